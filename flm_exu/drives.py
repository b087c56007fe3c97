"""Inputs that drive the manipulator: motor torques and prescribed hub motions.

Two kinds, told apart by ``drive.prescribed``:

- a :class:`TorqueDrive` gives the motor torque u(t) [N m] acting on the rotor
  (:class:`BangBang`, :class:`TabulatedTorque`);
- a :class:`PrescribedMotion` gives the hub angle θ(t) with its rate and acceleration
  (:class:`SpinUp`, :class:`CallableMotion`); the hub then follows it exactly, the rotor, joint
  spring and bearing are bypassed (an ideal drive), and the result reports the torque the drive
  had to apply at the hub.

Every drive lists its ``breakpoints``: times where the input is not smooth. The integrators
end a step exactly there, so that a step never straddles a jump of the input.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

__all__ = ["Drive", "TorqueDrive", "BangBang", "TabulatedTorque", "PrescribedMotion",
           "SpinUp", "CallableMotion", "drive_from_dict"]


def _finite(owner: str, name: str, value: Any, *, positive: bool = False,
            nonnegative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{owner}.{name} must be a real number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or (positive and value <= 0) or (nonnegative and value < 0):
        rng = "(0, inf)" if positive else "[0, inf)" if nonnegative else "(-inf, inf)"
        raise ValueError(f"{owner}.{name} = {value!r} is out of range: valid range is {rng}")
    return value


class Drive(ABC):
    """Common interface of all inputs."""

    prescribed: bool = False

    @abstractmethod
    def breakpoints(self, t_end: float) -> np.ndarray:
        """Times in (0, t_end) where the input or its derivative jumps [s], ascending."""

    def to_dict(self) -> dict[str, Any]:
        """Type name and parameters, for result metadata and cache keys."""
        return {"type": type(self).__name__, **asdict(self)}  # type: ignore[call-overload]


class TorqueDrive(Drive):
    """A motor torque u(t) [N m] acting on the rotor."""

    prescribed = False

    @abstractmethod
    def torque(self, t: float | np.ndarray) -> float | np.ndarray:
        """Motor torque at time(s) ``t`` [N m]."""


@dataclass(frozen=True)
class BangBang(TorqueDrive):
    """The paper's bang-bang torque (its Fig. 3).

    u = +amplitude on [t_on, t_switch), −amplitude on [t_switch, t_off), 0 otherwise.

    Parameters
    ----------
    amplitude : float
        Torque level [N m]; the paper's 0.3 N m.
    t_on, t_switch, t_off : float
        Switching times [s], 0 ≤ t_on ≤ t_switch ≤ t_off; the paper's 0.2, 0.5, 0.8 s.
    """

    amplitude: float = 0.3
    t_on: float = 0.2
    t_switch: float = 0.5
    t_off: float = 0.8

    def __post_init__(self) -> None:
        for key in ("amplitude", "t_on", "t_switch", "t_off"):
            object.__setattr__(self, key, _finite("BangBang", key, getattr(self, key),
                                                  nonnegative=key != "amplitude"))
        if not self.t_on <= self.t_switch <= self.t_off:
            raise ValueError(f"BangBang needs 0 <= t_on <= t_switch <= t_off, got t_on="
                             f"{self.t_on}, t_switch={self.t_switch}, t_off={self.t_off} s")

    def torque(self, t):
        t = np.asarray(t, dtype=float)
        u = np.where((t >= self.t_on) & (t < self.t_switch), self.amplitude, 0.0)
        u = np.where((t >= self.t_switch) & (t < self.t_off), -self.amplitude, u)
        return float(u) if u.ndim == 0 else u

    def breakpoints(self, t_end):
        times = {self.t_on, self.t_switch, self.t_off}
        return np.array(sorted(x for x in times if 0.0 < x < t_end))

    def rigid_body_motion(self, inertia: float, t) -> tuple:
        """Angle [rad] and rate [rad/s] of a free rigid body of ``inertia`` [kg m²] at ``t``.

        Exact: θ(t) = (1/J) ∫₀ᵗ (t − s) u(s) ds for this piecewise-constant u, from rest.
        """
        t = np.asarray(t, dtype=float)
        angle = np.zeros_like(t)
        rate = np.zeros_like(t)
        for start, end, level in ((self.t_on, self.t_switch, self.amplitude),
                                  (self.t_switch, self.t_off, -self.amplitude)):
            span = np.clip(t - start, 0.0, end - start)  # time spent in this segment so far
            rate += level * span
            angle += level * span * (t - start - 0.5 * span)
        return angle / inertia, rate / inertia


@dataclass(frozen=True)
class TabulatedTorque(TorqueDrive):
    """A motor torque interpolated piecewise linearly in a table.

    Before the first and after the last time the end values hold.

    Parameters
    ----------
    times : array_like
        Strictly increasing times [s].
    torques : array_like
        Torques at those times [N m].
    """

    times: tuple = field(default=())
    torques: tuple = field(default=())

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=float).ravel()
        torques = np.asarray(self.torques, dtype=float).ravel()
        if times.size < 2 or times.shape != torques.shape:
            raise ValueError("TabulatedTorque needs times and torques of equal length >= 2, got "
                             f"{times.size} times and {torques.size} torques")
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(torques))):
            raise ValueError("TabulatedTorque.times and .torques must be finite")
        if np.any(np.diff(times) <= 0):
            raise ValueError("TabulatedTorque.times must be strictly increasing")
        object.__setattr__(self, "times", tuple(times.tolist()))
        object.__setattr__(self, "torques", tuple(torques.tolist()))

    def torque(self, t):
        u = np.interp(t, self.times, self.torques)
        return float(u) if np.ndim(u) == 0 else u

    def breakpoints(self, t_end):
        return np.array([x for x in self.times if 0.0 < x < t_end])


class PrescribedMotion(Drive):
    """A prescribed hub angle θ(t) [rad] with rate [rad/s] and acceleration [rad/s²]."""

    prescribed = True

    @abstractmethod
    def angle(self, t): ...

    @abstractmethod
    def rate(self, t): ...

    @abstractmethod
    def acceleration(self, t): ...


@dataclass(frozen=True)
class SpinUp(PrescribedMotion):
    """Smooth spin-up to a constant rate (the classic rotating-beam test motion).

    θ(t) = (Ω/T)[t²/2 + (T/2π)²(cos(2πt/T) − 1)] for t ≤ T, then Ω(t − T/2).

    Parameters
    ----------
    omega : float
        Final rate Ω [rad/s].
    t_ramp : float
        Ramp time T [s], > 0.
    """

    omega: float = 4.0
    t_ramp: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "omega", _finite("SpinUp", "omega", self.omega))
        object.__setattr__(self, "t_ramp", _finite("SpinUp", "t_ramp", self.t_ramp,
                                                   positive=True))

    def angle(self, t):
        t = np.asarray(t, dtype=float)
        w, T = self.omega, self.t_ramp
        ramp = (w / T) * (0.5 * t**2 + (T / (2 * np.pi)) ** 2 * (np.cos(2 * np.pi * t / T) - 1))
        out = np.where(t <= T, ramp, w * (t - 0.5 * T))
        return float(out) if out.ndim == 0 else out

    def rate(self, t):
        t = np.asarray(t, dtype=float)
        w, T = self.omega, self.t_ramp
        ramp = (w / T) * (t - (T / (2 * np.pi)) * np.sin(2 * np.pi * t / T))
        out = np.where(t <= T, ramp, w)
        return float(out) if out.ndim == 0 else out

    def acceleration(self, t):
        t = np.asarray(t, dtype=float)
        w, T = self.omega, self.t_ramp
        out = np.where(t <= T, (w / T) * (1 - np.cos(2 * np.pi * t / T)), 0.0)
        return float(out) if out.ndim == 0 else out

    def breakpoints(self, t_end):
        return np.array([self.t_ramp]) if 0.0 < self.t_ramp < t_end else np.array([])


@dataclass(frozen=True)
class CallableMotion(PrescribedMotion):
    """A prescribed hub motion from three user functions of time.

    Parameters
    ----------
    angle_fn, rate_fn, acceleration_fn : callable
        θ(t) [rad], θ̇(t) [rad/s], θ̈(t) [rad/s²]; scalar in, scalar out. The caller is
        responsible for their consistency (rate the derivative of angle, …).
    breaks : tuple of float
        Times where the motion is not smooth [s].
    label : str
        A name for metadata and cache keys (the functions themselves are not hashable data).
    """

    angle_fn: Callable[[float], float] = field(repr=False, default=None)  # type: ignore[assignment]
    rate_fn: Callable[[float], float] = field(repr=False, default=None)  # type: ignore[assignment]
    acceleration_fn: Callable[[float], float] = field(repr=False, default=None)  # type: ignore[assignment]
    breaks: tuple = ()
    label: str = "callable"

    def __post_init__(self) -> None:
        for key in ("angle_fn", "rate_fn", "acceleration_fn"):
            if not callable(getattr(self, key)):
                raise TypeError(f"CallableMotion.{key} must be a callable of time t [s]")
        object.__setattr__(self, "breaks", tuple(float(b) for b in self.breaks))

    def angle(self, t):
        return np.vectorize(self.angle_fn, otypes=[float])(t) if np.ndim(t) else float(self.angle_fn(t))

    def rate(self, t):
        return np.vectorize(self.rate_fn, otypes=[float])(t) if np.ndim(t) else float(self.rate_fn(t))

    def acceleration(self, t):
        return (np.vectorize(self.acceleration_fn, otypes=[float])(t) if np.ndim(t)
                else float(self.acceleration_fn(t)))

    def breakpoints(self, t_end):
        return np.array(sorted(b for b in self.breaks if 0.0 < b < t_end))

    def to_dict(self) -> dict[str, Any]:
        return {"type": "CallableMotion", "label": self.label, "breaks": list(self.breaks)}


_DRIVES = {cls.__name__: cls for cls in (BangBang, TabulatedTorque, SpinUp)}


def drive_from_dict(data: dict[str, Any]) -> Drive:
    """Rebuild a drive from :meth:`Drive.to_dict` (not possible for :class:`CallableMotion`)."""
    data = dict(data)
    kind = data.pop("type", None)
    if kind not in _DRIVES:
        raise ValueError(f"cannot rebuild drive of type {kind!r}; known: {', '.join(_DRIVES)}")
    return _DRIVES[kind](**data)
