"""Checks that vouch for a run by comparing it with a companion run, and the a-priori phase
check of the Exudyn models' fixed step: each found by trying the models away from the paper's
case, where a wrong history had been returned as a success.

References: the converged ANCF (more elements, the same or a smaller step) for the physics,
the same model at a step or mesh refined until it no longer changes for the discretisation.
Tolerances are those of the checks themselves (a bound of 0.1 of the tip's peak), the
measured values beside them.
"""

import math

import numpy as np
import pytest

from flm_exu import BangBang, Feedback, LinkParams, SpinUp, simulate
from flm_exu.models.exudyn_adapter import phase_error

P = LinkParams.from_preset("paper_table1")
THIN = P.replace(thickness=0.0008, second_moment=None, area=None)      # a 0.8 mm strip
THICK = P.replace(thickness=0.019, width=0.0032, second_moment=None)  # f1 = 79 Hz


def _tip_error(run, reference):
    """max |tip − tip_ref| / max |tip_ref| at the run's samples (the reference interpolated
    linearly: it is sampled at least as finely)."""
    ref = np.interp(run.t, reference.t, reference.tip_deflection)
    return float(np.max(np.abs(run.tip_deflection - ref)) / np.max(np.abs(ref)))


# ----------------------------------------------------- stiffening companion that fails
def test_failed_stiffening_companion_fails_the_run():
    """A 10 kg payload on the Table I link: the unstiffened AMM keeps the payload's
    centrifugal softening m_p θ̇² L, its stiffened companion diverges, and the AMM's tip is
    far from the nonlinear beam (ANCF: 76 % of the peak, measured with 32 elements). The
    check used to skip a failed companion and pass the run; now nothing vouches for the run
    beyond the companion's end, and the run fails from there."""
    heavy = P.replace(payload_mass=10.0)
    amm = simulate("amm", heavy, BangBang(), 1.0)
    assert not amm.success and "stiffening" in amm.message
    assert amm.stats["stiffening_note"] == "the stiffened companion diverged"
    ancf = simulate("ancf", heavy, BangBang(), 1.0).check()
    full = simulate("amm", heavy, BangBang(), 1.0, {"max_stiffening_error": None,
                                                    "max_truncation_error": None,
                                                    "max_form_error": None}).check()
    assert _tip_error(full, ancf) > 0.5              # the check was right to refuse it
    cms = simulate("cms", P.replace(payload_mass=1.0), BangBang(), 1.0)
    assert not cms.success and "stiffening" in cms.message


def test_stiffening_check_on_coarse_output():
    """output_step = 1 s leaves two samples (t = 0, 1 s): the estimate was the gap at those
    two samples over their own peak (a false failure of 1.5 for the CMS, and the AMM skipped
    the check on a first-order estimate from two rates). The companions are now compared on
    their own grid, so the estimate is that of the fine output (0.042, the paper case)."""
    fine = simulate("cms", P, BangBang(), 1.0).check()
    for model in ("cms", "amm"):
        coarse = simulate(model, P, BangBang(), 1.0, {"output_step": 1.0}).check()
        assert len(coarse.t) == 2
        assert coarse.stats["stiffening_error"] == pytest.approx(
            fine.stats["stiffening_error"], rel=0.05)


def test_cms_feedback_is_stiffening_checked():
    """Under a Feedback drive the CMS's stiffening companions used to be skipped (they would
    call the controller again): a 0.2 kg payload under a bang-bang sampled by a controller
    passed, 25 % off the ANCF. They now replay the torque the run applied; the estimate is
    the open-loop one (the same torque, sampled every 1 ms: measured 0.2990 against
    0.2986)."""
    heavy, bang = P.replace(payload_mass=0.2), BangBang()
    open_loop = simulate("cms", heavy, bang, 1.0)
    closed = simulate("cms", heavy, Feedback(lambda t, y: bang.torque(t), sample_time=1e-3),
                      1.0)
    assert not closed.success and "stiffening" in closed.message
    assert closed.stats["stiffening_error"] == pytest.approx(
        open_loop.stats["stiffening_error"], rel=0.02)


