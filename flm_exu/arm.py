"""A serial arm of flexible links: the parameter object, and the rigid chain's dynamics.

An arm is a sequence of segments, each today's :class:`~flm_exu.params.LinkParams`: the
joint's drive and rotating hub at its root (``hub_inertia``, ``rotor_inertia`` through
``gear_ratio``, ``joint_stiffness``, ``friction_torque``, ``bearing_damping``), the link, and
the body at its tip (``payload_mass``, ``payload_inertia``, ``payload_offset``: the next
joint's motor housing, or the payload). Joint i+1 sits at the end of link i (its length), its
motor (the rotor) mounted on link i. A one-segment arm is exactly today's single link.

The arm moves in a horizontal plane (``gravity=None``) or in a vertical one with gravity g
along −y (``gravity=9.81``); ``joint_angles`` is the configuration it starts in: q₁ the
first link's angle from +x, qᵢ link i's angle relative to link i−1 (a straight arm: all 0).

Today: the parameter object (:class:`ArmParams`, with presets) and the rigid chain's
equations of motion (:func:`rigid_dynamics`, :func:`rigid_simulate`): the rigid limit the
flexible models of the arm are held to. The ``ancf`` model of the flexible arm
(:mod:`flm_exu.models.ancf.arm`), the ``amm`` one (:mod:`flm_exu.models.amm.arm`) and the
``cms`` one (:mod:`flm_exu.models.cms.arm`: one floating-frame reduced body per link) are
built: ``simulate("ancf", arm, drives, t_end)``, one drive per joint, or (``ancf``, ``amm``)
one :class:`~flm_exu.drives.Feedback` for all joints (:func:`check_arm_feedback`; the arm's
outputs in :data:`flm_exu.outputs.ARM_OUTPUT_KINDS`); ``flm_exu.linearize(model, arm,
configuration=...)`` their MIMO plants (see ``docs/design.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import _checks
from .params import LinkParams

__all__ = ["ArmParams", "check_drives", "check_arm_feedback", "check_torque_drives",
           "drive_records", "is_feedback", "with_configuration", "rigid_dynamics", "rigid_simulate", "MAX_SEGMENTS"]

_OWNER = "ArmParams"
#: the most segments an arm may have (the models' cost grows with each)
MAX_SEGMENTS = 10


@dataclass(frozen=True)
class ArmParams:
    """A planar serial arm of flexible links (SI units).

    Parameters
    ----------
    segments : tuple of LinkParams
        The segments from the base outward, 1 to :data:`MAX_SEGMENTS` (see the module).
    gravity : float or None
        g [m/s²] along −y in a vertical plane, 0 < g ≤ 1000; None: a horizontal plane.
    joint_angles : tuple of float, optional
        The configuration at rest [rad] (q₁ absolute from +x, the others relative); default
        all 0 (the arm straight along +x).
    """

    segments: tuple
    gravity: float | None = None
    joint_angles: tuple = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        segments = self.segments
        if isinstance(segments, LinkParams):
            segments = (segments,)
        try:
            segments = tuple(segments)
        except TypeError:
            raise TypeError(f"{_OWNER}.segments must be a sequence of LinkParams, got "
                            f"{type(self.segments).__name__}") from None
        if not 1 <= len(segments) <= MAX_SEGMENTS:
            raise ValueError(f"{_OWNER}.segments has {len(segments)} segments: valid 1 to "
                             f"{MAX_SEGMENTS}")
        for i, s in enumerate(segments):
            if not isinstance(s, LinkParams):
                raise TypeError(f"{_OWNER}.segments[{i}] must be a LinkParams, got "
                                f"{type(s).__name__}")
        object.__setattr__(self, "segments", segments)
        if self.gravity is not None:
            object.__setattr__(self, "gravity", _checks.real(
                _OWNER, "gravity", self.gravity, low=0.0, low_open=True, high=1e3,
                unit="m/s^2 (None: a horizontal plane)"))
        angles = self.joint_angles
        if angles is None:
            angles = (0.0,) * len(segments)
        try:
            angles = tuple(angles)
        except TypeError:
            raise TypeError(f"{_OWNER}.joint_angles must be a sequence of {len(segments)} "
                            f"angles [rad], got {self.joint_angles!r}") from None
        if len(angles) != len(segments):
            raise ValueError(f"{_OWNER}.joint_angles has {len(angles)} angles for "
                             f"{len(segments)} segments")
        object.__setattr__(self, "joint_angles", tuple(
            _checks.real(_OWNER, f"joint_angles[{i}]", a, low=-1e6, high=1e6, unit="rad")
            for i, a in enumerate(angles)))

    @property
    def n_joints(self) -> int:
        return len(self.segments)

    def replace(self, **changes: Any) -> "ArmParams":
        """A checked copy with some fields changed (``segments``, ``gravity``,
        ``joint_angles``)."""
        unknown = set(changes) - {"segments", "gravity", "joint_angles"}
        if unknown:
            raise TypeError(f"{_OWNER} has no field(s) {sorted(unknown)}; valid fields: "
                            f"segments, gravity, joint_angles")
        data = {"segments": self.segments, "gravity": self.gravity,
                "joint_angles": self.joint_angles, **changes}
        if "segments" in changes and "joint_angles" not in changes and \
                len(tuple(changes["segments"])) != self.n_joints:
            data["joint_angles"] = None
        return ArmParams(**data)

    def to_dict(self) -> dict[str, Any]:
        return {"segments": [s.to_dict() for s in self.segments], "gravity": self.gravity,
                "joint_angles": list(self.joint_angles)}

    @classmethod
    def from_dict(cls, data: dict) -> "ArmParams":
        if not isinstance(data, dict) or "segments" not in data:
            raise TypeError(f"{_OWNER}.from_dict needs a dict with 'segments'")
        unknown = set(data) - {"segments", "gravity", "joint_angles"}
        if unknown:
            raise TypeError(f"{_OWNER} has no field(s) {sorted(unknown)}")
        return cls(segments=tuple(LinkParams.from_dict(s) for s in data["segments"]),
                   gravity=data.get("gravity"), joint_angles=data.get("joint_angles"))

    @classmethod
    def from_preset(cls, name: str | Path) -> "ArmParams":
        """An arm preset (a TOML file, read as untrusted input like
        :meth:`LinkParams.from_preset`): an ``[arm]`` table (``gravity`` [m/s²] or "none",
        ``joint_angles`` [rad]) and one ``[[segments]]`` table per segment, each a
        LinkParams table, or ``preset = "name"`` with fields that change it."""
        from .params import read_preset

        path, data = read_preset(name)
        arm = data.get("arm", {})
        segments = data.get("segments")
        if not isinstance(arm, dict) or not isinstance(segments, list) or not segments:
            raise ValueError(f"preset {path}: an arm preset holds an [arm] table and one "
                             f"[[segments]] table per segment")
        unknown = set(arm) - {"gravity", "joint_angles"}
        if unknown:
            raise ValueError(f"preset {path}: [arm] has unknown field(s) {sorted(unknown)}; "
                             f"valid: gravity, joint_angles")
        built = []
        for i, table in enumerate(segments):
            if not isinstance(table, dict):
                raise ValueError(f"preset {path}: [[segments]] {i + 1} must be a table")
            table = dict(table)
            base = table.pop("preset", None)
            try:
                if base is not None:
                    if not isinstance(base, str) or "/" in base or "\\" in base:
                        raise ValueError(f"preset must be a preset name, got {base!r}")
                    built.append(LinkParams.from_preset(base).replace(**table))
                else:
                    built.append(LinkParams.from_dict(table))
            except (TypeError, ValueError) as exc:
                raise type(exc)(f"preset {path}: [[segments]] {i + 1}: {exc}") from None
        gravity = arm.get("gravity")
        if isinstance(gravity, str) and gravity.strip().lower() == "none":
            gravity = None
        try:
            return cls(segments=tuple(built), gravity=gravity,
                       joint_angles=arm.get("joint_angles"))
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"preset {path}: {exc}") from None


def with_configuration(arm: ArmParams, configuration, owner: str) -> ArmParams:
    """``arm`` in ``configuration`` (n joint angles [rad], relative as ``joint_angles``;
    None: the arm itself), or TypeError / ValueError naming ``<owner>.configuration``."""
    if configuration is None:
        return arm
    n = arm.n_joints
    if isinstance(configuration, (str, bytes)) or not np.iterable(configuration):
        raise TypeError(f"{owner}.configuration must be {n} joint angles [rad], got "
                        f"{configuration!r}")
    values = list(configuration)
    if len(values) != n:
        raise ValueError(f"{owner}.configuration has {len(values)} angle(s) for an arm of "
                         f"{n} joints")
    angles = tuple(_checks.real(owner, f"configuration[{i}]", v, low=-1e6, high=1e6,
                                unit="rad") for i, v in enumerate(values))
    return arm.replace(joint_angles=angles)


def check_drives(arm: ArmParams, drives: Any):
    """``drives`` as a tuple of one :class:`~flm_exu.drives.Drive` per joint of ``arm``
    (a single drive is accepted for a one-segment arm), each recordable (``to_dict``); or
    one :class:`~flm_exu.drives.Feedback` that drives every joint, returned as it is
    (:func:`check_arm_feedback`).

    Raises
    ------
    TypeError, ValueError
        Naming what is wrong: not a sequence, the wrong number, an element not a Drive.
    """
    from .drives import Drive

    n = arm.n_joints
    if getattr(drives, "feedback", False):
        return check_arm_feedback(arm, drives)
    if isinstance(drives, Drive):
        if n == 1:
            drives = (drives,)
        else:
            raise TypeError(f"an arm of {n} joints needs one drive per joint, a tuple of {n} "
                            f"drives; got one {type(drives).__name__}")
    try:
        drives = tuple(drives)
    except TypeError:
        raise TypeError(f"drives must be a tuple of {n} drives (one per joint), got "
                        f"{type(drives).__name__}") from None
    if len(drives) != n:
        raise ValueError(f"drives has {len(drives)} drive(s) for an arm of {n} joints: give "
                         f"one per joint")
    for i, d in enumerate(drives):
        if not isinstance(d, Drive):
            raise TypeError(f"drives[{i}] must be a Drive (BangBang(), TabulatedTorque(...), "
                            f"...), got {type(d).__name__}")
        d.to_dict()          # a drive the result cannot record is refused before any solver
    return drives


def check_arm_feedback(arm: ArmParams, drive: Any):
    """``drive``, a :class:`~flm_exu.drives.Feedback`, checked to drive ``arm``: its outputs
    the arm's (:func:`flm_exu.outputs.check_arm_outputs`: ``joint_angle_i``, ``joint_rate_i``,
    ``tip_deflection_i``, ``root_strain_i``, i ≤ n), its saturation one limit or one per
    joint; a controller that declares its outputs (a LinearController) with n torques.

    Raises
    ------
    ValueError, TypeError
        Naming ``Feedback.outputs`` / ``Feedback.saturation`` and the valid values.
    """
    from .outputs import arm_outputs, check_arm_outputs

    n = arm.n_joints
    if not drive.for_arm:
        raise ValueError(f"Feedback.outputs = {drive.outputs!r} are a single link's outputs: "
                         f"an arm's Feedback reads the arm's, e.g. outputs="
                         f"flm_exu.outputs.arm_outputs({n}) = {arm_outputs(n)!r}")
    check_arm_outputs("Feedback.outputs", drive.outputs, n)
    drive.joint_limits(n)
    torques = getattr(drive.controller, "n_torques", None)
    if isinstance(torques, int) and torques != n:
        raise ValueError(f"Feedback.controller gives {torques} torque(s) a call; an arm of {n} "
                         f"joints needs {n} (a LinearController with {n} outputs)")
    drive.to_dict()
    return drive


def is_feedback(drives: Any) -> bool:
    """Whether an arm's checked drives are one Feedback for all joints."""
    return bool(getattr(drives, "feedback", False))


