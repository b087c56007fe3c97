"""Physics and machinery of the Craig-Bampton floating-frame model (``"cms"``).

Every test uses a mode cache in a temporary folder of this session (``FLM_EXU_CACHE`` is set
for the whole module), except the cache tests, which use their own folders.

Tolerances come from the discretisation, measured on the paper's link (Table I preset, rigid
joint, no payload; modes = in-plane HCB fixed-interface modes), errors against the beam's
frequency equation 13.391 / 35.316 / 65.209 / 116.564 Hz (docs/design.md).

The default mesh, the structured grid of 27-node bricks (mesh = "hex", mesh_size = element
length along the link, 4 root layers; flm_exu.models.cms.hexmesh):

    h       nu     modes  nodes   f1       f2       f3       f4
    0.018   0.33   8      1635    +0.017 % +0.171 % +0.343 % +0.395 %
    0.01    0.33   8      2805    +0.008   +0.144   +0.258   +0.231     (default)
    0.005   0.33   8      9855    +0.006   +0.130   +0.226   +0.186
    0.0025  0.33   8      19575   +0.006   +0.129   +0.225   +0.183
    0.018   0      8              +0.006   +0.023   +0.076   +0.144
    0.01    0      8              -0.001   +0.001   +0.007   +0.013
    0.0025  0      8              -0.003   -0.005   -0.011   -0.022
    0.01    0.33   3              +0.015   +0.313   +0.682
    0.01    0.33   4              +0.009   +0.167   +0.304   +0.287
    0.01    0.33   6              +0.008   +0.145   +0.260   +0.234
    0.01    0.33   12, 16         +0.008   +0.144   +0.257   +0.231

So at the default the 0.01-0.26 % above the beam splits into the Poisson effect of the
clamped root face (nu 0.33 vs 0 at 0.0025: +0.009, +0.134, +0.236, +0.205 %) and the mesh
(0.01 vs 0.0025: +0.002, +0.014, +0.033, +0.048 %; the root face's strain singularity keeps
the rate at h^1.5-2.6 instead of h^4); modal truncation beyond 8 modes is < 0.001 %. With
nu = 0 the converged solid is the Euler-Bernoulli beam to 0.02 % (the rest is shear and the
5-digit reference).

Netgen's 10-node tetrahedra (mesh = "tet", mesh_size = maxh), the mesh of earlier versions:

    maxh    nu     modes  nodes   f1       f2       f3       f4
    0.018   0.33   8              +0.221 % +0.903 % +1.956 % +2.785 %
    0.01    0.33   8      3k      +0.012   +0.191   +0.347   +0.321
    0.005   0.33   8              +0.008   +0.174   +0.306   +0.256
    0.0032  0.33   8      25k     +0.007   +0.153   +0.267   +0.220
    0.01    0      8              -0.001   +0.002   +0.009   +0.017
"""

import os
import stat
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import dataclasses

import numpy as np
import pytest

import flm_exu
from flm_exu import BangBang, LinkParams, SpinUp, natural_frequencies, simulate
from flm_exu.models import cms
from flm_exu.models.cms import (basis as cms_basis, eigen as cms_eigen, run as cms_run,
                                settings as cms_settings, stations as cms_stations,
                                solid as cms_solid)
from flm_exu.models.beam_modes import BeamProblem, solve_modes
from flm_exu.models.cms import CacheWarning, CMSSettings

# docs/design.md "Reference values": Table I hub, I = 5.253e-11 m^4, rigid joint, free pivot, no
# payload; roots of the beam's frequency equation (confirmed there by 200 Hermite elements).
HUB_FREQUENCIES_HZ = np.array([13.391, 35.316, 65.209, 116.564])


@pytest.fixture(scope="module", autouse=True)
def session_cache(tmp_path_factory):
    """A fresh mode cache for this module (also for calls with default settings)."""
    folder = tmp_path_factory.mktemp("cms_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FLM_EXU_CACHE", str(folder))
        yield folder


@pytest.fixture(scope="module")
def undamped(table1):
    return table1.replace(damping_ratio=0.0)


@pytest.fixture(scope="module")
def bangbang_default(table1):
    return simulate("cms", table1, BangBang(), 1.0).check()


