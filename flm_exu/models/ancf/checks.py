"""The ANCF model's validity range for a run: its settings' limits and the mesh check (an
a-posteriori indicator from the run's own curvature, :func:`mesh_indicator`, decides where it
proves the error small; elsewhere a companion run with half as many elements,
:func:`_mesh_estimate`)."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Callable

import numpy as np

from .. import exudyn_adapter as X
from ...checks import stiffening
from ...drives import Drive
from ...params import LinkParams
from ...checks.companion import CompanionRun, companion_estimate
from ...checks.step import step_advice, step_estimate
from ...checks.validity import (CompanionCheck, CompanionEstimate, ValidityLimits,
                                time_step_coverage)
from ...results import SimulationResult
from .collect import ANCFPlan
from .settings import _MAX_ELEMENTS, ANCFSettings

#: the default mesh bound (ANCFSettings.max_mesh_error): a relaxed bound does not widen
#: where the indicator decides
_DEFAULT_BOUND = ANCFSettings().max_mesh_error
_DEFAULT_STEP_BOUND = ANCFSettings().max_step_error

__all__ = ["validity_limits", "mesh_indicator", "indicator_skips", "step_indicator"]


#: the outputs beside the tip the mesh companion is compared by
_SENSORS = SimulationResult.VOUCHED_BY_CHECKS


def validity_limits(plan: ANCFPlan, simulate: Callable, result=None) -> ValidityLimits:
    """The validity range of a run (:meth:`ANCFSettings.validity_limits`), with the mesh
    check (``ANCFSettings.max_mesh_error``) when the run recorded its steps.

    Parameters
    ----------
    plan : ANCFPlan
        The run's plan, after the run (``plan.outcome`` holds every step's tip).
    simulate : callable
        ``simulate(params, drive, t_end, settings)``: how the mesh companion runs (the
        model's own simulate, passed in so that this module does not import the model).
    """
    p, settings, drive, t_end, model = (plan.params, plan.settings, plan.drive, plan.t_end,
                                        plan.model)
    full = plan.outcome.full_tip if plan.outcome is not None else None
    loop = X.kind_of(drive).reads_outputs
    step_checked = (settings.max_step_error is not None and full is not None
                    and result is not None)
    unvouched, exact = time_step_coverage(p, drive, step_checked)
    limits = replace(settings.validity_limits(), unvouched=unvouched, exact=exact)
    companions = ()
    # under feedback the companions close the same loop with a controller that starts
    # anew, or replay the torque this run applied where the controller cannot run again
    fresh = drive.fresh() if loop else None
    replay = (X.applied_torque_table(model.mbs, model.drive, full[0])
              if loop and fresh is None and full is not None else None)
    companion_drive = fresh or stiffening.replayed_drive(drive, *(replay or (None, None)))
    if settings.max_mesh_error is not None and full is not None:
        mesh = CompanionCheck(
            "mesh", settings.max_mesh_error,
            _mesh_estimate(p, settings, companion_drive, t_end, *full, simulate=simulate,
                           initial=plan.initial, result=result,
                           fields=(plan.outcome.mesh_fields
                                   if settings.mesh_indicator
                                   and indicator_skips(p, drive, settings, plan.initial)
                                   else None)),
            "from the mesh (estimate: its change against a companion mesh of half as many "
            "elements, twice as many for one element; near the bound, against twice as many "
            "at the observed rate)", "ANCFSettings.max_mesh_error",
            "the mesh does not resolve this run; raise ANCFSettings.n_elements (e.g. to "
            f"{min(2 * settings.n_elements, _MAX_ELEMENTS)}), or set max_mesh_error=None to "
            "accept this mesh")
        companions += (mesh,)
    if step_checked:
        step_settings = dict(max_mesh_error=None, max_step_error=None, max_phase_error=None,
                             max_energy_residual=None, max_momentum_error=None,
                             max_step_fraction=None,
                             output_step=None if settings.output_step is None
                             else min(settings.output_step, stiffening.COARSEST_OUTPUT))

        def run_at(dt):
            return simulate(p, companion_drive, t_end,
                            replace(settings, dt=dt, **step_settings), plan.initial)

        by_companion = step_estimate(settings.dt, drive.sample_time if loop else None,
                                     run_at, result, output_step=settings.output_step)
        companions += (CompanionCheck(
            "step", settings.max_step_error,
            (_step_estimate(settings.dt, *full, by_companion)
             if settings.step_indicator and indicator_skips(p, drive, settings, plan.initial)
             else by_companion),
            "from the time step (estimate: its change against the same run at twice the "
            "step, or half)", "ANCFSettings.max_step_error",
            step_advice(settings.dt, "ANCFSettings")),)
    return replace(limits, companions=companions)


#: a mesh estimate above this fraction of the bound is confirmed against a finer companion
_CONFIRM = 0.5

#: the indicator's weights (docs/calibration.md, "The ANCF mesh indicator"): the energy
#: norm's relative error squared (an eigenvalue's relative error), the period error that
#: accumulates over the run, and the energy norm's error times the deflection ψ (the
#: geometric nonlinearity, which takes the tip's superconvergence away)
_INDICATOR_WEIGHTS = (30.0, 3.0, 3.0)
#: the calibrated constant: 1.25 times the largest true tip error / indicator on the set
#: (2.47: a spin-up of a link on the full drive train, 4 elements; docs/calibration.md)
_INDICATOR_TIP = 3.1
#: the indicator decides only where the estimate is within this fraction of the bound
#: (and of the default 0.1): the companion confirms beyond, as without it
_INDICATOR_SHARE = 0.5
#: the meshes the calibration covered from below (coarser: the companion runs)
_INDICATOR_MIN_ELEMENTS = 4


def indicator_skips(params: LinkParams, drive: Drive, settings: ANCFSettings,
                    initial=None) -> bool:
    """Whether the mesh indicator may decide a run (what its calibration covered): an open
    loop from rest, at least :data:`_INDICATOR_MIN_ELEMENTS` elements, a free tip or a
    point payload (a rigid payload body's moment at the tip is not recovered)."""
    return (initial is None and not X.kind_of(drive).reads_outputs
            and settings.n_elements >= _INDICATOR_MIN_ELEMENTS
            and params.payload_inertia == 0.0 and params.payload_offset == 0.0)


def mesh_indicator(fields: dict, end: float, deflection: float) -> float:
    """The a-posteriori mesh indicator of a run up to ``end`` [s] [-], from its curvature
    residuals (:func:`~flm_exu.models.ancf.elements.curvature_residuals`) and its largest
    tip deflection over the length, ``deflection`` ψ [-]:

        I = a η² + b ω_e ∫ ‖e‖² dt / max_t ‖κ_h‖² + c ψ η,   η = max_t ‖e‖ / max_t ‖κ_h‖,

    e = κ* − κ_h the recovered curvature's difference (L² norms over the link), ω_e the
    error field's own frequency [rad/s] (its rate's size over its size, over the run),
    (a, b, c) = :data:`_INDICATOR_WEIGHTS`. A Hermite cable's tip is superconvergent in a
    linear static bend (its error is the energy norm's squared); in a vibration the energy
    norm's error squared is the relative error of the modes' eigenvalues, whose period
    error accumulates (the second term); a large deflection takes the superconvergence
    away (the third). Times :data:`_INDICATOR_TIP` it bounds the tip's mesh error relative
    to its peak on the calibration set (docs/calibration.md)."""
    times = fields["times"]
    rows = int(np.searchsorted(times, end + 1e-12, side="right"))
    if rows < 2:
        return 0.0
    error2, kappa2 = fields["error2"][:rows], fields["kappa2"][:rows]
    peak2 = float(np.max(kappa2))
    if not peak2 > 0.0:
        return 0.0
    size = float(np.sum(fields["nodal2"][1:rows]))
    omega = math.sqrt(float(np.sum(fields["rate2"][1:rows])) / size) if size > 0.0 else 0.0
    integral = float(np.dot(0.5 * (error2[1:] + error2[:-1]), np.diff(times[:rows])))
    eta = math.sqrt(float(np.max(error2)) / peak2)
    a, b, c = _INDICATOR_WEIGHTS
    return a * eta * eta + b * omega * integral / peak2 + c * deflection * eta


def _mesh_estimate(params: LinkParams, settings: ANCFSettings, drive: Drive, t_end: float,
                   times: np.ndarray, tip: np.ndarray, *, simulate: Callable, initial=None,
                   result=None, fields: dict | None = None):
    """The mesh check of a run, for ``finalize``: a callable (t, tip, threshold) ->
    :class:`flm_exu.checks.validity.CompanionEstimate`. Where the run's own indicator
    (``fields``: its curvature residuals, :func:`mesh_indicator`) times its calibrated
    constant is within :data:`_INDICATOR_SHARE` of the bound, that is the estimate (of the
    tip only: the outputs beside it stay unvouched; nothing runs, the note says so);
    elsewhere (or ``fields`` None) it compares the run's tip at every step (``times``
    [s], ``tip`` [m]) with a companion of half as many elements (see
    ``ANCFSettings.max_mesh_error``), through the one companion-check shell
    (:func:`flm_exu.checks.companion.companion_estimate`); ``simulate`` runs the companion."""
    n = settings.n_elements
    other = n // 2 if n >= 2 else 2
    # e_n <= d/2 for an error that falls >= 3-fold per halving (Hermite cubics fall 4-fold
    # in their asymptotic range; a calibration set of 53 random links needed 0.53 at dt
    # 1e-4 s: long lightly damped runs and large deflections converge more slowly); against
    # a finer companion e_n <= d + e_2n <= d + e_n/4, i.e. e_n <= 4d/3
    factor = 1.0 / 2.0 if other < n else 4.0 / 3.0
    finer = 2 * n if other < n and 2 * n <= _MAX_ELEMENTS else None

    # the tip history only: no checks of its own (a residual the run shares, e.g. of the
    # step, is the run's own finding, not the mesh's); a solver failure still ends it;
    # sampled as the run, but at least every 1 ms (a coarse output would miss the peak)
    step = settings.output_step
    companion = replace(settings, n_elements=other, max_mesh_error=None,
                        output_step=None if step is None
                        else min(step, stiffening.COARSEST_OUTPUT),
                        max_energy_residual=None, max_phase_error=None,
                        max_momentum_error=None, max_step_error=None)

    def estimate(t, _tip, threshold):
        end = float(t[-1]) + 1e-12
        if fields is not None:
            start = time.perf_counter()
            checked = int(np.searchsorted(times, end, side="right"))
            psi = float(np.max(np.abs(tip[:checked]), initial=0.0)) / params.length
            indicator = mesh_indicator(fields, float(t[-1]), psi)
            share = _INDICATOR_SHARE * min(threshold, _DEFAULT_BOUND)
            if _INDICATOR_TIP * indicator <= share:
                # the tip only (outputs None), and not a "skipped" note: the outputs beside
                # the tip stay unvouched (on the set where it decides, the root strain's mesh
                # error reached 0.15 of its peak, the tip acceleration's 0.37, the hub
                # torque's on the full drive train 50 times the tip's estimate)
                return CompanionEstimate(
                    _INDICATOR_TIP * indicator, None, time.perf_counter() - start,
                    f"decided by the a-posteriori mesh indicator (estimate "
                    f"{_INDICATOR_TIP * indicator:.3g} <= {share:g}, no companion run), "
                    f"which estimates the tip only; set ANCFSettings.mesh_indicator=False "
                    f"to have the companion compare this output")
        # the sensors at the run's output samples (root strain and tip acceleration converge
        # as the tip does, or faster: the change against half the mesh is 4-22 times their
        # error on the paper link, tests/test_coverage.py)
        sensors_checked = None if result is None else (t, {
            name: np.asarray(getattr(result, name))[:len(t)] for name in _SENSORS
            if getattr(result, name) is not None})

        runs = {}        # elements -> the companion's run (each runs once)

        def against(elements: int, factor: float):
            def run() -> CompanionRun:
                if elements not in runs:
                    runs[elements] = simulate(params, drive, t_end,
                                              replace(companion, n_elements=elements), initial)
                other_run = runs[elements]
                grid = np.asarray(other_run.t, dtype=float)
                m = int(np.searchsorted(grid, end, side="right"))
                checked = int(np.searchsorted(times, end, side="right"))
                # both on the companion's step grid: the run's every-step tip at its samples
                return CompanionRun(tip=np.asarray(other_run.tip_deflection)[:m],
                                    times=grid[:m],
                                    failed="" if other_run.success else other_run.message[:160],
                                    reference=np.interp(grid[:m], times, tip),
                                    peak=float(np.max(np.abs(tip[:checked]), initial=0.0)),
                                    outputs={name: np.asarray(getattr(other_run, name))[:m]
                                             for name in _SENSORS
                                             if getattr(other_run, name) is not None})

            return companion_estimate(t, _tip, threshold, run,
                                      f"the {elements}-element companion", factor=factor,
                                      outputs=sensors_checked)

        found = against(other, factor)
        if finer is None or not found.available or not (
                found.relative_error > _CONFIRM * threshold):
            return found
        # near or beyond the bound: d/3 assumes the asymptotic rate, which a strongly bent
        # or long link has not reached at 8 elements (an independent tester's 2 m link: d/3
        # 0.093 against the true 0.127); a companion of twice the elements gives the observed
        # rate, d_coarse / d_fine = 2^p, and the error e_n = d_fine / (1 − 2^−p)
        coarse_change = found.relative_error / factor
        fine_change = against(finer, 1.0).relative_error
        rate = (1.0 / (1.0 - fine_change / coarse_change)
                if 0.0 < fine_change < coarse_change else 2.0)
        return against(finer, min(2.0, max(4.0 / 3.0, rate)))

    return estimate


#: the step indicator's calibrated constant: 1.25 times the largest true tip error /
#: indicator on the set (docs/calibration.md, "The ANCF step indicator")
_STEP_INDICATOR = 3.9


def step_indicator(dt: float, times: np.ndarray, tip: np.ndarray, end: float) -> float:
    """The a-posteriori time-step indicator of a run up to ``end`` [s] [-], from its tip
    deflection ``tip`` [m] at every step ``times`` [s] of size ``dt`` [s]:

        S = (dt²/12) ∫ |d³w/dt³| dt / max |w|.

    The trapezoidal rule (generalized-α at ρ∞ → 1) lengthens a mode's period by (ω dt)²/12,
    so a mode of amplitude A at ω lags by A ω³ dt² t/12 after t; over the modes the tip's
    third derivative (its third differences) sums A ω³, whatever the drive excites. Times
    :data:`_STEP_INDICATOR` it bounds the tip's step error relative to its peak on the
    calibration set."""
    rows = int(np.searchsorted(times, end + 1e-12, side="right"))
    w = np.asarray(tip, dtype=float)[:rows]
    peak = float(np.max(np.abs(w), initial=0.0))
    if rows < 4 or not peak > 0.0:
        return 0.0
    # the integral of |d³w/dt³| over the run, from the third differences
    jerk_sum = float(np.add.reduce(np.abs(np.diff(w, 3)))) / dt ** 2
    return dt * dt / 12.0 * jerk_sum / peak


def _step_estimate(dt: float, times: np.ndarray, tip: np.ndarray, by_companion: Callable):
    """The step check with ``ANCFSettings.step_indicator``: where :func:`step_indicator`
    times its constant is within :data:`_INDICATOR_SHARE` of the bound (and of 0.1), the
    estimate of the tip only (no companion; the outputs beside the tip, whose step error
    it does not bound, stay unvouched); elsewhere ``by_companion`` (the step companions)."""

    def estimate(t, _tip, threshold):
        start = time.perf_counter()
        found = _STEP_INDICATOR * step_indicator(dt, times, tip, float(t[-1]))
        share = _INDICATOR_SHARE * min(threshold, _DEFAULT_STEP_BOUND)
        if found <= share:
            return CompanionEstimate(
                found, None, time.perf_counter() - start,
                f"decided by the a-posteriori step indicator (estimate {found:.3g} <= "
                f"{share:g}, no companion run), which estimates the tip only; set "
                f"ANCFSettings.step_indicator=False to have the companion compare this output")
        return by_companion(t, _tip, threshold)

    return estimate
