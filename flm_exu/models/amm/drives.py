"""The AMM's one drive dispatch: how each kind of drive reaches the integrators.

:func:`drive_plan` sorts a drive into one of three kinds (:func:`kind_of`) and builds its
time grid; :func:`integrate` runs a :class:`DrivePlan`; :func:`replayed` gives the plan a
companion run (a check) follows. Adding a drive kind touches :mod:`flm_exu.drives` and this
module only.

``"torque"``
    a :class:`~flm_exu.drives.TorqueDrive` that is linear between its breakpoints
    (``piecewise_linear``: BangBang, TabulatedTorque, a ShapedTorque of those): the grid
    holds it exactly as a table u(t) = u_a + slope (t − knot) on each knot interval
    (:func:`_torque_segments`), integrated open loop by the compiled RK4 or ``solve_ivp``
    (:mod:`~flm_exu.models.amm.integrators`); any other torque is refused, naming
    TabulatedTorque.
``"feedback"``
    a :class:`~flm_exu.drives.Feedback`: RK4 steps end at every sample, the controller's
    torque is held in between (:mod:`~flm_exu.models.amm.feedback`: a LinearController in the
    compiled loop, any other callable from Python); RK4 only, and a given dt must divide the
    sample time. The run also gives the torques it held (the replay grid), which the
    companions run open loop (a rerun would call the controller again); for the same reason
    the automatic step is not refined under feedback (``DrivePlan.refinable``).
``"prescribed"``
    a :class:`~flm_exu.drives.PrescribedMotion`: the hub is a constraint, the modes alone
    are integrated (chunked RK4 or ``solve_ivp``) with the hub torque that drives them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache, wraps
from typing import NamedTuple

import numpy as np

from ...drives import Drive, TorqueDrive
from ...results import SimulationResult
from .feedback import _integrate_feedback
from .integrators import _open_loop_samples, _prescribed_result, _torque_result
from .settings import AMMSettings
from .system import AMMSystem

__all__ = ["DrivePlan", "drive_plan", "integrate", "kind_of", "companion_plan"]

#: the kinds of drive the AMM integrates
KINDS = ("torque", "feedback", "prescribed")


def kind_of(drive: Drive) -> str:
    """The drive's kind for the AMM: "prescribed", "feedback" or "torque"."""
    if drive.prescribed:
        return "prescribed"
    return "feedback" if drive.feedback else "torque"


@dataclass(frozen=True)
class DrivePlan:
    """How a run's drive reaches the integrators.

    Attributes
    ----------
    drive : Drive
        The drive integrated (a companion's replay: a stand-in whose torque is the grid's).
    kind : str
        One of :data:`KINDS`.
    grid : tuple
        (knots [s], output index, u_a [N m], slope [N m/s]); u_a and slope are None
        for a motion or a controller (no torque table).
    """

    drive: Drive
    kind: str
    grid: tuple

    @property
    def prescribed(self) -> bool:
        """The hub is a constraint (its motion is given)."""
        return self.kind == "prescribed"

    @property
    def refinable(self) -> bool:
        """Whether the run may be repeated with a finer step (not under feedback: a rerun
        would call the controller again for the same samples)."""
        return self.kind != "feedback"


def drive_plan(drive: Drive, settings: AMMSettings, t_end: float) -> DrivePlan:
    """The :class:`DrivePlan` of a run, its drive checked against the settings (ValueError
    naming the setting)."""
    kind = kind_of(drive)
    if kind == "feedback":
        if settings.integrator != "rk4":
            raise ValueError("the amm model runs a Feedback drive with AMMSettings.integrator="
                             "'rk4' only (steps end at every sample instant)")
        if settings.dt is not None:
            drive.steps_per_sample(settings.dt, "the amm model (AMMSettings.dt)")
    return DrivePlan(drive, kind, _time_grid(t_end, settings, drive))


class Integrated(NamedTuple):
    """A run's result (not yet finalized) and, under feedback, the replay grid: (knots,
    output index, the torque held on each knot interval [N m], zero slopes)."""

    result: SimulationResult
    replay_grid: tuple | None = None


def companion_plan(plan: DrivePlan, replay_grid: tuple | None) -> DrivePlan:
    """The plan a companion of a run under ``plan`` follows: the plan itself, or under
    feedback the same loop with a controller that starts anew (:meth:`flm_exu.drives.
    Feedback.fresh`), or where the controller cannot run again the torques the run held
    (``replay_grid``), open loop."""
    if plan.kind != "feedback":
        return plan
    fresh = plan.drive.fresh()
    if fresh is not None:
        return DrivePlan(fresh, "feedback", plan.grid)
    return DrivePlan(_Replay(), "torque", replay_grid)


#: a diverging run overflows to inf/nan (in solve_ivp, in the outputs' assembly, and in the
#: kernels run uncompiled under NUMBA_DISABLE_JIT) before :func:`flm_exu.checks.validity.finalize`
#: cuts it to its finite part and says so: no RuntimeWarning for what the result reports
def _divergence_quiet(fn):
    """``fn`` under ``np.errstate(over="ignore", invalid="ignore")`` (a fresh one per call:
    the companion's run nests inside the stiffening estimate)."""
    @wraps(fn)
    def quiet(*args, **kwargs):
        with np.errstate(over="ignore", invalid="ignore"):
            return fn(*args, **kwargs)
    return quiet