def drive_records(drives: Any) -> list:
    """The result's record of an arm's drives: each drive's ``to_dict()`` (one entry for
    a Feedback that drives every joint)."""
    return [drives.to_dict()] if is_feedback(drives) else [d.to_dict() for d in drives]


def check_torque_drives(drives: tuple, owner: str, prescribed: bool = False,
                        refusal: str | None = None) -> None:
    """Refuse, naming the drive, any of ``drives`` that is not a motor torque given in time
    (a Feedback controller, not a TorqueDrive; a prescribed motion unless ``prescribed``):
    what the arm models take. ``owner``: the model's name for the message; ``refusal``:
    why that model has no prescribed joint motion (its message).

    With ``prescribed`` (the ``ancf`` arm) a :class:`~flm_exu.drives.PrescribedMotion` is
    joint i's angle qᵢ(t) = qᵢ(0) + θᵢ(t) (relative, as ``ArmResult.joint_angle``); the arm
    starts at rest in ``ArmParams.joint_angles``, so θᵢ(0) and θ̇ᵢ(0) must be 0 (within
    1e-12: a constraint violated at t = 0 would jerk the chain); torques and motions may be
    mixed."""
    from .drives import TorqueDrive

    if is_feedback(drives):
        return
    for i, d in enumerate(drives):
        if prescribed and getattr(d, "prescribed", False):
            angle, rate = float(d.angle(0.0)), float(d.rate(0.0))
            if not (math.isfinite(angle) and math.isfinite(rate)
                    and abs(angle) <= 1e-12 and abs(rate) <= 1e-12):
                raise ValueError(f"drives[{i}] ({type(d).__name__}) starts at angle "
                                 f"{angle!r} rad, rate {rate!r} rad/s: a prescribed joint "
                                 f"motion is the joint angle's change from "
                                 f"ArmParams.joint_angles[{i}], and the arm starts there at "
                                 f"rest; give a motion with angle(0) = rate(0) = 0 (set the "
                                 f"start in joint_angles)")
            continue
        if getattr(d, "feedback", False):
            raise ValueError(f"drives[{i}] is a Feedback controller (Feedback): one Feedback "
                             f"drives the whole arm, its controller returning one torque per "
                             f"joint: pass it alone, simulate(model, arm, Feedback(...), "
                             f"t_end); in a tuple {owner} takes motor torques only, one per "
                             f"joint (BangBang, TabulatedTorque, ShapedTorque)")
        if getattr(d, "prescribed", False):
            why = refusal or "a kinematic joint drive is not built for it"
            raise ValueError(f"drives[{i}] is a prescribed motion ({type(d).__name__}): "
                             f"{owner} has no prescribed joint motion ({why}); it takes "
                             f"motor torques only, one per joint, or one Feedback (a stiff "
                             f"PD per joint tracks a motion); the amm, ancf and cms arms "
                             f"take prescribed joint motions")
        if not isinstance(d, TorqueDrive):
            raise ValueError(f"drives[{i}] is {type(d).__name__}: {owner} takes motor "
                             f"torques only yet, one per joint (BangBang, TabulatedTorque, "
                             f"ShapedTorque or another TorqueDrive)")


