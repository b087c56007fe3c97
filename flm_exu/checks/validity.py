"""One rule for every model's result: the valid part only, and failures said plainly.

Every model ends its ``simulate`` with :func:`finalize`. It looks at the finished result in a
fixed order and keeps the samples *before* the first of these events:

1. a non-finite value in any history (the state or an energy diverged);
2. a tip deflection beyond the model's small-deformation range (``max_deflection`` × L, for
   the linear-in-deformation models ``amm`` and ``cms``; ``None`` for the nonlinear ``ancf``);
3. a tip-deflection error from the missing centrifugal stiffening beyond
   ``max_stiffening_error`` of the peak (the linear models without geometric stiffening; the
   estimate is :mod:`flm_exu.checks.stiffening`'s, given as ``ValidityLimits.stiffening_estimate``),
   or the end of that estimate where a companion run failed (nothing vouches beyond it);
   then the same for each further companion check (``ValidityLimits.companions``: the
   ``ancf`` model's mesh, the ``amm`` model's mode truncation);
4. an angular-momentum residual (a free hub: H(t) − H(0) − ∫τ dt, the Exudyn models)
   whose implied hub drift exceeds ``max_momentum_error`` of the hub's travel (the Newton
   iterations' residual acting as a torque: the energy balance cannot see it);
5. an energy-balance residual beyond ``max_energy_residual`` of the run's peak input work
   (the discretisation no longer resolves the dynamics: the step or the mesh is too coarse).

The range check runs on the finite part first, so a run that left the model's range and then
made the solver fail is reported for leaving the range (the cause), not for the solver (the
symptom). Each check looks only at the part before the events found so far, and the message
names the events earliest first: the result is cut at the first. A result that passes all of
them keeps the model's own ``success`` and ``message``; a result that fails one is
``success=False`` with a message that names the event, its time, the limit, and what to
change. The returned arrays are always finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import numpy as np

from ..results import EnergyRecord, SimulationResult

_ADD = np.add.reduce      # (values, None): the sum of all elements, without np.sum's wrapper

__all__ = ["CompanionCheck", "CompanionEstimate", "ValidityLimits", "compare_outputs",
           "compare_tips", "finalize", "finalize_arm", "finite_length", "finite_rows",
           "time_step_coverage"]


class CompanionEstimate(NamedTuple):
    """What a companion check found (the centrifugal stiffening's, the mesh's).

    Attributes
    ----------
    relative_error : float
        Estimated max |error of the tip deflection| / its peak over the checked times (up to
        ``valid_until``) [-]; nan when unavailable.
    first_time : float or None
        First time at which the estimated error exceeds ``threshold`` × the peak [s]; None if
        never (or unavailable).
    wall_time : float
        Cost of the companion runs [s].
    note : str
        Why the estimate is unavailable or ends early ("" when it covers the whole run).
    valid_until : float or None
        The estimate holds up to this time only [s] (a companion run failed or diverged
        there; 0: it could not run at all): the checked run cannot be vouched for beyond it,
        and :func:`finalize` fails it from there on. None: the whole run (also for a
        deliberate skip, whose ``note`` says why).
    outputs : dict or None
        The same estimate for the outputs beside the tip that the companion also gives
        (:data:`flm_exu.results.SimulationResult.VOUCHED_BY_CHECKS`: ``root_strain``,
        ``tip_acceleration``, ``hub_torque``): output name -> factor · max |y − y_c| / max
        |y_c| over the compared times [-]; None when the companion gives only the tip (then
        the check vouches for none of them, unless ``note`` is a deliberate skip).
    decided_by : str or None
        The output whose estimate this is, where a check compares more than the tip and
        another output decided (the ``amm`` arm's ``joint_rate_2``); None: the tip
        deflection. The failure's message names it.
    """

    relative_error: float
    first_time: float | None
    wall_time: float = 0.0
    note: str = ""
    valid_until: float | None = None
    outputs: dict | None = None
    decided_by: str | None = None

    @property
    def available(self) -> bool:
        return self.note == ""


def compare_outputs(times: np.ndarray, checked: dict, companion_times: np.ndarray,
                    companion: dict, factor: float = 1.0) -> dict:
    """Each output's estimate of a companion check [-]: factor · max |y − y_c| / max |y_c|
    at ``times`` [s] (the checked samples inside the companion's span; the companion's
    ``companion`` histories at ``companion_times`` interpolated there, exact where the grids
    share a sample); 0 where both are zero, inf where only the companion is. ``checked``
    holds the run's histories at ``times``; an output either lacks is left out."""
    times = np.asarray(times, dtype=float)
    companion_times = np.asarray(companion_times, dtype=float)
    found = {}
    if len(companion_times) == 0:
        return found
    inside = times <= companion_times[-1] + 1e-12
    for name, values in checked.items():
        other = companion.get(name)
        if values is None or other is None:
            continue
        n = min(len(companion_times), len(other))
        mine = np.asarray(values, dtype=float)[:len(times)][inside[:len(values)]]
        theirs = np.interp(times[:len(mine)], companion_times[:n],
                           np.asarray(other, dtype=float)[:n])
        peak = float(np.max(np.abs(theirs), initial=0.0))
        gap = factor * float(np.max(np.abs(mine - theirs), initial=0.0))
        found[name] = (gap / peak if peak > 0.0 else (0.0 if gap == 0.0 else math.inf))
    return found


def compare_tips(times: np.ndarray, tip, companion, peak: float, threshold: float, *,
                 factor: float = 1.0, wall_time: float = 0.0, note: str = "",
                 valid_until: float | None = None) -> CompanionEstimate:
    """The estimate of a companion check: factor · |tip − companion| at ``times`` over
    ``peak`` [-], and the first of ``times`` where it exceeds ``threshold`` (0 and None for
    a zero ``peak``); ``wall_time``, ``note`` and ``valid_until`` as in
    :class:`CompanionEstimate`."""
    if peak == 0.0:
        return CompanionEstimate(0.0, None, wall_time, note, valid_until)
    gap = factor * np.abs(np.asarray(tip, dtype=float) - np.asarray(companion, dtype=float))
    above = np.flatnonzero(~(gap <= threshold * peak))
    first = float(times[above[0]]) if above.size else None
    return CompanionEstimate(float(np.max(gap, initial=0.0)) / peak, first, wall_time, note,
                             valid_until)


def finite_length(values: np.ndarray) -> int:
    """Number of leading finite entries of ``values``."""
    finite = np.isfinite(values)
    return len(values) if finite.all() else int(np.argmin(finite))


@dataclass(frozen=True)
class CompanionCheck:
    """A check of a run against a companion run of a finer discretisation or fuller model.

    Parameters
    ----------
    name : str
        Short name, for ``stats["<name>_error"]``, ``"<name>_note"``, ``"<name>_time"``.
    bound : float
        Largest estimated tip-deflection error accepted, as a fraction of the tip's peak [-].
    estimate : callable or tuple
        ``estimate(t, tip_deflection, bound)`` returning a :class:`CompanionEstimate`,
        called on the valid part so far; or such a tuple precomputed.
    source : str
        What the error comes from and how it is estimated, for the message ("from the mesh
        (estimate: ...)").
    setting : str
        The bound's setting, for the message (``"ANCFSettings.max_mesh_error"``).
    advice : str
        What to do when the estimate exceeds the bound.
    """

    name: str
    bound: float
    estimate: Any
    source: str
    setting: str
    advice: str


@dataclass(frozen=True)
class ValidityLimits:
    """A model's validity range, checked on every result.

    Parameters
    ----------
    max_deflection : float or None
        Largest tip deflection accepted, as a fraction of the link length [-]; None for a
        model valid at large deflection.
    max_energy_residual : float
        Largest |energy residual| accepted, as a fraction of the run's peak |input work| [-].
    owner : str
        Settings class whose fields the advice names (``"AMMSettings"``).
    range_advice : str
        What to do when the deflection leaves the range.
    residual_advice : str
        What to do when the energy residual exceeds its bound.
    divergence_advice : str
        What to do when the state is not finite.
    max_stiffening_error : float or None
        Largest estimated tip-deflection error from the missing centrifugal stiffening, as a
        fraction of the tip peak [-]; None (default) skips the check.
    stiffening_estimate : callable or tuple or None
        ``estimate(t, tip_deflection, threshold)`` returning ``(relative_error, first_time,
        ...)`` (a :class:`flm_exu.checks.stiffening.StiffeningEstimate`; ``first_time`` None if the
        error never exceeds ``threshold`` of the peak, ``relative_error`` nan when no estimate
        is available; its ``valid_until``, if set, is where a companion failed: the run fails
        from there on, since nothing vouches for it), called on the finite, in-range part;
        or such a tuple precomputed.
    stiffening_advice : str
        What to do when the stiffening error exceeds its bound.
    companions : tuple of CompanionCheck
        Further checks against companion runs (the ANCF's mesh, the AMM's mode truncation),
        checked in this order after the stiffening.
    unvouched : dict
        Outputs of :data:`~flm_exu.results.SimulationResult.VOUCHED_BY_CHECKS` that no check
        of this run can vouch for, whatever the companions find: output name -> why, and
        what to do instead (the CMS's strain at the clamp of its solid; the Exudyn models'
        accelerations, which no check estimates against the time step).
    max_momentum_error : float or None
        Largest hub-angle drift the angular momentum balance's residual implies, as a
        fraction of the hub's travel [-] (``extra["angular_momentum"]`` H and
        ``extra["external_impulse"]`` ∫τ dt of a free hub: the drift ∫(H − H(0) − ∫τ) dt /
        J, J the rigid inertia); None (or a result without those histories) skips it.
    momentum_advice : str
        What to do when the momentum balance fails.
    exact : dict
        Outputs of ``VOUCHED_BY_CHECKS`` that are exact given the vouched ones: output name
        -> why (the Exudyn models' hub torque through a rigid joint without rotor inertia
        or friction: the drive's torque less the bearing's).
    """

    max_deflection: float | None
    max_energy_residual: float
    owner: str
    range_advice: str
    residual_advice: str
    divergence_advice: str
    max_stiffening_error: float | None = None
    stiffening_estimate: Callable[..., Any] | tuple | None = None
    stiffening_advice: str = ""
    companions: tuple = ()
    unvouched: dict = field(default_factory=dict)
    exact: dict = field(default_factory=dict)
    max_momentum_error: float | None = None
    momentum_advice: str = ""


def _series(result: SimulationResult) -> list[np.ndarray]:
    arrays = [np.asarray(getattr(result, name)) for name in SimulationResult.SERIES]
    arrays.append(np.asarray(result.tip_position))
    arrays += [np.asarray(getattr(result.energy, name)) for name in EnergyRecord.FIELDS]
    arrays += [np.asarray(v) for v in result.extra.values()]
    # the optional shape and sensors: a NaN there cuts the result like one in any history
    arrays += [np.asarray(getattr(result, name)) for name in ("deflection",)
               + SimulationResult.SENSORS if getattr(result, name) is not None]
    return arrays


def finite_rows(result: SimulationResult) -> int:
    """Number of leading samples at which every history of ``result`` is finite."""
    n_all = len(result.t)
    with np.errstate(over="ignore", invalid="ignore"):
        return _finite_rows(_series(result), n_all)


def _finite_rows(series: list, n_all: int) -> int:
    n = n_all
    for values in series:
        if values.ndim == 0 or values.shape[0] != n_all or n == 0 or values.dtype.kind != "f":
            continue
        values = values[:n]
        # one reduction without a temporary settles the usual case: the sum of finite values
        # is finite (unless it overflows, which the row-wise check below then sorts out)
        if math.isfinite(_ADD(values, None)):
            continue
        ok = np.isfinite(values.reshape(n, -1)).all(axis=1)
        if not ok.all():
            n = int(np.argmin(ok))
    return n


def roundoff_energy(params, n_samples: int) -> float:
    """Energy-balance residual that round-off alone can leave [J] (a floor for the bound).

    A run whose input work is itself of round-off size (a drive of 1e-14 rad/s, say) is not
    judged relative to it: the strain energies and Kelvin–Voigt dissipation computed from
    coordinates known to about ε·L carry an absolute error of order (EA·L + EI/L)·δ² per
    sample. With δ = 1e3·ε (generous: the measured floor of the ANCF paper link is a thousand
    times lower) this is 1e-16 J for the paper link over 600 samples, eleven orders of magnitude
    below the residual bound of the paper case (1e-2 × 0.06 J), so it decides only for runs
    with an input work below about 1e-14 J (a torque below about 1e-7 N m on the paper link).
    """
    if params is None:
        return 0.0
    delta = 1e3 * np.finfo(float).eps
    return float(max(n_samples, 1) * (params.axial_stiffness * params.length
                                       + params.bending_stiffness / params.length) * delta**2)


def _first_exceeding(values: np.ndarray, bound: float) -> int | None:
    bad = np.flatnonzero(~(np.abs(values) <= bound))
    return int(bad[0]) if bad.size else None


#: the names :func:`finalize` gives the check that failed a run (``stats["failed_check"]``)
CHECK_NAMES = ("divergence", "max_deflection", "stiffening", "truncation", "mesh", "step",
               "momentum", "energy_residual", "solver")


def finalize(result: SimulationResult, limits: ValidityLimits) -> SimulationResult:
    """Cut ``result`` to its valid part and mark it failed if it left the model's range.

    Parameters
    ----------
    result : SimulationResult
        As the model produced it (``success`` False if its solver already failed).
    limits : ValidityLimits
        The model's validity range.

    Returns
    -------
    SimulationResult
        The same object, possibly shortened, with ``success`` and ``message`` updated and
        ``stats["validity"]`` saying which check decided; a failed one also names it in
        ``stats["failed_check"]``: "divergence", "max_deflection", a companion check's name
        ("stiffening", "truncation", "mesh"), "energy_residual", or "solver" (the solver
        failed and no check did).
    """
    if not isinstance(result, SimulationResult):
        return finalize_arm(result, limits)
    n_all = len(result.t)
    n = finite_rows(result)
    t = np.asarray(result.t)
    # (sample index, text) of each event found; every later check looks only at the part
    # before the events found so far, and the message names them earliest first (the run
    # is cut at the earliest)
    events: list[tuple[int, str, str]] = []     # (sample, text, check name)
    if n < n_all:
        when = f"t = {t[n]:.6g} s" if n < len(t) else "the end"
        events.append((n, f"the state is not finite from {when} on (it diverged); "
                          f"{limits.divergence_advice}", "divergence"))
    cut = n
    length = result.params.length if result.params is not None else None
    tip = np.asarray(result.tip_deflection)[:cut]
    if limits.max_deflection is not None and length is not None:
        k = _first_exceeding(tip, limits.max_deflection * length)
        if k is not None:
            peak = float(np.max(np.abs(tip[np.isfinite(tip)]), initial=0.0))
            events.append((k, (
                f"tip deflection {abs(tip[k]):.3g} m at t = {t[k]:.6g} s (peak {peak:.3g} m) "
                f"exceeds {limits.owner}.max_deflection = {limits.max_deflection:g} of the "
                f"length L = {length:g} m: beyond the small-deformation range of this "
                f"linear-in-deformation model; {limits.range_advice}"), "max_deflection"))
            cut = k
    stats = {}
    checks = _companion_checks(limits)
    if cut > 0 and _negligible_tip(result, tip[:cut], cut):
        # a (near-)rigid link: a tip error of any fraction of a tip this small is below
        # 1e-4 of the endpoint's travel, so the companion checks have nothing to decide
        stats["companion_note"] = (f"skipped: the tip's peak is below {_NEGLIGIBLE_TIP:g} of "
                                   f"the endpoint's travel L max|θ|")
        checks = ()
    estimates = []          # (check, what it found) of each companion check that ran
    for check in checks:
        if cut == 0:
            break
        k, text, more, found = _companion_check(t[:cut], tip[:cut], check.estimate,
                                                check.bound, check.name,
                                                f"{check.source}, beyond {check.setting}",
                                                check.advice)
        stats.update(more)
        estimates.append((check, found))
        if k is not None:
            events.append((k, text, check.name))
            cut = k
    if cut > 0 and limits.max_momentum_error is not None:
        k, text, more = _momentum_check(result, cut, limits)
        stats.update(more)
        if k is not None:
            events.append((k, text, "momentum"))
            cut = k
    if cut > 0 and limits.max_energy_residual is not None:
        k, text = _energy_check(result, t, cut, limits,
                                roundoff_energy(result.params, cut), "the peak input work")
        if k is not None:
            events.append((k, text, "energy_residual"))
            cut = k
    events.sort(key=lambda event: event[0])
    problems = [text for _, text, _ in events]
    stats["coverage"] = _coverage(result, limits, estimates,
                                  skipped=stats.get("companion_note", ""))
    result.stats = dict(result.stats, **stats,
                        validity="ok" if not problems else problems[0][:60])
    if problems or not result.success:
        # which check decided (the earliest event), by name: what a study's expected
        # failures are matched against ("solver": the solver failed, no check did)
        result.stats["failed_check"] = events[0][2] if events else "solver"
        if cut < n_all:
            _truncate(result, cut)
        solver = result.message if not result.success else ""
        text = "; ".join(problems) if problems else solver
        if problems and solver:
            text += f" (the solver then reported: {solver})"
        result.success = False
        result.message = text
    return result


def _energy_check(result, t: np.ndarray, cut: int, limits: ValidityLimits, floor: float,
                  against: str) -> tuple[int | None, str]:
    """The energy balance over the first ``cut`` samples: the first sample whose residual
    exceeds ``max_energy_residual`` of the record's scale (and ``floor`` [J], round-off),
    and the message (``against``: what the scale is, for it); (None, "") if none."""
    residual = np.asarray(result.energy.residual)[:cut]
    scale = result.energy.scale(cut)
    if not scale > 0:
        return None, ""
    k = _first_exceeding(residual, max(limits.max_energy_residual * scale, floor))
    if k is None:
        return None, ""
    worst = float(np.max(np.abs(residual)) / scale)
    return k, (f"energy balance violated: |residual| exceeds {limits.owner}."
               f"max_energy_residual = {limits.max_energy_residual:g} of {against} from "
               f"t = {t[k]:.6g} s on (worst {worst:.3g}): the discretisation does not resolve "
               f"this run; {limits.residual_advice}")


def finalize_arm(result, limits: ValidityLimits):
    """:func:`finalize` for an arm's :class:`~flm_exu.arm_results.ArmResult`: the
    divergence check, each link's deflection range (``limits.max_deflection`` × Lᵢ, the
    ``amm`` arm; the message names the link), the companion checks of
    ``limits.companions`` (the ``ancf`` model's mesh check, the ``amm`` model's truncation,
    per link: the estimate compares every link's tip itself, and names the worst in
    ``stats["<name>_worst_link"]``, 1-based, which the message then names) and the energy
    balance (1 to 5 of the module but the stiffening and momentum), the same rule and
    messages.

    The coverage recorded is :meth:`~flm_exu.arm_results.ArmResult.recorded_coverage` with
    every output of ``limits.unvouched`` declared not vouched for, its reason the note (the
    ``cms`` arm's root strain, and its tips where its stiffening pair cannot run).

    Not yet for arms: the stiffening check of :attr:`ValidityLimits.max_stiffening_error`
    (the arms give theirs as a companion check, per link) and estimates of the outputs
    beside the tips.
    """
    n_all = len(result.t)
    n = _finite_rows(result.arrays(), n_all)
    t = np.asarray(result.t)
    events: list[tuple[int, str, str]] = []
    if n < n_all:
        when = f"t = {t[n]:.6g} s" if n < len(t) else "the end"
        events.append((n, f"the state is not finite from {when} on (it diverged); "
                          f"{limits.divergence_advice}", "divergence"))
    cut = n
    stats = {}
    if cut > 0 and limits.max_deflection is not None and result.params is not None:
        first = None
        for i, (s, tip) in enumerate(zip(result.params.segments, result.tip_deflection)):
            bound = limits.max_deflection * s.length
            k = _first_exceeding(np.asarray(tip)[:cut], bound)
            if k is not None and (first is None or k < first[0]):
                first = (k, i, bound)
        if first is not None:
            k, i, bound = first
            events.append((k,
                f"link {i + 1}'s tip deflection exceeds {limits.owner}.max_deflection = "
                f"{limits.max_deflection:g} of its length (|w| > {bound:.4g} m) from t = "
                f"{t[k]:.6g} s on: the model is linear in the deformation; "
                f"{limits.range_advice}", "max_deflection"))
            cut = k
    for check in limits.companions:
        if cut == 0:
            break
        k, text, more, _ = _companion_check(t[:cut], None, check.estimate, check.bound,
                                            check.name,
                                            f"{check.source}, beyond {check.setting}",
                                            check.advice)
        stats.update(more)
        worst = result.stats.get(f"{check.name}_worst_link")
        if k is not None:
            if worst is not None:
                text = f"link {worst}: {text}"
            events.append((k, text, check.name))
            cut = k
    if cut > 0 and limits.max_energy_residual is not None:
        floor = max(roundoff_energy(segment, cut) for segment in result.params.segments)
        # gravity's potential is of its datum's size (y = 0 at the base): its round-off
        # decides a run that barely moves (an arm hanging at rest)
        potential = np.asarray(result.energy.gravity)[:cut]
        floor = max(floor, 1e3 * np.finfo(float).eps
                    * float(np.max(np.abs(potential), initial=0.0)))
        k, text = _energy_check(result, t, cut, limits, floor,
                                "the peak input work plus the peak change of gravity's "
                                "potential")
        if k is not None:
            events.append((k, text, "energy_residual"))
            cut = k
    events.sort(key=lambda event: event[0])
    problems = [text for _, text, _ in events]
    validity = (problems[0][:60] if problems else
                "ok" if result.success else result.stats.get("validity", "ok"))
    coverage = result.recorded_coverage()
    # a link whose tip a companion check skipped as negligible (a stiff link; its errors
    # entry None): its tip and shape, relative to their own tiny peaks, are not checked
    skipped_links = sorted({i + 1 for key, errors in result.stats.items()
                            if key.endswith("_errors") and isinstance(errors, list)
                            for i, e in enumerate(errors) if e is None})
    if skipped_links:
        note = (f"not estimated for link(s) {', '.join(map(str, skipped_links))}: their tips "
                f"are below {_NEGLIGIBLE_TIP:g} of their travel, and the companion checks skip "
                f"them (their error relative to the tip's own peak is not checked; the joint "
                f"angles and the end effector are)")
        for name in _RELATIVE_TO_THE_TIP:
            if name in coverage:
                coverage[name] = {"vouched": False, "by": "", "estimate": None,
                                  "bound": None, "note": note}
    for name, why in limits.unvouched.items():
        # what the model says no check of this run can vouch for (the cms arm's root
        # strain; its tips where the stiffening pair cannot run)
        if name in coverage:
            coverage[name] = {"vouched": False, "by": "", "estimate": None, "bound": None,
                              "note": why}
    result.stats = dict(result.stats, **stats, validity=validity, coverage=coverage)
    if problems or not result.success:
        # a result already failed by its model's own checks keeps their name
        result.stats["failed_check"] = (events[0][2] if events else
                                        result.stats.get("failed_check", "solver"))
        if cut < n_all:
            result.truncate(cut)
        solver = result.message if not result.success else ""
        text = "; ".join(problems) if problems else solver
        if problems and solver:
            text += f" (the solver then reported: {solver})"
        result.success = False
        result.message = text
    return result


def momentum_drift(result: SimulationResult, cut: int | None = None) -> np.ndarray | None:
    """The hub-angle drift the angular momentum balance's residual implies [rad], at each
    sample: ∫₀ᵗ (H − H(0) − ∫₀ˢ τ) ds / J (J the rigid inertia about the pivot); None for a
    result without ``extra["angular_momentum"]`` and ``extra["external_impulse"]``."""
    H = result.extra.get("angular_momentum")
    impulse = result.extra.get("external_impulse")
    if H is None or impulse is None or result.params is None:
        return None
    t = np.asarray(result.t, dtype=float)[:cut]
    residual = (np.asarray(H, dtype=float)[:cut] - float(H[0])
                - np.asarray(impulse, dtype=float)[:cut])
    drift = np.zeros(len(t))
    if len(t) > 1:
        drift[1:] = np.cumsum(0.5 * (residual[1:] + residual[:-1]) * np.diff(t))
    return drift / result.params.rigid_inertia


#: a hub travel below this [rad] counts as this for the momentum check's fraction (a drift of
#: a thousandth of it is no error of a run whose hub does not move)
_MOMENTUM_TRAVEL_FLOOR = 1e-6


def _momentum_check(result: SimulationResult, cut: int, limits: ValidityLimits
                    ) -> tuple[int | None, str, dict]:
    """First sample where the momentum balance's drift exceeds ``max_momentum_error`` of
    the hub's travel (None if none), the message, and ``stats["momentum_error"]``."""
    drift = momentum_drift(result, cut)
    if drift is None:
        return None, "", {}
    theta = np.asarray(result.hub_angle, dtype=float)[:cut]
    travel = max(float(np.max(np.abs(theta - theta[0]), initial=0.0)), _MOMENTUM_TRAVEL_FLOOR)
    relative = np.abs(drift) / travel
    worst = float(np.max(relative, initial=0.0))
    stats = {"momentum_error": worst if math.isfinite(worst) else None}
    k = _first_exceeding(relative, limits.max_momentum_error)
    if k is None:
        return None, "", stats
    t = np.asarray(result.t)
    text = (f"angular momentum balance violated: H(t) − H(0) − ∫τ dt drifts the hub by "
            f"{relative[k]:.3g} of its travel from t = {t[k]:.6g} s on (worst {worst:.3g}), "
            f"beyond {limits.owner}.max_momentum_error = {limits.max_momentum_error:g} (the "
            f"energy balance cannot see it); {limits.momentum_advice}")
    return k, text, stats


def _coverage(result: SimulationResult, limits: ValidityLimits, estimates: list,
              skipped: str = "") -> dict:
    """Which outputs of ``result`` its checks vouch for (``stats["coverage"]``, read as
    :attr:`SimulationResult.coverage`): output name -> ``{"vouched", "by", "estimate",
    "bound", "note"}``.

    The outputs of :data:`~flm_exu.results.SimulationResult.VOUCHED_WITH_RUN` (hub, rotor,
    tip, the link's shape) are what every check of the run looks at: they are vouched for
    over the returned part. Each output of :data:`~flm_exu.results.SimulationResult.
    VOUCHED_BY_CHECKS` the result gives is vouched for only when (1) the model names no
    reason it cannot be (``limits.unvouched``), (2) the companion checks ran, and (3) every
    one that ran estimated that output within the check's bound, or was deliberately
    skipped as unable to matter (a note "skipped: ..."), at least one with a number.
    """
    coverage = {}
    for name in SimulationResult.VOUCHED_WITH_RUN:
        coverage[name] = {"vouched": True, "by": "the run's checks", "estimate": None,
                          "bound": None, "note": ""}
        if skipped and name in _RELATIVE_TO_THE_TIP:
            # the endpoint and the hub are right (the tip's error is below 1e-4 of the
            # travel), but the tip's own history, relative to its tiny peak, is not checked:
            # an arm's link falling under gravity, its tip 3e-4 m over a 1.5 m travel, was
            # 11 % off it without the stiffening (an independent tester)
            coverage[name].update(vouched=False, by="", note=(
                f"not estimated: the companion checks were {skipped}; its error relative to "
                f"its own peak is not checked (the endpoint and the hub are)"))
    for name in SimulationResult.VOUCHED_BY_CHECKS:
        if getattr(result, name, None) is None:
            continue
        entry = {"vouched": False, "by": "", "estimate": None, "bound": None, "note": ""}
        coverage[name] = entry
        if name in limits.unvouched:
            entry["note"] = limits.unvouched[name]
            continue
        if name in limits.exact:
            entry.update(vouched=True, by=limits.exact[name], estimate=0.0)
            continue
        if skipped:
            entry["note"] = (f"not estimated: the companion checks were {skipped}; no "
                             f"check estimates an output of a tip this small")
            continue
        worst, by, missing, exceeded = None, [], "", ""
        for check, found in estimates:
            value = (found.outputs or {}).get(name)
            if value is None:
                if not found.note.startswith("skipped"):
                    missing = missing or (
                        f"not estimated by the {check.name} check ("
                        + (found.note or "its companion gives the tip only") + ")")
                continue
            by.append(check.name)
            worst = value if worst is None else max(worst, value)
            if not value <= check.bound and not exceeded:
                size = f"{value:.3g}" if math.isfinite(value) else "more than 10 times"
                exceeded = (f"its error is estimated at {size} of its peak by the "
                            f"{check.name} check, beyond {check.setting} = {check.bound:g}; "
                            f"{check.advice}")
                entry["bound"] = check.bound
        entry["estimate"] = None if worst is None or not math.isfinite(worst) else worst
        entry["by"] = ", ".join(by)
        if exceeded or missing:
            entry["note"] = exceeded or missing
        elif worst is None:
            entry["note"] = ("not estimated: no check of this run estimates it (the "
                             f"companion checks are off; see {limits.owner})")
        else:
            entry["vouched"] = True
            entry["bound"] = min(check.bound for check, found in estimates
                                 if (found.outputs or {}).get(name) is not None)
    return coverage


def time_step_coverage(params, drive, step_checked: bool = False) -> tuple[dict, dict]:
    """What the checks of an Exudyn model's run can say of the outputs beside the tip,
    whatever its companions find: (``ValidityLimits.unvouched``: output name -> why not, and
    what to do instead; ``ValidityLimits.exact``: none).

    The accelerations and the hub torque are the integrator's (its accelerations, its
    multipliers, the torque as sampled on the step grid, which within a step differs from
    the drive's: an adversarial tester's 5 ms pulse on a 1.5 ms step came out 47 % off);
    only the step companion (:mod:`flm_exu.checks.step`) estimates their error.
    ``step_checked``: it runs and its estimate decides; otherwise they are not vouched
    for."""
    if step_checked:
        return {}, {}
    advice = ("set max_step_error (default 0.1) to have its time-step error estimated, or read "
              "it from the 'amm' model, whose checks estimate it")
    why = "no check estimates its time-step error (max_step_error=None); "
    return {"tip_acceleration": why + advice, "hub_torque": why + advice}, {}


#: the outputs whose error is judged relative to the tip's own peak: not vouched for when the
#: companion checks skip a negligible tip
_RELATIVE_TO_THE_TIP = ("tip_deflection", "deflection")

#: a tip whose peak is below this fraction of the endpoint's travel L max|θ| is negligible
#: for the companion checks (its error, whatever its fraction of that peak, is below 1e-4 of
#: the endpoint's travel at their bound of 0.1)
_NEGLIGIBLE_TIP = 1e-3


def _negligible_tip(result: SimulationResult, tip: np.ndarray, cut: int) -> bool:
    if result.params is None:
        return False
    theta = np.asarray(result.hub_angle)[:cut]
    travel = result.params.length * float(np.max(np.abs(theta - theta[0]), initial=0.0))
    return float(np.max(np.abs(tip), initial=0.0)) <= _NEGLIGIBLE_TIP * travel


def _companion_check(t: np.ndarray, tip: np.ndarray, found, bound: float, name: str,
                     beyond: str, advice: str
                     ) -> tuple[int | None, str, dict, CompanionEstimate]:
    """First sample beyond a companion check's bound (None if none), the message, stats
    (``<name>_error``, ``<name>_note``, ``<name>_time``, ``<name>_outputs``) and the
    estimate itself. ``found``: a
    :class:`CompanionEstimate` or a callable (t, tip, bound) giving one; ``beyond``: the
    message's middle, after "tip deflection off by up to X of its peak ..."."""
    if callable(found):
        found = found(t, tip, bound)
    if not isinstance(found, CompanionEstimate):
        found = CompanionEstimate(*found)
    error, first = float(found[0]), found[1]
    note = getattr(found, "note", "")
    valid_until = getattr(found, "valid_until", None)
    stats = {f"{name}_error": error if np.isfinite(error) else None}
    if note:
        stats[f"{name}_note"] = note
    stats[f"{name}_time"] = float(found.wall_time)
    if found.outputs is not None:
        stats[f"{name}_outputs"] = {key: float(value) for key, value in found.outputs.items()}
    if first is not None and np.isfinite(error) and first <= t[-1]:
        k = max(1, int(np.searchsorted(t, first - 1e-12)))
        # beyond 10 peaks the number only says how fast the two runs part (a linear model
        # diverging in a spin-up gave "off by up to 7.37e+48 of its peak")
        size = (f"off by up to {error:.3g} of its peak" if error <= 10.0 else
                "off by more than 10 times its peak (the two runs part ways)")
        text = (f"{found.decided_by or 'tip deflection'} {size} {beyond} = {bound:g} from t = "
                f"{t[min(k, len(t) - 1)]:.6g} s on (valid until t = "
                f"{t[max(k - 1, 0)]:.6g} s); {advice}")
        return k, text, stats, found
    if valid_until is not None and valid_until < t[-1] - 1e-12:
        # a companion failed: nothing vouches for the run beyond where it ended (for the
        # stiffening, the same regime, e.g. a heavy payload's centrifugal softening, makes
        # the linear model wrong)
        k = max(1, int(np.searchsorted(t, valid_until, side="right")))
        what = name.replace("_", " ")
        text = (f"the {what} error cannot be estimated beyond t = {valid_until:.6g} s "
                f"({note}): nothing vouches for this run's tip there; {advice}")
        return k, text, stats, found
    return None, "", stats, found


def _companion_checks(limits: ValidityLimits) -> tuple:
    """The stiffening check (when set) and ``limits.companions``, in the order checked."""
    if limits.max_stiffening_error is None or limits.stiffening_estimate is None:
        return tuple(limits.companions)
    stiffening = CompanionCheck(
        "stiffening", limits.max_stiffening_error, limits.stiffening_estimate,
        "from the missing centrifugal stiffening (estimate: the AMM with and without "
        "geometric stiffening)", f"{limits.owner}.max_stiffening_error",
        "the hub's spin stiffens the link and this linear model lacks that term; "
        + limits.stiffening_advice)
    return (stiffening,) + tuple(limits.companions)


def _truncate(result: SimulationResult, n: int) -> None:
    """Keep the first ``n`` samples of every history, in place."""
    n_all = len(result.t)
    for name in SimulationResult.SERIES:
        setattr(result, name, np.asarray(getattr(result, name))[:n])
    result.tip_position = np.asarray(result.tip_position)[:n]
    for name in EnergyRecord.FIELDS:
        setattr(result.energy, name, np.asarray(getattr(result.energy, name))[:n])
    result.extra = {k: (np.asarray(v)[:n] if np.ndim(v) and np.shape(v)[0] == n_all else v)
                    for k, v in result.extra.items()}
    for name in ("deflection",) + SimulationResult.SENSORS:   # stations: positions, not time
        if getattr(result, name) is not None:
            setattr(result, name, np.asarray(getattr(result, name))[:n])
