"""The step check of the fixed-step (Exudyn) models under feedback: the same closed loop at
another step, through the one companion-check shell.

Open loop, the step is checked before anything is solved: the trapezoidal rule's phase error
of the first flexible mode, (ω dt)²/12 per radian while it rings (``max_phase_error``), holds
the step's error of the tip (the paper case: 0.37 % of the peak at the default step, the
estimate below gives 0.39 %). Under a :class:`~flm_exu.drives.Feedback` the loop makes modes
of its own that no rule knows before the run: a stiff PD on a light hub turns the motor into
a torque that jumps every sample, and an independent tester's ANCF run (1.88 m link, 0.98 kg
payload, PD 280·(0.33 − θ) − 46.9 θ̇ at 1 ms, saturated at 1.04 N m) came back as success
34 % off the tip of the converged run, while its mesh estimate said 0.09. So after a
Feedback run a companion closes the same loop (:meth:`~flm_exu.drives.Feedback.fresh`) at
twice the step, and the change d bounds the error for an error that falls at least 2-fold
per halving, e ≤ d: the methods are of second order, but a closed loop on a coarse step is
not in their asymptotic range (the tester's run: its error falls only 1.5-fold from 1 ms to
0.5 ms, 5-fold from 0.5 to 0.25 ms; d/3 would say 0.22 against the true 0.34, d says 0.66).
Where twice the step would not divide the controller's sample time, or the coarse
companion fails, the companion runs at half the step and e ≤ d + e/2, e ≤ 2d (the tester's
run: 0.66). The companion is compared on the tip and on the outputs beside it
(:func:`flm_exu.checks.companion.companion_estimate`), so under feedback the accelerations
and the hub torque are estimated too.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from .companion import CompanionRun, companion_estimate

__all__ = ["step_estimate", "step_advice", "STEP_SENSORS"]

#: the bounds from the change d: e <= d against twice the step, e <= 2d against half of it
#: (for an error that falls at least 2-fold per halving)
_COARSER, _FINER = 1.0, 2.0
#: the outputs beside the tip the step companion is compared by
STEP_SENSORS = ("root_strain", "tip_acceleration", "hub_torque")


def _divides(step: float, sample_time: float) -> bool:
    ratio = sample_time / step
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, ratio) and round(ratio) >= 1


def step_estimate(dt: float, sample_time: float | None, run_at: Callable, result,
                  label: str = "companion"):
    """The step check of a fixed-step run, for ``finalize``: a callable (t, tip, threshold)
    -> :class:`~flm_exu.checks.validity.CompanionEstimate`.

    Parameters
    ----------
    dt : float
        The run's step [s].
    sample_time : float or None
        The controller's sample time [s] (a companion's step must divide it); None for none.
    run_at : callable
        ``run_at(step)`` runs the companion at ``step`` (the same case and loop, its own
        checks off) and returns its :class:`~flm_exu.results.SimulationResult`.
    result : SimulationResult
        The checked run (its outputs beside the tip are compared too).
    label : str
        What the notes call the companion.
    """
    coarse = 2.0 * dt
    can_coarsen = sample_time is None or _divides(coarse, sample_time)

    def estimate(t, tip, threshold):
        start = time.perf_counter()
        tried = ""
        companion, factor = None, _FINER
        if can_coarsen:
            companion, factor = run_at(coarse), _COARSER
            if not companion.success:
                # a step twice as long may leave Newton's range where the run's does not:
                # the finer companion decides then
                tried = f"at {coarse:g} s: {companion.message[:80]}; "
                companion, factor = None, _FINER
        step = coarse if factor == _COARSER else 0.5 * dt

        def run() -> CompanionRun:
            found = companion if companion is not None else run_at(step)
            times = np.asarray(found.t, dtype=float)
            return CompanionRun(np.asarray(found.tip_deflection, dtype=float), times,
                                "" if found.success else (tried + found.message[:160]),
                                outputs={name: np.asarray(getattr(found, name))
                                         for name in STEP_SENSORS
                                         if getattr(found, name) is not None})

        checked = (t, {name: np.asarray(getattr(result, name))[:len(t)]
                       for name in STEP_SENSORS if getattr(result, name) is not None})
        return companion_estimate(t, tip, threshold, run,
                                  f"the {label} at {step:g} s", factor=factor, start=start,
                                  outputs=checked)

    return estimate


def step_advice(dt: float, owner: str) -> str:
    """What to do when the step check fails a run."""
    return (f"the step does not resolve this closed loop; reduce {owner}.dt (e.g. to "
            f"{0.5 * dt:g} s), or set max_step_error=None to accept this step")
