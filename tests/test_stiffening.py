"""The a-posteriori estimate of the centrifugal stiffening the linear models lack.

Reference: the ANCF cable model (geometrically exact, so the stiffening is in). Converged:
16 elements at dt = 1e-4 s (32 elements at 5e-5 s agree to 1e-3 of the tip peak); the CI
version uses 8 elements at dt = 2.5e-4 s, whose tip history is within 4e-4 of the peak of
the converged one on the damped Table I link (ANCFSettings.dt table), far below the effects
measured here (>= 0.7 %).

The derived tolerance: with e the estimate (4-mode AMM without vs with stiffening), e_true
the linear model's error against ANCF and delta the stiffened AMM's own error against ANCF,
the triangle inequality in the max norm gives |e - e_true| <= delta + (peak normalisation,
below 1 % here); for the AMM's own history compared at other mode counts the tip histories
of the linear models differ by up to 3.5 % (cms vs 4-mode AMM, measured), which adds to the
bound for cms.
"""

import numpy as np
import pytest

from flm_exu import BangBang, LinkParams, SpinUp, simulate
from flm_exu.checks import stiffening
from flm_exu.models.amm import AMMSettings
from flm_exu.drives import TorqueDrive
from flm_exu.checks.validity import ValidityLimits, finalize


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b)))


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("cms_stiffening"))


def _case(length, amplitude):
    return LinkParams.from_preset("paper_table1").replace(length=length), \
        BangBang(amplitude=amplitude)


# --------------------------------------------------------------------------------------------
# the check in the cms model
# --------------------------------------------------------------------------------------------
def test_cms_short_link_fails_with_the_stiffening_advice(cache):
    """L = 0.5 m, the paper's bang-bang (peak hub rate 15 rad/s): the cms tip history is 22 %
    of its peak off the converged ANCF (the lead's measurement; 0.223 here, slow test), while
    the deflection stays small (w/L = 0.034, within max_deflection): only the stiffening
    check catches it."""
    p, d = _case(0.5, 0.3)
    r = simulate("cms", p, d, 1.0, {"cache_dir": cache})
    assert not r.success
    assert "CMSSettings.max_stiffening_error = 0.1" in r.message
    assert "'ancf' model" in r.message
    assert r.stats["stiffening_error"] == pytest.approx(0.254, abs=0.01)   # module table
    # the valid part ends where the estimated gap first exceeds 0.1 of the peak
    assert 0.4 < r.t[-1] < 0.6
    assert np.max(np.abs(r.tip_deflection)) < 0.1 * p.length
    off = simulate("cms", p, d, 1.0, {"cache_dir": cache, "max_stiffening_error": None})
    assert off.success and off.t[-1] == pytest.approx(1.0)
    assert "stiffening_error" not in off.stats


def test_cms_paper_case_passes(cache):
    """The paper's 0.9 m link: estimate 0.042 (true 0.032), below the default 0.1."""
    p, d = _case(0.9, 0.3)
    r = simulate("cms", p, d, 1.0, {"cache_dir": cache})
    assert r.success, r.message
    assert 0.02 < r.stats["stiffening_error"] < 0.06


def test_cms_settings_field_is_checked():
    from flm_exu.models.cms import CMSSettings
    assert CMSSettings().max_stiffening_error == 0.1
    assert CMSSettings(max_stiffening_error=None).max_stiffening_error is None
    assert CMSSettings(max_stiffening_error=np.float32(0.5)).max_stiffening_error == 0.5
    with pytest.raises(ValueError, match=r"CMSSettings.max_stiffening_error.*\(0, 1\]"):
        CMSSettings(max_stiffening_error=0.0)
    with pytest.raises(TypeError, match="CMSSettings.max_stiffening_error"):
        CMSSettings(max_stiffening_error="0.1")


