"""Identification of what no data sheet gives, from measured runs, with its uncertainty.

:func:`identify` fits parameters of a model (:data:`IDENTIFIABLE`: drive friction, viscous
damping, structural damping, the tip body's inertia) to runs measured under the rig's
controller, by ``scipy.optimize.least_squares`` from several starts, and says how well the
data pin each one down.

The cost sees what a model of the rig must reproduce (``scales``):

- the hub angle θ11 and the deflection angle θ12 over each whole run, sampled every
  controller period, in units of ``hub`` and ``deflection`` [deg] (RMS errors of that size
  cost 1 each);
- the ringing after each step, by its features, not its phase: the frequency of θ12 from 1 s
  after the reference stops (in units of ``frequency`` [Hz]) and its RMS amplitude there (in
  units of ``amplitude`` [deg]). A time-domain cost alone rewards a model that damps the
  ringing away (a ringing of the right size in the wrong phase costs up to twice a missing
  one); the features make a missing or mistuned ringing cost what it is.

The fit's own evaluations run without the models' companion checks (the mode-truncation,
stiffening and mesh companions: two thirds of an AMM rig run's time); the identified model is
then run with every check, and its result says whether the model vouches for it.

Uncertainty: the Jacobian at the optimum gives standard errors, s² (JᵀJ)⁻¹ with s² the
residual variance per degree of freedom; they assume independent residuals, which samples
of one run are not, so they are lower bounds. A parameter is reported as *not pinned down*
when its 95 % interval spans more than a factor of 2, when it correlates with another beyond
0.95, when starts of about the best cost end at values that differ by more than that
interval, when it sits at a bound, or when the best start stopped at ``max_evaluations``
before converging; and as *unchecked* (not confirmed) when no second start reached about
the best cost, so that nothing tested the minimum's uniqueness (a start that stopped at a
much higher cost found another local minimum, or a region where the loop is unstable).
Cross-validation (:func:`cross_validate`) fits on part of the runs and predicts the
rest without refitting.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .runs import DiscreteController, Run, RINGING_DELAY, ringing_frequency
from .setup import RigSetup
from .simulate import LQG_INPUTS, compare_run, simulate_runs

__all__ = ["IDENTIFIABLE", "Identification", "identify", "cross_validate", "DEFAULT_SCALES"]

#: what can be identified: LinkParams field → (lower, upper bound, unit, what it is)
IDENTIFIABLE = {
    "friction_torque": (1e-5, 0.05, "N m", "Coulomb friction (= stiction) at the rotor"),
    "bearing_damping": (1e-7, 1e-2, "N m s/rad", "viscous damping at the rotor"),
    "damping_ratio": (1e-4, 0.2, "-", "structural damping, first mode's ratio"),
    "payload_inertia": (1e-3, 0.3, "kg m^2", "tip body's inertia about its centre"),
}
#: the companion checks the fit's inner evaluations leave out (the final run has them)
COMPANION_CHECKS = ("max_truncation_error", "max_stiffening_error", "max_mesh_error")
#: the cost's units (see the module)
DEFAULT_SCALES = {"hub": 0.5, "deflection": 0.2, "frequency": 0.05, "amplitude": 0.05}
_DEG = 180.0 / math.pi


@dataclass
class Identification:
    """What :func:`identify` found.

    Attributes
    ----------
    model : str
    names : tuple of str
        The identified parameters.
    values : dict
        Their identified values (SI).
    start : dict
        The values the first start began at (the given ``params``, clipped to the bounds).
    std_error : dict
        Standard errors from the Jacobian (lower bounds: see the module).
    interval : dict
        95 % intervals, (low, high), clipped to the bounds.
    correlation : ndarray
        Correlation matrix of the estimates.
    pinned : dict
        Name → True if the data pin it down, else the reason it is not (str).
    cost : float
        ½ Σ residual² at the optimum.
    starts : list of dict
        Every start's result: ``x0``, ``values``, ``cost``, ``evaluations``.
    params : LinkParams
        The given parameters with the identified values.
    fit_runs : tuple of str
    comparisons : list of RunComparison
        Each fitted run simulated with the identified values.
    wall_time : float
        [s].
    """

    model: str
    names: tuple
    values: dict
    start: dict
    std_error: dict
    interval: dict
    correlation: np.ndarray
    pinned: dict
    cost: float
    starts: list
    params: Any
    fit_runs: tuple
    comparisons: list = field(default_factory=list)
    wall_time: float = 0.0

    def table(self) -> list[dict]:
        """One row per parameter: name, unit, start, value, std_error, 95 % interval, pinned."""
        rows = []
        for name in self.names:
            low, high = self.interval[name]
            rows.append({"parameter": name, "unit": IDENTIFIABLE[name][2],
                         "start": self.start[name], "identified": self.values[name],
                         "std_error": self.std_error[name], "ci95_low": low, "ci95_high": high,
                         "pinned": self.pinned[name] is True,
                         "why_not": "" if self.pinned[name] is True else self.pinned[name]})
        return rows


def _ringing_window(run: Run) -> float:
    moving = np.flatnonzero(np.diff(run.reference) != 0.0)
    return (float(run.t[moving[-1] + 1]) if len(moving) else 0.0) + RINGING_DELAY


def _features(t, deflection, since):
    """(frequency [Hz], RMS amplitude [deg]) of θ12's ringing after ``since``."""
    keep = t >= since
    amplitude = float(np.std(deflection[keep]) * _DEG) if np.any(keep) else 0.0
    frequency = ringing_frequency(t, deflection, since).frequency if amplitude > 0 else math.nan
    return frequency, amplitude


