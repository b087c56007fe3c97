"""Any t_end in the Exudyn models.

A t_end off the fixed step grid ends with one shorter step
(flm_exu.models.exudyn_adapter.time_steps, run_dynamic): the run is the one to the next grid point,
with the same steps, torque samples and sample instants, stopped at t_end. So the two agree to
round-off at every common time, and the last, shorter step only adds its local error (O(h^3) for the
trapezoidal rule / generalized-alpha) to the accumulated O(dt^2) error of the whole steps: the error
at t_end lies within the error envelope of the grid times before it. Reference runs use dt/5 (their
t_end on their own grid), so their own error is 1/25 of the run's.
"""

import math
import re

import numpy as np
import pytest

from flm_exu import BangBang, SpinUp, simulate
from flm_exu.models import exudyn_adapter as X
from flm_exu.drives import Feedback

DT = 5e-4                                    # the default step of both Exudyn models
#: a computed t_end off the grid (1.0033 / 5e-4 = 2006.6 steps), as a user writes it
T_END = 0.903 + 0.1003
#: companion checks off where a comparison needs every step and no second run
QUIET = {"ancf": {"output_step": None, "max_mesh_error": None},
         "cms": {"output_step": None, "max_stiffening_error": None}}


def _residual(r):
    return float(np.max(np.abs(r.energy_residual)) / np.max(np.abs(r.energy.input_work)))


@pytest.mark.parametrize("model", ["ancf", "cms"])
def test_off_grid_t_end_runs_to_it_at_the_default_dt(model, table1):
    """The paper case to 0.903 + 0.1003 s at the default dt (it used to be refused): it ends
    at t_end exactly, the output grid is the 1 ms one up to 1.003 s and then t_end, the
    result names the shorter last step (stats, message), and the energy balance holds as on
    the grid (measured 1.0e-5 (ancf), 6.4e-6 (cms) of the input work; the defaults leave
    1e-5 ... 1e-4, README)."""
    r = simulate(model, table1, BangBang(), T_END).check()
    assert r.t[-1] == T_END
    steps = np.diff(r.t)
    np.testing.assert_allclose(steps[:-1], 1e-3, rtol=1e-9)
    last = T_END - math.floor(T_END / DT) * DT
    assert steps[-1] == pytest.approx(0.3e-3, rel=1e-9)
    assert r.stats["last_step"] == pytest.approx(last, rel=1e-9)
    assert r.stats["steps"] == math.floor(T_END / DT) + 1
    assert "the last one 0.0003 s" in r.message
    assert _residual(r) < 1e-4


def _envelope_check(run, reference, t_end, names=("hub_angle", "tip_deflection"),
                    window=0.08):
    """The error of ``run`` at t_end against ``reference`` is within 1.5 times its largest
    error at the grid times of the ``window`` before (80 ms: one period of the paper link's
    first flexible mode, 13.4 Hz, so the envelope of the ringing error, not a zero of it)."""
    t = np.asarray(run.t)
    before = (t >= t_end - window) & (t < t_end - 1e-12)
    for name in names:
        x, ref = np.asarray(getattr(run, name)), np.asarray(getattr(reference, name))
        ref_t = np.asarray(reference.t)
        err = np.abs(x - np.interp(t, ref_t, ref))
        peak = float(np.max(np.abs(ref)))
        assert err[-1] <= 1.5 * np.max(err[before]) + 1e-9 * peak, \
            f"{name}: error {err[-1]:.3g} at t_end, {np.max(err[before]):.3g} before"


@pytest.mark.parametrize("switch", [0.15, 0.30028])
@pytest.mark.parametrize("model", ["ancf", "cms"])
def test_off_grid_run_is_the_run_to_the_next_grid_point_stopped_at_t_end(model, switch,
                                                                          table1):
    """t_end = 0.3003 s against the run to 0.3005 s: the same values at every common time
    (the same steps: to round-off, 1e-12 of the peaks), and at t_end an error against a
    dt/5 run within the error envelope of the grid times before it (the shorter step adds
    only its local error): for a torque constant over the end (switch at 0.15 s), and for a
    ±0.3 N m switch 0.28 ms into the 0.3 ms last step (its impulse kept by
    last_step_sample: the hub rate was 5.5 % of its peak off with the torque's value at
    t_end, 9 times the 0.6 % before; now 0.02 % (ancf), 0.09 % (cms))."""
    drive = BangBang(t_on=0.0, t_switch=switch, t_off=0.35)
    t_end, t_next = 0.3003, 0.3005
    off = simulate(model, table1, drive, t_end, QUIET[model]).check()
    nxt = simulate(model, table1, drive, t_next, QUIET[model]).check()
    assert off.t[-1] == t_end and len(off.t) == len(nxt.t)
    np.testing.assert_array_equal(off.t[:-1], nxt.t[:-1])
    for name in ("hub_angle", "hub_rate", "tip_deflection", "hub_torque"):
        a, b = np.asarray(getattr(off, name))[:-1], np.asarray(getattr(nxt, name))[:-1]
        assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b)), name
    np.testing.assert_allclose(off.energy.input_work[:-1], nxt.energy.input_work[:-1],
                               rtol=0, atol=1e-12 * np.max(nxt.energy.input_work))
    reference = simulate(model, table1, drive, t_end, dict(QUIET[model], dt=DT / 5)).check()
    _envelope_check(off, reference, t_end, names=("hub_angle", "hub_rate", "tip_deflection"))
    # the energy balance of the shorter step is the trapezoidal rule's as for any step
    scale = float(np.max(np.abs(nxt.energy.input_work)))
    assert abs(off.energy_residual[-1]) <= 2 * np.max(np.abs(nxt.energy_residual)) + 1e-9 * scale