def relative_peak_error(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# ------------------------------------------------------------------------------ frequencies
def test_frequencies_of_paper_case(table1):
    f = natural_frequencies("cms", table1, 3)
    np.testing.assert_allclose(f, HUB_FREQUENCIES_HZ[:3], rtol=0.01)
    # the table above: the default sits 0-0.4 % above the beam (mesh and Poisson both stiffen)
    assert np.all(f / HUB_FREQUENCIES_HZ[:3] - 1 > -2e-4)
    assert np.all(f / HUB_FREQUENCIES_HZ[:3] - 1 < 4e-3)


def test_poisson_effect_versus_discretisation(table1):
    """nu = 0 reproduces the beam; nu = 0.33 adds the clamped-root stiffening of 0-0.3 %."""
    f_nu = natural_frequencies("cms", table1, 4, CMSSettings(poisson_ratio=0.33))
    f_0 = natural_frequencies("cms", table1, 4, CMSSettings(poisson_ratio=0.0))
    # maxh 0.01, nu 0: mesh error alone, +0.000..0.02 % (table); 0.05 % covers it
    np.testing.assert_allclose(f_0, HUB_FREQUENCIES_HZ, rtol=5e-4)
    poisson = f_nu / f_0 - 1
    assert np.all(poisson > 0)                      # the clamp stops the anticlastic strain
    assert np.all(poisson < 4e-3)
    assert np.all(poisson[1:] > 1e-3)               # +0.16..0.34 % on f2..f4 (table)


def test_mesh_convergence_coarse(table1):
    """Conforming elements converge from above; the root face's strain singularity limits
    the rate to h^p with p >= 1.2 (table: 1.5-2.6), so halving the error needs h / 1.8 at
    most: from 0.018 m to 0.01 m the error against 0.005 m falls below half (measured
    0.20-0.33)."""
    f = np.array([natural_frequencies("cms", table1, 4, CMSSettings(mesh_size=h))
                  for h in (0.018, 0.01, 0.005)])
    assert np.all(np.diff(f, axis=0) < 0)
    assert np.all(f[-1] > HUB_FREQUENCIES_HZ)          # the Poisson clamp: above the beam
    assert np.all(f[1] - f[2] < 0.5 * (f[0] - f[2]))


def test_tetrahedra_and_bricks_agree(table1):
    """Netgen's tetrahedra (the independent mesh, mesh="tet") converge from above to the
    brick grid's frequencies: at maxh 0.01 m they lie above the 0.005 m grid by their own mesh
    error (table: 0.005-0.10 % against maxh 0.0032 m, which is itself 0.001-0.04 % above the
    converged grid), so by less than 0.15 %."""
    bricks = natural_frequencies("cms", table1, 4, CMSSettings(mesh_size=0.005))
    tets = natural_frequencies("cms", table1, 4, CMSSettings(mesh="tet", mesh_size=0.01))
    assert np.all(tets > bricks)
    np.testing.assert_allclose(tets, bricks, rtol=1.5e-3)


@pytest.mark.slow
def test_mesh_convergence_fine(table1):
    """Grid 0.01 -> 0.005 -> 0.0025 m (19.6k nodes): the mesh part of the error is < 0.05 %."""
    f = np.array([natural_frequencies("cms", table1, 4, CMSSettings(mesh_size=h))
                  for h in (0.01, 0.005, 0.0025)])
    assert np.all(np.diff(f, axis=0) < 0)                       # monotone from above
    np.testing.assert_allclose(f[0], f[-1], rtol=6e-4)          # table: <= 0.048 %
    f0 = np.array([natural_frequencies("cms", table1, 4,
                                       CMSSettings(mesh_size=h, poisson_ratio=0.0))
                   for h in (0.005, 0.0025)])
    np.testing.assert_allclose(f0[-1], HUB_FREQUENCIES_HZ, rtol=3e-4)   # table: 0.022 %
    poisson = f[-1] / f0[-1] - 1                                # converged Poisson effect
    assert np.all((poisson > 0) & (poisson < 3.5e-3))


def test_mode_count_convergence(table1):
    f = np.array([natural_frequencies("cms", table1, 3, CMSSettings(n_modes=m))
                  for m in (3, 6, 12)])
    # nested Ritz spaces: never increasing with more modes, and converged by 6 modes. Nested
    # only to the reduction's reproducibility: Exudyn's HCB uses ARPACK with a random start
    # vector ("results are not fully repeatable", exudyn.FEM), and identical builds were seen
    # to differ by up to 3e-7 of f1 (the 6 -> 12 step moves f1 by about 5e-7 of itself)
    assert np.all(np.diff(f, axis=0) <= 1e-6 * f[0])
    np.testing.assert_allclose(f[1], f[2], rtol=1e-4)
    assert np.all(f[0] - f[2] > 3 * (f[1] - f[2]))


@pytest.mark.slow
def test_mode_count_convergence_fine(table1):
    f8 = natural_frequencies("cms", table1, 4, CMSSettings(n_modes=8))
    f16 = natural_frequencies("cms", table1, 4, CMSSettings(n_modes=16))
    np.testing.assert_allclose(f8, f16, rtol=5e-5)


def test_payload_mass_and_inertia_match_the_beam(table1):
    """Point mass and rotary inertia at the tip against the beam's BVP with the same payload.

    With nu = 0 the model is the beam (0.02 % at maxh 0.01); J_p = 1e-4 kg m^2 lowers f4 by
    12 %, so the rotary-inertia term is really tested.
    """
    p = table1.replace(payload_mass=0.05, payload_inertia=1e-4)
    exact = solve_modes(BeamProblem.from_params(p, "hub"), 4).frequency_hz
    f = natural_frequencies("cms", p, 4, CMSSettings(poisson_ratio=0.0))
    np.testing.assert_allclose(f, exact, rtol=5e-4)
    no_inertia = solve_modes(BeamProblem.from_params(p.replace(payload_inertia=0.0), "hub"),
                             4).frequency_hz
    assert exact[3] < 0.95 * no_inertia[3]


def test_joint_spring_and_rotor_frequencies_match_the_amm(full):
    """With joint spring and rotor the AMM's hub modes are exact for its beam (test_amm)."""
    f_amm = natural_frequencies("amm", full, 4, {"n_modes": 6})
    f = natural_frequencies("cms", full, 4, CMSSettings(poisson_ratio=0.0))
    np.testing.assert_allclose(f, f_amm, rtol=5e-4)


def test_basis_holds_in_plane_bending_modes_only(table1):
    """The clamped solid's spectrum starts 3.29 (y), 19.3 (z), 20.6 (y), 57.8 (y), 113 (y),
    121 (z), 187 (y), 280 (y), 287 Hz (torsion) ...; only the y bending modes are kept."""
    basis = cms.mode_basis(table1, CMSSettings())
    assert basis.in_plane.all() and len(basis.clamped_frequencies) == CMSSettings().n_modes
    # clamped-free limit for I = 5.253e-11 (frequency equation, docs/design.md): 3.287,
    # 20.598, 57.676 Hz; the solid is +0.1..0.3 % stiffer (Poisson clamp and mesh, as for the
    # hub frequencies)
    rel = basis.clamped_frequencies[:3] / np.array([3.287, 20.598, 57.676]) - 1
    assert np.all((rel > 0) & (rel < 4e-3))
    assert np.all(np.diff(basis.clamped_frequencies) > 0)
    dropped = basis.dropped_frequencies
    # out-of-plane EB: 19.39 and 121.5 Hz for the 18.9 mm width (shear: the solid is softer)
    np.testing.assert_allclose(dropped[:2], [19.28, 120.59], rtol=5e-3)
    f = natural_frequencies("cms", table1, 5)
    assert np.min(np.abs(f[:, None] - dropped[None, :2])) > 1.0


# ------------------------------------------------------------------------------ dynamics
def test_result_fields_and_frames(bangbang_default, table1):
    r = bangbang_default
    n = len(r.t)
    assert r.tip_position.shape == (n, 2)
    for name in ("hub_angle", "hub_rate", "rotor_angle", "tip_deflection", "hub_torque"):
        assert getattr(r, name).shape == (n,)
    np.testing.assert_allclose(np.diff(r.t), 1e-3, rtol=1e-9)           # output_step
    # tip deflection in the hub frame, tip position inertial: consistent with each other
    c, s = np.cos(r.hub_angle), np.sin(r.hub_angle)
    np.testing.assert_allclose(-s * r.tip_position[:, 0] + c * r.tip_position[:, 1],
                               r.tip_deflection, atol=1e-12)
    along = c * r.tip_position[:, 0] + s * r.tip_position[:, 1]
    assert np.max(np.abs(along - table1.length)) < 2e-3                  # foreshortening only
    # planar: the out-of-plane tip motion is mesh-asymmetry noise (< 1e-4 of the in-plane)
    assert np.max(np.abs(r.extra["tip_z"])) < 1e-4 * np.max(np.abs(r.tip_deflection))
    np.testing.assert_array_equal(r.rotor_angle, r.hub_angle)            # rigid joint, G = 1
    assert r.extra["modal_coordinates"].shape == (n, CMSSettings().n_modes)
    assert r.stats["steps"] == round(1.0 / CMSSettings().dt) == 2000      # dt = 5e-4


def test_agreement_with_amm_paper_case(bangbang_default, table1):
    """The paper case (zeta_1 = 0.01) against the AMM with 4 hub modes.

    Measured at the defaults: hub angle 0.04 % of its peak, tip deflection 0.6 % of its peak.
    The AMM uses the paper's I = 5.253e-11 and an EB beam (no nu); the CMS meshes the
    rectangle with that same A and I (section_rectangle), so its only physical difference is
    the +0.16..0.28 % Poisson stiffening of the clamped root (test_poisson_effect...), plus
    the time step (default dt = 5e-4: 0.4 % tip error against dt = 2.5e-5, CMSSettings.dt).
    """
    a = simulate("amm", table1, BangBang(), 1.0, {"n_modes": 4}).check()
    r = bangbang_default
    np.testing.assert_allclose(r.t, a.t, atol=1e-12)
    assert relative_peak_error(r.hub_angle, a.hub_angle) < 0.01
    assert relative_peak_error(r.tip_deflection, a.tip_deflection) < 0.05
    # and the rigid-body limit of the motion (docs/design.md: 0.664622 rad) within 0.5 %
    assert abs(r.hub_angle[-1] - 0.664622) < 5e-3 * 0.664622


def test_undamped_difference_to_amm_is_the_poisson_stiffening(undamped):
    """Without damping the late tip history is sensitive to 0.2 % frequency shifts.

    Undamped, nu = 0.33 differs from the AMM by ~11 % of the tip peak at t ~ 1 s: the
    +0.16 % / +0.28 % higher f2 / f3 of the clamped solid turn into phase drift of the
    35/65 Hz ringing. With nu = 0 (the solid as an EB beam) the same run agrees to 0.2 %.
    So the difference is the 3D root physics, not an error of either model. Undamped tip
    histories need dt = 1e-4 (0.3 % error; the default 5e-4 gives 7.9 %, CMSSettings.dt).
    """
    # both linear models without stiffening (undamped, that alone is 34 % of the tip peak by
    # t = 1 s, flm_exu.checks.stiffening): the stiffening check is off to compare them as they are
    # (the AMM has the check too since f821893)
    a = simulate("amm", undamped, BangBang(), 1.0, {"n_modes": 4,
                                                     "max_stiffening_error": None}).check()
    r0 = simulate("cms", undamped, BangBang(), 1.0, {"poisson_ratio": 0.0, "dt": 1e-4,
                                                     "max_stiffening_error": None}).check()
    assert relative_peak_error(r0.hub_angle, a.hub_angle) < 1e-3
    assert relative_peak_error(r0.tip_deflection, a.tip_deflection) < 0.01
    r = simulate("cms", undamped, BangBang(), 1.0, {"poisson_ratio": 0.33, "dt": 1e-4,
                                                    "max_stiffening_error": None}).check()
    early = r.t <= 0.5
    # the first half (before the drift accumulates) still agrees to ~1 %
    assert (np.max(np.abs(r.tip_deflection - a.tip_deflection)[early])
            < 0.02 * np.max(np.abs(a.tip_deflection)))
    assert relative_peak_error(r.tip_deflection, a.tip_deflection) > 0.03


#: energy tests of undamped or payload runs: the tip history there is off the stiffened one by
#: more than the default max_stiffening_error (undamped paper case: estimate 0.34, true 0.28
#: against the converged ANCF; flm_exu.checks.stiffening), which is not what these tests check
_NO_STIFFENING_CHECK = {"max_stiffening_error": None}
#: the energy balance tests hold the balance, not the accuracy: an undamped link at the
#: default step is 7.7 % off the tip of a run at dt/8, which the step check reports (its
#: estimate 0.12, beyond 0.1): those tests switch it off
_BALANCE_ONLY = {"max_step_error": None}


def test_energy_balance_undamped(undamped):
    r = simulate("cms", undamped, BangBang(), 1.0, _NO_STIFFENING_CHECK | _BALANCE_ONLY).check()
    scale = np.max(np.abs(r.energy.input_work))
    assert scale > 0.05
    np.testing.assert_array_equal(r.energy.dissipated, 0.0)
    # measured 5.2e-5 (2e-6 with a 1e-6 N Newton tolerance: the default's drive-scaled 3.3e-4 N
    # is what remains; the time-step error of the default dt is 60 times larger in the tip)
    assert np.max(np.abs(r.energy_residual)) < 1e-3 * scale
    np.testing.assert_array_equal(r.energy.joint, 0.0)


def test_energy_balance_with_all_losses(full):
    r = simulate("cms", full, BangBang(), 1.5).check()
    e = r.energy
    scale = np.max(np.abs(e.input_work))
    assert e.dissipated[-1] > 0.5 * e.input_work[-1]                  # the losses really act
    assert np.max(e.joint) > 0                                         # the spring works
    assert np.max(np.abs(r.energy_residual)) < 1e-3 * scale           # measured 7.0e-6
    # Coulomb friction never exceeds T_s (exact stiction: the holding torque is tested
    # against it at every step's end)
    assert np.all(np.abs(r.extra["friction_torque"]) <= full.friction_torque * (1 + 1e-3))
    a = simulate("amm", full, BangBang(), 1.5, {"n_modes": 4}).check()
    assert relative_peak_error(r.hub_angle, a.hub_angle) < 0.01        # measured 0.16 %
    # measured 1.2 %: mostly the 4-mode AMM's missing stiffening and the CMS step (the exact
    # stiction no longer depends on the Newton tolerance, tests/test_ancf_features.py)
    assert relative_peak_error(r.tip_deflection, a.tip_deflection) < 0.05


def test_energy_balance_payload_and_trapezoidal(table1):
    p = table1.replace(payload_mass=0.05, payload_inertia=1e-5)
    r = simulate("cms", p, BangBang(), 1.0,
                 {"integrator": "trapezoidal", "dt": 2e-4, **_NO_STIFFENING_CHECK}).check()
    scale = np.max(np.abs(r.energy.input_work))
    assert np.max(np.abs(r.energy_residual)) < 1e-3 * scale


def test_prescribed_spin_up(undamped):
    drive = SpinUp(omega=4.0, t_ramp=1.0)
    r = simulate("cms", undamped, drive, 1.5).check()
    np.testing.assert_allclose(r.hub_angle, drive.angle(r.t), atol=1e-9)
    scale = np.max(np.abs(r.energy.input_work))
    assert np.max(np.abs(r.energy_residual)) < 1e-3 * scale
    a = simulate("amm", undamped, drive, 1.5, {"n_modes": 4}).check()
    # slow motion, quasi-static deflection: the two linear-elastic models agree closely
    assert relative_peak_error(r.tip_deflection, a.tip_deflection) < 0.02   # measured 0.4 %
    assert relative_peak_error(r.hub_torque, a.hub_torque) < 0.02           # measured 0.3 %


def test_fast_spin_beyond_the_model_limit_is_a_failure(undamped):
    """No geometric stiffening: spun near the first clamped frequency (20.7 rad/s) the linear
    floating-frame body softens and diverges. The run must say so, not return garbage."""
    r = simulate("cms", undamped, SpinUp(omega=30.0, t_ramp=0.5), 1.5, {"dt": 5e-4})
    assert not r.success
    assert "max_deflection" in r.message and "ancf" in r.message
    # the result is the valid part only (validity.finalize): up to the first sample beyond
    # max_deflection L, while the run went on to diverge (the message gives its peak)
    limit = CMSSettings().max_deflection * undamped.length
    assert 0.9 * limit < np.max(np.abs(r.tip_deflection)) <= limit
    peak = float(r.message.split("(peak ")[1].split(" m)")[0])
    assert peak > 0.25 * undamped.length
    with pytest.raises(flm_exu.SimulationError, match="geometric stiffening"):
        r.check()
    # a Newton failure (here the divergence itself at 60 rad/s) gives the valid part of the run
    r = simulate("cms", undamped, SpinUp(omega=60.0, t_ramp=0.5), 2.0, {"dt": 1e-3})
    assert not r.success and "CMSSettings" in r.message
    assert len(r.t) == len(r.hub_angle) == len(r.energy.kinetic) < 2001


def test_newton_failure_after_leaving_the_range_names_the_range(table1, capfd):
    """The paper link spun at 30 rad/s (past its first clamped frequency,
    20.7 rad/s) leaves the small-deformation range at t = 0.15 s, diverges and makes Newton
    fail at t = 3.04 s (2.79 s on Netgen's mesh). The cause is the range, so the message must name
    it first (with the Newton failure after it), and the result is the finite part before the range
    was left.
    Exudyn's "DYNAMIC SOLVER FAILED" banner must not reach stdout."""
    r = simulate("cms", table1, SpinUp(omega=30.0, t_ramp=0.5), 5.0, {"dt": 1e-3})
    assert not r.success
    assert r.message.startswith("tip deflection") and "CMSSettings.max_deflection" in r.message
    assert "'ancf' model" in r.message
    assert "(the solver then reported: Newton did not converge" in r.message
    limit = CMSSettings().max_deflection * table1.length
    assert 0 < len(r.t) < 1000 and np.max(np.abs(r.tip_deflection)) <= limit
    for values in (r.t, r.hub_angle, r.tip_deflection, r.energy.kinetic, r.energy_residual):
        assert np.all(np.isfinite(values))
    out = capfd.readouterr().out
    assert "SOLVER FAILED" not in out and out.strip() == ""


def test_energy_residual_bound():
    """A residual above max_energy_residual (1 % of the peak input work)
    marks the run failed, with the part before it. The default paper case leaves 6.3e-6
    (trapezoidal rule, Newton tolerance): 1/1600 of the bound. Generalized-alpha with
    rho_inf = 0 at dt = 1e-3 s on the undamped link dissipates the 35-116 Hz modes that the
    torque steps ring numerically (no sensor sees it): measured residual above 1 % from the
    0.5 s switch on; the trapezoidal rule (rho_inf = 1) at the same step balances."""
    p = LinkParams.from_preset("paper_table1")
    r = simulate("cms", p, BangBang(), 1.0).check()
    assert r.relative_energy_residual < 1e-2 / 100 and r.stats["validity"] == "ok"
    undamped = p.replace(damping_ratio=0.0)
    r = simulate("cms", undamped, BangBang(), 1.0, {"dt": 1e-3, "spectral_radius": 0.0,
                                                    **_NO_STIFFENING_CHECK, **_BALANCE_ONLY})
    assert not r.success and "CMSSettings.max_energy_residual" in r.message
    assert "reduce CMSSettings.dt" in r.message and "spectral_radius=1" in r.message
    assert 0.45 < r.t[-1] < 1.0
    scale = np.max(np.abs(r.energy.input_work))
    assert np.max(np.abs(r.energy_residual)) <= 1e-2 * scale
    ok = simulate("cms", undamped, BangBang(), 1.0, {"dt": 1e-3, "spectral_radius": 1.0,
                                                     **_NO_STIFFENING_CHECK, **_BALANCE_ONLY})
    assert ok.check().relative_energy_residual < 1e-3


# ------------------------------------------------------------------------------ speed machinery
def _assert_same_result(a, b, rtol=1e-12):
    assert a.success == b.success
    assert a.message.split(";")[0][:40] == b.message.split(";")[0][:40]
    np.testing.assert_array_equal(a.t, b.t)
    arrays = [(name, getattr(a, name), getattr(b, name))
              for name in ("hub_angle", "hub_rate", "rotor_angle", "tip_deflection",
                           "tip_position", "hub_torque")]
    arrays += [(f"energy.{name}", getattr(a.energy, name), getattr(b.energy, name))
               for name in a.energy.FIELDS]
    arrays += [(f"extra.{name}", a.extra[name], b.extra[name]) for name in a.extra]
    for name, x, y in arrays:
        assert x.shape == y.shape, name
        scale = max(float(np.max(np.abs(x), initial=0.0)), 1e-300)
        assert float(np.max(np.abs(x - y), initial=0.0)) <= rtol * scale, name


def _one_run(case, table1, full):
    return {
        "paper": (table1, BangBang(), 0.6, {}),
        "spring_bearing_payload": (full.replace(friction_torque=0.0, payload_mass=0.05,
                                                payload_inertia=1e-5),
                                   BangBang(), 0.6, {"dt": 2.5e-4}),
        "odd_output_step": (table1, flm_exu.TabulatedTorque(times=(0.0, 0.1, 0.3),
                                                            torques=(0.0, 0.2, -0.1)),
                            0.3, {"dt": 1e-4, "output_step": 7e-4}),
        "friction": (full, BangBang(), 0.3, {}),
        "prescribed": (table1, SpinUp(omega=4.0, t_ramp=0.4), 0.3, {}),
    }[case]


@pytest.mark.parametrize("case", ["paper", "spring_bearing_payload", "odd_output_step",
                                  "friction", "prescribed"])
def test_one_recording_path_gives_exudyns_own_energies(case, table1, full):
    """One recording path for every drive (C++ sensors every step, the energies in
    numpy from the reduced matrices afterwards, no Python sensor). The energies at the final
    state must be Exudyn's own KineticEnergy / PotentialEnergy outputs of the body, the hub
    and the rotor, and the tip position the tip marker's, to round-off; the output grid ends
    on the last step."""
    from flm_exu.models import exudyn_adapter as ex

    params, drive, t_end, changes = _one_run(case, table1, full)
    settings = CMSSettings(**changes)
    model = cms.build_model(params, settings, drive)
    status, rows = cms.run_model(model, params, settings, drive, t_end)
    r = cms_run._collect(model, params, settings, drive, status, rows)
    assert status.ok and rows == round(t_end / settings.dt) + 1
    assert r.t[-1] == pytest.approx(t_end, abs=1e-12)
    mbs, b = model.mbs, model.body
    KE, PE = ex.OV.KineticEnergy, ex.OV.PotentialEnergy
    origin = [0.0, 0.0, 0.0]
    kinetic = mbs.GetObjectOutputBody(b.body, KE, localPosition=origin)
    if b.hub is not None:
        kinetic += mbs.GetObjectOutputBody(b.hub, KE, localPosition=origin)
    if model.drive.rotor_node is not None:
        rate = float(np.ravel(mbs.GetNodeOutput(model.drive.rotor_node, ex.OV.Coordinates_t))[0])
        kinetic += 0.5 * params.reflected_rotor_inertia * rate**2
    strain = mbs.GetObjectOutputBody(b.body, PE, localPosition=origin)
    # the tip position from the modal coordinates is the tip-face marker's
    np.testing.assert_allclose(r.tip_position[-1], mbs.GetMarkerOutput(b.tip_marker,
                                                                       ex.OV.Position)[:2],
                               rtol=0, atol=1e-14 * params.length)
    assert r.extra["tip_z"][-1] == pytest.approx(
        mbs.GetMarkerOutput(b.tip_marker, ex.OV.Position)[2], abs=1e-14 * params.length)
    assert r.energy.kinetic[-1] == pytest.approx(kinetic, rel=1e-12)
    assert r.energy.strain[-1] == pytest.approx(strain, rel=1e-10)
    # and simulate is build -> run -> collect -> finalize
    _assert_same_result(simulate("cms", params, drive, t_end, settings), r)


def test_failed_runs_keep_their_valid_part(table1):
    """A Newton failure keeps the rows stored before it; a run beyond max_deflection keeps
    the part within it (validity.finalize), both finite."""
    r = simulate("cms", table1.replace(damping_ratio=0.0), BangBang(amplitude=30.0), 1.0,
                 {"dt": 1e-3})
    assert not r.success and "Newton" in r.message and 2 < len(r.t) < 1001
    r = simulate("cms", table1, BangBang(), 0.6, {"max_deflection": 0.01})
    assert not r.success and "max_deflection" in r.message
    assert np.max(np.abs(r.tip_deflection)) <= 0.01 * table1.length
    for values in (r.t, r.tip_deflection, r.energy.kinetic, r.energy_residual):
        assert np.all(np.isfinite(values))


def test_grid_torque_samples_are_the_per_step_samples():
    from flm_exu.models import exudyn_adapter as ex
    from flm_exu.drives import TorqueDrive

    class ScalarOnly(TorqueDrive):          # a drive that cannot take arrays
        def torque(self, t):
            return 0.1 if float(t) >= 0.05 else 0.0

        def breakpoints(self, t_end):
            return np.array([0.05])

    dt = 1e-3
    for drive in (BangBang(), flm_exu.TabulatedTorque(times=(0.0, 0.31, 0.7),
                                                      torques=(0.0, 0.2, -0.1)), ScalarOnly()):
        got = ex.grid_torque_samples(drive, dt, 0, 1001)
        want = [ex.sampled_torque(drive, round(k * dt / dt) * dt, dt) for k in range(1001)]
        np.testing.assert_array_equal(got, want)


def test_default_newton_tolerance_depends_on_friction(table1, full):
    assert CMSSettings().newton_relative_tolerance(table1) == cms.RELATIVE_TOLERANCE == 1e-5
    assert CMSSettings().newton_relative_tolerance(full) == 1e-8
    assert CMSSettings(relative_tolerance=1e-6).newton_relative_tolerance(full) == 1e-6


def test_default_newton_tolerance_costs_no_accuracy(table1):
    """The defaults (relative 1e-5, absolute 1e-3 of the drive's force scale: 3e-4 here)
    against 1e-8 / 1e-6 on the paper case: the same history to 5e-5 of its peak (measured
    9e-6 tip, 2e-6 hub angle; the time-step error of the default dt is 4e-3, so the
    Newton error is 1/400 of it) and an energy residual below 1e-5 of the input work
    (measured 6.3e-6), with 30 % fewer Newton iterations (4660 against 6751)."""
    loose = simulate("cms", table1, BangBang(), 1.0).check()
    assert loose.stats["absolute_tolerance"] == pytest.approx(1e-3 * 0.3 / table1.length)
    tight = simulate("cms", table1, BangBang(), 1.0,
                     {"relative_tolerance": 1e-8, "absolute_tolerance": 1e-6}).check()
    assert relative_peak_error(loose.tip_deflection, tight.tip_deflection) < 5e-5
    assert relative_peak_error(loose.hub_angle, tight.hub_angle) < 5e-5
    assert loose.relative_energy_residual < 1e-5
    assert loose.stats["newton_iterations"] < 0.8 * tight.stats["newton_iterations"]


def test_basis_is_kept_in_memory_while_its_file_is_unchanged(tmp_path, table1, monkeypatch):
    settings = CMSSettings(cache_dir=str(tmp_path), mesh_size=0.018)
    first = cms.mode_basis(table1, settings)
    loaded = cms.mode_basis(table1, settings)
    assert loaded.source == "cache"

    def no_read(*args, **kwargs):
        raise AssertionError("the cache file was read again although it is unchanged")

    with monkeypatch.context() as mp:
        mp.setattr(cms_basis, "_read_cache", no_read)
        again = cms.mode_basis(table1, settings)
    assert again.source == "cache" and again.interface is loaded.interface
    np.testing.assert_array_equal(again.clamped_frequencies, first.clamped_frequencies)
    # a changed file (same size, same key) is read and verified again
    with np.load(first.path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["massMatrixReduced"] = arrays["massMatrixReduced"] * 1.01
    np.savez(first.path, **arrays)
    with pytest.warns(CacheWarning, match="checksum"):
        assert cms.mode_basis(table1, settings).source == "built"


# ------------------------------------------------------------------------------ cache
def test_cache_is_reused(tmp_path, table1, monkeypatch):
    settings = CMSSettings(cache_dir=str(tmp_path))
    first = cms.mode_basis(table1, settings)
    assert first.source == "built" and first.path.is_file()
    assert first.path.parent == tmp_path / "cms"

    def no_build(*args, **kwargs):
        raise AssertionError("the basis was rebuilt although it is cached")

    monkeypatch.setattr(cms_basis, "_build_basis", no_build)
    second = cms.mode_basis(table1, settings)
    assert second.source == "cache"
    np.testing.assert_array_equal(second.clamped_frequencies, first.clamped_frequencies)
    np.testing.assert_array_equal(second.interface.modeBasis, first.interface.modeBasis)
    r = simulate("cms", table1, BangBang(), 0.3, settings).check()
    assert r.stats["basis_source"] == "cache"
    # the hub, drive and damping are not part of the basis: same file
    assert cms.cache_path(table1.replace(hub_inertia=1e-3, damping_ratio=0.0),
                          settings) == first.path


def test_cache_key_covers_the_basis(tmp_path, table1):
    s = CMSSettings(cache_dir=str(tmp_path))
    base = cms.cache_path(table1, s)
    others = [cms.cache_path(table1, CMSSettings(cache_dir=str(tmp_path), poisson_ratio=0.3)),
              cms.cache_path(table1, CMSSettings(cache_dir=str(tmp_path), mesh_size=0.011)),
              cms.cache_path(table1, CMSSettings(cache_dir=str(tmp_path), n_modes=9)),
              cms.cache_path(table1.replace(payload_mass=0.01), s),
              cms.cache_path(table1.replace(payload_inertia=1e-6), s),
              cms.cache_path(table1.replace(youngs_modulus=70e9), s),
              cms.cache_path(table1.replace(length=0.8), s)]
    assert len({base, *others}) == len(others) + 1


def test_damaged_cache_is_rebuilt(tmp_path, table1):
    settings = CMSSettings(cache_dir=str(tmp_path), mesh_size=0.018)
    good = cms.mode_basis(table1, settings)
    path = good.path
    # 1) truncated file (a crash while copying, a full disk)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.warns(CacheWarning, match="not usable"):
        again = cms.mode_basis(table1, settings)
    assert again.source == "built"
    np.testing.assert_allclose(again.clamped_frequencies, good.clamped_frequencies, rtol=1e-6)
    assert cms.mode_basis(table1, settings).source == "cache"     # the rebuilt file is good
    # 2) a valid zip whose stiffness matrix was changed: the checksum catches it
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["stiffnessMatrixReduced"] = arrays["stiffnessMatrixReduced"] * 1.01
    np.savez(path, **arrays)
    with pytest.warns(CacheWarning, match="checksum"):
        assert cms.mode_basis(table1, settings).source == "built"
    # 3) an entry written for another basis under this name (stale key)
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["flm_key"] = np.array('{"stale": true}')
    np.savez(path, **arrays)
    with pytest.warns(CacheWarning, match="stale"):
        assert cms.mode_basis(table1, settings).source == "built"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert cms.mode_basis(table1, settings).source == "cache"
    assert not list(path.parent.glob("*.tmp"))                     # atomic writes leave none


def test_warm_cache_run_does_not_import_ngsolve(tmp_path):
    """ngsolve is imported only to build a basis on Netgen's mesh (mesh="tet"): neither the
    default brick grid nor a run from the cache imports it. Each process runs the given
    (mesh, expected basis source) pairs in turn and reports whether either module was
    imported by then (the two runs from the cache share one process: neither may import it)."""
    def run(*runs):
        code = textwrap.dedent(f"""
            import sys
            from flm_exu import LinkParams, BangBang, simulate
            p = LinkParams.from_preset("paper_table1")
            for mesh, source in {list(runs)!r}:
                s = {{"cache_dir": {str(tmp_path)!r}, "mesh_size": 0.018, "dt": 1e-3,
                      "max_step_error": None,
                      "mesh": mesh}}
                r = simulate("cms", p, BangBang(), 0.2, s).check()
                assert r.stats["basis_source"] == source, (mesh, r.stats["basis_source"])
            print("ngsolve" in sys.modules, "netgen" in sys.modules)
        """)
        out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                             text=True)
        return out.stdout.strip().splitlines()[-1]

    assert run(("hex", "built")) == "False False"
    assert run(("tet", "built")) == "True True"
    assert run(("tet", "cache"), ("hex", "cache")) == "False False"


def test_the_coarsest_grid_still_classifies_its_modes(table1):
    """mesh_size = L/8, the largest allowed: the in-plane classification slices the grid per
    node plane, so the coarse grid's modes are recognised (slices one mesh size wide
    averaged the higher modes away: RuntimeError "bug of the mode classification"). Its
    first clamped frequency is the converged grid's to 0.5 % (measured +0.30 % against the
    0.0025 m grid: 8 quadratic elements resolve the first mode, the sixth is 16 % high)."""
    basis = cms.mode_basis(table1, CMSSettings(mesh_size=table1.length / 8, use_cache=False))
    f = basis.clamped_frequencies
    assert len(f) == 6 and np.all(np.diff(f) > 0)
    fine = cms.mode_basis(table1, CMSSettings(n_modes=1))          # the default grid
    np.testing.assert_allclose(f[0], fine.clamped_frequencies[0], rtol=5e-3)


def test_tetrahedra_without_ngsolve_are_refused_before_meshing(table1, monkeypatch):
    """ngsolve is an optional dependency (``flm_exu[tet]``): without it mesh="tet" is bad
    input with the fix in the message, and the default grid still runs."""
    real = cms_settings.importlib.util.find_spec
    monkeypatch.setattr(cms_settings.importlib.util, "find_spec",
                        lambda name, *a: None if name == "ngsolve" else real(name, *a))
    with pytest.raises(ValueError, match=r"CMSSettings.mesh = 'tet'.*pip install 'flm_exu\[tet\]'"):
        natural_frequencies("cms", table1, 2, {"mesh": "tet", "use_cache": False})
    assert natural_frequencies("cms", table1, 2, {"mesh_size": 0.018}).shape == (2,)


def test_bases_with_other_mode_counts_share_one_mesh(tmp_path, table1, monkeypatch):
    """Bases of one geometry and mesh size that differ only in n_modes or the
    payload mesh and import the solid once per process (the payload goes on a copy of its
    mass matrix, so a later unloaded basis is unloaded); their reduced matrices are those of a fresh
    build up to the eigensolver's own run-to-run spread (two fresh builds differ by 1e-9 in the
    reduced stiffness and in the modes' signs): frequencies to 1e-8."""
    s4 = CMSSettings(cache_dir=str(tmp_path), mesh_size=0.018, n_modes=4)
    first = cms.mode_basis(table1, s4)
    assert first.timings["solid"] in ("built", "reused")

    def no_mesh(*args, **kwargs):
        raise AssertionError("the solid was meshed again")

    loaded = table1.replace(payload_mass=0.05, payload_inertia=1e-5)
    with monkeypatch.context() as mp:
        mp.setattr(cms_solid, "_mesh_and_import", no_mesh)
        heavy = cms.mode_basis(loaded, s4)              # the payload on a copy of the mass
        six = cms.mode_basis(table1, dataclasses.replace(s4, n_modes=6))
    assert heavy.timings["solid"] == "reused"
    assert six.source == "built" and six.timings["solid"] == "reused"
    heavy_fresh = cms.mode_basis(loaded, dataclasses.replace(s4, use_cache=False))
    np.testing.assert_allclose(heavy.clamped_frequencies, heavy_fresh.clamped_frequencies,
                               rtol=1e-5)
    assert heavy.clamped_frequencies[0] < 0.7 * first.clamped_frequencies[0]
    assert six.timings["mesh"] == 0.0 and six.timings["import"] == 0.0
    fresh = cms.mode_basis(table1, CMSSettings(mesh_size=0.018, n_modes=6, use_cache=False))
    assert fresh.timings["solid"] == "built"        # use_cache=False: always mesh and reduce
    np.testing.assert_allclose(six.clamped_frequencies, fresh.clamped_frequencies, rtol=1e-5)
    np.testing.assert_allclose(six.clamped_frequencies[:4], first.clamped_frequencies,
                               rtol=1e-5)
    # the reduced mass is the identity of mass-normalised modes to round-off; the reduced
    # stiffness (the eigenvalues) differs between two fresh builds by up to 1.8e-6 (measured,
    # three builds: ARPACK's start vector), so the shared solid is held to ten times that
    np.testing.assert_allclose(np.diag(six.interface.massMatrixReduced),
                               np.diag(fresh.interface.massMatrixReduced), rtol=1e-12)
    np.testing.assert_allclose(np.diag(six.interface.stiffnessMatrixReduced),
                               np.diag(fresh.interface.stiffnessMatrixReduced), rtol=2e-5)


def test_fewer_modes_take_the_solids_eigensolution(tmp_path, table1, monkeypatch):
    """A basis with no more in-plane modes than one already solved for the same
    solid and payload takes that solution's first modes (no eigensolve); they are the modes
    of a solve of its own to the eigensolver's round-off (fresh builds of the old code
    differed by 1.8e-6 in the reduced stiffness, see above), and the in-plane selection is
    the same (same dropped out-of-plane frequencies below the highest kept mode)."""
    s8 = CMSSettings(cache_dir=str(tmp_path), mesh_size=0.018, n_modes=8)
    eight = cms.mode_basis(table1, s8)

    def no_solve(*args, **kwargs):
        raise AssertionError("solved again")

    with monkeypatch.context() as mp:
        mp.setattr(cms_eigen, "_clamped_eigensolution", no_solve)
        three = cms.mode_basis(table1, dataclasses.replace(s8, n_modes=3))
    own = cms.mode_basis(table1, dataclasses.replace(s8, n_modes=3, use_cache=False))
    assert own.timings["clamped_modes_computed"] < eight.timings["clamped_modes_computed"]
    np.testing.assert_array_equal(three.clamped_frequencies, eight.clamped_frequencies[:3])
    np.testing.assert_allclose(three.clamped_frequencies, own.clamped_frequencies, rtol=2e-6)
    k3, k_own = three.interface.stiffnessMatrixReduced, own.interface.stiffnessMatrixReduced
    np.testing.assert_allclose(np.diag(k3), np.diag(k_own), rtol=2e-5)
    # off the diagonal both are round-off of the modes' K-orthogonality (measured 1e-9)
    np.testing.assert_allclose(k3 - np.diag(np.diag(k3)), 0.0, atol=1e-8 * k_own.max())
    np.testing.assert_allclose(three.dropped_frequencies, own.dropped_frequencies, rtol=2e-6)


def test_fresh_builds_are_identical(table1):
    """The eigensolver's start vector is fixed (cms_eigen._EIGEN_SEED): two builds of one basis,
    in any state of the process, give the same arrays (ARPACK's own start vector gave
    1e-9 … 2e-6 between builds), so a basis built in a study's worker is the parent's."""
    s = CMSSettings(mesh_size=0.018, n_modes=4, use_cache=False)
    a, b = cms.mode_basis(table1, s), cms.mode_basis(table1, s)
    for name, value in a.interface.GetDictionary().items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(value, b.interface.GetDictionary()[name], err_msg=name)


def test_reduced_body_is_exudyns(table1):
    """cms_basis._reduced_body (vectorised skew matrices) gives what Exudyn's
    ObjectFFRFreducedOrderInterface constructor gives for the same FE model and modes:
    the same formulas and operations, so equal to round-off (measured: identical)."""
    from exudyn.FEM import ObjectFFRFreducedOrderInterface

    s = CMSSettings(mesh_size=0.018, n_modes=3, use_cache=False)
    solid = cms_solid._solid(table1, s)
    cms_solid._add_payload(solid, table1.replace(payload_mass=0.05, payload_inertia=1e-5))
    modes, _, in_plane, _, _ = cms_eigen._clamped_modes(solid, table1, 3)
    modes = np.ascontiguousarray(modes[:, np.flatnonzero(in_plane)[:3]])
    ours = cms_basis._reduced_body(solid.fem, modes).GetDictionary()
    solid.fem.modeBasis = {"matrix": modes, "type": "HCBmodes"}
    theirs = ObjectFFRFreducedOrderInterface(solid.fem, rigidBodyNodeType=cms.NODE_TYPE
                                             ).GetDictionary()
    assert set(ours) == set(theirs)
    for name, value in theirs.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_allclose(ours[name], value, rtol=1e-13,
                                       atol=1e-13 * max(np.abs(value).max(), 1e-300),
                                       err_msg=name)
        else:
            assert str(ours[name]) == str(value), name


def test_cache_can_be_switched_off(tmp_path, table1):
    settings = CMSSettings(cache_dir=str(tmp_path), use_cache=False, mesh_size=0.018)
    basis = cms.mode_basis(table1, settings)
    assert basis.source == "built" and basis.path is None
    assert cms.mode_basis(table1, settings).source == "built"
    assert not any(tmp_path.rglob("*"))


def test_unwritable_cache_does_not_stop_a_run(tmp_path, table1, monkeypatch):
    def refuse(*args, **kwargs):
        raise PermissionError("read-only file system")

    monkeypatch.setattr(cms_basis, "_write_cache", refuse)
    settings = CMSSettings(cache_dir=str(tmp_path / "ro"), mesh_size=0.018)
    with pytest.warns(CacheWarning, match="could not write"):
        basis = cms.mode_basis(table1, settings)
    assert basis.source == "built" and basis.path is None


def test_cache_dir_default_from_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("FLM_EXU_CACHE", str(tmp_path / "x"))
    assert CMSSettings().resolved_cache_dir() == tmp_path / "x" / "cms"
    monkeypatch.delenv("FLM_EXU_CACHE")
    assert cms.default_cache_dir() == Path.home() / ".cache" / "flm_exu"


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("changes, field", [
    ({"n_modes": 0}, "n_modes"),
    ({"n_modes": 2.5}, "n_modes"),
    ({"n_modes": 1000}, "n_modes"),
    ({"mesh_size": 0.0}, "mesh_size"),
    ({"mesh_size": -0.01}, "mesh_size"),
    ({"mesh_size": float("nan")}, "mesh_size"),
    ({"poisson_ratio": 0.5}, "poisson_ratio"),
    ({"poisson_ratio": -0.1}, "poisson_ratio"),
    ({"dt": 0.0}, "dt"),
    ({"spectral_radius": 1.5}, "spectral_radius"),
    ({"integrator": "rk4"}, "integrator"),
    ({"element_order": 3}, "element_order"),
    ({"newton": "quasi"}, "newton"),
    ({"max_deflection": 0.0}, "max_deflection"),
    ({"output_step": 0.0}, "output_step"),
])
def test_bad_settings(changes, field):
    with pytest.raises(ValueError, match=f"CMSSettings.{field}"):
        CMSSettings(**changes)


def test_bad_input_against_the_parameters(table1):
    # the grid: between 8 and 2000 elements along the 0.9 m link
    with pytest.raises(ValueError, match=r"mesh_size.*\[0.00045, 0.1125\] m"):
        simulate("cms", table1, BangBang(), 1.0, {"mesh_size": 0.2})
    with pytest.raises(ValueError, match="mesh_size"):
        natural_frequencies("cms", table1, 3, {"mesh_size": 1e-4})
    # Netgen: a mesh coarser than the section would span the whole link cross-section
    with pytest.raises(ValueError, match="mesh_size.*larger than the link's section"):
        simulate("cms", table1, BangBang(), 1.0, {"mesh_size": 0.05, "mesh": "tet"})
    with pytest.raises(ValueError, match="mesh_size"):
        natural_frequencies("cms", table1, 3, {"mesh_size": 1e-4, "mesh": "tet"})
    with pytest.raises(ValueError, match="CMSSettings.mesh"):
        CMSSettings(mesh="quad")
    with pytest.raises(ValueError, match="CMSSettings.dt"):
        # misses the spin-up's ramp end (a torque's switches and t_end may lie anywhere)
        simulate("cms", table1, SpinUp(omega=1.0, t_ramp=0.2), 1.0, {"dt": 3e-4})
    with pytest.raises(ValueError, match="n_modes"):
        natural_frequencies("cms", table1, 5, {"n_modes": 4})
    with pytest.raises(TypeError, match="CMSSettings has no field"):
        simulate("cms", table1, BangBang(), 1.0, {"modes": 4})


# --------------------------------------------------------------------------------------
def test_default_mesh_scales_with_the_link(table1):
    """The default element length is L/90 for every link, and the
    grid resolves the section itself (two elements across its larger side, one across the
    other, root layers down to a quarter of the smaller side), so the node count does not
    depend on the length. Kane, Ryan & Banerjee's 8 m beam (A = 7.2968e-5 m^2,
    I = 8.2189e-9 m^4, E = 6.8952e10 Pa, rho = 2766.67 kg/m^3: a 36.8 mm deep, 2 mm wide
    section): 2925 nodes, the basis in 2.2 s (60 clamped modes solved for 6 in-plane ones:
    the 2 mm width makes the out-of-plane modes soft), clamped f1..f4 +0.011, +0.002, -0.007,
    -0.021 % off the beam's frequency equation (Netgen's default maxh there was the
    section's 0.0368 m: 4554 nodes, 2.7 s; an absolute 0.01 m gave 43,566 nodes and 73 s).
    Netgen's default (mesh="tet") keeps its rule min(L/90, max(0.55 w, t)) within [s/4, s]."""
    assert CMSSettings().resolved_mesh_size(table1) == 0.01
    A, I = 7.2968e-5, 8.2189e-9
    t = float(np.sqrt(12 * I / A))
    krb = LinkParams(length=8.0, width=A / t, thickness=t, area=A, second_moment=I,
                     youngs_modulus=6.8952e10, density=2766.67)
    assert CMSSettings().resolved_mesh_size(krb) == pytest.approx(8.0 / 90, rel=1e-3)
    long = table1.replace(length=1.5)
    short = table1.replace(length=0.1)
    for p in (table1, krb, long, short):
        assert cms_basis._estimated_nodes(p, CMSSettings()) < 6000
    # no shorter along the link than across it: a quarter of the larger side for short links
    assert CMSSettings().resolved_mesh_size(short) == pytest.approx(0.25 * max(short.section_rectangle))
    tet = CMSSettings(mesh="tet")
    assert tet.resolved_mesh_size(krb) == pytest.approx(t, rel=1e-12)   # the section
    width = long.section_rectangle[0]
    assert tet.resolved_mesh_size(long) == pytest.approx(0.55 * width)
    assert tet.resolved_mesh_size(short) == pytest.approx(0.25 * width)
    basis = cms.mode_basis(krb, CMSSettings())
    assert basis.n_nodes == cms_basis._estimated_nodes(krb, CMSSettings()) == 2925
    clamped = solve_modes(BeamProblem.from_params(krb, "clamped"), 4).frequency_hz
    f = basis.clamped_frequencies[:4]
    # the paper case's mesh tolerance (the table at the top: within 0.05 % of the converged
    # grid at the default, the Poisson clamp aside); measured 2.1e-4 here
    np.testing.assert_allclose(f, clamped, rtol=1e-3)


class _Planted:
    """An object whose unpickling creates a file: what a planted cache entry could run."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_planted_pickle_in_the_cache_is_not_executed(tmp_path, table1):
    """The cache is read with allow_pickle=False, so a file planted under a
    basis's name with a pickled object is refused (not run) and the basis rebuilt."""
    settings = CMSSettings(cache_dir=str(tmp_path), mesh_size=0.018)
    path = cms.cache_path(table1, settings)
    path.parent.mkdir(parents=True)
    marker = tmp_path / "pwned"
    np.savez(path, flm_key=np.array("x"), bomb=np.array([_Planted(marker)], dtype=object))
    with pytest.warns(CacheWarning, match="not usable"):
        basis = cms.mode_basis(table1, settings)
    assert basis.source == "built" and not marker.exists()
    # what the rebuilt file holds needs no pickle at all, and is used again
    with np.load(path, allow_pickle=False) as npz:
        assert all(npz[name].dtype != object for name in npz.files)
    cms_basis._LOADED.clear()
    assert cms.mode_basis(table1, settings).source == "cache"
    # the planted file would have run code with allow_pickle=True (the test's own check)
    bomb = tmp_path / "bomb.npz"
    np.savez(bomb, bomb=np.array([_Planted(marker)], dtype=object))
    with np.load(bomb, allow_pickle=True) as npz:
        npz["bomb"]
    assert marker.exists()


def test_unreadable_cache_file_is_left_alone(tmp_path, table1, monkeypatch):
    """On a shared cache another user's file may be unreadable to us;
    it is not deleted or replaced: our basis goes to a name of our own beside it."""
    settings = CMSSettings(cache_dir=str(tmp_path), mesh_size=0.018)
    path = cms.cache_path(table1, settings)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"another user's basis")
    # (the tests run as root, who can read anything: unreadability is simulated)
    monkeypatch.setattr(cms_basis, "_readable", lambda p: Path(p) != path)
    with pytest.warns(CacheWarning, match="cannot be read"):
        basis = cms.mode_basis(table1, settings)
    assert basis.source == "built" and basis.path != path and basis.path.is_file()
    assert path.read_bytes() == b"another user's basis"
    cms_basis._LOADED.clear()
    with pytest.warns(CacheWarning, match="cannot be read"):
        assert cms.mode_basis(table1, settings).source == "cache"