def _measured_features(run: Run, since: float):
    """:func:`_features` of a measured run (the same at every evaluation: kept)."""
    from .simulate import _memo

    return _memo(("features", id(run), since), (run,),
                 lambda: _features(run.t, run.deflection_angle, since))


def _residuals(results, runs, every: int, scales: dict) -> np.ndarray:
    """The cost's residual vector (see the module)."""
    parts = []
    n_runs = len(runs)
    for result, run in zip(results, runs):
        n = len(run.t)
        if len(result.t) < n or not result.success:
            # a failed or short run: every residual at a large value (the fit moves away)
            m = len(range(0, n, every))
            parts.append(np.full(2 * m + 2, 10.0 / math.sqrt(n_runs)))
            continue
        k = slice(0, n, every)
        m = len(range(0, n, every))
        norm = math.sqrt(m * n_runs)
        parts.append((result.hub_angle[k] - run.hub_angle[k]) * _DEG / (scales["hub"] * norm))
        parts.append((result.deflection_angle[k] - run.deflection_angle[k]) * _DEG
                     / (scales["deflection"] * norm))
        since = _ringing_window(run)
        f_meas, a_meas = _measured_features(run, since)
        f_mod, a_mod = _features(result.t[:n], result.deflection_angle[:n], since)
        if not math.isfinite(f_meas):
            df = 0.0
        elif not math.isfinite(f_mod):
            df = 10.0 * scales["frequency"]     # no ringing where the rig rings
        else:
            df = f_mod - f_meas
        parts.append(np.array([df / scales["frequency"], (a_mod - a_meas) / scales["amplitude"]])
                     / math.sqrt(n_runs))
    return np.concatenate(parts)


def _jobs(jobs, starts: int) -> int:
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"identify: jobs = {jobs!r} must be an integer >= 1")
    return min(jobs, starts)


@dataclass
class _Problem:
    """One fit's data: what every start needs (picklable, for the starts' processes)."""

    model: str
    runs: list
    controller: Any
    p0: Any
    names: tuple
    settings: Any
    setup: Any
    inputs: tuple
    recording: list
    every: int
    scales: dict
    lo: np.ndarray
    hi: np.ndarray
    max_evaluations: int

    def params_at(self, x):
        return self.p0.replace(**{n: float(v) for n, v in zip(self.names, np.exp(x))})

    def residuals(self, x):
        import warnings

        from ..results import ValidityWarning

        with warnings.catch_warnings():
            # a start far off may drive the loop unstable: such a run costs as a failure
            # (_residuals), it is not news for the console
            warnings.simplefilter("ignore", ValidityWarning)
            results = simulate_runs(self.model, self.runs, self.controller,
                                    self.params_at(x), self.settings, self.setup,
                                    self.inputs, recording=self.recording)
        return _residuals(results, self.runs, self.every, self.scales)

    def fit(self, x0) -> dict:
        from scipy.optimize import least_squares

        fit = least_squares(self.residuals, x0, bounds=(self.lo, self.hi), diff_step=0.05,
                            x_scale=1.0, max_nfev=self.max_evaluations, method="trf")
        return {"x0": dict(zip(self.names, np.exp(x0).tolist())),
                "values": dict(zip(self.names, np.exp(fit.x).tolist())),
                "cost": float(fit.cost), "evaluations": int(fit.nfev),
                "converged": bool(fit.status > 0),
                "fit": {"x": fit.x, "jac": fit.jac, "fun": fit.fun}}


