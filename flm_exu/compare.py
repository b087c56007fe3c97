"""Several models on the same parameters and input, in one call.

>>> from flm_exu import LinkParams, BangBang, compare
>>> c = compare(["amm", "ancf"], LinkParams.from_preset("paper_table1"), BangBang(), 1.0)
>>> c.table()            # errors against the reference (ANCF), energy residual, wall time
>>> c.plot("compare.png")

In a notebook the :class:`Comparison` shows itself as its table.
"""

from __future__ import annotations

import html
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .drives import Drive
from .params import LinkParams
from .models.registry import get_model, simulate
from .results import SimulationResult, ValidityWarning

__all__ = ["compare", "Comparison", "TABLE_COLUMNS"]

#: Columns of :meth:`Comparison.table`, in order (the index is the run's label)
TABLE_COLUMNS = ("model", "success", "valid_until", "hub_angle_error", "tip_error",
                 "energy_residual", "wall_time", "setup_time", "message")


@dataclass
class Comparison:
    """The runs of :func:`compare` and how far each is from the reference.

    Attributes
    ----------
    results : dict of str to SimulationResult
        Label → result, in the order given (a run whose model raised has no entry: see
        ``failures``). The label is the model's name unless ``models`` was a mapping.
    reference : str
        The label of the reference run (``"reference"`` for a given result not among them).
    reference_result : SimulationResult
        The reference run.
    failures : dict of str to str
        Label → message of each run that raised an exception instead of returning a result.
    models : dict of str to str
        Label → model name, for every run asked for.
    """

    results: dict[str, SimulationResult]
    reference: str
    reference_result: SimulationResult
    failures: dict[str, str] = field(default_factory=dict)
    models: dict[str, str] = field(default_factory=dict)

    def table(self):
        """One row per run (index: its label), in the order given, as a pandas DataFrame.

        Columns
        -------
        model : str
            The model's registry name.
        success : bool
            The run succeeded (a failed run keeps its valid part in ``results``).
        valid_until : float
            The last time the run vouches for [s]: the end asked for when it succeeded,
            where its checks stopped it when it failed (NaN without a result).
        hub_angle_error : float
            max |θ − θ_ref| / max |θ_ref| [-] over the reference's output times that both
            runs vouch for (up to the smaller ``valid_until``; the run interpolated linearly
            onto them); 0 for the reference itself. For a failed run (or reference) it covers
            only that valid part: read it with ``valid_until``. NaN when the two valid parts
            do not overlap or the reference's θ is 0 throughout.
        tip_error : float
            max |v(L) − v_ref(L)| / max |v_ref(L)| [-] for the tip deflection, likewise.
        energy_residual : float
            The run's relative energy residual, max |residual| / max |input work| [-]
            (:attr:`SimulationResult.relative_energy_residual`; NaN without a result).
        wall_time : float
            Wall-clock time of the run itself [s] (NaN without a result), without its
            one-off setup.
        setup_time : float
            One-off setup within the run [s]: numba compilation, a CMS basis built (NaN
            without a result).
        message : str
            "" for a successful run, else why it failed (the model's message, or the exception
            it raised).
        """
        import pandas as pd

        ref = self.reference_result
        rows = {}
        labels = list(self.models) + ([self.reference] if self.reference not in self.models
                                      else [])
        for label in labels:
            result = self.results.get(label, ref if label == self.reference else None)
            model = self.models.get(label, ref.model)
            if result is None:
                rows[label] = dict(model=model, success=False, valid_until=np.nan,
                                   hub_angle_error=np.nan,
                                   tip_error=np.nan, energy_residual=np.nan,
                                   wall_time=np.nan, setup_time=np.nan,
                                   message=self.failures.get(label, ""))
                continue
            d_theta, d_tip = _errors(result, ref, label == self.reference)
            rows[label] = dict(model=model, success=bool(result.success),
                               valid_until=result.valid_until,
                               hub_angle_error=d_theta, tip_error=d_tip,
                               energy_residual=_relative_residual(result),
                               wall_time=float(result.wall_time),
                               setup_time=float(result.setup_time),
                               message="" if result.success else result.message)
        frame = pd.DataFrame.from_dict(rows, orient="index", columns=list(TABLE_COLUMNS))
        frame.index.name = "run"
        return frame.astype({"success": bool, "valid_until": float,
                             "hub_angle_error": float, "tip_error": float,
                             "energy_residual": float, "wall_time": float,
                             "setup_time": float})

    def plot(self, path: str | os.PathLike | None = None):
        """Overlaid hub angle, tip deflection and mechanical energy of every run (see
        :func:`flm_exu.figures.plot_comparison`); saved to ``path`` if given. Returns the
        Figure."""
        from .figures import plot_comparison

        runs = dict(self.results)
        if self.reference not in runs:
            runs[self.reference] = self.reference_result
        return plot_comparison(runs, path=path, reference=self.reference)

    def _repr_html_(self) -> str:
        table = self.table()
        shown = table.drop(columns="message")
        text = shown.to_html(float_format=lambda v: f"{v:.3g}", na_rep="—")
        lines = [f"<p><b>Comparison</b> of {len(table)} runs against <b>"
                 f"{html.escape(self.reference)}</b> (errors relative to the reference's peak)"
                 "</p>", text]
        for label, row in table.iterrows():
            if not row["success"]:
                lines.append(f"<p style=\"color:#b00\">{html.escape(str(label))} failed: "
                             f"{html.escape(str(row['message']))}</p>")
        return "\n".join(lines)

    def __repr__(self) -> str:
        ok = sum(bool(r.success) for r in self.results.values())
        return (f"Comparison({len(self.models)} runs, {ok} succeeded, reference="
                f"{self.reference!r})")


