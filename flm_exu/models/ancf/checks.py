"""The ANCF model's validity range for a run: its settings' limits and the mesh check (a
companion run with half as many elements, :func:`_mesh_estimate`)."""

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
from ...checks.validity import CompanionCheck, CompanionEstimate, ValidityLimits, compare_tips
from .collect import ANCFPlan
from .settings import _MAX_ELEMENTS, ANCFSettings

__all__ = ["validity_limits"]



def validity_limits(plan: ANCFPlan, simulate: Callable) -> ValidityLimits:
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
    limits = settings.validity_limits()
    full = plan.outcome.full_tip if plan.outcome is not None else None
    if settings.max_mesh_error is not None and full is not None:
        # under feedback the companion replays the torque this run applied
        replay = (X.applied_torque_table(model.mbs, model.drive, full[0])
                  if X.kind_of(drive).reads_outputs else None)
        mesh = CompanionCheck(
            "mesh", settings.max_mesh_error,
            _mesh_estimate(p, settings,
                           stiffening.replayed_drive(drive, *(replay or (None, None))),
                           t_end, *full, simulate=simulate),
            "from the mesh (estimate: its change against a companion mesh of half as many "
            "elements, twice as many for one element)", "ANCFSettings.max_mesh_error",
            "the mesh does not resolve this run; raise ANCFSettings.n_elements (e.g. to "
            f"{min(2 * settings.n_elements, _MAX_ELEMENTS)}), or set max_mesh_error=None to "
            "accept this mesh")
        limits = replace(limits, companions=(mesh,))
    return limits


def _mesh_estimate(params: LinkParams, settings: ANCFSettings, drive: Drive, t_end: float,
                   times: np.ndarray, tip: np.ndarray, *, simulate: Callable):
    """The mesh check of a run, for ``finalize``: a callable (t, tip, threshold) ->
    :class:`flm_exu.checks.validity.CompanionEstimate` comparing the run's tip at every step
    (``times``, ``tip``) with a companion of half as many elements (see
    ``ANCFSettings.max_mesh_error``); ``simulate`` runs the companion."""
    n = settings.n_elements
    other = n // 2 if n >= 2 else 2
    # e_n <= d/3 for an error that falls >= 4-fold per halving; against a finer companion
    # e_n <= d + e_2n <= d + e_n/4, i.e. e_n <= 4d/3
    factor = 1.0 / 3.0 if other < n else 4.0 / 3.0

    def estimate(t, _tip, threshold):
        start = time.perf_counter()
        # the tip history only: no checks of its own (a residual the run shares, e.g. of the
        # step, is the run's own finding, not the mesh's); a solver failure still ends it
        # sampled as the run, but at least every 1 ms (a coarse output would miss the peak)
        step = settings.output_step
        companion = replace(settings, n_elements=other, max_mesh_error=None,
                            output_step=None if step is None
                            else min(step, stiffening.COARSEST_OUTPUT),
                            max_energy_residual=None, max_phase_error=None)
        label = f"the {other}-element companion"
        try:
            coarse = simulate(params, drive, t_end, companion)
        except Exception as exc:    # noqa: BLE001  (an estimate must never break the run)
            return CompanionEstimate(math.nan, None, time.perf_counter() - start,
                                     f"{label} cannot run ({type(exc).__name__}: {exc})", 0.0)
        note = "" if coarse.success else f"{label} failed ({coarse.message[:160]})"
        grid = np.asarray(coarse.t, dtype=float)
        m = int(np.searchsorted(grid, float(t[-1]) + 1e-12, side="right"))
        wall = time.perf_counter() - start
        if m == 0:
            return CompanionEstimate(math.nan, None, wall, note, 0.0)
        valid_until = float(grid[m - 1]) if note else None
        checked = int(np.searchsorted(times, float(t[-1]) + 1e-12, side="right"))
        peak = float(np.max(np.abs(tip[:checked]), initial=0.0))
        # both on the step grid: the run's every-step tip at the companion's samples
        return compare_tips(grid[:m], np.interp(grid[:m], times, tip),
                            np.asarray(coarse.tip_deflection)[:m], peak, threshold,
                            factor=factor, wall_time=wall, note=note, valid_until=valid_until)

    return estimate
