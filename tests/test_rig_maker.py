"""The maker's lumped model, rebuilt from the published numbers, is the one the shipped LQG
was designed on (its discrete plant ``lqg.Ad``, ``lqg.Bd`` in the controller file), and puts
the flexible mode at the 2.69 Hz the data's README quotes."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest
from scipy.io import loadmat

from flm_exu import rig
from flm_exu.rig import maker


def test_the_published_numbers_rebuild_the_lqg_design_plant():
    design = loadmat(rig.QUANSER_2DSFL / "stage1_lqg_controller.mat")["lqg"][0, 0]
    discrete = ct.c2d(maker.lumped_model(), 0.01, "zoh")
    # the published values have 4 digits (J11 = 0.06354: ±8e-5 relative): the matrices
    # agree to that, entry by entry (measured 4.9e-5 at most)
    np.testing.assert_allclose(discrete.A, design["Ad"], rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(discrete.B[:, 0], design["Bd"][:, 0], rtol=1e-4)
    # and the maker's J_L is the CAD inertia less m · 0.079² (the README's arithmetic)
    p = maker.PUBLISHED
    assert p["tip_inertia"] == pytest.approx(p["tip_inertia_cad"] - p["tip_mass"] * 0.079**2,
                                             abs=1e-5)
    # Ks = E w t³ / (4 L) and the gauge's (2/3)(L/t)
    assert p["lumped_stiffness"] == pytest.approx(
        p["youngs_modulus"] * p["width"] * p["thickness"]**3 / (4 * p["length"]), rel=1e-3)
    assert p["gauge_conversion"] == pytest.approx(2 * p["length"] / (3 * p["thickness"]),
                                                  rel=1e-4)


def test_the_lumped_flexible_mode_is_2_69_hz():
    assert maker.lumped_frequency() == pytest.approx(2.69, abs=0.005)


def test_the_lumped_model_in_closed_loop_rings_like_the_rig_but_damps_ten_times_more():
    """The README compares the lumped model's open-loop 2.69 Hz with the rig's closed-loop
    1.8 Hz. Closed by its own LQG (zero-order hold at 10 ms) the lumped model has a pair at
    1.88 Hz, 2 % above the rig's ringing, but with ζ = 0.40, where the rig's ringing decays
    with ζ ≤ 0.04 in every run (measured from 1 s after each step; some runs barely decay:
    a limit cycle, which no linear model gives): the lumped model's error is its damping."""
    block = rig.load_controller(rig.QUANSER_2DSFL / "stage1_lqg_controller.mat")
    modes = maker.closed_loop_modes(block)
    (f_lumped, zeta_lumped), _ = modes
    measured = [rig.measured_ringing(r) for r in rig.load_runs(rig.QUANSER_2DSFL
                                                               / "stage1_lqg_steps")]
    f_rig = np.mean([m.frequency for m in measured])
    assert f_lumped == pytest.approx(f_rig, rel=0.04)
    assert zeta_lumped == pytest.approx(0.40, abs=0.01)
    assert max(m.damping_ratio for m in measured) < 0.04
    assert zeta_lumped > 10 * max(m.damping_ratio for m in measured)