class _PD:
    """A stateless PD on the hub angle (setpoint 0.2 rad), counting its calls."""

    def __init__(self):
        self.calls, self.last = [], None

    def __call__(self, t, y):
        self.calls.append(t)
        self.last = 0.02 * (0.2 - y["hub_angle"]) - 0.004 * y["hub_rate"]
        return self.last


@pytest.mark.parametrize("model", ["ancf", "cms"])
@pytest.mark.parametrize("t_end", [0.2013, 0.2003])
def test_feedback_run_ending_mid_sample(model, t_end, table1):
    """A PD sampled every 2 ms (4 steps): t_end = 0.2013 s ends in the third step of the
    sample taken at 0.2 s, t_end = 0.2003 s in the first (its sample at 0.2 s < t_end is
    taken in the last step). The controller is called once at every sample instant in
    [0, t_end) (as the AMM samples, Feedback.sample_times), the last row holds the last
    sample's torque, the run equals the one to the next grid point at every common time,
    and its error at t_end against a dt/5 run is within the envelope before it."""
    def run(t, dt=DT):
        pd = _PD()
        r = simulate(model, table1, Feedback(pd, sample_time=2e-3), t,
                     dict(QUIET[model], dt=dt)).check()
        return r, pd

    off, pd = run(t_end)
    assert off.t[-1] == t_end
    expected = Feedback(pd, sample_time=2e-3).sample_times(t_end)
    np.testing.assert_allclose(pd.calls, expected, rtol=0, atol=1e-12)
    assert off.extra["applied_torque"][-1] == pytest.approx(pd.last, rel=1e-12)
    nxt, _ = run(t_end + 2e-4)
    for name in ("hub_angle", "tip_deflection"):
        a, b = np.asarray(getattr(off, name))[:-1], np.asarray(getattr(nxt, name))[:-1]
        assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b)), name
    assert _residual(off) < 1e-4
    reference, _ = run(t_end, DT / 5)
    _envelope_check(off, reference, t_end, names=("hub_angle",))


def test_amm_and_exudyn_models_end_at_the_same_t_end(table1):
    """The AMM always took any t_end (its output grid appends t_end); the Exudyn models now
    end there too, and agree with it at t_end as at the grid times before it: the gap at
    t_end is within 1.5 times the largest gap of the 80 ms before (paper case, hub angle:
    ancf 1.26e-3 of the peak at t_end, 1.26e-3 before; cms 5.9e-6, 1.6e-4 before). Under a
    prescribed spin-up (its 0.2 s ramp on the step grid, t_end not) the hub ends on the
    motion's angle at t_end, and the tip deflections agree likewise."""
    for drive, name in ((BangBang(), "hub_angle"),
                        (SpinUp(omega=1.0, t_ramp=0.2), "tip_deflection")):
        runs = {m: simulate(m, table1, drive, T_END).check() for m in ("amm", "ancf", "cms")}
        amm = runs["amm"]
        assert amm.t[-1] == pytest.approx(T_END, rel=1e-15, abs=0)
        for m in ("ancf", "cms"):
            r = runs[m]
            assert r.t[-1] == T_END, m
            if drive.prescribed:
                assert r.hub_angle[-1] == pytest.approx(drive.angle(T_END), rel=1e-9)
            t = np.asarray(r.t)
            gap = np.abs(np.asarray(getattr(r, name))
                         - np.interp(t, amm.t, getattr(amm, name)))
            before = gap[(t >= T_END - 0.08) & (t < T_END - 1e-12)]
            peak = float(np.max(np.abs(getattr(amm, name))))
            assert gap[-1] <= 1.5 * np.max(before) + 1e-9 * peak, \
                f"{type(drive).__name__} {m}: {gap[-1] / peak:.3g}, {np.max(before) / peak:.3g}"


