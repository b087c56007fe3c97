"""The whole Quanser arm's measured runs, replayed open loop in the arm models.

The recording (``arm_full_state_feedback/``, read by :func:`~flm_exu.rig.runs.load_runs`
into one :class:`~flm_exu.rig.runs.Run` of kind ``"arm"``; :func:`load_arm_run`) is the arm
under the maker's full-state feedback: square waves of ±25° at joint 1 and ±10° at joint 2,
each joint moving in turn every 2.5 s. The arm models take torques only (no Feedback on an
arm yet), so the runs are *replayed*: the measured motor currents, turned into motor torques
(:class:`ArmRigSetup`: torque per ampere at the joint, divided by the gear ratio: the models'
drives act on the rotor), drive the model open loop (one
:class:`~flm_exu.drives.TabulatedTorque` per joint), piece by piece (:func:`manoeuvres`: one
piece per joint motion, from its start to the next one's), each piece from rest at the
measured joint angles (the arm models take no initial state yet: the strips' ringing left
from the piece before, 0.1-0.2° against the 1-2° a motion excites, is not carried over).

What such a replay can show and what it cannot:

- the strip deflection angles θ12 and θ22 (the root strain gauges' static conversion
  θ = (2/3)(L/t) ε, through the rig's 2 Hz strain filter as logged): driven by the joints'
  accelerations, which the measured currents set while a joint moves;
- the ringing frequencies, where the joints hold still (the rig's friction holds them);
- the joint angles only as far as the torque balance is modelled: an open-loop torque
  integrates every error of the friction model into the angle, and nothing pulls it back.
  Joint 1's Coulomb friction is identified (stage 1); joint 2's is published nowhere (every
  arm model takes friction there, but no number for it exists), while the holds show it
  holding a steady torque: the joint angles drift, and the report says by how much.

:func:`replay_arm` runs one piece, :func:`compare_arm` measures it against the recording.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import _checks
from .runs import QUANSER_2DSFL, Run, load_runs, ringing_frequency

__all__ = ["ArmRigSetup", "ArmReplay", "ArmComparison", "load_arm_run", "manoeuvres",
           "replay_arm", "compare_arm", "deflection_angles", "strain_filter",
           "ARM_RUNS", "ARM_SIGNALS"]

#: the whole-arm recording shipped with the package
ARM_RUNS = QUANSER_2DSFL / "arm_full_state_feedback"
#: the signals a whole-arm run must hold (``Run.extra`` besides θ11, θ12, r1)
ARM_SIGNALS = ("th21", "th22", "Im1", "Im2", "th21_ref")
_OWNER = "ArmRigSetup"
_DEG = 180.0 / math.pi


@dataclass(frozen=True)
class ArmRigSetup:
    """The arm rig's actuator and sensor chain, per joint (SI units).

    Parameters
    ----------
    torque_per_ampere : tuple of float
        Joint torque per ampere at each drive's output [N m/A], > 0 (the Quanser's
        0.75 · Kt · ratio: 8.925 and 0.87).
    current_limit : tuple of float
        Each amplifier's limit [A] (documentation: the replay uses the measured current).
    encoder_counts : int or None
        Counts per motor revolution (the joint's resolution 2π/(counts · ratio)).
    deflection_filter : tuple (frequency [Hz], damping ratio) or None
        The second-order low-pass the logged strain angles passed (the Quanser's 2 Hz, 0.9).
    """

    torque_per_ampere: tuple = (8.925, 0.87)
    current_limit: tuple = (0.94, 0.94)
    encoder_counts: int | None = 4096
    deflection_filter: tuple | None = (2.0, 0.9)

    def __post_init__(self) -> None:
        for name, unit in (("torque_per_ampere", "N m/A"), ("current_limit", "A")):
            values = getattr(self, name)
            try:
                values = tuple(values)
            except TypeError:
                raise TypeError(f"{_OWNER}.{name} must be one value per joint [{unit}], got "
                                f"{values!r}") from None
            if not values:
                raise ValueError(f"{_OWNER}.{name} is empty: one value per joint")
            object.__setattr__(self, name, tuple(
                _checks.real(_OWNER, f"{name}[{i}]", v, low=0.0, low_open=True, high=1e6,
                             unit=unit) for i, v in enumerate(values)))
        if len(self.current_limit) != len(self.torque_per_ampere):
            raise ValueError(f"{_OWNER}: {len(self.torque_per_ampere)} torques per ampere "
                             f"but {len(self.current_limit)} current limits")
        if isinstance(self.encoder_counts, str) and self.encoder_counts.lower() == "none":
            object.__setattr__(self, "encoder_counts", None)
        if self.encoder_counts is not None:
            object.__setattr__(self, "encoder_counts", _checks.integer(
                _OWNER, "encoder_counts", self.encoder_counts, low=1, high=1 << 40))
        f = self.deflection_filter
        if isinstance(f, str) and f.strip().lower() == "none":
            f = None
        if f is not None:
            try:
                frequency, damping = f
            except (TypeError, ValueError):
                raise TypeError(f"{_OWNER}.deflection_filter must be (frequency [Hz], damping "
                                f"ratio) or None, got {f!r}") from None
            f = (_checks.real(_OWNER, "deflection_filter[0]", frequency, low=1e-3, high=1e6,
                              unit="Hz"),
                 _checks.real(_OWNER, "deflection_filter[1]", damping, low=0.0,
                              low_open=True, high=10.0))
        object.__setattr__(self, "deflection_filter", f)

    @property
    def n_joints(self) -> int:
        return len(self.torque_per_ampere)

    def motor_torques(self, currents, gear_ratios) -> list[np.ndarray]:
        """Each joint's current [A] as the models' motor torque at the rotor [N m]:
        current · torque per ampere / gear ratio (the joint then gets the gear ratio times
        it, the motor's torque at the drive's output)."""
        if len(currents) != self.n_joints or len(gear_ratios) != self.n_joints:
            raise ValueError(f"{_OWNER}.motor_torques: {self.n_joints} joints, got "
                             f"{len(currents)} currents and {len(gear_ratios)} gear ratios")
        return [np.asarray(i, float) * k / g
                for i, k, g in zip(currents, self.torque_per_ampere, gear_ratios)]

    @classmethod
    def from_preset(cls, name: str | Path) -> "ArmRigSetup":
        """The ``[rig]`` table of an arm preset (``quanser_2dsfl_arm``): every field
        stated (``encoder_counts`` / ``deflection_filter`` = "none" for none)."""
        from ..params import read_preset

        path, data = read_preset(name)
        table = data.get("rig")
        required = ("torque_per_ampere", "current_limit", "encoder_counts",
                    "deflection_filter")
        if not isinstance(table, dict):
            raise ValueError(f"preset {path}: no [rig] table: give {', '.join(required)}")
        unknown = sorted(set(table) - set(required))
        missing = [k for k in required if k not in table]
        if unknown or missing:
            raise ValueError(f"preset {path}: [rig] "
                             + (f"has unknown field(s) {unknown}" if unknown else "")
                             + ("; " if unknown and missing else "")
                             + (f"lacks {', '.join(missing)}" if missing else "")
                             + f"; valid: {', '.join(required)}")
        table = dict(table)
        if isinstance(table.get("deflection_filter"), list):
            table["deflection_filter"] = tuple(table["deflection_filter"])
        try:
            return cls(**table)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"preset {path}: {exc}") from None


def load_arm_run(folder: str | Path = ARM_RUNS) -> Run:
    """The whole-arm run in ``folder`` (the ``data_fsf_*.mat`` files, see
    :mod:`flm_exu.rig.runs`), in SI units: θ11 (``hub_angle``), θ12
    (``deflection_angle``), r1 (``reference``) and in ``extra`` θ21, θ22 [rad], Im1, Im2 [A]
    and the references (``*_ref``). ValueError if the folder holds no whole-arm run or one
    without a signal of :data:`ARM_SIGNALS`."""
    runs = [r for r in load_runs(folder) if r.kind == "arm"]
    if len(runs) != 1:
        raise ValueError(f"{str(folder)!r} holds no whole-arm run (data_fsf_*.mat files)")
    run = runs[0]
    missing = [s for s in ARM_SIGNALS if s not in run.extra]
    if missing:
        raise ValueError(f"{str(folder)!r}: the whole-arm run lacks {', '.join(missing)}")
    return run


def _moves(t, reference) -> list[tuple[float, float]]:
    """The (start, end) [s] of each change of a reference (consecutive changing samples)."""
    changing = np.flatnonzero(np.diff(reference) != 0.0)
    if not len(changing):
        return []
    groups = np.split(changing, np.flatnonzero(np.diff(changing) > 1) + 1)
    return [(float(t[g[0]]), float(t[g[-1] + 1])) for g in groups]


def manoeuvres(run: Run) -> list[dict]:
    """The run's pieces: one per joint motion (a change of either reference), from its start
    to the next motion's start (the last to the run's end). Each a dict: ``name``
    (``"j1_1"`` …), ``joint`` (1 or 2), ``t0``, ``t1`` [s], ``move_end`` [s] (the
    reference stops changing), ``step`` [rad] (the reference's change)."""
    refs = {1: run.reference, 2: np.asarray(run.extra["th21_ref"])}
    moves = sorted((start, end, joint) for joint, ref in refs.items()
                   for start, end in _moves(run.t, ref))
    out = []
    counts = {1: 0, 2: 0}
    for k, (start, end, joint) in enumerate(moves):
        counts[joint] += 1
        t1 = moves[k + 1][0] if k + 1 < len(moves) else float(run.t[-1])
        ref = refs[joint]
        i0 = max(int(np.searchsorted(run.t, start)) - 1, 0)
        i1 = min(int(np.searchsorted(run.t, end)), len(run.t) - 1)
        out.append({"name": f"j{joint}_{counts[joint]}", "joint": joint, "t0": start,
                    "t1": t1, "move_end": end, "step": float(ref[i1] - ref[i0])})
    return out


def strain_filter(signal, dt: float, frequency: float, damping: float,
                  start=(0.0, 0.0)) -> np.ndarray:
    """``signal`` (sampled every ``dt``) through the second-order low-pass ωₙ²/(s² + 2ζωₙ s
    + ωₙ²), held over each sample (zero-order hold), output the state before each sample is
    taken in: the rig's strain chain as :class:`~flm_exu.rig.setup.RigSetup` models it."""
    from scipy.signal import cont2discrete

    wn = 2.0 * math.pi * frequency
    A = np.array([[0.0, 1.0], [-wn * wn, -2.0 * damping * wn]])
    B = np.array([[0.0], [wn * wn]])
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt, "zoh")
    z = np.array(start, float)
    out = np.empty(len(signal))
    for k, value in enumerate(np.asarray(signal, float)):
        out[k] = z[0]
        z = Ad @ z + Bd[:, 0] * value
    return out


def deflection_angles(result, setup: ArmRigSetup | None = None, filtered: bool = True
                      ) -> list[np.ndarray]:
    """Each link's deflection angle as the rig logs it [rad]: (2/3)(Lᵢ/tᵢ) · its root strain
    (the gauge's static conversion), through the rig's strain filter if ``filtered``.

    The arms' root strain is not vouched for by their checks
    (:data:`~flm_exu.arm_results.ArmResult.NOT_VOUCHED`): say so where it is shown."""
    out = []
    dt = float(np.mean(np.diff(result.t))) if len(result.t) > 1 else 0.0
    for s, strain in zip(result.params.segments, result.root_strain):
        theta = (2.0 / 3.0) * (s.length / s.thickness) * np.asarray(strain, float)
        if filtered and setup is not None and setup.deflection_filter is not None and dt > 0:
            theta = strain_filter(theta, dt, *setup.deflection_filter)
        out.append(theta)
    return out


@dataclass
class ArmReplay:
    """One piece of the whole-arm run replayed in a model (rig conventions, SI).

    Attributes
    ----------
    name, model : str
    t0 : float
        The piece's start in the recording [s]; ``t`` counts from it.
    t : ndarray
        The model's output times [s] from 0.
    joint_angle : ndarray (n_t, 2)
        θ11, θ21 [rad] (absolute joint-1 angle, joint 2 relative to link 1's tip tangent).
    deflection_angle : ndarray (n_t, 2)
        θ12, θ22 [rad] as logged: the gauges' conversion through the strain filter.
    deflection_raw : ndarray (n_t, 2)
        The same before the filter.
    friction : float
        Joint 1's Coulomb friction the model ran with [N m at the rotor] (0: none).
    success : bool
    message : str
    result : ArmResult or None
    """

    name: str
    model: str
    t0: float
    t: np.ndarray
    joint_angle: np.ndarray
    deflection_angle: np.ndarray
    deflection_raw: np.ndarray
    friction: float = 0.0
    success: bool = True
    message: str = ""
    result: Any = None


def replay_arm(model: str, run: Run, piece: dict, params, setup: ArmRigSetup | None = None,
               settings: Any = None, friction: float = 0.0) -> ArmReplay:
    """Replay one piece (:func:`manoeuvres`) of the whole-arm ``run`` in ``model``: the
    measured currents as motor torques (:meth:`ArmRigSetup.motor_torques`), from rest at the
    measured joint angles at the piece's start, on the log's grid.

    Parameters
    ----------
    model : str
        An arm model (``"amm"``, ``"ancf"``).
    params : ArmParams or str
        The arm, or an arm preset name (its ``[rig]`` table gives ``setup``).
    friction : float
        Coulomb friction at joint 1's rotor [N m] (stage 1's identified 0.010215), set on the
        first segment; a model that takes none refuses it (ValueError, before any run).
    """
    from ..arm import ArmParams
    from ..drives import TabulatedTorque
    from ..models.registry import simulate

    if isinstance(params, (str, Path)):
        if setup is None:
            setup = ArmRigSetup.from_preset(params)
        params = ArmParams.from_preset(params)
    if not isinstance(params, ArmParams) or params.n_joints != 2:
        raise TypeError("replay_arm: params must be a two-joint ArmParams or an arm preset")
    if setup is None:
        raise TypeError("replay_arm: params is an ArmParams, so give setup= (ArmRigSetup)")
    t0, t1 = float(piece["t0"]), float(piece["t1"])
    keep = (run.t >= t0 - 1e-9) & (run.t <= t1 + 1e-9)
    t = run.t[keep] - run.t[keep][0]
    q0 = (float(run.hub_angle[keep][0]), float(run.extra["th21"][keep][0]))
    segments = (params.segments[0].replace(friction_torque=float(friction)),
                params.segments[1])
    arm = params.replace(segments=segments, joint_angles=q0)
    torques = setup.motor_torques([run.extra["Im1"][keep], run.extra["Im2"][keep]],
                                  [s.gear_ratio for s in arm.segments])
    drives = tuple(TabulatedTorque(tuple(t), tuple(u)) for u in torques)
    chosen = {**(settings or {}), "output_step": run.sample_time}
    result = simulate(model, arm, drives, float(t[-1]), chosen)
    raw = np.column_stack(deflection_angles(result, setup, filtered=False))
    logged = np.column_stack(deflection_angles(result, setup, filtered=True))
    return ArmReplay(piece["name"], model, t0, np.asarray(result.t), np.asarray(
        result.joint_angle), logged, raw, float(friction), bool(result.success),
        result.message, result)


@dataclass(frozen=True)
class ArmComparison:
    """A replayed piece against the recording (angles in degrees).

    ``rms_*`` and ``peak_*``: RMS and largest |model − measured| over the piece (θ12 from
    half a second after each gauge comes alive: the recording's strain channel 1 reads
    exactly 0 until 1.004 s, and its filter starts there); ``change_*``: each joint's angle
    change over the piece [deg], model and measured (their difference: the open-loop
    drift); ``ringing_*``: θ12's and θ22's ringing
    frequency [Hz] in the hold after the motion (from ``RING_DELAY`` after the reference
    stops); ``valid``: the model's run passed its checks and covers the piece."""

    name: str
    model: str
    friction: float
    rms: dict
    peak: dict
    change_model: dict
    change_measured: dict
    ringing_model: dict
    ringing_measured: dict
    valid: bool
    notes: tuple = field(default_factory=tuple)


#: where the hold's ringing is fitted from: this long after the reference stops [s]
RING_DELAY = 0.5


def _live(run: Run, name: str) -> float:
    """The first time [s] a signal is not exactly zero (the gauges start late)."""
    values = run.deflection_angle if name == "th12" else np.asarray(run.extra[name])
    nonzero = np.flatnonzero(values != 0.0)
    return float(run.t[nonzero[0]]) if len(nonzero) else math.inf


def compare_arm(replay: ArmReplay, run: Run, piece: dict, settle: float = 0.5
                ) -> ArmComparison:
    """Measure a replayed piece against the recording (see :class:`ArmComparison`); the
    strain channels count from ``settle`` [s] after they come alive (their filter's start)."""
    keep = (run.t >= piece["t0"] - 1e-9) & (run.t <= piece["t1"] + 1e-9)
    tm = run.t[keep] - run.t[keep][0]
    measured = {"th11": run.hub_angle[keep], "th21": np.asarray(run.extra["th21"])[keep],
                "th12": run.deflection_angle[keep], "th22": np.asarray(run.extra["th22"])[keep]}
    n = min(len(tm), len(replay.t))
    model = {"th11": replay.joint_angle[:n, 0], "th21": replay.joint_angle[:n, 1],
             "th12": replay.deflection_angle[:n, 0], "th22": replay.deflection_angle[:n, 1]}
    rms, peak, notes = {}, {}, []
    for name in measured:
        use = np.ones(n, bool)
        if name in ("th12", "th22"):
            use = tm[:n] + piece["t0"] >= _live(run, name) + settle
        if not use.any():
            rms[name] = peak[name] = math.nan
            notes.append(f"{name}: no live samples in the piece")
            continue
        d = (model[name][use] - measured[name][:n][use]) * _DEG
        rms[name], peak[name] = float(np.sqrt(np.mean(d**2))), float(np.max(np.abs(d)))
    change_model = {k: float((model[k][n - 1] - model[k][0]) * _DEG) for k in ("th11", "th21")}
    change_measured = {k: float((measured[k][n - 1] - measured[k][0]) * _DEG)
                       for k in ("th11", "th21")}
    since = piece["move_end"] - piece["t0"] + RING_DELAY
    ring_m, ring_x = {}, {}
    for name in ("th12", "th22"):
        ring_x[name] = ringing_frequency(tm, measured[name], since).frequency
        ring_m[name] = ringing_frequency(replay.t[:n], model[name], since).frequency
    if n < len(tm):
        notes.append(f"the model's result ends at t = {replay.t[n - 1]:g} s")
    return ArmComparison(piece["name"], replay.model, replay.friction, rms, peak,
                         change_model, change_measured, ring_m, ring_x,
                         bool(replay.success) and n == len(tm), tuple(notes))
