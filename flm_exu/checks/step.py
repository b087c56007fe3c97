"""The step check of the fixed-step (Exudyn) models: the same run (under feedback the same
closed loop) at another step, through the one companion-check shell.

Before anything is solved the step is held to the first flexible mode: the trapezoidal
rule's phase error, (ω dt)²/12 per radian while it rings (``max_phase_error``). That rule
knows neither the modes a short pulse excites nor those a closed loop makes: a 1 N m
bang-bang of 18 ms a phase on a stiff 1 m link (31 × 7.8 mm, undamped) left both Exudyn
models 19-20 % off the hub angle of the converged run at the default step (2 % at a quarter
of it) with every other check passed; under a :class:`~flm_exu.drives.Feedback` a stiff PD
on a light hub turns the motor into a torque that jumps every sample, and an independent
tester's ANCF run (1.88 m link, 0.98 kg payload, PD 280·(0.33 − θ) − 46.9 θ̇ at 1 ms,
saturated at 1.04 N m) came back as success 34 % off the tip, while its mesh estimate said
0.09. So after every run a companion runs the same case (under feedback the same loop,
:meth:`~flm_exu.drives.Feedback.fresh`) at twice the step, and its change d bounds the error
as e ≤ 0.6 d: the methods are of second order (e ≤ d/3 in their asymptotic range), but a
pulse or a closed loop on a coarse step is not in it. Measured on the Exudyn models, true
error / d at the default step against a step of 6.25e-5 s: 0.32-0.43 on the paper case,
undamped, with a payload, a 0.4 m link, a spin-up (the paper case: true 0.39 %, estimate
0.70 %; undamped: 8.4 %, estimate 13 %, so the default step fails an undamped paper link,
as its phase rule already advises dt ≤ 2.5e-4 s for 1 %); 0.55-0.60 on the 18 ms pulse;
0.51 on the tester's PD (true 0.34, d 0.66).
Where twice the step would not divide the controller's sample time, or the coarse
companion fails or its estimate is beyond the bound (0.6 d may overstate an error whose
coarse companion is far outside the asymptotic range), the companion runs at half the step
and e ≤ d + e/2, e ≤ 2d; with both changes known, the observed rate d_coarse / d_fine =
2^p gives e = d_fine / (1 − 2^−p), between 4/3 and 2 times d_fine. The companion is compared on the tip and on the outputs beside it
(:func:`flm_exu.checks.companion.companion_estimate`), so the accelerations and the hub
torque are estimated too.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..results import SimulationResult
from .companion import CompanionRun, companion_estimate

__all__ = ["step_estimate", "step_advice", "STEP_SENSORS"]

#: the bounds from the change d: e <= 0.6 d against twice the step (an error that falls at
#: least 2.67-fold per halving; measured true/d: 0.32-0.43 on smooth runs, second order in
#: its asymptotic range, 0.55-0.60 for an 18 ms pulse on a stiff undamped link, 0.51 for the
#: tester's saturated PD), e <= 2d against half of it (at least 2-fold)
_COARSER, _FINER = 0.6, 2.0
#: the outputs beside the tip the step companion is compared by
STEP_SENSORS = SimulationResult.VOUCHED_BY_CHECKS


def _divides(step: float, sample_time: float) -> bool:
    ratio = sample_time / step
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, ratio) and round(ratio) >= 1


def step_estimate(dt: float, sample_time: float | None, run_at: Callable, result,
                  label: str = "companion", output_step: float | None = None):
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
    output_step : float or None
        The run's output step [s] (the coarse companion runs only where twice the step
        divides it); None: every step.
    """
    coarse = 2.0 * dt
    # the coarse companion's samples must be the run's (an interpolated companion would
    # add its own error), and its steps must keep the controller's sample instants
    can_coarsen = ((sample_time is None or _divides(coarse, sample_time))
                   and (output_step is None or _divides(coarse, output_step)))

    def estimate(t, tip, threshold):
        start = time.perf_counter()
        checked = (t, {name: np.asarray(getattr(result, name))[:len(t)]
                       for name in STEP_SENSORS if getattr(result, name) is not None})

        def against(found, step, factor, tried=""):
            def run() -> CompanionRun:
                return CompanionRun(np.asarray(found.tip_deflection, dtype=float),
                                    np.asarray(found.t, dtype=float),
                                    "" if found.success else (tried + found.message[:160]),
                                    outputs={name: np.asarray(getattr(found, name))
                                             for name in STEP_SENSORS
                                             if getattr(found, name) is not None})

            return companion_estimate(t, tip, threshold, run, f"the {label} at {step:g} s",
                                      factor=factor, start=start, outputs=checked)

        tried, coarse_change = "", None
        if can_coarsen:
            try:
                coarse_run = run_at(coarse)
            except ValueError as error:      # a motion's breakpoints off the coarse grid
                coarse_run, tried = None, f"at {coarse:g} s: {error}; "
            if coarse_run is not None and coarse_run.success:
                found = against(coarse_run, coarse, _COARSER)
                if found.first_time is None and all(
                        value <= threshold for value in (found.outputs or {}).values()):
                    return found
                # beyond the bound: a step twice as long may be far outside the asymptotic
                # range where the run's is not (then 0.6 d overstates the error): the finer
                # companion decides, at twice the cost, for the runs that need it
                coarse_change = found.relative_error / _COARSER
            elif coarse_run is not None:
                # a step twice as long may leave Newton's range where the run's does not
                tried = f"at {coarse:g} s: {coarse_run.message[:80]}; "
        fine_run = run_at(0.5 * dt)
        factor = _FINER
        if coarse_change:
            # both changes known: the observed rate, d_coarse / d_fine = 2^p, gives the error
            # e = d_fine / (1 − 2^−p) (Richardson), between 4/3 (p = 2) and 2 (p = 1)
            fine_change = against(fine_run, 0.5 * dt, 1.0).relative_error
            if fine_change > 0 and coarse_change > fine_change:
                factor = min(_FINER, max(4.0 / 3.0, 1.0 / (1.0 - fine_change / coarse_change)))
        return against(fine_run, 0.5 * dt, factor, tried)

    return estimate


def step_advice(dt: float, owner: str) -> str:
    """What to do when the step check fails a run."""
    return (f"the step does not resolve this run; reduce {owner}.dt (e.g. to "
            f"{0.5 * dt:g} s), or set max_step_error=None to accept this step")