# ------------------------------------------------------------------------ the rigid chain
def _bodies(arm: ArmParams) -> list[dict]:
    """The rigid chain's bodies: for each segment i, its hub (turning with link i), its link
    (a uniform rod), its tip body, and its rotor (on link i−1, or the ground, turning at
    ω_{i−1} + G q̇ᵢ). Each: segment, kind, mass, inertia about its centre, the centre's
    distance from joint i along link i."""
    out = []
    for i, s in enumerate(arm.segments):
        m_link = s.link_mass
        out.append({"i": i, "kind": "link", "m": m_link, "J": m_link * s.length**2 / 12.0,
                    "r": 0.5 * s.length})
        out.append({"i": i, "kind": "hub", "m": 0.0, "J": s.hub_inertia, "r": 0.0})
        if s.payload_mass > 0 or s.payload_inertia > 0:
            out.append({"i": i, "kind": "tip", "m": s.payload_mass, "J": s.payload_inertia,
                        "r": s.payload_radius})
    return out


def rigid_dynamics(arm: ArmParams, q, qd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rigid chain's M(q), the Coriolis and centrifugal torques c(q, q̇) and the gravity
    torques g(q): M q̈ + c + g = τ (joint torques at the drive outputs [N m]).

    Lagrange's equations of the rigid bodies of :func:`_bodies` (links as uniform rods, rigid
    joints: rotor i turns at ω_{i−1} + Gᵢ q̇ᵢ, its kinetic energy ½ Iᵣ (ω_{i−1} + Gᵢ q̇ᵢ)²);
    ∂M/∂q by complex-step differentiation (exact to round-off), c from the Christoffel
    symbols. A one-segment arm: M = LinkParams.rigid_inertia.
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    n = arm.n_joints
    if q.shape != (n,) or qd.shape != (n,):
        raise ValueError(f"rigid_dynamics: q and qd must have {n} entries")
    M = _mass_matrix(arm, q)
    h = 1e-30
    dM = np.empty((n, n, n))
    for k in range(n):
        step = np.zeros(n, dtype=complex)
        step[k] = 1j * h
        dM[:, :, k] = _mass_matrix(arm, q + step).imag / h
    # c_i = Σ_jk (∂M_ij/∂q_k − ½ ∂M_jk/∂q_i) q̇_j q̇_k
    c = np.einsum("ijk,j,k->i", dM, qd, qd) - 0.5 * np.einsum("jki,j,k->i", dM, qd, qd)
    g = _gravity_torques(arm, q)
    return M, c, g