def test_cache_files_respect_the_umask(tmp_path, table1):
    old = os.umask(0o022)
    try:
        basis = cms.mode_basis(table1, CMSSettings(cache_dir=str(tmp_path), mesh_size=0.018))
    finally:
        os.umask(old)
    assert stat.S_IMODE(basis.path.stat().st_mode) == 0o644     # mkstemp alone: 0600


def test_unwritable_cache_keeps_the_basis_in_memory(tmp_path, table1, monkeypatch):
    """A cache folder that is a file (or read-only) warns and keeps the basis for the rest
    of the process instead of crashing or rebuilding it for every run."""
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    settings = CMSSettings(cache_dir=str(blocker), mesh_size=0.018, n_modes=5)
    with pytest.warns(CacheWarning, match="could not write"):
        first = cms.mode_basis(table1, settings)
    assert first.source == "built" and first.path is None

    def no_build(*args, **kwargs):
        raise AssertionError("rebuilt although the basis is in memory")

    monkeypatch.setattr(cms_basis, "_build_basis", no_build)
    again = cms.mode_basis(table1, settings)
    assert again.source == "memory" and again.interface is first.interface
    r = simulate("cms", table1, BangBang(), 0.3, settings).check()
    assert r.stats["basis_source"] == "memory"


@pytest.mark.parametrize("changes, field, error", [
    ({"use_cache": "no"}, "use_cache", TypeError),
    ({"use_cache": 0}, "use_cache", TypeError),
    ({"output_step": float("inf")}, "output_step", ValueError),
    ({"dt": "5e-4"}, "dt", TypeError),
    ({"max_deflection": True}, "max_deflection", TypeError),
    ({"max_energy_residual": 0.0}, "max_energy_residual", ValueError),
    ({"mesh_size": float("inf")}, "mesh_size", ValueError),
    ({"cache_dir": 3}, "cache_dir", TypeError),
    ({"element_order": 2.0}, "element_order", TypeError),
])
def test_settings_are_checked_field_by_field(changes, field, error):
    """Every field is checked (flm_exu._checks), the message names it."""
    with pytest.raises(error, match=f"CMSSettings.{field}"):
        CMSSettings(**changes)