# --------------------------------------------------------------------- advice in refusals
def _advised(message):
    """(the bound, the example) of a refusal's "use dt <= X s (e.g. Y s" advice."""
    bound = re.search(r"dt <= ([0-9.e+-]+) s", message)
    example = re.search(r"\(e\.g\. ([0-9.e+-]+) s", message)
    return (float(bound.group(1)) if bound else None), float(example.group(1))


@pytest.mark.parametrize("t_end", [0.8, 0.7777])
@pytest.mark.parametrize("drive", [BangBang(), Feedback(lambda t, y: 0.0, sample_time=1e-3),
                                   SpinUp(omega=1.0, t_ramp=0.2)])
def test_phase_advice_never_repeats_the_refused_step(drive, t_end):
    """A step refused by a hair (the largest valid one 5e-7 below it) was advised as
    "dt <= 0.0005 s", the refused 5e-4 s itself. The advice now rounds down, and its example
    is a step the model takes: a Feedback's sample instants and a motion's breakpoints on
    its grid, t_end (0.7777 s is off every grid here) no longer a multiple."""
    f1, zeta = 13.39, 0.01
    bound = X.phase_error(f1, zeta, DT, t_end) * (1 - 1e-6)
    phase = (f1, zeta, bound, "ANCFSettings.max_phase_error")
    with pytest.raises(ValueError, match="too coarse") as info:
        X.check_time_step("ANCFSettings.dt", DT, drive, t_end, phase=phase)
    limit, example = _advised(str(info.value))
    assert limit < DT and f"{limit:g}" != f"{DT:g}" and example < DT
    X.check_time_step("ANCFSettings.dt", example, drive, t_end, phase=phase)   # accepted


def test_step_and_breakpoint_advice_is_a_step_the_model_takes():
    """The resolution refusal (f_max) and the breakpoint refusal name an example step below
    the refused one that passes the same check."""
    with pytest.raises(ValueError, match="first flexible") as info:
        X.check_time_step("ANCFSettings.dt", 4e-3, BangBang(), 1.0, f_max=13.39)
    limit, example = _advised(str(info.value))
    assert example <= limit < 4e-3
    X.check_time_step("ANCFSettings.dt", example, BangBang(), 1.0, f_max=13.39)
    motion = SpinUp(omega=1.0, t_ramp=0.2)
    with pytest.raises(ValueError, match="breakpoint") as info:
        X.check_time_step("ANCFSettings.dt", 3e-4, motion, 0.9)
    _, example = _advised(str(info.value))
    assert example < 3e-4
    X.check_time_step("ANCFSettings.dt", example, motion, 0.9)


def test_time_steps_split_any_t_end():
    """n whole steps and a last one shorter than dt; on the grid (to round-off: 0.903 + 1.2
    is 2.1029999999999998) no last step, as before."""
    assert X.time_steps(DT, 0.903 + 1.2) == (4206, 0.0)
    n, last = X.time_steps(DT, 1.0003)
    assert n == 2000 and last == pytest.approx(3e-4, rel=1e-9)
    n, last = X.time_steps(DT, 3e-4)                     # shorter than one step
    assert n == 0 and last == pytest.approx(3e-4, rel=1e-12)
    t = X.step_times(DT, 1.0003, 2002)
    assert t[-1] == 1.0003 and t[-2] == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(X.step_lengths(DT, 1.0003, 2002)[-2:], [DT, 3e-4], rtol=1e-9)


@pytest.mark.parametrize("model", ["ancf", "cms"])
def test_failures_off_the_grid_say_why(model, table1):
    """The failure paths are those of a run on the grid: a controller's bad torque at the
    sample taken in the last, shorter step (t_n = 0.2 s < t_end = 0.2003 s) is raised with
    its time, and a Newton failure (ancf: tolerances below its round-off floor; the small
    dense CMS system meets them) gives success=False, its message and the valid part."""
    bad = Feedback(lambda t, y: float("inf") if t >= 0.2 else 0.0, sample_time=1e-3)
    with pytest.raises(ValueError, match=r"torque inf at t = 0.2 s"):
        simulate(model, table1, bad, 0.2003, QUIET[model])
    if model == "cms":
        return
    r = simulate(model, table1, BangBang(t_on=0.0), 0.1003,
                 dict(QUIET[model], absolute_tolerance=1e-14, relative_tolerance=1e-14))
    assert not r.success and "Newton did not converge" in r.message
    assert len(r.t) < 0.1003 / DT and np.all(np.isfinite(r.hub_angle))