def _absolute(arm: ArmParams, q):
    return np.cumsum(q)


def _mass_matrix(arm: ArmParams, q) -> np.ndarray:
    n = arm.n_joints
    phi = _absolute(arm, q)
    dtype = np.result_type(q, float)
    M = np.zeros((n, n), dtype=dtype)
    lengths = [s.length for s in arm.segments]
    for b in _bodies(arm):
        i = b["i"]
        # the centre's velocity Jacobian: ∂p/∂q_k = Σ_{k<=j<i} L_j u⊥(φ_j) + r u⊥(φ_i)
        Jp = np.zeros((2, n), dtype=dtype)
        for k in range(i + 1):
            for j in range(k, i):
                Jp[:, k] += lengths[j] * np.array([-np.sin(phi[j]), np.cos(phi[j])])
            Jp[:, k] += b["r"] * np.array([-np.sin(phi[i]), np.cos(phi[i])])
        omega = np.zeros(n, dtype=dtype)
        omega[:i + 1] = 1.0                         # ω_i = Σ_{k<=i} q̇_k
        M = M + b["m"] * (Jp.T @ Jp) + b["J"] * np.outer(omega, omega)
    for i, s in enumerate(arm.segments):
        # rotor i: on link i−1 (the ground for i = 0), turning at ω_{i−1} + G q̇_i
        a = np.zeros(n, dtype=dtype)
        a[:i] = 1.0
        a[i] = s.gear_ratio
        M = M + s.rotor_inertia * np.outer(a, a)
    return M