def test_numpy_scalars_are_accepted_as_settings():
    s = CMSSettings(n_modes=np.int64(4), dt=np.float64(5e-4), spectral_radius=np.float32(1.0),
                    mesh_size=np.float64(0.01), use_cache=np.bool_(True))
    assert type(s.n_modes) is int and s.n_modes == 4
    assert type(s.dt) is float and type(s.spectral_radius) is float
    assert s.use_cache is True


@pytest.mark.parametrize("params_name, drive", [("table1", BangBang()), ("full", BangBang()),
                                                ("table1", SpinUp(omega=2.0, t_ramp=1.0))])
def test_memory_estimate(params_name, drive, request):
    """The registry refuses runs that cannot fit by this estimate, made
    without building anything. Measured peak RSS growth of 40 s runs (ru_maxrss, one
    recording path with every-step sensors): 65.3 / 74.2 / 59.3 MB against estimates of
    75.5 / 81.9 / 66.6 MB (1.1-1.2 x)."""
    p = request.getfixturevalue(params_name)
    one = cms.memory_estimate(p, drive, 1.0, None)
    assert cms.memory_estimate(p, drive, 2.0, {}) == pytest.approx(2 * one, rel=0.01)
    assert 0.5e6 < one < 5e6                       # 40 s: 59-74 MB measured
    assert cms.memory_estimate(p, drive, 1e6, None) > 1e12
    assert cms.memory_estimate(p, drive, 1.0, {"n_modes": 12}) > one


