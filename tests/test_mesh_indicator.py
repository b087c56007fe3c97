"""The ANCF mesh check's a-posteriori indicator (``ANCFSettings.mesh_indicator``): the
run's own curvature jumps decide the mesh check where, times the constant calibrated on 221
random links (docs/calibration.md, "The ANCF mesh indicator"), they prove the tip's error
within half the bound; elsewhere the companion decides as without it.

References: the converged ANCF (more elements, the same step) for the tip's true mesh error;
a closed-form bend for the recovery's convergence order.
"""

import numpy as np
import pytest

from flm_exu import BangBang, Feedback, LinkParams, simulate
from flm_exu.initial import InitialState
from flm_exu.models.ancf.checks import indicator_skips
from flm_exu.models.ancf.elements import curvature_residuals
from flm_exu.models.ancf.settings import ANCFSettings

P = LinkParams.from_preset("paper_table1")
THIN = P.replace(thickness=0.0008, second_moment=None, area=None)      # a 0.8 mm strip
ON = {"mesh_indicator": True}
REFERENCE = {"n_elements": 32, "max_mesh_error": None, "max_step_error": None}


def _tip_error(run, reference):
    ref = np.interp(run.t, reference.t, reference.tip_deflection)
    return float(np.max(np.abs(run.tip_deflection - ref)) / np.max(np.abs(ref)))


def _bent_nodes(n: int, a: float = 1e-3, length: float = 1.0) -> np.ndarray:
    """Nodal coordinates (1, n + 1, 4) of the uniformly loaded cantilever's shape
    y = a x²(6L² − 4Lx + x²)/(3L⁴), its curvature quadratic in x."""
    x = np.linspace(0.0, length, n + 1)
    y = a * x**2 * (6 * length**2 - 4 * length * x + x**2) / (3 * length**4)
    dy = a * (12 * length**2 * x - 12 * length * x**2 + 4 * x**3) / (3 * length**4)
    return np.stack([x, y, np.ones_like(x), dy], axis=1)[None]


def test_curvature_residuals_fall_as_the_energy_norm_does():
    """The recovered curvature's difference of a Hermite interpolant of a quadratic
    curvature (a uniform load's bend, w'''' constant): inside, the interpolant's curvature
    error is h² w''''/12 at both ends of every element, so the nodes do not jump (to O(h³));
    at the free tip the recovered value 0 differs from the element's by h² w''''/12 over
    one element: the L² norm falls as h^2.5 (measured 2.500 per halving). A cubic bend (a
    tip load: curvature linear, which the cable represents exactly) leaves none."""
    norms = []
    for n in (4, 8, 16):
        fields = curvature_residuals(_bent_nodes(n), 1.0 / n, True, np.zeros(1))
        norms.append(np.sqrt(fields["error2"][0] / fields["kappa2"][0]))
    rates = np.log2(np.array(norms[:-1]) / np.array(norms[1:]))
    np.testing.assert_allclose(rates, 2.5, atol=0.05)
    x = np.linspace(0.0, 1.0, 9)
    cubic = np.stack([x, 1e-3 * x**2 * (3 - x), np.ones_like(x), 1e-3 * (6 * x - 3 * x**2)],
                     axis=1)[None]
    fields = curvature_residuals(cubic, 1.0 / 8, False, np.zeros(1))
    # (the free-tip value 0 is the load's: a tip force leaves a curvature at the tip, so the
    # tip is not taken as moment-free here)
    assert fields["error2"][0] < 1e-12 * fields["kappa2"][0]


def test_indicator_decides_the_paper_case_and_bounds_its_error():
    """Paper case, 8 elements: the indicator's estimate 0.035 (no companion run) bounds
    the tip's error against 32 elements (0.00065); the run is the default's, bit for bit;
    the outputs beside the tip, whose mesh errors it does not bound, are not vouched for
    (the default's companion vouches for them)."""
    run = simulate("ancf", P, BangBang(), 1.0, ON).check()
    assert run.stats["mesh_note"].startswith("decided by the a-posteriori mesh indicator")
    reference = simulate("ancf", P, BangBang(), 1.0, REFERENCE)
    assert _tip_error(run, reference) < run.stats["mesh_error"] < 0.05
    assert run.coverage["tip_deflection"].vouched and run.coverage["hub_angle"].vouched
    for name in ("root_strain", "tip_acceleration", "hub_torque"):
        entry = run.coverage[name]
        assert not entry.vouched and "mesh_indicator=False" in entry.note
    default = simulate("ancf", P, BangBang(), 1.0, {"max_mesh_error": None})
    np.testing.assert_array_equal(run.tip_deflection, default.tip_deflection)