def _relative_residual(result: SimulationResult) -> float:
    return float(result.relative_energy_residual) if len(result.t) else float("nan")


def _errors(result: SimulationResult, ref: SimulationResult, same: bool) -> tuple[float, float]:
    """(max |Δθ|, max |Δtip|) relative to the reference's peaks, over the times both runs
    vouch for (a failed run's arrays end where its checks stopped it); NaN when undefined."""
    if same:
        return (0.0, 0.0) if len(ref.t) else (np.nan, np.nan)
    if len(result.t) < 2 or len(ref.t) < 2:
        return np.nan, np.nan
    t_ref = np.asarray(ref.t, float)
    inside = (t_ref >= result.t[0]) & (t_ref <= result.t[-1])   # no extrapolation
    if not inside.any():
        return np.nan, np.nan
    out = []
    for name in ("hub_angle", "tip_deflection"):
        reference = np.asarray(getattr(ref, name), float)
        peak = float(np.max(np.abs(reference)))
        mine = np.interp(t_ref[inside], result.t, np.asarray(getattr(result, name), float))
        worst = float(np.max(np.abs(mine - reference[inside])))
        out.append(worst / peak if peak > 0 else np.nan)
    return out[0], out[1]


def compare(models, params: LinkParams, drive: Drive, t_end: float,
            settings: Mapping[str, Any] | None = None,
            reference: str | SimulationResult = "ancf") -> Comparison:
    """Run several models on the same parameters and drive, and compare them.

    Parameters
    ----------
    models : sequence of str, or mapping of str to str
        Model names (``"amm"``, ``"cms"``, ``"ancf"``), each run once; or a mapping label →
        model name to run one model several times with different settings, e.g.
        ``{"amm 2 modes": "amm", "amm 8 modes": "amm"}``.
    params : LinkParams
    drive : Drive
    t_end : float
        End time of every run [s].
    settings : mapping, optional
        Label → settings of that run (a settings dataclass or a dict of changes, as
        :func:`flm_exu.simulate` takes); runs not named get their defaults.
    reference : str or SimulationResult
        The label of the run the others are measured against (default ``"ancf"``, the
        nonlinear FE model), or a result computed beforehand (labelled ``"reference"``).

    Returns
    -------
    Comparison

    Raises
    ------
    ValueError, TypeError
        Unknown model names, settings for a label not run, invalid settings, or a reference
        that is neither a run's label nor a SimulationResult: checked before anything runs.
        A run that fails, or raises while it runs, does not raise: it is marked failed in the
        table with its message.
    """
    if isinstance(models, str):
        models = [models]
    if isinstance(models, Mapping):
        labels = {str(k): v for k, v in models.items()}
    else:
        models = list(models)
        if len(set(models)) != len(models):
            raise ValueError(f"compare: models {models!r} name a model twice; give a mapping "
                             "label -> model name to run one model with several settings")
        labels = {name: name for name in models}
    if not labels:
        raise ValueError("compare: no models given")
    for label, name in labels.items():
        if not isinstance(name, str):
            raise TypeError(f"compare: model of run {label!r} must be a model name, got {name!r}")
        get_model(name)     # unknown names: ValueError listing the valid ones
    settings = dict(settings or {})
    unknown = [k for k in settings if k not in labels]
    if unknown:
        raise ValueError(f"compare: settings for {unknown!r}, which are not among the runs "
                         f"{list(labels)!r}")
    checked = {label: get_model(labels[label]).make_settings(value)   # fail before running
               for label, value in settings.items()}
    if isinstance(reference, SimulationResult):
        ref_label, given = "reference", reference
        if ref_label in labels:
            raise ValueError("compare: a run is labelled 'reference', the name of a given "
                             "reference result; label it otherwise")
    elif isinstance(reference, str):
        if reference not in labels:
            raise ValueError(f"compare: reference {reference!r} is not one of the runs "
                             f"{list(labels)!r}; name one of them, or pass a SimulationResult")
        ref_label, given = reference, None
    else:
        raise TypeError(f"compare: reference must be a run's label or a SimulationResult, got "
                        f"{type(reference).__name__}")

    results: dict[str, SimulationResult] = {}
    failures: dict[str, str] = {}
    for label, name in labels.items():
        try:
            with warnings.catch_warnings():     # the table reports a failed run itself
                warnings.simplefilter("ignore", ValidityWarning)
                results[label] = simulate(name, params, drive, t_end, checked.get(label))
        except Exception as exc:    # a model that cannot run is one row of the table
            failures[label] = f"{type(exc).__name__}: {exc}"
    if given is None:
        if ref_label in failures:
            ref = _failed_placeholder(labels[ref_label], failures[ref_label])
        else:
            ref = results[ref_label]
    else:
        ref = given
    return Comparison(results=results, reference=ref_label, reference_result=ref,
                      failures=failures, models=labels)


def _failed_placeholder(model: str, message: str) -> SimulationResult:
    """An empty failed result standing for a reference whose model raised."""
    from .results import EnergyRecord

    empty = np.zeros(0)
    return SimulationResult(model=model, t=empty, hub_angle=empty, hub_rate=empty,
                            rotor_angle=empty, tip_deflection=empty,
                            tip_position=np.zeros((0, 2)), hub_torque=empty,
                            energy=EnergyRecord(empty, empty, empty, empty, empty),
                            success=False, message=message)
