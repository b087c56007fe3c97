"""Measured runs of a flexible-link rig and its discrete controllers, read from MATLAB files.

Two file formats are read (those of the Quanser 2-DOF Serial Flexible Link recordings that
ship with the package, :data:`QUANSER_2DSFL`):

- a *step file* (one run of stage 1): ``time`` (N×1) [s], ``X1_meas`` (N×4: joint angle θ11
  [rad], strip deflection angle θ12 [rad] from the strain gauge, the rig's filtered rates of
  both [rad/s]), ``X1_ref`` (N×4, column 0 the commanded joint angle r [rad], already
  smoothed by the rig);
- a *whole-arm file*: one array ``data_<signal>`` (N×3: time [s], reference, measurement) per
  file, signals ``th11``, ``th12``, ``th21``, ``th22`` [deg] and ``Im1``, ``Im2`` [A]; the
  files of one folder are one run.

Files are data only: a MAT file cannot run code through :func:`scipy.io.loadmat`, and each
file is checked for size, fields, shapes and finite values before anything is used.

Sign conventions (read from the data, ``tests/test_rig_data.py``): θ11 and r are positive in
the same sense, and so is θ12, the tip's angle from the hub's line: while the joint
accelerates toward a positive step the tip lags and θ12 swings negative (its largest
excursion in the first 0.3 s of hub motion has the sign opposite to the step in all nine
step runs), as the package's ``tip_deflection`` does under a positive torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = ["Run", "DiscreteController", "load_runs", "load_run", "load_controller",
           "chain_order", "ringing_frequency", "measured_ringing", "Ringing", "QUANSER_2DSFL",
           "MAX_FILE_BYTES"]

#: the Quanser 2-DOF Serial Flexible Link recordings shipped with the package (MIT licence,
#: notice in the folder)
QUANSER_2DSFL = Path(__file__).resolve().parent / "data" / "quanser_2dsfl"

#: the largest MAT file read [bytes] (the shipped ones are 50-160 KB)
MAX_FILE_BYTES = 64 << 20

_ARM_SIGNALS = ("th11", "th12", "th21", "th22", "Im1", "Im2")
_DEG = math.pi / 180.0


@dataclass(frozen=True, eq=False)
class Run:
    """One measured run, in the rig's conventions (SI: rad, rad/s, A, s).

    Attributes
    ----------
    name : str
        The file's (or the folder's) stem.
    t : ndarray (N,)
        Sample times [s], from 0, strictly increasing.
    hub_angle : ndarray (N,)
        Joint-1 angle θ11 [rad] (the encoder's).
    deflection_angle : ndarray (N,)
        Strip-1 deflection angle θ12 [rad] (the maker's static conversion of the root strain
        gauge, θ = (2/3)(L/t) ε).
    reference : ndarray (N,)
        Commanded joint-1 angle r [rad].
    hub_rate, deflection_rate : ndarray (N,) or None
        The rig's own filtered derivatives [rad/s], where logged.
    extra : dict
        Further logged signals by name (the whole-arm runs: ``th21``, ``th22`` [rad],
        ``Im1``, ``Im2`` [A] measured, ``*_ref`` their references).
    kind : str
        ``"stage1_step"`` or ``"arm"``.
    """

    name: str
    t: np.ndarray
    hub_angle: np.ndarray
    deflection_angle: np.ndarray
    reference: np.ndarray
    hub_rate: np.ndarray | None = None
    deflection_rate: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    kind: str = "stage1_step"

    @property
    def sample_time(self) -> float:
        """The mean sample interval [s]."""
        return float((self.t[-1] - self.t[0]) / (len(self.t) - 1))

    def __repr__(self) -> str:
        return (f"Run({self.name!r}, {self.kind}, {len(self.t)} samples, "
                f"t = 0..{self.t[-1]:.3g} s, r {math.degrees(self.reference[0]):+.3g}° → "
                f"{math.degrees(self.reference[-1]):+.3g}°)")


@dataclass(frozen=True, eq=False)
class DiscreteController:
    """A discrete controller block of the rig: ``u = C x + D v``, ``x⁺ = A x + B v``.

    v is the block's input vector (the stage-1 LQG: [θ11, θ12, θ̇11, θ̇12, r, r, 0, 0]), u
    the motor current command [A], clipped to ±``umax`` after the block (whose observer
    sees the unclipped command).

    Attributes
    ----------
    A, B, C, D : ndarray
        (n, n), (n, m), (1, n), (1, m).
    sample_time : float
        [s].
    umax : float
        Current limit [A].
    name : str
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    sample_time: float
    umax: float
    name: str = ""

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    def linear_controller(self, inputs, torque_per_unit: float = 1.0, references=None,
                          initial_state=None):
        """This block as a :class:`~flm_exu.controllers.LinearController` of the models.

        Parameters
        ----------
        inputs : sequence of str or None
            The meaning of each of the block's inputs v, in order: an output name
            (``"hub_angle"``, ``"deflection_angle"``, ...), a reference label (given in
            ``references``), or None for an input the block must not use (its columns of B
            and D must be zero; ValueError otherwise). Inputs of the same label are summed
            (the stage-1 LQG reads r twice).
        torque_per_unit : float
            Joint torque per unit of the block's output [N m per A for a current command].
        references : dict, optional
            Reference label → signal r(t) (see ``LinearController``).
        initial_state : array_like, optional
            The block's state x at the run's start (default zero; see
            :func:`replay_states` for a run in the middle of a recording).

        Returns
        -------
        LinearController
            Torque [N m] = ``torque_per_unit`` · u; clip it with the Feedback's
            ``saturation`` = ``torque_per_unit`` · ``umax``.
        """
        import control as ct

        from ..controllers import LinearController

        inputs = list(inputs)
        if len(inputs) != self.n_inputs:
            raise ValueError(f"{self.name}: {len(inputs)} input names for {self.n_inputs} "
                             f"inputs")
        labels = list(dict.fromkeys(n for n in inputs if n is not None))
        B = np.zeros((self.A.shape[0], len(labels)))
        D = np.zeros((1, len(labels)))
        for j, name in enumerate(inputs):
            if name is None:
                if np.any(self.B[:, j]) or np.any(self.D[:, j]):
                    raise ValueError(f"{self.name}: input {j} is used by the block (non-zero "
                                     f"B or D column); name it")
                continue
            B[:, labels.index(name)] += self.B[:, j]
            D[:, labels.index(name)] += self.D[:, j]
        system = ct.ss(self.A, B, torque_per_unit * self.C, torque_per_unit * D,
                       self.sample_time, inputs=labels, outputs=["torque"])
        return LinearController(system, self.sample_time, references=references,
                                initial_state=initial_state)


def _loadmat(path: Path) -> dict:
    from scipy.io import loadmat

    path = Path(path)
    if path.suffix != ".mat" or not path.is_file():
        raise ValueError(f"{str(path)!r} is not an existing .mat file")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise ValueError(f"{str(path)!r} is {size} bytes, more than a rig recording's "
                         f"{MAX_FILE_BYTES} bytes: not read")
    try:
        return loadmat(path, squeeze_me=False, struct_as_record=True)
    except Exception as exc:  # noqa: BLE001  (any decoder error is a bad file, said once)
        raise ValueError(f"{str(path)!r} is not a readable MAT file "
                         f"({type(exc).__name__}: {exc})") from None


def _array(path: Path, data: dict, name: str, columns: int | None = None) -> np.ndarray:
    if name not in data:
        raise ValueError(f"{path.name}: no field {name!r}")
    value = data[name]
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiu" or value.ndim != 2:
        raise ValueError(f"{path.name}: {name} must be a real 2-D array")
    value = np.asarray(value, dtype=float)
    if columns is not None and value.shape[1] != columns:
        raise ValueError(f"{path.name}: {name} must have {columns} columns, got "
                         f"{value.shape[1]}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{path.name}: {name} has non-finite values")
    return value


def _check_time(path: Path, t: np.ndarray) -> np.ndarray:
    if len(t) < 2 or t[0] != 0.0 or not np.all(np.diff(t) > 0):
        raise ValueError(f"{path.name}: time must start at 0 s and strictly increase")
    return t


def load_run(path: str | Path) -> Run:
    """One stage-1 step file (see the module's docstring)."""
    path = Path(path)
    data = _loadmat(path)
    t = _check_time(path, _array(path, data, "time").ravel())
    measured = _array(path, data, "X1_meas", 4)
    reference = _array(path, data, "X1_ref", 4)
    if len(measured) != len(t) or len(reference) != len(t):
        raise ValueError(f"{path.name}: time, X1_meas and X1_ref differ in length")
    return Run(path.stem, t, measured[:, 0], measured[:, 1], reference[:, 0],
               hub_rate=measured[:, 2], deflection_rate=measured[:, 3], kind="stage1_step")


def _load_arm(folder: Path, files: list[Path]) -> Run:
    signals = {}
    t = None
    for path in files:
        name = path.stem[len("data_fsf_"):]
        if name not in _ARM_SIGNALS:
            raise ValueError(f"{path.name}: unknown whole-arm signal {name!r}; known: "
                             f"{', '.join(_ARM_SIGNALS)}")
        columns = _array(path, _loadmat(path), f"data_{name}", 3)
        times = _check_time(path, columns[:, 0])
        if t is None:
            t = times
        elif len(times) != len(t) or not np.array_equal(times, t):
            raise ValueError(f"{path.name}: its times differ from the other files' of "
                             f"{folder.name}: not one run")
        scale = 1.0 if name.startswith("Im") else _DEG
        signals[name] = columns[:, 2] * scale
        signals[f"{name}_ref"] = columns[:, 1] * scale
    missing = [s for s in ("th11", "th12") if s not in signals]
    if missing:
        raise ValueError(f"{folder.name}: whole-arm run without {', '.join(missing)}")
    extra = {k: v for k, v in signals.items() if k not in ("th11", "th12", "th11_ref")}
    return Run(folder.name, t, signals["th11"], signals["th12"], signals["th11_ref"],
               extra=extra, kind="arm")


def load_runs(folder: str | Path) -> list[Run]:
    """Every run in ``folder``: each step file (``*.mat`` with ``X1_meas``) a run, sorted by
    name, and the whole-arm files (``data_fsf_*.mat``) together one run.

    The order is the files'; :func:`chain_order` finds the order of the recording.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{str(folder)!r} is not a folder")
    files = sorted(p for p in folder.glob("*.mat") if p.is_file())
    arm = [p for p in files if p.name.startswith("data_fsf_")]
    runs = [load_run(p) for p in files if p not in arm]
    if arm:
        runs.append(_load_arm(folder, arm))
    if not runs:
        raise ValueError(f"{str(folder)!r} holds no run files (*.mat)")
    return runs


def load_controller(path: str | Path, name: str = "lqg_ss") -> DiscreteController:
    """The discrete block ``name`` (a struct with fields A, B, C, D, umax) of a MAT file;
    its sample time from the file's ``Ts_ctrl`` [s]."""
    path = Path(path)
    data = _loadmat(path)
    block = data.get(name)
    if not (isinstance(block, np.ndarray) and block.dtype.names and block.size == 1):
        raise ValueError(f"{path.name}: no controller struct {name!r}")
    block = block.reshape(-1)[0]
    parts = {}
    for key in ("A", "B", "C", "D", "umax"):
        if key not in block.dtype.names:
            raise ValueError(f"{path.name}: {name} has no field {key!r}")
        parts[key] = _array(path, {key: block[key]}, key)
    A, B, C, D = (parts[k] for k in "ABCD")
    n, m = A.shape[0], B.shape[1]
    if A.shape != (n, n) or B.shape[0] != n or C.shape != (1, n) or D.shape != (1, m):
        raise ValueError(f"{path.name}: {name}'s A, B, C, D do not fit together "
                         f"({A.shape}, {B.shape}, {C.shape}, {D.shape})")
    ts = _array(path, data, "Ts_ctrl").ravel()
    umax = float(parts["umax"].ravel()[0])
    if len(ts) != 1 or not ts[0] > 0 or not umax > 0:
        raise ValueError(f"{path.name}: Ts_ctrl and umax must be positive scalars")
    return DiscreteController(A, B, C, D, float(ts[0]), umax, name)


def chain_order(runs: list[Run]) -> list[int]:
    """The order in which ``runs`` were recorded, as indices into ``runs``: each run starts
    exactly where the one before it ended (the same encoder count of θ11 and the same
    reference), the first one where none ended.

    Raises ValueError if the runs do not form one chain.
    """
    def joins(a: Run, b: Run) -> bool:
        return (a.hub_angle[-1] == b.hub_angle[0]
                and math.isclose(a.reference[-1], b.reference[0], abs_tol=1e-9))

    n = len(runs)
    after = {i: [j for j in range(n) if j != i and joins(runs[i], runs[j])] for i in range(n)}
    before = {j: [i for i in range(n) if j in after[i]] for j in range(n)}
    firsts = [j for j in range(n) if not before[j]]
    if len(firsts) != 1 or any(len(v) > 1 for v in after.values()):
        raise ValueError(f"the runs do not form one chain (starts: "
                         f"{[runs[j].name for j in firsts]}): give the whole recording (to "
                         f"simulate part of it: simulate_runs(..., recording=all_runs))")
    order = firsts
    while after[order[-1]]:
        order.append(after[order[-1]][0])
    if len(order) != n:
        raise ValueError("the runs do not form one chain (a cycle or a second piece)")
    return order


class Ringing(NamedTuple):
    """A fitted ringing: a·exp(−σ τ)·sin(2π f τ + φ) + c + d τ, τ = t − since.

    Attributes
    ----------
    frequency : float
        f [Hz].
    frequency_error : float
        Its standard error [Hz] (from the fit's Jacobian and residual variance).
    decay_rate : float
        σ [1/s] (negative: the ringing grows over the fitted part).
    damping_ratio : float
        σ / √(σ² + (2π f)²) [-].
    amplitude : float
        |a| [the signal's unit] at ``since``.
    """

    frequency: float
    frequency_error: float
    decay_rate: float
    damping_ratio: float
    amplitude: float


_NO_RINGING = Ringing(math.nan, math.nan, math.nan, math.nan, math.nan)


def ringing_frequency(t, signal, since: float) -> Ringing:
    """The ringing of ``signal`` after ``since`` [s]: its frequency [Hz], the frequency's
    standard error, decay rate, damping ratio and amplitude (a :class:`Ringing`).

    A damped sinusoid plus a straight line is fitted by least squares (started from the
    periodogram's peak above 0.5 Hz, at four phases: the phase makes the cost multi-modal).
    All nan when the part after ``since`` is shorter than two periods of the peak or the fit
    fails.
    """
    from scipy.optimize import curve_fit

    t, signal = np.asarray(t, float), np.asarray(signal, float)
    keep = t >= since
    tau, s = t[keep] - since, signal[keep]
    if len(tau) < 16:
        return _NO_RINGING
    dt = float(np.mean(np.diff(tau)))
    detrended = s - np.polyval(np.polyfit(tau, s, 1), tau)
    n_fft = 8 * len(tau)
    power = np.abs(np.fft.rfft(detrended * np.hanning(len(tau)), n_fft))
    freqs = np.fft.rfftfreq(n_fft, dt)
    band = freqs > 0.5
    f0 = float(freqs[band][np.argmax(power[band])])
    if tau[-1] < 2.0 / f0:
        return _NO_RINGING

    def model(x, a, sigma, f, phi, c, d):
        return a * np.exp(-sigma * x) * np.sin(2 * np.pi * f * x + phi) + c + d * x

    a0 = float(np.sqrt(2.0) * np.std(detrended))
    best = None
    for phi in (0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi):
        try:
            values, cov = curve_fit(model, tau, s, p0=(a0, 0.5, f0, phi, float(np.mean(s)), 0.0),
                                    maxfev=4000)
        except (RuntimeError, ValueError):
            continue
        cost = float(np.sum((model(tau, *values) - s) ** 2))
        if best is None or cost < best[0]:
            best = (cost, values, cov)
    if best is None or not np.all(np.isfinite(best[2])):
        return _NO_RINGING
    _, (a, sigma, f, _, _, _), cov = best
    f = abs(float(f))
    return Ringing(f, float(np.sqrt(cov[2, 2])), float(sigma),
                   float(sigma / math.hypot(sigma, 2 * math.pi * f)), abs(float(a)))


#: the ringing is measured from this long after the reference stops [s]: the closed loop's
#: slow settling of the hub (0.5-0.7 Hz) has decayed by then (measured on the shipped runs:
#: from 0.5 s after, the 20-30° steps' estimates scatter 4 times more)
RINGING_DELAY = 1.0


def measured_ringing(run: Run, delay: float = RINGING_DELAY) -> Ringing:
    """The ringing of ``run``'s deflection angle (:func:`ringing_frequency`) from ``delay``
    [s] after the reference stops changing."""
    moving = np.flatnonzero(np.diff(run.reference) != 0.0)
    since = (float(run.t[moving[-1] + 1]) if len(moving) else 0.0) + delay
    return ringing_frequency(run.t, run.deflection_angle, since)