# ------------------------------------------------------------------ square sections
#: (L, width, thickness) [m]; rtol of the clamped in-plane f1..f4 against the frequency
#: equation: 1e-3 is the paper case's mesh tolerance (measured 5.5e-4 square, 8.0e-4 near-square:
#: two quadratic elements across, Poisson stiffening of the root face); the 9 m link has one
#: element across its 0.1 m section (h = L/90 = the section) and L/t = 90 (shear lowers the
#: higher modes): measured 2.2e-3, 1.6e-3, 0.9e-3, 0.2e-3
SQUARE_LINKS = [((0.5, 0.002, 0.002), 1e-3), ((0.5, 0.002, 0.00202), 1e-3),
                ((9.0, 0.1, 0.1), 3e-3)]


@pytest.mark.parametrize("geometry, rtol", SQUARE_LINKS)
def test_square_sections_separate_in_and_out_of_plane(geometry, rtol, tmp_path):
    """A square section's bending pairs are degenerate: the eigensolver returns 45° mixes,
    which the in-plane classifier cannot call either way (RuntimeError "only 3 in-plane
    modes among 240 clamped modes; lower CMSSettings.n_modes" before). The basis must give
    the in-plane frequencies of the beam's frequency equation (bending about the thickness)
    and drop the out-of-plane ones (bending about the width: f × width / thickness)."""
    length, width, thickness = geometry
    p = LinkParams(length=length, width=width, thickness=thickness, youngs_modulus=71e9,
                   density=2710.0)
    basis = cms.mode_basis(p, CMSSettings(cache_dir=tmp_path))
    clamped = solve_modes(BeamProblem.from_params(p, "clamped"), 4).frequency_hz
    np.testing.assert_allclose(basis.clamped_frequencies[:4], clamped, rtol=rtol)
    out_of_plane = clamped[0] * width / thickness
    assert np.min(np.abs(basis.dropped_frequencies / out_of_plane - 1)) < rtol