# --------------------------------------------------------------------------------------------
# the estimate against the true error
# --------------------------------------------------------------------------------------------
def _check_against_ancf(length, amplitude, ancf_settings, cache, **changes):
    p, d = _case(length, amplitude)
    p = p.replace(**changes)
    reference = simulate("ancf", p, d, 1.0, ancf_settings).check()
    # the linear AMM's whole history (its stiffening and model-form checks off: the form
    # check's exact companion would see the same missing stiffening)
    linear = simulate("amm", p, d, 1.0, {"n_modes": 4, "max_deflection": None,
                                         "max_stiffening_error": None,
                                         "max_form_error": None}).check()
    stiff = simulate("amm", p, d, 1.0, {"n_modes": 4, "geometric_stiffening": True,
                                        "max_deflection": None}).check()
    cms = simulate("cms", p, d, 1.0, {"cache_dir": cache, "max_deflection": None,
                                      "max_stiffening_error": None}).check()
    found = stiffening.estimate(p, d, 1.0, reference.t)
    e = found.relative_error
    delta = _rel(stiff.tip_deflection, reference.tip_deflection)
    true_amm = _rel(linear.tip_deflection, reference.tip_deflection)
    true_cms = _rel(cms.tip_deflection, reference.tip_deflection)
    # the estimate is the two AMM companions' gap
    assert e == pytest.approx(_rel(linear.tip_deflection, stiff.tip_deflection), rel=1e-9)
    slack = 0.01                                                   # peak normalisation
    assert abs(e - true_amm) <= delta + slack
    assert abs(e - true_cms) <= delta + _rel(cms.tip_deflection, linear.tip_deflection) + slack
    return (e, true_amm, true_cms, delta, _rel(cms.tip_deflection, linear.tip_deflection),
            np.max(np.abs(stiff.tip_deflection)) / length)


@pytest.mark.parametrize("length, amplitude", [(0.5, 0.3), (0.9, 0.3), (0.5, 0.1)])
def test_estimate_agrees_with_the_true_error(length, amplitude, cache):
    """CI version (8 ANCF elements, dt = 2.5e-4 s). The stiffened AMM is within 3.5 % of the
    ANCF for w/L < 0.09 (measured 0.2-0.8 % here), so the estimate is within 1 +- 0.035/e_true
    of the true error: a factor 1.35 where the check decides (e_true >= 0.1), and on the same
    side of the 0.1 bound in each case."""
    e, true_amm, true_cms, delta, _, w_over_l = _check_against_ancf(
        length, amplitude, {"n_elements": 8, "dt": 2.5e-4}, cache)
    assert w_over_l < 0.09 and delta < 0.035
    for true in (true_amm, true_cms):
        assert (e > 0.1) == (true > 0.1)
        if true >= 0.1:
            assert 1 / 1.35 <= e / true <= 1.35


@pytest.mark.slow
@pytest.mark.parametrize("length, amplitude, changes, delta_max", [
    (0.5, 0.1, {}, 0.035), (0.5, 0.3, {}, 0.035), (0.5, 0.6, {}, 0.035),
    (0.9, 0.15, {}, 0.035), (0.9, 0.3, {}, 0.035), (0.9, 0.6, {}, 0.035),
    (1.5, 0.3, {}, 0.1),                                     # w/L = 0.096
    (0.9, 0.3, {"payload_mass": 0.05}, 0.04), (0.9, 0.3, {"payload_mass": 0.2}, 0.1),
    (0.9, 0.3, {"damping_ratio": 0.0}, 0.09)])
def test_estimate_agrees_with_the_converged_error(length, amplitude, changes, delta_max, cache):
    """The cases of the module table, against the converged ANCF (16 elements, dt 1e-4 s):
    the stiffened AMM's own error delta is as measured (0.2-3 % damped without payload and
    w/L < 0.09; larger for the 1.5 m link, heavy payloads and undamped runs), the estimate is
    never below the true error by more than delta (for cms plus its gap to the 4-mode AMM),
    and errs on the safe side where it decides (ratio 1.0-1.4 measured, bound 1.45)."""
    e, true_amm, true_cms, delta, gap, w_over_l = _check_against_ancf(
        length, amplitude, {"n_elements": 16, "dt": 1e-4}, cache, **changes)
    assert delta < delta_max
    for true, other in ((true_amm, 0.0), (true_cms, gap)):
        if true >= 0.1:
            assert 0.95 <= e / true <= 1 + (delta + other) / true + 0.02
            if not changes.get("damping_ratio", 1) == 0:
                assert e / true <= 1.45


# --------------------------------------------------------------------------------------------
# the estimate's own contract
# --------------------------------------------------------------------------------------------
def test_own_history_needs_one_companion():
    """Given the AMM's own tip history (the amm hook), only the stiffened companion runs, with
    the same settings, and the result equals the two-companion estimate."""
    p, d = _case(0.5, 0.3)
    # the AMM's own check (max_stiffening_error) off: the whole linear history is the input
    settings = AMMSettings(n_modes=4, max_deflection=None, max_stiffening_error=None,
                           max_form_error=None)
    own = simulate("amm", p, d, 1.0, settings)
    one = stiffening.estimate(p, d, 1.0, own.t, own.tip_deflection, settings=settings)
    two = stiffening.estimate(p, d, 1.0, own.t)
    assert one.relative_error == pytest.approx(two.relative_error, rel=1e-12)
    assert one.first_time == two.first_time
    error, first = stiffening.stiffening_error(p, d, 1.0, own.t, own.tip_deflection,
                                               threshold=0.2, settings=settings)
    assert error == pytest.approx(one.relative_error) and first > one.first_time