# ----------------------------------------------------------------------- ANCF mesh check
def test_ancf_mesh_check_fails_an_unresolved_mesh():
    """A 0.8 mm strip under the paper's bang-bang bends far more than Table I's link: with
    the default 8 elements its tip was 47 % of the peak off the 64-element run (16: 6 %,
    32: 1 %) and the run a success (a coarse cable is still conservative: residual 1e-4).
    The mesh check fails it (32 elements pass: the next test, under -m slow)."""
    coarse = simulate("ancf", THIN, BangBang(), 1.0)
    assert not coarse.success and "ANCFSettings.max_mesh_error" in coarse.message
    assert "n_elements" in coarse.message


@pytest.mark.slow
def test_ancf_mesh_check_passes_the_resolved_mesh_within_its_bound():
    """The strip above at 32 elements passes and agrees with 64 within the bound (20 s)."""
    fine = simulate("ancf", THIN, BangBang(), 1.0, {"n_elements": 32}).check()
    reference = simulate("ancf", THIN, BangBang(), 1.0, {"n_elements": 64,
                                                          "max_mesh_error": None,
                                                          "max_step_error": None})
    assert _tip_error(fine, reference) <= fine.stats["mesh_error"] < 0.1


def test_ancf_mesh_estimate_bounds_the_error():
    """Paper case, 8 elements: the estimate (the change against 4 elements, / 2) bounds the
    error against 32 elements (measured 0.0039 against 0.00065; h⁴ gives 16x per halving
    where the estimate assumes 4x). One element is checked against two (4d/3)."""
    run = simulate("ancf", P, BangBang(), 1.0).check()
    reference = simulate("ancf", P, BangBang(), 1.0, {"n_elements": 32,
                                                       "max_mesh_error": None,
                                                       "max_step_error": None})
    assert _tip_error(run, reference) < run.stats["mesh_error"] < 0.02
    one = simulate("ancf", P, BangBang(), 1.0, {"n_elements": 1})
    assert not one.success and one.stats["mesh_error"] > 1.0
    off = simulate("ancf", P, BangBang(), 1.0, {"max_mesh_error": None}).check()
    assert "mesh_error" not in off.stats
    np.testing.assert_array_equal(off.tip_deflection, run.tip_deflection)


# ------------------------------------------------------------------- phase of the step
def test_phase_error_formula():
    """ε = ω τ (ω dt)²/12, τ = t_end or 1/(e ζ ω): the trapezoidal rule's period error
    (ω dt)²/12 (Hughes, The Finite Element Method, 1987, sec. 9.3) times the ringing."""
    omega = 2 * math.pi * 10.0
    assert phase_error(10.0, 0.0, 1e-3, 2.0) == pytest.approx(omega * 2.0 * (omega * 1e-3)
                                                              ** 2 / 12)
    tau = 1 / (math.e * 0.05 * omega)
    assert phase_error(10.0, 0.05, 1e-3, 2.0) == pytest.approx(omega * tau * (omega * 1e-3)
                                                               ** 2 / 12)


@pytest.mark.parametrize("model", ["cms", "ancf"])
def test_step_too_coarse_for_a_stiff_link_is_refused(model):
    """A 19 mm thick section (f1 = 79 Hz): at the default dt = 5e-4 s the CMS tip was 14 %
    of the peak off its dt = 5e-5 s run (undamped: 111 %) with a clean energy balance. The
    step is now refused before anything is solved, with a valid dt in the message; at that
    dt the run agrees with one at a quarter of it within the bound (ε = 0.1 rad)."""
    settings = {"max_mesh_error": None} if model == "ancf" else {}
    with pytest.raises(ValueError, match=r"dt = 0.0005 s is too coarse.*e\.g\. ([0-9.e-]+) s"
                       ) as info:
        simulate(model, THICK, BangBang(), 1.0, settings)
    dt = float(info.value.args[0].split("(e.g. ")[1].split(" s")[0])
    assert dt < 5e-4
    every = dict(settings, output_step=None)
    run = simulate(model, THICK, BangBang(), 1.0, dict(every, dt=dt)).check()
    reference = simulate(model, THICK, BangBang(), 1.0, dict(every, dt=dt / 4)).check()
    assert _tip_error(run, reference) < 0.1


