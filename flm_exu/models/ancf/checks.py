"""The ANCF model's validity range for a run: its settings' limits and the mesh check (a
companion run with half as many elements, :func:`_mesh_estimate`)."""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from .. import exudyn_adapter as X
from ...checks import stiffening
from ...drives import Drive
from ...params import LinkParams
from ...checks.companion import CompanionRun, companion_estimate
from ...checks.step import step_advice, step_estimate
from ...checks.validity import CompanionCheck, ValidityLimits, time_step_coverage
from ...results import SimulationResult
from .collect import ANCFPlan
from .settings import _MAX_ELEMENTS, ANCFSettings

__all__ = ["validity_limits"]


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
                           initial=plan.initial, result=result),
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

        companions += (CompanionCheck(
            "step", settings.max_step_error,
            step_estimate(settings.dt, drive.sample_time if loop else None, run_at, result,
                          output_step=settings.output_step),
            "from the time step (estimate: its change against the same run at twice the "
            "step, or half)", "ANCFSettings.max_step_error",
            step_advice(settings.dt, "ANCFSettings")),)
    return replace(limits, companions=companions)


#: a mesh estimate above this fraction of the bound is confirmed against a finer companion
_CONFIRM = 0.5


def _mesh_estimate(params: LinkParams, settings: ANCFSettings, drive: Drive, t_end: float,
                   times: np.ndarray, tip: np.ndarray, *, simulate: Callable, initial=None,
                   result=None):
    """The mesh check of a run, for ``finalize``: a callable (t, tip, threshold) ->
    :class:`flm_exu.checks.validity.CompanionEstimate` comparing the run's tip at every step
    (``times`` [s], ``tip`` [m]) with a companion of half as many elements (see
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