def test_prescribed_motion_and_unavailable_cases():
    """A prescribed spin-up runs the clamped-basis companions; a drive the AMM does not take
    gives no estimate (nan, a note), and finalize then does not fail the run."""
    p = LinkParams.from_preset("paper_table1")
    t = np.linspace(0.0, 1.0, 1001)
    spin = stiffening.estimate(p, SpinUp(omega=2.0, t_ramp=0.5), 1.0, t)
    assert spin.available and 0.0 < spin.relative_error < 0.1

    class Unrunnable(TorqueDrive):     # (the AMM now takes Feedback drives)
        def torque(self, t):
            raise RuntimeError("no torque here")

        def breakpoints(self, t_end):
            return np.array([])

    found = stiffening.estimate(p, Unrunnable(), 1.0, t)
    assert not found.available and np.isnan(found.relative_error) and found.first_time is None
    assert "cannot run" in found.note
    found = stiffening.StiffeningEstimate(float("nan"), None, 0.0, "the AMM companion failed")
    r = simulate("amm", p, BangBang(), 1.0)
    limits = ValidityLimits(max_deflection=None, max_energy_residual=None, owner="X",
                            range_advice="", residual_advice="", divergence_advice="",
                            max_stiffening_error=0.1, stiffening_estimate=found)
    r = finalize(r, limits)
    assert r.success and r.stats["stiffening_error"] is None
    assert r.stats["stiffening_note"] == "the AMM companion failed"


def test_finalize_order_and_cut():
    """Order finite -> range -> stiffening -> residual: a precomputed estimate cuts at its
    first time; the range check, when it fires earlier, comes first in the message."""
    p, d = _case(0.5, 0.3)
    unchecked = {"max_deflection": None, "max_stiffening_error": None,   # the AMM's own off
                 "max_form_error": None}
    base = dict(max_energy_residual=0.01, owner="X", range_advice="R", residual_advice="E",
                divergence_advice="D", stiffening_advice="S")
    r = finalize(simulate("amm", p, d, 1.0, unchecked),
                 ValidityLimits(max_deflection=None, max_stiffening_error=0.1,
                                stiffening_estimate=(0.3, 0.5), **base))
    assert not r.success and r.t[-1] == pytest.approx(0.499)
    assert "X.max_stiffening_error = 0.1 from t = 0.5 s" in r.message and r.message.endswith("S")
    r = finalize(simulate("amm", p, d, 1.0, unchecked),
                 ValidityLimits(max_deflection=0.01, max_stiffening_error=0.1,
                                stiffening_estimate=(0.3, 0.9), **base))
    assert r.message.startswith("tip deflection") and "max_deflection" in r.message
    assert "max_stiffening_error" not in r.message          # cut before 0.9 s by the range
    calls = []
    r = finalize(simulate("amm", p, d, 1.0, unchecked),
                 ValidityLimits(max_deflection=None, max_stiffening_error=None,
                                stiffening_estimate=lambda *a: calls.append(a), **base))
    assert r.success and not calls                           # None disables the check


def test_feedback_controller_is_called_once_per_sample_in_every_linear_model(cache):
    """The estimate never reruns a user's controller (a stateful controller would see a
    second closed loop): for a Feedback drive it is skipped with a note (cms), or the AMM
    replays the torques the controller held (amm). Counted: calls == sample instants."""
    from flm_exu import Feedback

    p = LinkParams.from_preset("paper_table1")
    for model, settings in (("amm", {}), ("cms", {"cache_dir": cache, "n_modes": 4})):
        calls = []

        def controller(t, y):
            calls.append(t)
            return 1.6 * (0.2 - y["hub_angle"]) - 0.35 * y["hub_rate"]

        drive = Feedback(controller, outputs=("hub_angle", "hub_rate"), sample_time=1e-3)
        r = simulate(model, p, drive, 0.3, settings)
        assert r.success, r.message
        assert len(calls) == len(set(calls)) == 300, model     # t = 0, 1, ..., 299 ms
    direct = stiffening.estimate(p, drive, 0.3, r.t)
    assert np.isnan(direct.relative_error) and "Feedback" in direct.note
