"""The one shell of every companion check: a run checked against a companion run.

A *companion check* estimates an error of a run that the run cannot see in itself (the
centrifugal stiffening a linear model lacks, the modes an assumed-modes basis truncates, the
mesh of an ANCF beam) by running a *companion*, the same case with that error changed, and
comparing the two tip histories:

    e = factor · max_t |w(t) − w_c(t)| / max_t |w_c(t)|

(``factor`` turns the change d into a bound on the error: 1 for a companion that is the
reference, 4/3 for a finer companion when the error falls at least 4-fold, 1/3 for a coarser
one). :func:`companion_estimate` is the common part, written once: its timing, the call of
the model's companion run inside ``try``/``except`` (an estimate must never break the run: a
companion that raises gives the note ``"<label> cannot run (Type: message)"`` and
``valid_until`` 0), the cut to the companion's finite, valid part with ``valid_until`` and a
note when it failed or diverged, the peak, and
:func:`flm_exu.checks.validity.compare_tips` with the model's factor. A model supplies only
how to run its companion (a callable returning a :class:`CompanionRun`), a label and the
factor; what the model decides before (a skip: "the stiffening cannot matter here") stays
with the model.

How the models use it
---------------------
``amm``, stiffening
    the stiffened companion on the run's own grid and step (:class:`CompanionRun` with
    ``times`` None), factor 1, its divergence noted as "the stiffened companion diverged".
``amm``, mode truncation
    a companion with more modes, on the run's grid or on its own 1 ms grid (``times``
    given, interpolated onto the run's), factor 4/3.
``cms`` (and ``amm`` with more than :data:`COMPANION_MODES` modes), stiffening
    :func:`stiffening_pair`: two AMM companions of :data:`COMPANION_MODES` modes, with and
    without the stiffening, compared on their own output grid (``reference`` is the
    unstiffened one there), factor 1.
``ancf``, mesh
    a companion of half (or, for one element, twice) the elements on its own step grid: its
    run gives ``times`` (its samples up to the checked end), ``reference`` (the run's
    every-step tip interpolated onto them) and ``peak`` (the run's own tip peak), with the
    factor 1/3 (or 4/3); its failure reason is the companion's message.

The stiffening companions' shared settings live here too (:data:`COMPANION_MODES`,
:data:`COARSEST_OUTPUT`, :func:`coarse_output`, :func:`companion_settings`), below both the
models and :mod:`flm_exu.checks.stiffening`: this module imports no model.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, NamedTuple

import numpy as np

from ..results import SimulationResult
from .validity import CompanionEstimate, compare_outputs, compare_tips, finite_length

#: the outputs beside the tip a companion run is compared by
_SENSORS = SimulationResult.VOUCHED_BY_CHECKS

__all__ = ["CompanionRun", "companion_estimate", "stiffening_pair", "companion_settings",
           "coarse_output", "COMPANION_MODES", "COARSEST_OUTPUT", "StiffeningEstimate"]

#: modes of the AMM companion: the stiffening acts mostly on the first mode, 4 resolve it
#: (the stiffened 4-mode AMM is within 0.2 … 3 % of the converged ANCF, see
#: :mod:`flm_exu.checks.stiffening`)
COMPANION_MODES = 4
#: the companion's output step is the checked history's, within these bounds [s]
_OUTPUT_STEP_RANGE = (1e-4, 1e-3)
#: a checked history sampled coarser than this [s] is not compared on its own samples (a few
#: samples miss the tip's peak): the companions are compared on their own grid
COARSEST_OUTPUT = _OUTPUT_STEP_RANGE[1]

#: What a stiffening estimate found (see :class:`flm_exu.checks.validity.CompanionEstimate`).
StiffeningEstimate = CompanionEstimate


def coarse_output(times: np.ndarray) -> bool:
    """Whether a history at ``times`` [s] is sampled coarser than :data:`COARSEST_OUTPUT`."""
    return len(times) > 1 and (times[-1] - times[0]) / (len(times) - 1) > COARSEST_OUTPUT


def companion_settings(base, *, geometric_stiffening: bool, output_step=None):
    """The AMM settings of a stiffening companion: ``base`` (an ``AMMSettings``) with
    ``geometric_stiffening`` as given, the range check off (the companion must not be cut
    where the checked model is), and its own stiffening and form checks off (no recursion)."""
    changes = {"geometric_stiffening": geometric_stiffening, "max_deflection": None}
    if output_step is not None:
        changes["output_step"] = output_step
    names = {f.name for f in dataclasses.fields(base)}
    for check in ("max_stiffening_error", "max_form_error"):
        if check in names:
            changes[check] = None
    return dataclasses.replace(base, **changes)


class CompanionRun(NamedTuple):
    """What a model's companion run gives :func:`companion_estimate`.

    Attributes
    ----------
    tip : ndarray
        The companion's tip deflection [m].
    times : ndarray or None
        Its sample times [s] (the companion interpolated onto the checked times); None: the
        first ``len(tip)`` of the checked times, compared sample by sample (a companion on
        the run's own grid; one that failed with a zero tip gives no estimate, nan).
    failed : str or None
        Why the companion ended early (its message), "" if it did not; None: the shell
        judges, from a non-finite value or an end before the checked run's ("diverged").
    reference : ndarray or None
        The checked history at ``times``: the comparison is then on the companion's times
        (the ``cms`` stiffening pair's unstiffened companion, the ANCF run's tip
        interpolated); None compares the checked tip at the checked times with the
        companion interpolated there.
    peak : float or None
        The tip peak the error is relative to [m]; None: the companion's, over its samples
        up to the checked end.
    outputs : dict or None
        The companion's other outputs (``root_strain``, ``tip_acceleration``,
        ``hub_torque``) at the tip's samples, for the same comparison (see
        :func:`companion_estimate`'s ``outputs``); None: the tip only.
    """

    tip: np.ndarray
    times: np.ndarray | None = None
    failed: str | None = None
    reference: np.ndarray | None = None
    peak: float | None = None
    outputs: dict | None = None


def companion_estimate(t, tip, threshold: float, run: Callable[[], CompanionRun], label: str,
                       *, factor: float = 1.0, cannot_run: str | None = None,
                       diverged: str | None = None,
                       start: float | None = None,
                       outputs: tuple | None = None) -> CompanionEstimate:
    """A companion check's estimate of the checked tip ``tip`` [m] at times ``t`` [s].

    Parameters
    ----------
    t, tip : ndarray
        The checked run's valid part so far (times [s], tip deflection [m]).
    threshold : float
        Fraction of the peak for ``first_time`` [-].
    run : callable
        ``run()`` runs the companion and returns a :class:`CompanionRun`; an exception is
        noted (``"<cannot_run> (Type: message)"``, ``valid_until`` 0), never raised.
    label : str
        The companion, for the notes ("the 4-mode companion").
    factor : float
        Factor from the tips' change to the error bound [-] (see the module).
    cannot_run : str, optional
        The note's text before ``" (Type: message)"``; default ``"<label> cannot run"``.
    diverged : str, optional
        The note of a companion the shell finds diverged; default
        ``"<label> failed (diverged)"``.
    start : float, optional
        ``time.perf_counter()`` at the check's start (the model's own work before it
        counted in ``wall_time``); default now.
    outputs : tuple (times, dict) or None
        The checked run's other outputs (name -> history at ``times`` [s], its output
        samples): each is compared with the companion's (:attr:`CompanionRun.outputs`) as
        the tip is, with the same ``factor`` (:func:`flm_exu.checks.validity.
        compare_outputs`), over the companion's valid span; the estimate's ``outputs``.

    Returns
    -------
    CompanionEstimate
        ``valid_until`` (with ``note``) where the companion failed or diverged: the estimate
        covers the part before; nan and ``valid_until`` 0 if nothing of it is usable.
    """
    start = time.perf_counter() if start is None else start
    try:
        found = run()
    except Exception as exc:    # noqa: BLE001  (an estimate must never break the run)
        text = f"{label} cannot run" if cannot_run is None else cannot_run
        return CompanionEstimate(math.nan, None, time.perf_counter() - start,
                                 f"{text} ({type(exc).__name__}: {exc})", 0.0)
    estimate = _tip_estimate(t, tip, threshold, found, label, factor, diverged, start)
    if outputs is None or found.outputs is None:
        return estimate
    companion_times = (np.asarray(t, dtype=float)[:len(found.tip)] if found.times is None
                       else np.asarray(found.times, dtype=float))
    n_ok = finite_length(np.asarray(found.tip, dtype=float))
    checked_times, checked = outputs
    # the histories both give (a companion may carry more: the AMM's modes' shares)
    companion_outputs = {name: np.asarray(values, dtype=float)[:n_ok]
                         for name, values in found.outputs.items() if name in checked}
    for values in companion_outputs.values():      # a non-finite sensor ends the span too
        n_ok = min(n_ok, finite_length(values))
    if n_ok == 0:
        return estimate
    found_outputs = compare_outputs(checked_times, checked, companion_times[:n_ok],
                                    {k: v[:n_ok] for k, v in companion_outputs.items()},
                                    factor)
    return estimate._replace(outputs=found_outputs, wall_time=time.perf_counter() - start)


def _tip_estimate(t, tip, threshold, found: CompanionRun, label, factor, diverged, start):
    """The tip's part of :func:`companion_estimate`, from the companion's run ``found``."""
    values = found.tip
    times = (np.asarray(t, dtype=float)[:len(values)] if found.times is None
             else found.times)
    n_ok = finite_length(values)
    failed = found.failed
    if failed is None:
        failed = ("diverged" if n_ok == 0 or times[n_ok - 1] < t[-1] - 1e-12 else "")
    if not failed:
        note = ""
    elif failed == "diverged" and diverged is not None:
        note = diverged
    else:
        note = f"{label} failed ({failed})"
    times, values = times[:n_ok], values[:n_ok]
    wall = time.perf_counter() - start
    if n_ok == 0:
        return CompanionEstimate(math.nan, None, wall, note, 0.0)
    if found.reference is not None:
        # on the companion's own samples, against the checked history there
        peak = (float(np.max(np.abs(values), initial=0.0)) if found.peak is None
                else found.peak)
        valid_until = float(times[-1]) if note else None
        return compare_tips(times, np.asarray(found.reference)[:n_ok], values, peak,
                            threshold, factor=factor, wall_time=wall, note=note,
                            valid_until=valid_until)
    if found.times is None:
        # the run's own grid: the companion's samples are the checked ones
        peak = float(np.max(np.abs(values), initial=0.0)) if found.peak is None else found.peak
        valid_until = float(t[n_ok - 1]) if note else None
        if peak == 0.0 and note:
            return CompanionEstimate(math.nan, None, wall, note, valid_until)
        return compare_tips(t[:n_ok], np.asarray(tip)[:n_ok], values, peak, threshold,
                            factor=factor, wall_time=wall, note=note, valid_until=valid_until)
    inside = t <= times[-1] + 1e-12
    peak = (float(np.max(np.abs(values[times <= t[-1] + 1e-12]), initial=0.0))
            if found.peak is None else found.peak)
    valid_until = (float(t[inside][-1]) if inside.any() else 0.0) if note else None
    return compare_tips(t[inside], np.asarray(tip)[inside], np.interp(t[inside], times, values),
                        peak, threshold, factor=factor, wall_time=wall, note=note,
                        valid_until=valid_until)


def _output_step(times: np.ndarray) -> float:
    if len(times) < 2:
        return _OUTPUT_STEP_RANGE[1]
    step = float(np.median(np.diff(times)))
    low, high = _OUTPUT_STEP_RANGE
    return min(max(step, low), high) if math.isfinite(step) and step > 0 else high


def stiffening_pair(simulate: Callable, default, params, drive, t_end: float,
                    tip_deflection_times, tip_deflection=None, *, threshold: float = 0.1,
                    settings=None, initial=None, outputs: bool = False) -> StiffeningEstimate:
    """The stiffening estimate from AMM companions (the body of
    :func:`flm_exu.checks.stiffening.estimate`, which documents it).

    ``outputs``: also estimate the stiffening's effect on the other outputs
    (``root_strain``, ``tip_acceleration``, ``hub_torque``) as the change between the pair's
    (with ``tip_deflection`` None only: the pair is then the estimate of every output).

    ``simulate(params, drive, t_end, settings, initial)`` runs the AMM (a finalized result)
    from ``initial`` (None: rest);
    ``default`` are the companion settings when ``settings`` is None (``COMPANION_MODES``
    modes, ``shapes="auto"``, on an output step of the checked history's).
    """
    start = time.perf_counter()
    times = np.asarray(tip_deflection_times, dtype=float)
    if times.size == 0:
        return StiffeningEstimate(0.0, None, 0.0)
    if getattr(drive, "feedback", False):
        # the companions close the same loop with a controller that starts anew; one that
        # cannot run again (state a second loop would corrupt) is not called again
        drive = drive.fresh()
        if drive is None:
            return StiffeningEstimate(math.nan, None, 0.0,
                                      "not estimated under this Feedback drive (its "
                                      "controller cannot run again: give it a reset(), or "
                                      "replay the applied torque: stiffening.replayed_drive)")
    step = _output_step(times)

    sensors = outputs and tip_deflection is None
    pair = {}           # the pair's other outputs on its grid (when ``sensors``)

    def companion(stiffened: bool):
        """(t, tip deflection [m], why it ended early: "" if it reached ``t_end``, its other
        outputs)."""
        base = default if settings is None else settings
        result = simulate(params, drive, t_end,
                          companion_settings(base, geometric_stiffening=stiffened,
                                             output_step=None if settings else step),
                          initial)
        t = np.asarray(result.t, dtype=float)
        tip = np.asarray(result.tip_deflection, dtype=float)
        others = {name: np.asarray(getattr(result, name), dtype=float)
                  for name in _SENSORS} if sensors else None
        if not result.success or len(t) == 0 or t[-1] < t_end - 1e-9:
            return t, tip, result.message[:160], others
        return t, tip, "", others

    def run() -> CompanionRun:
        grid, stiff, failed, others = companion(True)
        if tip_deflection is not None:
            return CompanionRun(stiff, grid, failed)
        linear_grid, linear, linear_failed, linear_others = companion(False)
        n = min(len(grid), len(linear_grid))     # one output grid, each cut where it failed
        if sensors:
            m = min([finite_length(stiff[:n]), finite_length(linear[:n])]
                    + [finite_length(v[:n]) for v in (*others.values(),
                                                      *linear_others.values())])
            pair.update(times=grid[:m], stiff={k: v[:m] for k, v in others.items()},
                        linear={k: v[:m] for k, v in linear_others.items()})
        return CompanionRun(stiff[:n], grid[:n], failed or linear_failed, linear[:n])

    checked = (np.zeros(0) if tip_deflection is None
               else np.asarray(tip_deflection, dtype=float))
    estimate = companion_estimate(times, checked, threshold, run, "the AMM companion",
                                  cannot_run="the AMM companion cannot run this case",
                                  start=start)
    if pair and len(pair["times"]):
        # the pair's change in each output, on its own grid (the unstiffened companion
        # stands for the checked run there, as for the tip)
        estimate = estimate._replace(outputs=compare_outputs(
            pair["times"], pair["linear"], pair["times"], pair["stiff"], 1.0))
    return estimate


def worst_link_estimate(found: list, start: float, stats: dict, name: str,
                        empty_note: str = "") -> CompanionEstimate:
    """An arm's companion estimate from its links' (``found``: (link index, its
    :class:`CompanionEstimate`) of every link checked): the link that leaves the bound first
    decides (its error), else the largest (nan if any link has none);
    ``stats["<name>_worst_link"]`` is that link, 1-based. No link checked: 0 with
    ``empty_note``. ``start`` is the check's ``time.perf_counter()`` at its start."""
    if not found:
        return CompanionEstimate(0.0, None, time.perf_counter() - start, empty_note)
    firsts = sorted((f.first_time, i) for i, f in found if f.first_time is not None)
    untils = [f.valid_until for _, f in found if f.valid_until is not None]
    notes = [f.note for _, f in found if f.note]
    values = [f.relative_error for _, f in found]
    if firsts:
        first, link = firsts[0]
        error = dict(found)[link].relative_error
    else:
        first = None
        finite = [(v, i) for (i, _), v in zip(found, values) if not math.isnan(v)]
        link = max(finite)[1] if finite else found[0][0]
        error = math.nan if len(finite) < len(values) else max(values)
    stats[f"{name}_worst_link"] = link + 1
    return CompanionEstimate(error, first, time.perf_counter() - start,
                             notes[0] if notes else "", min(untils) if untils else None,
                             decided_by=dict(found)[link].decided_by)
