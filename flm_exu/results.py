"""The one result type every model returns, its energy record, and their storage.

A :class:`SimulationResult` holds time histories in SI units sampled at the model's output
times, the energy record, and what produced it (model name, parameters, drive, settings,
versions). It saves to a single ``.npz`` file with its metadata as JSON inside, loads back,
and turns into a pandas DataFrame.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import stat
import textwrap
import zipfile
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ._files import atomic_file, check_npz_sizes
from .params import LinkParams

__all__ = ["Coverage", "EnergyRecord", "OutputNotVouched", "SimulationResult",
           "SimulationError", "ValidityWarning",
           "ResultFileError",
           "load_result_and_metadata", "package_versions", "default_stations",
           "result_file_path"]

FORMAT_VERSION = 1


def default_stations(length: float, n: int = 21) -> np.ndarray:
    """``n`` equally spaced stations along a link of ``length`` [m], clamp (0) and tip (L)
    included: the positions at which a model reports ``SimulationResult.deflection``.

    The default 21 stations (20 intervals) resolve the first four modes' shapes to the eye
    and cost 21 floats a sample; ``n`` ≥ 2.
    """
    from . import _checks

    length = _checks.real("default_stations", "length", length, low=0.0, low_open=True,
                          unit="m")
    n = _checks.integer("default_stations", "n", n, low=2)
    return np.linspace(0.0, length, n)


class ValidityWarning(UserWarning):
    """Issued by :func:`flm_exu.simulate` when a run fails its validity checks.

    The result is still returned (``success`` False, the arrays cut where the model stops
    vouching for them), so that a failed run cannot pass unnoticed in a notebook or a script
    that does not look at ``success``. Silence it where failures are expected and handled:
    ``warnings.simplefilter("ignore", flm_exu.ValidityWarning)``.
    """


class SimulationError(RuntimeError):
    """A model could not produce a valid result; the message says what to change."""


class OutputNotVouched(SimulationError):
    """An output of a result that no check of its run vouches for
    (:meth:`SimulationResult.check` with an output name); the message says why and what to
    do instead."""


class ResultFileError(ValueError):
    """A result file cannot be used: missing, unreadable, damaged, foreign or inconsistent.

    The message starts with the file's path and says what is wrong.
    """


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
        """input_work − (mechanical − mechanical(0) + dissipated) [J]; zero for exact
        dynamics (a run from rest has mechanical(0) = 0)."""
        mechanical = self.mechanical
        start = mechanical[0] if len(mechanical) else 0.0
        return self.input_work - (mechanical - start + self.dissipated)

    def scale(self, cut: int | None = None) -> float:
        """The energy the residual is measured against [J]: the initial mechanical energy
        plus the peak |input work| (over the first ``cut`` samples; all by default)."""
        work = np.abs(np.asarray(self.input_work)[:cut])
        start = float(self.mechanical[0]) if len(self.kinetic) else 0.0
        return abs(start) + float(np.max(work, initial=0.0))


class Coverage(NamedTuple):
    """Whether a result's checks vouch for one of its outputs (:attr:`SimulationResult.
    coverage`).

    Attributes
    ----------
    vouched : bool
        True when the checks vouch for the output over the result's returned part.
    by : str
        The checks whose estimates decided (comma-separated), or "the run's checks".
    estimate : float or None
        The largest estimated error of the output relative to its peak [-]; None if none.
    bound : float or None
        The bound that estimate is held to [-].
    note : str
        Why the output is not vouched for, and what would vouch for it ("" when it is).
    """

    vouched: bool
    by: str
    estimate: float | None
    bound: float | None
    note: str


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
        Wall-clock time of the run itself [s]: the solve and the model's checks, without
        the one-off costs in ``setup_time`` (numba compilation or loading its cache, a CMS
        mode basis built for this run), which a second identical run does not pay.
    setup_time : float
        Wall-clock time of those one-off costs within the call [s] (0 when there were none;
        nan for a result file written before it was recorded, whose ``wall_time`` may
        include them).
    params : LinkParams
        The physical parameters.
    settings : object
        The model's numerical settings (a dataclass; a dict after :meth:`load`).
    drive : dict
        The drive as ``Drive.to_dict()``.
    stats : dict
        Solver counters (steps, Newton iterations, …). The Exudyn models' ``dt`` [s] is their
        fixed step and ``last_step`` [s] the length of a last, shorter step that ends a run
        at a t_end off that step's grid (0.0 when t_end is a whole number of steps; the
        message then says "the last one … s to end at t_end").
    extra : dict of ndarray
        Model-specific histories (modal coordinates, …), same length as ``t``.
    stations : ndarray or None
        (n_x,) positions along the undeformed link at which ``deflection`` is given [m],
        increasing, from the clamp (0) to the tip (L) (see :func:`default_stations`). None
        when the model does not give the link's shape.
    deflection : ndarray or None
        (n_t, n_x) transverse displacement of the link at ``stations`` [m], in the frame
        turning with the hub, + in the sense of positive hub rotation (as ``tip_deflection``,
        which equals its last column; its first column, the clamp, is 0). None with
        ``stations``.
    root_strain : ndarray or None
        (n_t,) bending strain at the clamp's surface [-]: (thickness/2) · κ(0), + in tension
        on the trailing (−) surface (:data:`flm_exu.outputs.OUTPUTS`). None if not given.
    tip_acceleration : ndarray or None
        (n_t,) tip acceleration along the deformed link's normal at the tip [m/s²], + in the
        positive sense: what a one-axis accelerometer on the tip reads
        (:data:`flm_exu.outputs.OUTPUTS`). None if not given.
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
    stations: np.ndarray | None = None
    deflection: np.ndarray | None = None
    root_strain: np.ndarray | None = None
    tip_acceleration: np.ndarray | None = None
    setup_time: float = 0.0

    SERIES = ("t", "hub_angle", "hub_rate", "rotor_angle", "tip_deflection", "hub_torque")
    #: Outputs every check of a run looks at (the hub, the rotor, the tip and the link's
    #: shape): vouched for over the returned part (:attr:`coverage`)
    VOUCHED_WITH_RUN = ("hub_angle", "hub_rate", "rotor_angle", "tip_deflection",
                        "tip_position", "deflection")
    #: Outputs vouched for only where the run's companion checks estimated their own error
    #: within the checks' bounds (:attr:`coverage`)
    VOUCHED_BY_CHECKS = ("root_strain", "tip_acceleration", "hub_torque")
    #: Optional (n_t,) sensor histories (None when a model does not give them)
    SENSORS = ("root_strain", "tip_acceleration")
    #: Optional fields beside SERIES, saved when given: the link's shape and the sensors
    OPTIONAL = ("stations", "deflection") + SENSORS

    def __post_init__(self) -> None:
        problem = _optional_shape_problem({name: getattr(self, name) for name in self.OPTIONAL},
                                          len(np.asarray(self.t)))
        if problem:
            raise ValueError(f"SimulationResult: {problem}")
        for name in self.OPTIONAL:
            if getattr(self, name) is not None:
                setattr(self, name, np.asarray(getattr(self, name), dtype=float))

    # ------------------------------------------------------------------ derived values
    @property
    def energy_residual(self) -> np.ndarray:
        """input_work − (kinetic + strain + joint + dissipated) [J]."""
        return self.energy.residual

    @property
    def relative_energy_residual(self) -> float:
        """max |energy_residual| / (initial mechanical energy + max |input_work|) over the
        run [-] (0 without input from rest)."""
        scale = self.energy.scale()
        peak = float(np.max(np.abs(self.energy_residual), initial=0.0))
        return peak / scale if scale > 0 else peak

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        span = float(self.t[-1] - self.t[0]) if len(self.t) else 0.0
        return span / self.wall_time if self.wall_time > 0 else float("inf")

    def check(self, *outputs: str) -> "SimulationResult":
        """Return self, or raise if the run failed or an output named is not vouched for.

        Parameters
        ----------
        *outputs : str
            Outputs to be vouched for: fields of :attr:`coverage` (``"root_strain"``,
            ``"hub_torque"``, ...) or derived outputs of :data:`flm_exu.outputs.OUTPUTS`
            (``"deflection_angle"`` is vouched for with ``root_strain``). None named: the run
            only.

        Raises
        ------
        SimulationError
            The run failed (its message says why and what to change).
        OutputNotVouched
            A named output is not vouched for by the run's checks (the message says why,
            and what would vouch for it).
        ValueError
            A name that is not an output of the result (the message lists those it has).
        """
        if not self.success:
            raise SimulationError(f"{self.model}: {self.message}")
        coverage = self.coverage
        for output in outputs:
            for name in sorted(self._ingredients(output)):
                entry = coverage.get(name)
                if entry is None:
                    raise ValueError(f"{self.model}: {output!r} is not an output of this "
                                     f"result; it has {', '.join(coverage)}")
                if not entry.vouched:
                    via = f" (through {name})" if name != output else ""
                    raise OutputNotVouched(f"{self.model}: {output}{via} is not vouched for: "
                                           f"{entry.note}")
        return self

    def _ingredients(self, output: str) -> frozenset:
        from .outputs import OUTPUT_INFO, measured_ingredients

        if output in OUTPUT_INFO and self.params is not None:
            return measured_ingredients(output, self.params)
        return frozenset((output,))

    @property
    def coverage(self) -> dict[str, "Coverage"]:
        """Which outputs the run's checks vouch for: output name -> :class:`Coverage`.

        :data:`VOUCHED_WITH_RUN` are vouched for with the run (over its returned part);
        :data:`VOUCHED_BY_CHECKS` only where the run's companion checks estimated their error
        within the checks' bounds (:func:`flm_exu.checks.validity.finalize` decides; a
        result written before version 0.6 says "not recorded"). Read one through
        :meth:`check`.
        """
        recorded = self.stats.get("coverage")
        if not isinstance(recorded, dict):
            note = "not recorded (a result written before the coverage was)"
            return {name: Coverage(False, "", None, None, note)
                    for name in self.VOUCHED_WITH_RUN + self.VOUCHED_BY_CHECKS
                    if name != "deflection" or self.deflection is not None}
        out = {}
        for name, entry in recorded.items():
            entry = entry if isinstance(entry, dict) else {}
            estimate, bound = entry.get("estimate"), entry.get("bound")
            out[str(name)] = Coverage(
                bool(entry.get("vouched", False)), str(entry.get("by", "")),
                None if estimate is None else float(estimate),
                None if bound is None else float(bound), str(entry.get("note", "")))
        return out

    @property
    def vouched(self) -> tuple[str, ...]:
        """The outputs the run's checks vouch for (see :attr:`coverage`)."""
        return tuple(name for name, entry in self.coverage.items() if entry.vouched)

    @property
    def valid_until(self) -> float:
        """The last time the model vouches for [s]: ``t[-1]``, which for a failed run is
        where its checks stopped (before the end asked for); NaN for an empty result."""
        return float(self.t[-1]) if len(self.t) else float("nan")

    def __repr__(self) -> str:
        span = f"{self.t[0]:g}..{self.t[-1]:g} s" if len(self.t) else "empty"
        if self.success:
            status = "ok"
        else:
            first = self.message.split(";")[0].split(". ")[0]
            status = (f"FAILED, valid until {self.valid_until:g} s: "
                      f"{textwrap.shorten(first, 120)}")
        recorded = isinstance(self.stats.get("coverage"), dict)
        unvouched = [name for name, entry in self.coverage.items()
                     if not entry.vouched and recorded]
        status += f", not vouched: {', '.join(unvouched)}" if unvouched else ""
        return (f"SimulationResult(model={self.model!r}, {status}, t={span}, "
                f"{len(self.t)} samples, wall_time={self.wall_time:.3g} s)")

    # ------------------------------------------------------------------ conversion & I/O
    def to_dataframe(self):
        """All histories as a pandas DataFrame indexed by time [s].

        The sensors (``root_strain``, ``tip_acceleration``) are columns when given; the
        link's shape ``deflection`` is not (it is a 2-D field: see :attr:`deflection`).
        """
        import pandas as pd

        data = {name: getattr(self, name) for name in self.SERIES[1:]}
        data["tip_x"], data["tip_y"] = self.tip_position[:, 0], self.tip_position[:, 1]
        for name in EnergyRecord.FIELDS:
            data[f"energy_{name}"] = getattr(self.energy, name)
        data["energy_residual"] = self.energy_residual
        for name in self.SENSORS:
            if getattr(self, name) is not None:
                data[name] = getattr(self, name)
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
                "setup_time": self.setup_time,
                "params": self.params.to_dict() if self.params is not None else None,
                "settings": settings, "drive": self.drive, "stats": self.stats,
                "versions": self.versions}

    def save(self, path: str | os.PathLike, *, annotations: dict | None = None) -> Path:
        """Write to one ``.npz`` file (atomically: a half-written file is never left behind);
        returns its path.

        ``.npz`` is appended unless the name ends in it: ``"sv/case_m0.05"`` writes
        ``sv/case_m0.05.npz`` (see :func:`result_file_path`); :meth:`load` of the same name
        reads it back. A folder is refused (``IsADirectoryError``).

        ``annotations`` (JSON-serialisable) are stored beside the metadata, e.g. the study
        case a cached result belongs to; :func:`load_result_and_metadata` returns them.
        """
        path = result_file_path(path)
        arrays = {name: np.asarray(getattr(self, name)) for name in self.SERIES}
        arrays["tip_position"] = np.asarray(self.tip_position)
        for name in EnergyRecord.FIELDS:
            arrays[f"energy.{name}"] = np.asarray(getattr(self.energy, name))
        for name, values in self.extra.items():
            arrays[f"extra.{name}"] = np.asarray(values)
        for name in self.OPTIONAL:
            if getattr(self, name) is not None:
                arrays[name] = np.asarray(getattr(self, name))
        meta = self.metadata()
        if annotations is not None:
            meta["annotations"] = annotations
        arrays["metadata"] = np.array(json.dumps(meta, default=_json_default))
        save_npz_atomic(path, arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SimulationResult":
        """Read a file written by :meth:`save`, checking its content.

        ``path`` is what was given to :meth:`save`: ``load("run")`` reads ``run.npz``
        (a file of the very name given is read only if there is no such ``.npz``).

        Raises
        ------
        ResultFileError
            The file is missing, unreadable, truncated, not an ``.npz``, an ``.npz`` that is
            not a result of this package, of another format version, or holds inconsistent
            data (arrays of different lengths, invalid parameters); the message names the
            file and what is wrong.
        """
        return load_result_and_metadata(path)[0]

    def plot(self, path: str | os.PathLike | None = None, **kwargs):
        """Plot the main histories (see :func:`flm_exu.figures.plot_result`)."""
        from .figures import plot_result

        return plot_result(self, path=path, **kwargs)

    def animate(self, path: str | os.PathLike | None = None, *, scale: float | None = None,
                fps: float = 20.0, **kwargs):
        """Animate the link moving in the plane (see :func:`flm_exu.figures.animate_result`):
        written to ``path`` (``.gif``, ``.mp4``, ``.html`` by suffix), or, with no path, an
        object a notebook shows as an HTML player."""
        from .figures import animate_result

        return animate_result(self, path, scale=scale, fps=fps, **kwargs)

    def plot_shapes(self, times, path: str | os.PathLike | None = None, **kwargs):
        """Plot the link's deflection along its length at ``times`` [s] (see
        :func:`flm_exu.figures.plot_shapes`)."""
        from .figures import plot_shapes

        return plot_shapes(self, times, path=path, **kwargs)


def result_file_path(path: str | os.PathLike) -> Path:
    """The file :meth:`SimulationResult.save` writes for ``path``: ``path`` with ``.npz``
    appended unless its name already ends in ``.npz`` (``"case_m0.05"`` ->
    ``case_m0.05.npz``, ``"run.v2"`` -> ``run.v2.npz``; everything after a dot is kept).

    Raises
    ------
    IsADirectoryError
        ``path`` (or the ``.npz`` name made from it) is an existing folder, ends in a path
        separator, or is empty: a result is one file, give its name.
    """
    text = os.fspath(path)
    if isinstance(text, bytes):
        text = os.fsdecode(text)
    given = Path(text)
    if not text or text.endswith(("/", os.sep)) or given.is_dir():
        raise IsADirectoryError(f"result path {text!r} is a folder; give a file name (e.g. "
                                f"{str(given / 'result.npz')!r})")
    target = given if given.name.endswith(".npz") else given.with_name(given.name + ".npz")
    if target.is_dir():
        raise IsADirectoryError(f"result path {text!r}: {str(target)!r} is a folder; give "
                                "another file name")
    return target


def save_npz_atomic(path: str | os.PathLike, arrays: dict) -> None:
    """``np.savez`` to a temporary file in the same folder, then a rename: a reader never sees
    a half-written file, and an interrupted write leaves nothing behind.

    The file gets the permissions an ordinary ``open()`` would give it (``0o666`` less the
    umask), not the ``0o600`` of :func:`tempfile.mkstemp`: on a shared cache folder the other
    users can read it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as fh:
        np.savez(fh, **arrays)


# ------------------------------------------------------------------------- checked loading
_NPZ_MAGIC = b"PK\x03\x04"
_NPY_MAGIC = b"\x93NUMPY"


def load_result_and_metadata(path: str | os.PathLike) -> tuple["SimulationResult", dict]:
    """Read and check a result file; return the result and its stored metadata (with the
    ``annotations`` given to :meth:`SimulationResult.save`, if any).

    Nothing is unpickled (``allow_pickle=False``). Every problem raises
    :class:`ResultFileError` naming the file.
    """
    try:
        path = Path(path)
        if path.name and not path.name.endswith(".npz"):
            # the name given to save(), which appends .npz: read what it wrote
            written = path.with_name(path.name + ".npz")
            if written.is_file():
                path = written
    except (TypeError, ValueError, OSError) as exc:    # bytes, NUL, a name too long
        raise ResultFileError(f"{path!r}: not a usable result file path ({exc})") from None

    def fail(what: str) -> ResultFileError:
        return ResultFileError(f"{path}: {what}")

    try:
        if path.exists() and not stat.S_ISREG(path.stat().st_mode) and not path.is_dir():
            # a FIFO or a device would block the read for ever
            raise fail("not a regular file (a FIFO, socket or device): not a result file")
        with open(path, "rb") as fh:
            head = fh.read(8)
        size = path.stat().st_size
    except FileNotFoundError:
        also = "" if not path.name or path.name.endswith(".npz") else f" (nor {path.name}.npz)"
        raise fail(f"no such file{also}") from None
    except IsADirectoryError:
        raise fail("is a folder, not a result file") from None
    except ResultFileError:
        raise
    except (OSError, ValueError) as exc:
        raise fail(f"cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    if size == 0:
        raise fail("empty file (0 bytes): not a result file; an interrupted copy?")
    if head.startswith(_NPY_MAGIC):
        raise fail("a single .npy array, not an .npz result file written by "
                   "SimulationResult.save")
    if not head.startswith(_NPZ_MAGIC):
        raise fail(f"not an .npz file (it starts with {head[:8]!r}); result files are "
                   "written by SimulationResult.save")
    try:
        _check_sizes(path, size, fail)     # before anything is decompressed
        with np.load(path, allow_pickle=False) as data:
            names = list(data.files)       # in the order saved (extra's columns keep it)
            if "metadata" not in names:
                raise fail("an .npz file but not a flm_exu result: it has no 'metadata' "
                           f"entry (it holds {_listing(names)})")
            arrays = {name: data[name] for name in names}
        meta = _checked_metadata(arrays.pop("metadata"), fail)
        result = _result_from_arrays(arrays, meta, fail)
        _check_contract(result, meta, fail)
    except ResultFileError:
        raise
    except (zipfile.BadZipFile, EOFError, zlib.error, OSError) as exc:
        raise fail(f"truncated or damaged .npz file ({type(exc).__name__}: {exc})") from None
    except MemoryError:
        raise fail("too large to load into memory") from None
    except Exception as exc:    # noqa: BLE001 - a crafted file must never be an internal error
        # an entry that would need pickle (object arrays), raw bytes where a text belongs,
        # nesting deep enough for a RecursionError, numbers beyond a double, ...
        raise fail(f"not a usable result file ({type(exc).__name__}: "
                   f"{textwrap.shorten(str(exc), 200)})") from None
    return result, meta


#: Limits of a result file, checked from the zip directory before anything is decompressed:
#: a file may hold at most this many bytes of arrays in all, or, beyond SMALL_FILE_BYTES of
#: them, a compression ratio no real result reaches (float histories compress about 1.1-3x;
#: a history of zeros about 1000x: a "zip bomb" of 1 GB in 1.2 MB was accepted before).
MAX_RESULT_BYTES = 2 << 30
SMALL_FILE_BYTES = 64 << 20
MAX_COMPRESSION_RATIO = 50.0


def _check_sizes(path: Path, size: int, fail) -> None:
    """:func:`flm_exu._files.check_npz_sizes` with a result file's limits, as a
    :class:`ResultFileError`."""
    try:
        check_npz_sizes(path, max_bytes=MAX_RESULT_BYTES, small_bytes=SMALL_FILE_BYTES,
                        max_ratio=MAX_COMPRESSION_RATIO)
    except ValueError as exc:
        raise fail(str(exc)) from None


def _check_contract(result: "SimulationResult", meta: dict, fail) -> None:
    """A loaded result passes what a computed one passed: every value finite, the energy
    balance and the deflection limit of its own settings (when it says it succeeded)."""
    named = {name: getattr(result, name) for name in SimulationResult.SERIES}
    named["tip_position"] = result.tip_position
    named.update({f"energy.{k}": getattr(result.energy, k) for k in EnergyRecord.FIELDS})
    named.update({n: getattr(result, n) for n in SimulationResult.OPTIONAL
                  if getattr(result, n) is not None})
    named.update({f"extra.{k}": v for k, v in result.extra.items()})
    for name, values in named.items():
        values = np.asarray(values)
        if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            # the models return only the finite part of a run, failed or not
            raise fail(f"array {name!r} holds non-finite values: no model returns those")
    if not result.success:
        return
    settings = meta.get("settings") or {}
    limit = settings.get("max_energy_residual") if isinstance(settings, dict) else None
    if isinstance(limit, (int, float)) and not isinstance(limit, bool) and \
            result.relative_energy_residual > limit:
        raise fail(f"it says success, but its energy residual "
                   f"{result.relative_energy_residual:.3g} exceeds its own "
                   f"max_energy_residual = {limit:g}")
    bound = settings.get("max_deflection") if isinstance(settings, dict) else None
    if isinstance(bound, (int, float)) and not isinstance(bound, bool) and \
            result.params is not None and len(result.t):
        peak = float(np.max(np.abs(result.tip_deflection)))
        if peak > bound * result.params.length * (1 + 1e-9):
            raise fail(f"it says success, but its tip deflection {peak:.4g} m exceeds its own "
                       f"max_deflection = {bound:g} L")


def _listing(names) -> str:
    names = sorted(names)
    shown = ", ".join(repr(n) for n in names[:8])
    return (shown + (f", ... ({len(names)} entries)" if len(names) > 8 else "")) or "nothing"


_META_TYPES = {"model": str, "success": bool, "message": str, "wall_time": (int, float),
               "params": (dict, type(None)), "settings": (dict, type(None)), "drive": dict,
               "stats": dict, "versions": dict}


def _checked_metadata(raw: np.ndarray, fail) -> dict:
    if raw.dtype.kind not in "US" or raw.ndim != 0:
        raise fail(f"its 'metadata' entry is not a text (dtype {raw.dtype}, shape {raw.shape}):"
                   " not a flm_exu result file")
    try:
        meta = json.loads(str(raw), object_pairs_hook=_unique_keys)
    except ValueError as exc:
        raise fail(f"its 'metadata' entry is not JSON ({exc}): not a flm_exu result file"
                   ) from None
    if not isinstance(meta, dict) or "format" not in meta:
        raise fail("its 'metadata' has no format version: not a flm_exu result file")
    if meta["format"] != FORMAT_VERSION:
        raise fail(f"result format version {meta['format']!r}; this flm_exu reads version "
                   f"{FORMAT_VERSION} (re-run the simulation to write it again)")
    missing = [k for k in _META_TYPES if k not in meta]
    if missing:
        raise fail(f"its metadata lacks {', '.join(missing)}")
    for key, types in _META_TYPES.items():
        if not isinstance(meta[key], types) or (key == "wall_time"
                                                and isinstance(meta[key], bool)):
            raise fail(f"metadata field {key!r} has the wrong type "
                       f"({type(meta[key]).__name__})")
    if not (math.isfinite(meta["wall_time"]) and 0.0 <= meta["wall_time"] < 1e9):
        raise fail(f"metadata field 'wall_time' = {meta['wall_time']!r} is not a duration "
                   f"[s] (finite, >= 0)")
    return meta


def _unique_keys(pairs: list) -> dict:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise ValueError(f"a key given twice: {sorted({k for k in keys if keys.count(k) > 1})}")
    return dict(pairs)



def _result_from_arrays(arrays: dict, meta: dict, fail) -> "SimulationResult":
    required = list(SimulationResult.SERIES) + ["tip_position"] + [
        f"energy.{n}" for n in EnergyRecord.FIELDS]
    missing = [name for name in required if name not in arrays]
    if missing:
        raise fail(f"missing arrays {', '.join(missing)}")
    unknown = [name for name in arrays if name not in required
               and name not in SimulationResult.OPTIONAL and not name.startswith("extra.")]
    if unknown:
        raise fail(f"unexpected entries {_listing(unknown)}: not a result of this format")
    for name, values in arrays.items():
        # the models write native float64 histories (an extra may hold flags or counts):
        # anything else is not theirs, and a narrow type would be upcast 8x in memory
        if name.startswith("extra."):
            ok = values.dtype.kind in "biu" or values.dtype == np.float64
        else:
            ok = values.dtype == np.float64
        if not ok:
            raise fail(f"array {name!r} has dtype {values.dtype}; a result's histories are "
                       f"native float64 (not numeric as this package writes them)")
    t = arrays["t"]
    if t.ndim != 1:
        raise fail(f"'t' must be 1-D, has shape {t.shape}")
    n = t.shape[0]
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0) or (n and t[0] != 0.0):
        raise fail("'t' must be finite, start at 0 and increase strictly (every run starts "
                   "at rest at t = 0)")
    for name in required:
        values = arrays[name]
        want = (n, 2) if name == "tip_position" else (n,)
        if values.shape != want:
            raise fail(f"array {name!r} has shape {values.shape}, expected {want} "
                       f"(as many samples as t: {n})")
    for name, values in arrays.items():
        if name.startswith("extra.") and (values.ndim == 0 or values.shape[0] != n):
            raise fail(f"array {name!r} has shape {values.shape}; its first dimension must "
                       f"be the {n} samples of t")
    optional = {name: arrays.get(name) for name in SimulationResult.OPTIONAL}
    problem = _optional_shape_problem(optional, n)
    if problem:
        raise fail(problem)
    params = None
    if meta["params"] is not None:
        try:
            params = LinkParams.from_dict(meta["params"])
        except (TypeError, ValueError) as exc:
            raise fail(f"invalid parameters in its metadata: {exc}") from None
    series = {name: arrays[name].astype(float, copy=False) for name in SimulationResult.SERIES}
    energy = EnergyRecord(**{k: arrays[f"energy.{k}"].astype(float, copy=False)
                             for k in EnergyRecord.FIELDS})
    extra = {k[6:]: v for k, v in arrays.items() if k.startswith("extra.")}
    return SimulationResult(model=meta["model"], tip_position=arrays["tip_position"],
                            energy=energy, success=meta["success"], message=meta["message"],
                            wall_time=float(meta["wall_time"]), params=params,
                            setup_time=_setup_time(meta, fail),
                            settings=meta["settings"], drive=meta["drive"],
                            stats=meta["stats"], extra=extra, versions=meta["versions"],
                            **optional, **series)


def _setup_time(meta: dict, fail) -> float:
    """``setup_time`` of the metadata: nan if the file predates it (its ``wall_time`` may
    include the one-off costs), refused if not a number."""
    if "setup_time" not in meta:
        return math.nan
    value = meta["setup_time"]
    if value is None:                        # a nan written as JSON null
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise fail(f"metadata field 'setup_time' has the wrong type ({type(value).__name__})")
    return float(value)


def _optional_shape_problem(values: dict, n: int) -> str:
    """What is wrong with the optional fields' shapes ("" if nothing): ``stations`` 1-D,
    finite and increasing, given together with ``deflection`` of shape (n, len(stations));
    each sensor (n,)."""
    stations, deflection = values.get("stations"), values.get("deflection")
    if (stations is None) != (deflection is None):
        return ("'stations' and 'deflection' must be given together (the positions and the "
                "deflection there), got only " + ("'stations'" if deflection is None
                                                   else "'deflection'"))
    if stations is not None:
        stations, deflection = np.asarray(stations), np.asarray(deflection)
        if stations.ndim != 1 or stations.size < 1:
            return f"'stations' must be 1-D with at least 1 position, has shape {stations.shape}"
        if stations.dtype.kind not in "fiu" or not np.all(np.isfinite(stations)) \
                or np.any(np.diff(stations) <= 0):
            return "'stations' must be finite and strictly increasing positions [m]"
        if deflection.shape != (n, stations.size):
            return (f"array 'deflection' has shape {deflection.shape}, expected "
                    f"{(n, stations.size)} (samples of t x stations)")
    for name in SimulationResult.SENSORS:
        if values.get(name) is not None and np.shape(values[name]) != (n,):
            return (f"array {name!r} has shape {np.shape(values[name])}, expected {(n,)} "
                    f"(as many samples as t: {n})")
    return ""


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