def test_phase_check_leaves_the_paper_cases_and_a_stiff_link_alone():
    """The paper link at the default step (ε = 0.005), a prescribed spin-up (the hub held:
    the clamped frequency with Southwell's stiffening), and a near-rigid link whose first
    mode (1.3 kHz) is above the 1 ms output's Nyquist frequency (its vibration is tiny:
    static deflection ∝ 1/f1²) all run; dt = 0.01 s on the paper link does not
    (ε = 5 rad: the tip was 52 % low at dt = 0.1 s)."""
    simulate("cms", P, BangBang(), 1.0).check()
    simulate("ancf", P, SpinUp(omega=4.0, t_ramp=1.0), 1.0).check()
    stiff = P.replace(youngs_modulus=P.youngs_modulus * 1e4)
    simulate("cms", stiff, BangBang(), 1.0).check()
    for dt, output in ((1e-2, 1e-2), (0.1, None)):
        with pytest.raises(ValueError, match="CMSSettings.max_phase_error"):
            simulate("cms", P, BangBang(), 1.0, {"dt": dt, "output_step": output})
    simulate("cms", P, BangBang(), 1.0, {"dt": 1e-2, "output_step": 1e-2,
                                         "max_phase_error": None})


# ------------------------------------------------------------- AMM mode truncation check
def test_amm_truncation_check_fails_too_few_modes():
    """A 2 m link under a gentle ±0.05 N m bang-bang (tip 1.5 % of L, far inside the linear
    range): the paper's 2 modes were 22 % off in the hub angle and 21 % in the tip (against
    the ANCF; against 24 modes, measured here) and the run a success. Against twice the modes
    the check now fails it; 8 modes pass and agree with 24 within the bound."""
    long, gentle = P.replace(length=2.0), BangBang(amplitude=0.05)
    reference = simulate("amm", long, gentle, 1.0, {"n_modes": 24,
                                                    "max_truncation_error": None}).check()
    two = simulate("amm", long, gentle, 1.0)
    assert not two.success and "AMMSettings.max_truncation_error" in two.message
    unchecked = simulate("amm", long, gentle, 1.0, {"max_truncation_error": None}).check()
    assert _tip_error(unchecked, reference) > 0.15          # the check was right
    eight = simulate("amm", long, gentle, 1.0, {"n_modes": 8}).check()
    assert _tip_error(eight, reference) < eight.stats["truncation_error"] < 0.1


def test_amm_truncation_estimate_bounds_the_paper_case():
    """The paper case passes: its 2-mode tip is 6.0 % of the peak off 24 modes, the estimate
    (4/3 of the change against 4 modes) is 0.079; the companion costs one kernel run on the
    run's own grid."""
    run = simulate("amm", P, BangBang(), 1.0).check()
    reference = simulate("amm", P, BangBang(), 1.0, {"n_modes": 24,
                                                     "max_truncation_error": None})
    assert _tip_error(run, reference) < run.stats["truncation_error"] < 0.1


def test_suggested_step_puts_a_prescribed_motions_breakpoints_on_the_grid():
    """The refusal's dt must be one the model takes: under a prescribed motion it also divides
    the motion's breakpoints (found by the property tests: 0.3 s / 602 missed the ramp's end
    at 0.1 s, and the suggested dt was refused in turn). The thick link held by its hub:
    clamped f1 = 18 Hz, undamped for 4 s."""
    link, drive = THICK.replace(damping_ratio=0.0), SpinUp(omega=1.0, t_ramp=0.3)
    with pytest.raises(ValueError, match="breakpoints") as info:
        simulate("cms", link, drive, 4.0)
    dt = float(info.value.args[0].split("(e.g. ")[1].split(" s")[0])
    assert dt < 5e-4 and abs(round(0.3 / dt) * dt - 0.3) < 1e-9
    simulate("cms", link, drive, 4.0, {"dt": dt}).check()