def _gravity_torques(arm: ArmParams, q) -> np.ndarray:
    n = arm.n_joints
    if arm.gravity is None:
        return np.zeros(n)
    phi = _absolute(arm, q)
    lengths = [s.length for s in arm.segments]
    g = np.zeros(n)
    for b in _bodies(arm):
        i = b["i"]
        for k in range(i + 1):
            # ∂y/∂q_k of the centre, times m g: V = Σ m g y
            dy = sum(lengths[j] * math.cos(phi[j]) for j in range(k, i))
            dy += b["r"] * math.cos(phi[i])
            g[k] += b["m"] * arm.gravity * dy
    return g


def rigid_energy(arm: ArmParams, q, qd) -> float:
    """The rigid chain's kinetic plus gravity's potential energy [J] (y = 0 at the base)."""
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    T = 0.5 * qd @ _mass_matrix(arm, q) @ qd
    if arm.gravity is None:
        return float(T)
    phi = _absolute(arm, q)
    lengths = [s.length for s in arm.segments]
    V = 0.0
    for b in _bodies(arm):
        i = b["i"]
        y = sum(lengths[j] * math.sin(phi[j]) for j in range(i)) + b["r"] * math.sin(phi[i])
        V += b["m"] * arm.gravity * y
    return float(T + V)


def rigid_simulate(arm: ArmParams, torques: Callable[[float], Any], t_end: float,
                   times=None, qd0=None, rtol: float = 1e-10, atol: float = 1e-12):
    """The rigid chain under joint torques ``torques(t) -> (n,)`` [N m] from its
    ``joint_angles`` (rates ``qd0``, default 0), by scipy's DOP853: (t, q, q̇) at ``times``.

    The reference the flexible models' rigid limit is held to (very stiff links)."""
    from scipy.integrate import solve_ivp

    n = arm.n_joints
    y0 = np.concatenate([np.asarray(arm.joint_angles, float),
                         np.zeros(n) if qd0 is None else np.asarray(qd0, float)])

    def rhs(t, y):
        q, qd = y[:n], y[n:]
        M, c, g = rigid_dynamics(arm, q, qd)
        tau = np.asarray(torques(t), dtype=float).reshape(n)
        return np.concatenate([qd, np.linalg.solve(M, tau - c - g)])

    t_eval = None if times is None else np.asarray(times, float)
    sol = solve_ivp(rhs, (0.0, float(t_end)), y0, method="DOP853", rtol=rtol, atol=atol,
                    t_eval=t_eval)
    if not sol.success:
        raise RuntimeError(f"rigid_simulate: {sol.message}")
    return sol.t, sol.y[:n].T, sol.y[n:].T