@_divergence_quiet
def integrate(plan: DrivePlan, system: AMMSystem, settings: AMMSettings, t_end: float,
              h: float | None, initial=None, samples=None) -> Integrated:
    """Run ``plan`` on ``system`` with the RK4 step ``h`` [s] (None: the adaptive
    integrator), from rest or from ``initial`` (an InitialState; torque and feedback
    drives): the one place that sends each drive kind to its integrator. ``samples``: an
    open-loop torque run's :class:`~flm_exu.models.amm.integrators.TorqueSamples` already
    integrated (by :func:`flm_exu.models.amm.many.simulate_many`), only assembled here."""
    if plan.kind == "prescribed":
        return Integrated(_prescribed_result(system, settings, plan.drive, t_end, plan.grid,
                                             h))
    knots, out_index = plan.grid[:2]
    if plan.kind == "feedback":
        samples, replay = _integrate_feedback(system, settings, plan.drive, knots, out_index,
                                              h, system.params.friction_torque == 0.0,
                                              initial)
    else:
        if samples is None:
            samples = _open_loop_samples(system, settings, plan.drive, t_end, plan.grid, h,
                                         initial)
        replay = None
    return Integrated(_torque_result(system, settings, plan.drive, knots, out_index, samples),
                      replay)


def _output_times(t_end: float, step: float) -> np.ndarray:
    n = int(math.floor(t_end / step + 1e-9))
    times = np.arange(n + 1) * step
    return times if times[-1] >= t_end - 1e-12 else np.append(times, t_end)


def _knots(t_end: float, output_step: float, drive: Drive) -> tuple[np.ndarray, np.ndarray]:
    """Union of output times and drive breakpoints, and the knot index of each output."""
    outputs = _output_times(t_end, output_step)
    knots = np.union1d(outputs, drive.breakpoints(t_end))
    # merge knots closer than round-off so that no step is vanishingly small
    keep = np.concatenate([[True], np.diff(knots) > 1e-12 * max(1.0, t_end)])
    knots = knots[keep]
    index = np.searchsorted(knots, outputs - 1e-12 * max(1.0, t_end))
    return knots, index



def _time_grid(t_end: float, settings: AMMSettings, drive: Drive) -> tuple:
    """(knots, output index, u_a, slope): :func:`_knots` and, for a torque drive,
    :func:`_torque_segments` (None for a prescribed motion).

    Cached for hashable (frozen) drives: a study runs many parameter sets on one drive and
    end time, and the grid depends on neither the parameters nor the basis. The arrays are
    shared between runs: nothing may write to them (the kernels only read them).
    """
    if _value_hashed(drive):
        try:
            return _time_grid_cached(float(t_end), settings.output_step, drive)
        except TypeError:                   # an unhashable field: build the grid each time
            pass
    # a drive that may change between runs (hashed by identity) is never cached
    return _time_grid_cached.__wrapped__(float(t_end), settings.output_step, drive)


def _value_hashed(drive: Drive) -> bool:
    """Whether ``drive`` is a frozen dataclass (hashed by its values, which cannot change)."""
    params = getattr(type(drive), "__dataclass_params__", None)
    return params is not None and params.frozen


@lru_cache(maxsize=16)
def _time_grid_cached(t_end: float, output_step: float, drive: Drive) -> tuple:
    knots, index = _knots(t_end, output_step, drive)
    if kind_of(drive) != "torque":     # no torque table: a motion, or a controller
        return knots, index, None, None
    return (knots, index) + _torque_segments(drive, knots)


def _torque_segments(drive: TorqueDrive, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u(t) = u_a + slope (t − knot) on each interval between knots (exact for these drives)."""
    # any drive that says it is linear between its breakpoints (BangBang, TabulatedTorque,
    # a ShapedTorque of those): the knots hold every breakpoint, so two samples per interval
    # give it exactly
    if not drive.piecewise_linear:
        raise ValueError(f"the amm model takes piecewise-linear torques (drive."
                         f"piecewise_linear True: BangBang, TabulatedTorque, ShapedTorque of "
                         f"them); tabulate {type(drive).__name__} with "
                         f"TabulatedTorque(times, torques)")
    span = np.diff(knots)
    # values a quarter and three quarters into each interval: both off the breakpoints
    u1 = np.asarray(drive.torque(knots[:-1] + 0.25 * span), dtype=float)
    u3 = np.asarray(drive.torque(knots[:-1] + 0.75 * span), dtype=float)
    slope = (u3 - u1) / (0.5 * span)
    return u1 - 0.25 * span * slope, slope


class _Replay(TorqueDrive):
    """Stand-in drive of a companion run whose torque table is given in the grid."""

    piecewise_linear = True

    def torque(self, t):
        raise TypeError("a replayed torque is given by its grid")

    def breakpoints(self, t_end):
        return np.zeros(0)

    def to_dict(self):
        return {"type": "Replay"}