def identify(model: str, runs: list[Run], controller: DiscreteController,
             parameters=("friction_torque", "bearing_damping", "damping_ratio",
                         "payload_inertia"),
             bounds: dict | None = None, params="quanser_2dsfl_stage1", *,
             recording: list[Run] | None = None, settings: Any = None,
             setup: RigSetup | None = None, inputs=LQG_INPUTS, starts: int = 3,
             seed: int = 0, scales: dict | None = None, max_evaluations: int = 30,
             spread: float = 3.0, jobs: int = 1
             ) -> Identification:
    """Fit ``parameters`` of ``model`` to measured runs under their controller.

    Parameters
    ----------
    model : str
        ``"amm"``, ``"cms"`` or ``"ancf"``.
    runs : list of Run
        The runs fitted (all of one recording, or part of ``recording``).
    controller : DiscreteController
    parameters : sequence of str
        Names of :data:`IDENTIFIABLE` (LinkParams fields).
    bounds : dict, optional
        Name → (low, high) replacing :data:`IDENTIFIABLE`'s.
    params : LinkParams or str
        The rest of the system, and the first start (default the published stage 1).
    recording : list of Run, optional
        The whole recording, when ``runs`` is part of it.
    starts : int
        Starts of the fit: the given values, then log-uniform draws within a factor
        ``spread`` of them (and the bounds; ``seed``): friction makes the cost multi-modal,
        and draws across the whole box land where the loop is unstable.
    spread : float
        The factor around the given values the further starts are drawn from, > 1.
    jobs : int
        Processes for the starts (default 1: in this process). More run the starts at once
        in that many spawned processes (at most one per start; a script that calls this
        needs the ``if __name__ == "__main__":`` guard then); the result is the same.
    scales : dict, optional
        The cost's units (:data:`DEFAULT_SCALES`).
    max_evaluations : int
        Cost evaluations per start.

    Returns
    -------
    Identification
    """

    from .simulate import _resolve

    names = (parameters,) if isinstance(parameters, str) else tuple(parameters)
    unknown = [n for n in names if n not in IDENTIFIABLE]
    if unknown or not names:
        raise ValueError(f"identify: parameters {unknown or names!r} are not identifiable; "
                         f"valid: {', '.join(IDENTIFIABLE)}")
    scales = {**DEFAULT_SCALES, **(scales or {})}
    box = {n: tuple(float(v) for v in (bounds or {}).get(n, IDENTIFIABLE[n][:2])) for n in names}
    for n, (low, high) in box.items():
        if not 0 < low < high:
            raise ValueError(f"identify: bounds[{n!r}] = {(low, high)} must satisfy "
                             f"0 < low < high")
    p0, setup = _resolve(params, setup, "identify")
    started = time.perf_counter()
    runs = list(runs)
    recording = list(recording) if recording is not None else runs
    every = max(1, int(round(controller.sample_time / runs[0].sample_time)))
    lo = np.log([box[n][0] for n in names])
    hi = np.log([box[n][1] for n in names])

    from dataclasses import fields, replace

    from ..models.registry import get_model

    checked = get_model(model).make_settings(settings)
    unchecked = replace(checked, **{f.name: None for f in fields(checked)
                                    if f.name in COMPANION_CHECKS})

    first = np.clip(np.log([max(getattr(p0, n), box[n][0]) for n in names]), lo, hi)
    rng = np.random.default_rng(seed)
    if not spread > 1.0:
        raise ValueError(f"identify: spread = {spread!r} must be > 1")
    width = math.log(spread)
    x_starts = [first] + [np.clip(first + rng.uniform(-width, width, len(names)), lo, hi)
                          for _ in range(max(0, starts - 1))]
    problem = _Problem(model, runs, controller, p0, names, unchecked, setup, tuple(inputs),
                       recording, every, scales, lo, hi, max_evaluations)
    jobs = _jobs(jobs, len(x_starts))
    if jobs > 1:
        # the starts are independent: one process each, as many at once as there are cores
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            found = list(pool.map(problem.fit, x_starts))
    else:
        found = [problem.fit(x0) for x0 in x_starts]
    best = min(found, key=lambda f: f["cost"])
    fit = best["fit"]
    J, r = fit["jac"], fit["fun"]
    dof = max(1, len(r) - len(names))
    s2 = float(r @ r) / dof
    try:
        cov_log = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov_log = np.full((len(names), len(names)), np.inf)
    values = np.exp(fit["x"])
    sd_log = np.sqrt(np.clip(np.diag(cov_log), 0, np.inf))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_log / np.outer(sd_log, sd_log)
    std_error = dict(zip(names, (values * sd_log).tolist()))
    interval = {n: (max(box[n][0], float(v * math.exp(-1.96 * s))),
                    min(box[n][1], float(v * math.exp(1.96 * s))))
                for n, v, s in zip(names, values, sd_log)}
    pinned = {}
    near = [f for f in found if f["cost"] <= 1.1 * best["cost"]]
    for i, n in enumerate(names):
        reasons = []
        if not best["converged"]:
            reasons.append(f"the best start stopped at max_evaluations = {max_evaluations} "
                           f"before converging")
        if not math.isfinite(sd_log[i]) or 1.96 * sd_log[i] > math.log(2.0):
            reasons.append("its 95 % interval spans more than a factor of 2")
        others = [names[j] for j in range(len(names))
                  if j != i and math.isfinite(corr[i, j]) and abs(corr[i, j]) > 0.95]
        if others:
            reasons.append(f"it correlates beyond 0.95 with {', '.join(others)}")
        spread = [f["values"][n] for f in found if f["cost"] <= 1.1 * best["cost"]]
        if len(spread) > 1 and max(spread) / min(spread) > math.exp(1.96 * sd_log[i]) * 1.05:
            reasons.append("starts of about the same cost end at different values")
        if np.isclose(fit["x"][i], lo[i], atol=1e-3) or np.isclose(fit["x"][i], hi[i],
                                                                   atol=1e-3):
            reasons.append("it sits at a bound")
        if not reasons and len(near) < 2:
            reasons.append(f"unchecked: no second start reached about the best cost "
                           f"({len(found)} start{'s' if len(found) > 1 else ''}), so the "
                           f"minimum's uniqueness is untested")
        pinned[n] = True if not reasons else "; ".join(reasons)
    identified = problem.params_at(fit["x"])
    results = simulate_runs(model, runs, controller, identified, checked, setup, inputs,
                            recording=recording)
    for f in found:
        f.pop("fit")
    return Identification(
        model=model, names=names, values=dict(zip(names, values.tolist())),
        start=dict(zip(names, np.exp(first).tolist())), std_error=std_error,
        interval=interval, correlation=corr, pinned=pinned, cost=float(best["cost"]),
        starts=found, params=identified, fit_runs=tuple(r.name for r in runs),
        comparisons=[compare_run(res, run) for res, run in zip(results, runs)],
        wall_time=time.perf_counter() - started)


def cross_validate(identification: Identification, runs: list[Run],
                   controller: DiscreteController, *, recording: list[Run] | None = None,
                   settings: Any = None, setup: RigSetup | None = None, inputs=LQG_INPUTS):
    """The identified model's predictions of ``runs`` (not fitted), as RunComparisons."""
    results = simulate_runs(identification.model, runs, controller, identification.params,
                            settings, setup, inputs, recording=recording)
    return [compare_run(res, run) for res, run in zip(results, runs)]