@pytest.mark.parametrize("geometry, amplitude", [((0.5, 0.002, 0.002), 1e-4),
                                                 ((9.0, 0.1, 0.1), 0.3)])
def test_square_sections_simulate(geometry, amplitude, tmp_path):
    """The square links run (no exception for valid input), planar: the out-of-plane tip
    motion is mesh-asymmetry noise (< 1e-3 of the in-plane deflection)."""
    length, width, thickness = geometry
    p = LinkParams(length=length, width=width, thickness=thickness, youngs_modulus=71e9,
                   density=2710.0)
    # (the default step leaves these runs 35 % and 13 % off the tip of one at dt/8, which
    # the step check reports: this test holds the planarity, not the accuracy)
    r = simulate("cms", p, BangBang(amplitude=amplitude, t_on=0.0, t_switch=0.15,
                                    t_off=0.3), 0.3, {"cache_dir": str(tmp_path),
                                                      "max_step_error": None}).check()
    tip = float(np.max(np.abs(r.tip_deflection)))
    assert tip > 0
    assert float(np.max(np.abs(r.extra["tip_z"]))) < 1e-3 * tip


def test_preparation_names_the_basis_to_build(tmp_path, table1):
    """The study runner's hook: what a run needs built, its group (bases of one
    solid) and a rough cost that grows with the mesh; nothing once the basis is cached, with
    the cache off, or for a mesh size that does not fit (the run says why)."""
    s = CMSSettings(cache_dir=str(tmp_path), mesh_size=0.018, n_modes=2)
    piece = cms.preparation(table1, s)
    other = cms.preparation(table1, dataclasses.replace(s, n_modes=4))
    finer = cms.preparation(table1, dataclasses.replace(s, mesh_size=0.009))
    assert piece["key"] == cms.cache_path(table1, s).name and piece["key"] != other["key"]
    assert piece["group"] == other["group"] != finer["group"]
    assert 0 < piece["cost"] < other["cost"] < finer["cost"]
    cms.prepare(table1, s)
    assert cms.preparation(table1, s) is None
    assert cms.preparation(table1, dataclasses.replace(s, use_cache=False)) is None
    assert cms.preparation(table1, dataclasses.replace(s, mesh_size=1.0)) is None


