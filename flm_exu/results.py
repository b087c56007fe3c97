"""The one result type every model returns, its energy record, and their storage.

A :class:`SimulationResult` holds time histories in SI units sampled at the model's output
times, the energy record, and what produced it (model name, parameters, drive, settings,
versions). It saves to a single ``.npz`` file with its metadata as JSON inside, loads back,
and turns into a pandas DataFrame.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from .params import LinkParams

__all__ = ["EnergyRecord", "SimulationResult", "SimulationError", "package_versions"]

FORMAT_VERSION = 1


class SimulationError(RuntimeError):
    """A model could not produce a valid result; the message says what to change."""


def package_versions() -> dict[str, str]:
    """Versions that determine a result: flm_exu, exudyn, numpy, scipy (``"-"`` if absent)."""
    return dict(_versions())


@lru_cache(maxsize=1)
def _versions() -> tuple:
    out = {}
    for name in ("flm_exu", "exudyn", "numpy", "scipy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "-"
    return tuple(out.items())


@dataclass
class EnergyRecord:
    """Energy histories [J], sampled at the result's times.

    Attributes
    ----------
    kinetic : ndarray
        Kinetic energy of all bodies (rotor, hub, link, payload).
    strain : ndarray
        Elastic strain energy of the link.
    joint : ndarray
        Energy stored in the joint spring (zero for a rigid joint).
    dissipated : ndarray
        Energy dissipated so far by friction, bearing damping and structural damping.
    input_work : ndarray
        Work done so far by the drive, ∫ u α̇ dt (∫ τ_hub θ̇ dt for a prescribed motion).
    """

    kinetic: np.ndarray
    strain: np.ndarray
    joint: np.ndarray
    dissipated: np.ndarray
    input_work: np.ndarray

    FIELDS = ("kinetic", "strain", "joint", "dissipated", "input_work")

    @property
    def mechanical(self) -> np.ndarray:
        """Kinetic + strain + joint energy [J]."""
        return self.kinetic + self.strain + self.joint

    @property
    def residual(self) -> np.ndarray:
        """input_work − (kinetic + strain + joint + dissipated) [J]; zero for exact dynamics."""
        return self.input_work - (self.mechanical + self.dissipated)


@dataclass
class SimulationResult:
    """Time histories of one simulation, SI units.

    Attributes
    ----------
    model : str
        Registry name of the model (``"amm"``, ``"cms"``, ``"ancf"``).
    t : ndarray
        Output times [s].
    hub_angle, hub_rate : ndarray
        Hub angle θ [rad] and rate θ̇ [rad/s].
    rotor_angle : ndarray
        Motor rotor angle α [rad] (motor side of the gearbox: G × output angle).
    tip_deflection : ndarray
        Transverse displacement of the tip in the frame that turns with the hub [m].
    tip_position : ndarray
        (N, 2) tip position in the inertial frame [m].
    hub_torque : ndarray
        Torque the drive applied to the hub [N m]: through the joint spring, through the rigid
        joint, or by the constraint of a prescribed motion.
    energy : EnergyRecord
        Energy histories [J].
    success : bool
        False when the run failed; ``message`` then says why and what to change, and the
        arrays hold the valid part of the run before the failure.
    message : str
        Solver summary or failure reason.
    wall_time : float
        Wall-clock time of the solve [s].
    params : LinkParams
        The physical parameters.
    settings : object
        The model's numerical settings (a dataclass; a dict after :meth:`load`).
    drive : dict
        The drive as ``Drive.to_dict()``.
    stats : dict
        Solver counters (steps, Newton iterations, …).
    extra : dict of ndarray
        Model-specific histories (modal coordinates, …), same length as ``t``.
    """

    model: str
    t: np.ndarray
    hub_angle: np.ndarray
    hub_rate: np.ndarray
    rotor_angle: np.ndarray
    tip_deflection: np.ndarray
    tip_position: np.ndarray
    hub_torque: np.ndarray
    energy: EnergyRecord
    success: bool = True
    message: str = ""
    wall_time: float = 0.0
    params: LinkParams | None = None
    settings: Any = None
    drive: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    versions: dict = field(default_factory=package_versions)

    SERIES = ("t", "hub_angle", "hub_rate", "rotor_angle", "tip_deflection", "hub_torque")

    # ------------------------------------------------------------------ derived values
    @property
    def energy_residual(self) -> np.ndarray:
        """input_work − (kinetic + strain + joint + dissipated) [J]."""
        return self.energy.residual

    @property
    def relative_energy_residual(self) -> float:
        """max |energy_residual| / max |input_work| over the run [-] (0 without input)."""
        scale = float(np.max(np.abs(self.energy.input_work), initial=0.0))
        peak = float(np.max(np.abs(self.energy_residual), initial=0.0))
        return peak / scale if scale > 0 else peak

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        span = float(self.t[-1] - self.t[0]) if len(self.t) else 0.0
        return span / self.wall_time if self.wall_time > 0 else float("inf")

    def check(self) -> "SimulationResult":
        """Return self, or raise :class:`SimulationError` if the run failed."""
        if not self.success:
            raise SimulationError(f"{self.model}: {self.message}")
        return self

    def __repr__(self) -> str:
        status = "ok" if self.success else "FAILED"
        span = f"{self.t[0]:g}..{self.t[-1]:g} s" if len(self.t) else "empty"
        return (f"SimulationResult(model={self.model!r}, {status}, t={span}, "
                f"{len(self.t)} samples, wall_time={self.wall_time:.3g} s)")

    # ------------------------------------------------------------------ conversion & I/O
    def to_dataframe(self):
        """All histories as a pandas DataFrame indexed by time [s]."""
        import pandas as pd

        data = {name: getattr(self, name) for name in self.SERIES[1:]}
        data["tip_x"], data["tip_y"] = self.tip_position[:, 0], self.tip_position[:, 1]
        for name in EnergyRecord.FIELDS:
            data[f"energy_{name}"] = getattr(self.energy, name)
        data["energy_residual"] = self.energy_residual
        for name, values in self.extra.items():
            values = np.asarray(values)
            if values.ndim == 1:
                data[name] = values
            else:
                for j in range(values.shape[1]):
                    data[f"{name}_{j + 1}"] = values[:, j]
        return pd.DataFrame(data, index=pd.Index(self.t, name="t"))

    def metadata(self) -> dict[str, Any]:
        """JSON-serialisable description of the run (everything but the arrays)."""
        settings = self.settings
        if dataclasses.is_dataclass(settings) and not isinstance(settings, type):
            settings = dataclasses.asdict(settings)
        return {"format": FORMAT_VERSION, "model": self.model, "success": self.success,
                "message": self.message, "wall_time": self.wall_time,
                "params": self.params.to_dict() if self.params is not None else None,
                "settings": settings, "drive": self.drive, "stats": self.stats,
                "versions": self.versions}

    def save(self, path: str | os.PathLike) -> Path:
        """Write to one ``.npz`` file (atomically: a half-written file is never left behind)."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        arrays = {name: np.asarray(getattr(self, name)) for name in self.SERIES}
        arrays["tip_position"] = np.asarray(self.tip_position)
        for name in EnergyRecord.FIELDS:
            arrays[f"energy.{name}"] = np.asarray(getattr(self.energy, name))
        for name, values in self.extra.items():
            arrays[f"extra.{name}"] = np.asarray(values)
        arrays["metadata"] = np.array(json.dumps(self.metadata(), default=_json_default))
        save_npz_atomic(path, arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SimulationResult":
        """Read a file written by :meth:`save`."""
        with np.load(Path(path), allow_pickle=False) as data:
            meta = json.loads(str(data["metadata"]))
            if meta.get("format") != FORMAT_VERSION:
                raise ValueError(f"{path}: result format {meta.get('format')!r}, "
                                 f"expected {FORMAT_VERSION}")
            series = {name: data[name] for name in cls.SERIES}
            energy = EnergyRecord(**{n: data[f"energy.{n}"] for n in EnergyRecord.FIELDS})
            extra = {k[6:]: data[k] for k in data.files if k.startswith("extra.")}
            tip_position = data["tip_position"]
        params = LinkParams.from_dict(meta["params"]) if meta["params"] else None
        return cls(model=meta["model"], tip_position=tip_position, energy=energy,
                   success=meta["success"], message=meta["message"],
                   wall_time=meta["wall_time"], params=params, settings=meta["settings"],
                   drive=meta["drive"], stats=meta["stats"], extra=extra,
                   versions=meta["versions"], **series)

    def plot(self, path: str | os.PathLike | None = None, **kwargs):
        """Plot the main histories (see :func:`flm_exu.figures.plot_result`)."""
        from .figures import plot_result

        return plot_result(self, path=path, **kwargs)


def save_npz_atomic(path: str | os.PathLike, arrays: dict) -> None:
    """``np.savez`` to a temporary file in the same folder, then a rename: a reader never sees
    a half-written file, and an interrupted write leaves nothing behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.stem + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