@pytest.mark.parametrize("drive, t_end", [
    (BangBang(0.3, 0.0, 0.1, 0.2), 0.3),
    pytest.param(BangBang(), 1.0, marks=pytest.mark.slow)])     # (8 s)
def test_indicator_leaves_an_unresolved_mesh_to_the_companion(drive, t_end):
    """The 0.8 mm strip at 8 elements (under the paper's bang-bang 47 % off 64 elements; a
    0.3 s pulse: the companion's estimate 0.11): the indicator cannot prove it, the
    companion runs and fails it as without the indicator, with the same estimate."""
    with_indicator = simulate("ancf", THIN, drive, t_end, ON)
    without = simulate("ancf", THIN, drive, t_end)
    assert not with_indicator.success and "ANCFSettings.max_mesh_error" in with_indicator.message
    assert "mesh_note" not in with_indicator.stats
    assert with_indicator.stats["mesh_error"] == without.stats["mesh_error"]


def test_indicator_decides_only_what_its_calibration_covered():
    s = ANCFSettings(mesh_indicator=True)
    assert indicator_skips(P, BangBang(), s)
    assert not indicator_skips(P, BangBang(), ANCFSettings(n_elements=2, mesh_indicator=True))
    assert not indicator_skips(P.replace(payload_mass=0.05, payload_inertia=1e-6), BangBang(), s)
    assert not indicator_skips(P, Feedback(lambda t, y: 0.0, sample_time=1e-3), s)
    assert not indicator_skips(P, BangBang(), s, InitialState(tip_deflection=1e-3))
    with pytest.raises(ValueError, match="mesh_indicator"):
        ANCFSettings(mesh_indicator="yes")


# ------------------------------------------------------------------ the step indicator
def test_step_indicator_decides_the_paper_case_and_bounds_its_error():
    """Paper case, dt = 5e-4 s: the step indicator (dt²/12) ∫|w'''| dt / max|w|, times
    3.9, gives 0.039 (no companion run) against the tip's true step error 0.0039 (the run at
    dt/4, Richardson's 16/15 for a second-order rule); with both indicators on, no
    companion runs and only the hub, rotor, tip and shape are vouched for."""
    run = simulate("ancf", P, BangBang(), 1.0, {"step_indicator": True,
                                                "max_mesh_error": None}).check()
    assert run.stats["step_note"].startswith("decided by the a-posteriori step indicator")
    fine = simulate("ancf", P, BangBang(), 1.0, {"dt": 1.25e-4, "max_mesh_error": None,
                                                 "max_step_error": None})
    true = _tip_error(run, fine) * 16 / 15
    assert 0.003 < true < run.stats["step_error"] < 0.05
    both = simulate("ancf", P, BangBang(), 1.0, {"step_indicator": True, **ON}).check()
    assert both.stats["mesh_note"].startswith("decided") and both.stats["step_note"].startswith(
        "decided")
    assert set(both.vouched) == {"hub_angle", "hub_rate", "rotor_angle", "tip_deflection",
                                 "tip_position", "deflection"}


def test_step_indicator_leaves_a_short_pulse_to_the_companions():
    """A 10 ms pulse of 1 N m rings the higher modes: the indicator cannot prove the step
    (its estimate is beyond half the bound) and the step companions decide, as without
    it (estimate 0.023)."""
    drive = BangBang(1.0, 0.0, 0.01, 0.02)
    with_indicator = simulate("ancf", P, drive, 0.5, {"step_indicator": True,
                                                      "max_mesh_error": None})
    without = simulate("ancf", P, drive, 0.5, {"max_mesh_error": None})
    assert "step_note" not in with_indicator.stats
    assert with_indicator.stats["step_error"] == without.stats["step_error"]