def test_a_basis_from_a_larger_eigensolution_equals_one_solved_alone(tmp_path):
    """A basis of few modes taken from the solid's larger eigensolution (the paper study's
    2 modes after its 8) equals the one solved on its own, sign included: an eigenvector's
    sign is arbitrary and differed between solves of different size (found by review: the
    default run and --jobs 1 gave bases of opposite sign). Measured 6.7e-15."""
    from flm_exu.models import cms

    p = LinkParams.from_preset("paper_table1")

    def settings(n, folder):
        return cms.CMSSettings(n_modes=n, mesh_size=0.015, cache_dir=str(tmp_path / folder))

    alone = np.asarray(cms.mode_basis(p, settings(2, "alone")).interface.modeBasis)
    cms_solid._SOLIDS.clear()                  # a fresh process: mesh and solve again
    cms.mode_basis(p, settings(8, "reused"))
    reused = np.asarray(cms.mode_basis(p, settings(2, "reused")).interface.modeBasis)
    assert np.max(np.abs(alone - reused)) < 1e-10 * np.max(np.abs(alone))


# ------------------------------------------------------------- slender links, linear bricks
#: the paper's section on an 8 m link (L/t = 2500), the tester's case; ν = 0, so that the
#: solid is the Euler-Bernoulli beam up to shear and 3D effects of order (t/L)² ~ 1e-7
def _slender(table1, thickness=0.0032):
    return table1.replace(length=8.0, thickness=thickness, second_moment=None)


def _clamped_beam(p, n=4):
    """Clamped-free roots of the beam's frequency equation (flm_exu.models.beam_modes) [Hz] and the
    wavenumbers beta_i = (omega_i^2 rho A / EI)^(1/4) [1/m]."""
    f = solve_modes(BeamProblem.from_params(p, "clamped"), n).frequency_hz
    return f, ((2 * np.pi * f) ** 2 * p.mass_per_length / p.bending_stiffness) ** 0.25


def _slender_grid_bound(beta, h):
    """Discretisation bound of the brick grid on a slender link: once the elements are much
    longer than thick (h/t = 28 here), shear is a constraint and each 27-node brick bends with
    a linear slope, a constant curvature; the best piecewise-constant fit of a mode's
    curvature misses (beta h)^2 / 12 of its energy, so f is high by about (beta h)^2 / 24.
    Measured 1.1-1.4 times that for f1..f4 (+2.3e-5, +1.6e-4, +3.8e-4, +7.0e-4 at L/90):
    the bound is twice the estimate."""
    return (beta * h) ** 2 / 12


def test_slender_link_matches_the_beam(table1):
    """The tester's case: L = 8 m, paper section (L/t = 2500). The assembled K holds its
    entries to their rounding, which moved the old code's clamped f1 by +2.1 % and the hub
    f1 by +0.37 … 0.88 % (f2 +0.05 %); the eigenpairs are now refined with the element-strain
    product of K (cms_eigen._clamped_eigensolution). Clamped f1 … f4 +2.30e-5, +1.59e-4, +3.77e-4,
    +6.96e-4 off the beam (the grid's own error, _slender_grid_bound); with ν = 0.33 the
    Poisson clamp adds +1.9e-4 (converged, all four modes)."""
    p = _slender(table1)
    settings = CMSSettings(poisson_ratio=0.0, n_modes=4)
    basis = cms.mode_basis(p, settings)
    exact, beta = _clamped_beam(p)
    error = basis.clamped_frequencies / exact - 1
    h = settings.resolved_mesh_size(p)
    assert np.all(error > -1e-6)                     # conforming: from above (shear ~1e-7)
    assert np.all(error < _slender_grid_bound(beta, h))
    # the hub frequency, against the AMM (exact for the beam's frequency equation, test_amm):
    # measured +5.7e-5 (ν = 0.33: +8.3e-5; the old code +0.88 %); the hub mode's beta from
    # its frequency
    f_amm = natural_frequencies("amm", p, 2)
    f = natural_frequencies("cms", p, 2, CMSSettings(poisson_ratio=0.0))
    beta_hub = ((2 * np.pi * f_amm) ** 2 * p.mass_per_length / p.bending_stiffness) ** 0.25
    assert np.all(f / f_amm - 1 > -1e-6)
    assert np.all(f / f_amm - 1 < _slender_grid_bound(beta_hub, h))


def _slender_f1_errors(table1, divisions):
    """Clamped f1 of the slender link (ν = 0) on grids of L/division, relative to the beam's
    root, with the element lengths and the bound of :func:`_slender_grid_bound`."""
    p = _slender(table1)
    exact, beta = _clamped_beam(p, 1)
    sizes = p.length / np.asarray(divisions, dtype=float)
    errors = np.array([cms.mode_basis(p, CMSSettings(poisson_ratio=0.0, n_modes=1,
                                                     mesh_size=h)).clamped_frequencies[0]
                       for h in sizes]) / exact[0] - 1
    rates = np.log(errors[:-1] / errors[1:]) / np.log(sizes[:-1] / sizes[1:])
    return errors, rates, _slender_grid_bound(beta[0], sizes)


def test_slender_link_converges_coarse(table1):
    """The tester's "finer is worse" (+0.70 % at L/200) is gone: clamped f1 converges to the
    beam's root from above at the rate h^2 of constant-curvature bricks
    (_slender_grid_bound): measured +2.30e-5, +5.53e-6 at L/90, L/180 (rate 2.06)."""
    errors, rates, bound = _slender_f1_errors(table1, [90, 180])
    assert np.all(errors > 0) and np.all(errors < bound)
    assert np.all(rates > 1.8)


@pytest.mark.slow
def test_slender_link_converges_to_the_beam(table1):
    """As above on to L/400 (12k nodes): measured +2.30e-5, +4.41e-6, +8.65e-7 at L/90,
    L/200, L/400 (rates 2.07, 2.35), to < 2e-6 (the rest: shear and the 3D solid,
    ~(t/L)^2 = 1.6e-7)."""
    errors, rates, bound = _slender_f1_errors(table1, [90, 200, 400])
    assert np.all(errors > 0) and np.all(np.diff(errors) < 0)
    assert np.all(rates > 1.8)
    assert np.all(errors < bound)
    assert errors[-1] < 2e-6


def test_very_slender_link_is_solved_not_a_linalg_error(table1, monkeypatch):
    """L = 8 m, t = 1 mm (L/t = 8000): the assembled K is numerically indefinite there (its
    banded Cholesky failed: a bare LinAlgError); K + σ M (σ = 1e-16 of the largest Kii/Mii)
    is the preconditioner and the refined modes are the beam's as at L/t = 2500 (measured
    +2.32e-5, +1.60e-4, scale-invariant). SuperLU's factorisation (the path of large
    bandwidths), shifted as well, gives the same modes: the preconditioner does not decide
    the result (measured 2e-12). Beyond cms.MAX_SLENDERNESS (1e4) the link is refused
    before meshing, naming length / thickness and the valid range; the tetrahedra
    (assembled K only) from 1e3."""
    p = _slender(table1, 0.001)
    settings = CMSSettings(poisson_ratio=0.0, n_modes=2, use_cache=False)
    basis = cms.mode_basis(p, settings)
    exact, beta = _clamped_beam(p, 2)
    error = basis.clamped_frequencies / exact - 1
    assert np.all(error > -1e-6)
    assert np.all(error < _slender_grid_bound(beta, p.length / 90))
    with monkeypatch.context() as mp:
        mp.setattr(cms_eigen, "_BANDED_MAX_WORK", 0.0)
        sparse = cms.mode_basis(p, settings)
    np.testing.assert_allclose(sparse.clamped_frequencies, basis.clamped_frequencies,
                               rtol=1e-9)
    thin = _slender(table1, 0.0005)
    with pytest.raises(ValueError, match=r"length / thickness = 8 m / 0.0005 m = 1.6e\+04.*"
                                         r"valid range for mesh = 'hex' is L / thickness <= "
                                         r"10000"):
        natural_frequencies("cms", thin, 2)
    long = table1.replace(length=3.5)
    with pytest.raises(ValueError, match=r"valid range for mesh = 'tet' is L / thickness <= "
                                         r"1000.*use mesh = 'hex'"):
        simulate("cms", long, BangBang(), 1.0, {"mesh": "tet"})


def test_a_failed_eigensolve_is_a_value_error(table1, monkeypatch):
    """Where even the shifted factorisation fails (here: no shifts allowed, t = 1 mm, whose K
    is numerically indefinite) the user sees a ValueError naming the slenderness, not
    LAPACK's LinAlgError."""
    monkeypatch.setattr(cms_eigen, "_SHIFTS", ())
    with pytest.raises(ValueError, match=r"LinkParams.length / thickness = 8 m / 0.001 m = "
                                         r"8000 \(neither K nor K \+ σ M"):
        cms.mode_basis(_slender(table1, 0.001), CMSSettings(n_modes=2, use_cache=False))


@pytest.mark.parametrize("order", [1, 2])
def test_section_values_are_exact_for_the_elements_fields(order):
    """The stations' neutral-axis weights (cms_stations._section_value_weights) reproduce the
    value at (x_k, 0, 0) of a field a + b x (+ c x^2 for 27-node bricks: their space) plus any part
    odd in y or z, at every station, to round-off. 8-node bricks have two node planes across the
    thickness (the quadratic y term dropped; with it the fit had no solution: RuntimeError
    "no usable mesh slab" for element_order = 1)."""
    from flm_exu.models.cms import hexmesh as hm

    L, h = 0.9, 0.01
    grid = hm.grid(L, 0.0032, 0.019, h)
    x, y, z = hm.assemble(grid, order, 71e9, 0.33, 2710.0).positions.T
    c = 3.0 if order == 2 else 0.0
    u = 1.0 + 2.0 * x + c * x**2 + 5 * y + 7 * z + 11 * x * y + 13 * y * z - 17 * x * z**3
    for x_k in np.linspace(0.0, L, 21)[1:-1]:
        sel, weights = cms_stations._section_value_weights(np.column_stack([x, y, z]), x_k, h)
        assert weights @ u[sel] == pytest.approx(1.0 + 2.0 * x_k + c * x_k**2, rel=1e-10)


def test_linear_bricks_simulate(table1):
    """element_order = 1 (8-node bricks), a documented option: the run succeeds (its station
    operator raised RuntimeError "no usable mesh slab"). Linear bricks lock in bending
    (h/t = 3: the shear of a linear slope field), and as conforming elements they lie above
    the quadratic ones: measured f1 … f4 29.8 / 76.5 / 139 / 251 Hz against 13.39 / 35.37 /
    65.38 / 116.8."""
    result = simulate("cms", table1, BangBang(), 1.0, {"element_order": 1}).check()
    assert result.success
    np.testing.assert_allclose(result.deflection[:, -1], result.tip_deflection, rtol=1e-12,
                               atol=1e-15)
    f1 = natural_frequencies("cms", table1, 2, {"element_order": 1})
    f2 = natural_frequencies("cms", table1, 2)
    assert np.all(f1 > f2)
