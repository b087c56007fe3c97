"""Inputs that drive the manipulator: motor torques and prescribed hub motions.

Two kinds, told apart by ``drive.prescribed``:

- a :class:`TorqueDrive` gives the motor torque u(t) [N m] acting on the rotor
  (:class:`BangBang`, :class:`TabulatedTorque`, :class:`ShapedTorque`), or, for a
  :class:`Feedback` drive (``drive.feedback`` True), a controller computes it from the
  model's outputs at sample instants;
- a :class:`PrescribedMotion` gives the hub angle θ(t) with its rate and acceleration
  (:class:`SpinUp`, :class:`CallableMotion`); the hub then follows it exactly, the rotor, joint
  spring and bearing are bypassed (an ideal drive), and the result reports the torque the drive
  had to apply at the hub.

Every drive lists its ``breakpoints``: times where the input is not smooth. The integrators
end a step exactly there, so that a step never straddles a jump of the input.
"""

from __future__ import annotations

import dis
import math
import numbers
from abc import ABC, abstractmethod
from copy import deepcopy
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from types import CodeType, FunctionType, MappingProxyType, ModuleType
from typing import Any, Callable

import numpy as np

from . import _checks
from .outputs import OUTPUTS, check_outputs, is_arm_outputs

__all__ = ["Drive", "TorqueDrive", "BangBang", "TabulatedTorque", "ShapedTorque", "Feedback",
           "OUTPUTS", "PrescribedMotion", "SpinUp", "CallableMotion", "drive_from_dict"]

# Drive values are finite with |value| < 1e100: far beyond any physical torque, rate or time,
# and small enough that the models' products of them (u t², Ω² L, ...) cannot overflow.
_BOUND = 1e100


def _real(owner: str, name: str, value: Any, *, low: float = -_BOUND,
          low_open: bool = True, unit: str = "") -> float:
    """A finite real in (low, 1e100) (low included unless ``low_open``) as a float, or raise
    naming ``owner.name`` and the range. numpy scalars are accepted, bools refused."""
    return _checks.real(owner, name, value, low=low, high=_BOUND, low_open=low_open,
                        high_open=True, unit=unit)


def _strictly_increasing(owner: str, name: str, times) -> None:
    """Raise ValueError naming the first pair of ``times`` [s] that does not increase."""
    steps = np.diff(times)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise ValueError(f"{owner}.{name} must be strictly increasing, got "
                         f"{name}[{i}] = {times[i]!r} s, {name}[{i + 1}] = {times[i + 1]!r} s")


def _reals(owner: str, name: str, values: Any, *, unit: str = "") -> tuple:
    """A sequence of finite reals in (-1e100, 1e100), as a tuple of floats; each bad element
    is named ``owner.name[i]``."""
    if isinstance(values, (str, bytes)) or not np.iterable(values):
        raise TypeError(f"{owner}.{name} must be a sequence of real numbers"
                        f"{' [' + unit + ']' if unit else ''}, got {values!r}")
    try:
        items = np.asarray(values, dtype=object).ravel()  # object: no silent str -> float
    except ValueError:   # ragged nesting
        raise TypeError(f"{owner}.{name} must be a flat sequence of real numbers, got "
                        f"{values!r}") from None
    return tuple(_real(owner, f"{name}[{i}]", v, unit=unit) for i, v in enumerate(items))


class Drive(ABC):
    """Common interface of all inputs."""

    prescribed: bool = False
    #: True for a closed-loop drive (:class:`Feedback`): the torque is not a function of time
    feedback: bool = False
    #: True when the torque is piecewise linear between its breakpoints (the models may then
    #: integrate it exactly segment by segment)
    piecewise_linear: bool = False

    @abstractmethod
    def breakpoints(self, t_end: float) -> np.ndarray:
        """Times in (0, t_end) where the input or its derivative jumps [s], ascending."""

    def to_dict(self) -> dict[str, Any]:
        """Type name and parameters, for result metadata and cache keys (a dataclass drive's
        fields; a drive of another kind must define its own ``to_dict``)."""
        if not is_dataclass(self):
            raise TypeError(f"drive {type(self).__name__} is not a dataclass: make it a "
                            f"@dataclass(frozen=True) (its fields are the drive's record in "
                            f"the result) or give it a to_dict() method")
        values = {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]
        if any(not isinstance(v, _PLAIN) for v in values.values()):
            values = asdict(self)      # type: ignore[call-overload]  (nested: deep copies)
        return {"type": type(self).__name__, **values}


#: field values to_dict can return as they are (immutable; ``asdict`` would copy them
#: recursively, at ~60 µs a call: a tenth of a paper-case AMM run)
_PLAIN = (int, float, str, bool, type(None))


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
        Torque level [N m], finite with |amplitude| < 1e100; the paper's 0.3 N m.
    t_on, t_switch, t_off : float
        Switching times [s], 0 ≤ t_on ≤ t_switch ≤ t_off < 1e100; the paper's 0.2, 0.5, 0.8 s.

    numpy scalars are accepted; every value is checked and a bad one named
    (``BangBang.t_on``) with its range.
    """

    piecewise_linear = True   # class attribute, not a field

    amplitude: float = 0.3
    t_on: float = 0.2
    t_switch: float = 0.5
    t_off: float = 0.8

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", _real("BangBang", "amplitude", self.amplitude,
                                                    unit="N m"))
        for key in ("t_on", "t_switch", "t_off"):
            object.__setattr__(self, key, _real("BangBang", key, getattr(self, key), low=0.0,
                                                low_open=False, unit="s"))
        if not self.t_on <= self.t_switch <= self.t_off:
            raise ValueError(f"BangBang needs 0 <= t_on <= t_switch <= t_off, got t_on="
                             f"{self.t_on}, t_switch={self.t_switch}, t_off={self.t_off} s")

    def torque(self, t):
        if type(t) is float:     # the scalar path a solver's user function takes (exact)
            if self.t_on <= t < self.t_switch:
                return self.amplitude
            return -self.amplitude if self.t_switch <= t < self.t_off else 0.0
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
        Strictly increasing times [s], at least two, finite with |t| < 1e100.
    torques : array_like
        Torques at those times [N m], finite with |u| < 1e100.

    Each element is checked (numpy scalars accepted, strings and bools refused) and a bad one
    named, e.g. ``TabulatedTorque.times[1]``.
    """

    piecewise_linear = True   # class attribute, not a field

    times: tuple = field(default=())
    torques: tuple = field(default=())

    def __post_init__(self) -> None:
        times = _reals("TabulatedTorque", "times", self.times, unit="s")
        torques = _reals("TabulatedTorque", "torques", self.torques, unit="N m")
        if len(times) < 2 or len(times) != len(torques):
            raise ValueError("TabulatedTorque.times and .torques must have equal length >= 2, "
                             f"got {len(times)} times and {len(torques)} torques")
        _strictly_increasing("TabulatedTorque", "times", times)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "torques", torques)

    def torque(self, t):
        u = np.interp(t, self.times, self.torques)
        return float(u) if np.ndim(u) == 0 else u

    def breakpoints(self, t_end):
        return np.array([x for x in self.times if 0.0 < x < t_end])


@dataclass(frozen=True)
class ShapedTorque(TorqueDrive):
    """A torque convolved with a sequence of impulses (an input shaper's output).

    u(t) = Σᵢ Aᵢ · base.torque(t − tᵢ): the base torque, delayed by each impulse time tᵢ and
    scaled by its amplitude Aᵢ. Build it with :func:`flm_exu.shape_input`, which designs the
    impulses (ZV, ZVD, EI) against the link's modes.

    Parameters
    ----------
    base : TorqueDrive
        The torque that is shaped (not a :class:`Feedback`). It is evaluated at t − tᵢ, also
        before its own start: a :class:`BangBang` is zero there, a :class:`TabulatedTorque`
        holds its first value (so a table that starts at a non-zero torque stays continuous).
    times : tuple of float
        Impulse times tᵢ [s], 0 ≤ t₀ < t₁ < … < 1e100 (strictly increasing).
    amplitudes : tuple of float
        Impulse amplitudes Aᵢ [-], finite, as many as ``times``. A shaper's sum to 1, so that
        the shaped torque has the base's net impulse and the same final rigid-body motion;
        this class does not require it.
    """

    base: TorqueDrive = field(default_factory=lambda: BangBang())
    times: tuple = (0.0,)
    amplitudes: tuple = (1.0,)

    def __post_init__(self) -> None:
        if not isinstance(self.base, TorqueDrive) or self.base.feedback:
            raise TypeError(f"ShapedTorque.base must be a TorqueDrive that is a function of "
                            f"time (BangBang, TabulatedTorque, ShapedTorque, ...), got "
                            f"{type(self.base).__name__}")
        times = _reals("ShapedTorque", "times", self.times, unit="s")
        amplitudes = _reals("ShapedTorque", "amplitudes", self.amplitudes)
        if len(times) < 1 or len(times) != len(amplitudes):
            raise ValueError("ShapedTorque.times and .amplitudes must have equal length >= 1, "
                             f"got {len(times)} times and {len(amplitudes)} amplitudes")
        if times[0] < 0.0:
            raise ValueError(f"ShapedTorque.times[0] = {times[0]!r} is out of range: valid "
                             f"range is [0, 1e+100) s (a shaper cannot act before its input)")
        _strictly_increasing("ShapedTorque", "times", times)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "amplitudes", amplitudes)

    @property
    def piecewise_linear(self) -> bool:  # type: ignore[override]
        """Piecewise linear between breakpoints when the base is."""
        return bool(self.base.piecewise_linear)

    def torque(self, t):
        t = np.asarray(t, dtype=float)
        u = np.zeros_like(t)
        for t_i, a_i in zip(self.times, self.amplitudes):   # few impulses: loop, t vectorised
            u = u + a_i * np.asarray(self.base.torque(t - t_i), dtype=float)
        return float(u) if u.ndim == 0 else u

    def breakpoints(self, t_end):
        # each impulse time (the base may start with a kink at its t = 0, which its own
        # breakpoints in (0, t_end) do not list) and the base's breakpoints shifted by it
        points = []
        for t_i in self.times:
            if t_i >= t_end:
                break
            points.append(t_i)
            points.extend(np.asarray(self.base.breakpoints(t_end - t_i), dtype=float) + t_i)
        points = np.unique(np.asarray(points, dtype=float))
        return points[(points > 0.0) & (points < t_end)]

    def to_dict(self) -> dict[str, Any]:
        return {"type": "ShapedTorque", "base": self.base.to_dict(),
                "times": list(self.times), "amplitudes": list(self.amplitudes)}


_IMMUTABLE = (type(None), bool, int, float, complex, str, bytes, numbers.Number, range,
              type, ModuleType)


def _immutable(value: Any, depth: int = 0) -> bool:
    """Whether ``value`` cannot change: a number, a string, a read-only array, a module or
    class, a tuple or frozenset of such, or a function that keeps no state."""
    if depth > 4:
        return False
    if isinstance(value, _IMMUTABLE) or isinstance(value, np.generic):
        return True
    if isinstance(value, np.ndarray):
        return not value.flags.writeable and value.dtype != object
    if isinstance(value, (tuple, frozenset)):
        return all(_immutable(item, depth + 1) for item in value)
    if isinstance(value, FunctionType):
        return _keeps_no_state(value, depth + 1)
    return False


def _keeps_no_state(function: Any, depth: int = 0) -> bool:
    """Whether ``function`` is a plain Python function that keeps no state of its own: it
    rebinds no free or global name (no ``nonlocal``/``global`` assignment), its closure
    cells and defaults are immutable (:func:`_immutable`), and every global name it reads is
    immutable too: a module, a class, a builtin (but ``globals``, ``vars``, ``eval``,
    ``exec``), a number, a string, a read-only array, a tuple of such, or a function that
    keeps no state itself. Anything else it reads (a module-level list, a writable array, an
    object, an iterator) it could change, and a second loop would change it again."""
    if not isinstance(function, FunctionType):
        return False
    code = function.__code__
    namespace = getattr(function, "__globals__", {})
    builtins = namespace.get("__builtins__", {})
    builtins = builtins if isinstance(builtins, dict) else vars(builtins)
    codes = [code] + [c for c in code.co_consts if isinstance(c, CodeType)]
    for each in codes:
        for instruction in dis.get_instructions(each):
            if instruction.opname != "LOAD_GLOBAL":
                continue
            name = instruction.argval
            if name in namespace:
                value = namespace[name]
                if value is function:
                    continue            # (recursion)
                if not (isinstance(value, (ModuleType, type)) or _immutable(value, depth + 1)):
                    return False
            elif name in _REFLECTIVE or name not in builtins:
                return False
    for instruction in dis.get_instructions(code):
        if instruction.opname in ("STORE_ATTR", "DELETE_ATTR"):
            return False           # it sets an attribute: of itself, or of what it holds
        if instruction.opname in ("STORE_DEREF", "DELETE_DEREF", "STORE_GLOBAL",
                                  "DELETE_GLOBAL"):
            if instruction.opname.endswith("DEREF") and instruction.argval in code.co_cellvars:
                continue       # a variable of its own that an inner function reads
            return False
    for const in code.co_consts:   # nested functions (a lambda inside) rebind nothing either
        if isinstance(const, CodeType) and any(
                (i.opname in ("STORE_DEREF", "STORE_GLOBAL")
                 and i.argval not in const.co_cellvars) or i.opname == "STORE_ATTR"
                for i in dis.get_instructions(const)):
            return False
    cells = [cell.cell_contents for cell in (function.__closure__ or ())
             if _filled(cell)]
    defaults = list(function.__defaults__ or ()) + list((function.__kwdefaults__ or {}).values())
    return all(_immutable(value, depth) for value in cells + defaults)


#: builtins that reach a module's namespace (a function could change any global through them)
_REFLECTIVE = frozenset({"globals", "vars", "eval", "exec", "setattr", "delattr",
                         "__import__"})


def _functions_held(obj: Any) -> list:
    """The plain functions an object holds in its attributes, directly or in a tuple, list
    or dict there (what a deep copy shares with the original)."""
    found = []
    for value in vars(obj).values() if hasattr(obj, "__dict__") else ():
        items = (value.values() if isinstance(value, dict)
                 else value if isinstance(value, (tuple, list)) else (value,))
        found += [item for item in items if isinstance(item, FunctionType)]
    return found


def _filled(cell) -> bool:
    try:
        cell.cell_contents
    except ValueError:        # an empty cell (a name bound later)
        return False
    return True


@dataclass(frozen=True)
class Feedback(TorqueDrive):
    """A sampled-data controller: the motor torque from the model's outputs (zero-order hold).

    At every sample instant t_k = k · sample_time (k = 0, 1, …) the model measures the named
    outputs, calls :meth:`evaluate` (t_k, y) and holds the returned torque on [t_k, t_{k+1}).
    The outputs are those of the state reached at t_k under the torque held before
    (t_k⁻: for ``tip_acceleration`` the acceleration with the previous torque, zero torque at
    t_0 = 0), so the new torque never feeds back into its own measurement (no algebraic loop).

    Parameters
    ----------
    controller : callable
        ``controller(t, y) -> torque``: t the sample instant [s], y a read-only mapping from
        each name in ``outputs`` to its value at t (SI units, see :data:`~flm_exu.outputs.OUTPUTS`);
        returns the motor torque [N m] as a finite real scalar (a Python or numpy number, or a 0-d
        array; a shape-(1,) array is refused: return ``float(u[0])``). A model calls it exactly once
        per sample instant, in increasing time, in one run (never again for a repeated or rejected
        step), so the controller may keep its own state (an observer, an integrator). A controller
        with a ``reset()`` method (e.g. :class:`flm_exu.control.LinearController`) is reset at the
        first sample, t = 0, so one Feedback can drive several runs; any other stateful controller
        must be made anew for each run. The ``amm`` model runs a LinearController (not a subclass
        that overrides its call) in its compiled loop, with the same result and end state, at the
        cost of a plain torque; a Python controller costs a call per sample.
    outputs : tuple of str
        The outputs the controller reads, each one of :data:`~flm_exu.outputs.OUTPUTS`, no repeats.
        A controller that declares the outputs it reads as an ``outputs`` attribute (a tuple of
        names, as :class:`flm_exu.control.LinearController` does) must find all of them here
        (ValueError otherwise); a plain callable declares nothing.
    sample_time : float
        Sampling period T [s], 0 < T < 1e100. A model may require it to be a whole number of
        its own time steps (:meth:`steps_per_sample`).
    saturation : float, tuple of float, or None
        Torque limit [N m] > 0: the torque is clipped to ±saturation. None: no limit. For an
        arm, one number for every joint or a tuple of one limit per joint (motor side).

    Arms
    ----
    One Feedback drives every joint of an :class:`~flm_exu.arm.ArmParams`
    (``simulate("amm", arm, Feedback(...), t_end)``): its ``outputs`` are then the arm's
    (``joint_angle_i``, ``joint_rate_i``, ``tip_deflection_i``, ``root_strain_i``, i = 1 … n:
    :data:`flm_exu.outputs.ARM_OUTPUT_KINDS`; all of them, in their order:
    :func:`flm_exu.outputs.arm_outputs`), and the controller returns one motor torque per
    joint [N m] (a sequence or array of n; :meth:`evaluate_joints`). A
    :class:`~flm_exu.controllers.LinearController` with n outputs is such a controller.

    Notes
    -----
    A feedback drive holds code, so :meth:`to_dict` cannot rebuild it: study cases refuse it
    (their cache keys are made of the drive's data); run it with :func:`flm_exu.simulate`.
    ``torque(t)`` does not exist for it (the torque depends on the state): models check
    ``drive.feedback`` and call :meth:`evaluate`.
    """

    feedback = True   # class attribute, not a field

    controller: Callable[[float, Any], Any] = field(default=None)  # type: ignore[assignment]
    outputs: tuple = ("hub_angle", "hub_rate")
    sample_time: float = 1e-3
    saturation: float | None = None

    def __post_init__(self) -> None:
        if not callable(self.controller):
            raise TypeError(f"Feedback.controller must be a callable controller(t, y) -> torque "
                            f"[N m], got {self.controller!r}")
        if is_arm_outputs(self.outputs):
            # an arm's controller (flm_exu.outputs.ARM_OUTPUT_KINDS: joint_angle_1, ...);
            # the arm model checks them against its joints
            outputs = (self.outputs,) if isinstance(self.outputs, str) else tuple(self.outputs)
            if len(set(outputs)) != len(outputs):
                raise ValueError(f"Feedback.outputs has repeated names: {outputs!r}")
        else:
            outputs = check_outputs("Feedback.outputs", self.outputs, error=TypeError)
        object.__setattr__(self, "outputs", outputs)
        declared = getattr(self.controller, "outputs", None)
        if isinstance(declared, (tuple, list)) and all(isinstance(n, str) for n in declared):
            # a controller that names what it reads (a LinearController): an output not
            # handed over would fail at the first sample, deep in a run, as a bare KeyError
            unread = [name for name in declared if name not in outputs]
            if unread:
                raise ValueError(f"Feedback.outputs = {outputs!r} lacks {unread}, which the "
                                 f"controller reads (its outputs: {tuple(declared)!r}); hand "
                                 f"over every output it reads (controller.feedback() does)")
        object.__setattr__(self, "sample_time", _real("Feedback", "sample_time",
                                                      self.sample_time, low=0.0, unit="s"))
        designed = getattr(self.controller, "sample_time", None)
        stateful = getattr(getattr(self.controller, "system", None), "nstates", 1) > 0
        if (isinstance(designed, float) and stateful
                and not math.isclose(designed, self.sample_time, rel_tol=1e-9)):
            # a discrete law run at another rate has other dynamics (poles z = e^{sT})
            raise ValueError(f"Feedback.sample_time = {self.sample_time!r} s, but the "
                             f"controller was discretised at {designed!r} s: use its sample "
                             f"time (e.g. controller.feedback())")
        if self.saturation is not None and np.iterable(self.saturation) \
                and not isinstance(self.saturation, str):
            # per joint of an arm: one limit per joint (the arm model checks the count)
            limits = _reals("Feedback", "saturation", self.saturation, unit="N m")
            if not limits:
                raise ValueError("Feedback.saturation: give one limit per joint [N m], or "
                                 "one number, or None")
            object.__setattr__(self, "saturation", tuple(
                _real("Feedback", f"saturation[{i}]", v, low=0.0, unit="N m")
                for i, v in enumerate(limits)))
        elif self.saturation is not None:
            object.__setattr__(self, "saturation", _real("Feedback", "saturation",
                                                         self.saturation, low=0.0, unit="N m"))

    def fresh(self) -> "Feedback | None":
        """This feedback with a controller that starts anew, for a companion run that closes
        the same loop (the validity checks' companions), or None where the controller cannot
        be run again without touching the one the run used.

        A controller with a ``reset()`` method is deep-copied (the copy is reset at its first
        sample, as every run resets it): the run's controller and its end state are left as
        the run left them. A plain function that keeps no state is called again as it is:
        it rebinds no ``nonlocal`` or global name, sets no attribute, and its closure and
        defaults hold only immutable values (numbers, strings, tuples of them, read-only
        arrays, modules, classes, functions of the same kind). A copied controller that is
        the controller itself, or holds functions (a LinearController's references) that
        keep state, is none. Anything else (a callable object without
        ``reset()``, a closure over a list or a writable array) may keep state that a second
        loop would corrupt: None, and the companions replay the torque the run applied."""
        controller = self.controller
        if callable(getattr(controller, "reset", None)):
            try:
                copy = deepcopy(controller)
            except Exception:     # noqa: BLE001  (an uncopyable controller: replay instead)
                return None
            # a copy that is the controller itself (a function with a reset attribute, a
            # __deepcopy__ returning self), or that calls the user's own functions (its
            # references: a function is never copied) which keep state, is no fresh copy
            if copy is controller or not all(
                    _keeps_no_state(function) for function in _functions_held(copy)):
                return None
            return replace(self, controller=copy)
        return self if _keeps_no_state(controller) else None

    def torque(self, t):
        raise TypeError("a Feedback drive has no torque(t): its torque depends on the state. "
                        "Models call Feedback.evaluate(t, y) at each sample instant "
                        "(drive.feedback is True)")

    def _call(self, t: float, y, caller: str):
        """The controller's raw answer at ``t`` to the outputs ``y`` (the one prologue of
        :meth:`evaluate` and :meth:`evaluate_joints`, ``caller`` naming the one in the
        messages): every output present, read-only floats, ``reset()`` at the run's start,
        the controller's own exception noted with the time and the outputs."""
        missing = [name for name in self.outputs if name not in y]
        if missing:
            raise KeyError(f"Feedback.{caller} at t = {t:.9g} s: the model gave no value for "
                           f"output(s) {missing} (it gave {sorted(map(str, y))})")
        values = MappingProxyType({name: float(y[name]) for name in self.outputs})
        if t <= 0.0 and callable(getattr(self.controller, "reset", None)):
            self.controller.reset()     # a run starts: a stateful controller starts afresh
        try:
            return self.controller(t, values)
        except Exception as error:
            error.add_note(f"in Feedback controller {_qualified_name(self.controller)} at "
                           f"t = {t:.9g} s with y = {dict(values)}")
            raise

    def evaluate(self, t: float, y: Any) -> float:
        """The torque to hold from sample instant ``t`` on [N m].

        Parameters
        ----------
        t : float
            Sample instant [s].
        y : mapping
            Value of (at least) every name in ``outputs`` at ``t``; other entries are ignored.

        Returns
        -------
        float
            controller(t, y) checked to be a finite real scalar, clipped to ±saturation.

        Raises
        ------
        KeyError
            If ``y`` lacks one of ``outputs`` (a model error).
        TypeError, ValueError
            If the controller returns a non-scalar, non-real or non-finite torque; the message
            names the time and the value. An exception raised by the controller itself
            propagates with a note naming the time and the outputs.
        """
        u = self._call(t, y, "evaluate")
        if type(u) is not float:      # the common case needs no further type checks
            u = self._scalar(t, u)
        if not math.isfinite(u):
            raise ValueError(f"Feedback controller returned torque {u!r} at t = {t:.9g} s: it "
                             f"must be a finite real scalar [N m]")
        if self.saturation is not None:
            u = min(max(u, -self.saturation), self.saturation)
        return u

    @property
    def for_arm(self) -> bool:
        """Whether this Feedback reads an arm's outputs (``joint_angle_1``, ...:
        :data:`flm_exu.outputs.ARM_OUTPUT_KINDS`) and drives every joint of an arm."""
        return is_arm_outputs(self.outputs)

    def joint_limits(self, n: int) -> np.ndarray:
        """The saturation per joint of an arm of ``n`` joints [N m] (inf: none); ValueError
        naming ``Feedback.saturation`` when it gives neither one limit nor n."""
        if self.saturation is None:
            return np.full(n, math.inf)
        if isinstance(self.saturation, tuple):
            if len(self.saturation) != n:
                raise ValueError(f"Feedback.saturation gives {len(self.saturation)} limits for "
                                 f"an arm of {n} joints: give one per joint [N m], one number "
                                 f"for all, or None")
            return np.array(self.saturation, dtype=float)
        return np.full(n, float(self.saturation))

    def evaluate_joints(self, t: float, y: Any, n: int) -> np.ndarray:
        """An arm's torques to hold from sample instant ``t`` on, one per joint [N m].

        Parameters
        ----------
        t : float
            Sample instant [s].
        y : mapping
            Value of (at least) every name in ``outputs`` at ``t`` (the arm's outputs,
            :func:`flm_exu.outputs.arm_outputs`).
        n : int
            The arm's joints.

        Returns
        -------
        ndarray (n,)
            controller(t, y) checked to be n finite reals (a sequence or array of n; a plain
            number only for n = 1), each clipped to its joint's ±saturation
            (:meth:`joint_limits`).

        Raises
        ------
        KeyError
            If ``y`` lacks one of ``outputs`` (a model error).
        TypeError, ValueError
            If the controller returns anything but n finite reals; the message names the
            time and the value. The controller's own exception propagates with a note.
        """
        u = self._call(t, y, "evaluate_joints")
        if type(u) is np.ndarray and u.shape == (n,) and u.dtype == np.float64 \
                and np.isfinite(u).all():
            torques = u                          # the common case: no further checks
        else:
            torques = self._torques(t, u, n)
        limits = self.joint_limits(n)
        if not np.isinf(limits).all():
            torques = np.minimum(np.maximum(torques, -limits), limits)
        return torques

    @staticmethod
    def _torques(t: float, u: Any, n: int) -> np.ndarray:
        """The controller's output ``u`` as n finite torques, or TypeError / ValueError
        naming the time and the value."""
        where = f"Feedback controller returned torques {u!r} at t = {t:.9g} s"
        if isinstance(u, (bool, np.bool_, str, bytes)):
            raise TypeError(f"{where}: it must return {n} finite real torques [N m], one per "
                            f"joint, not {type(u).__name__}")
        if isinstance(u, np.ndarray) and u.dtype.kind not in "iuf":
            raise TypeError(f"{where}: an array of dtype {u.dtype}; return {n} real torques")
        try:
            torques = np.array(u, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"{where}: it must return {n} finite real torques [N m], one per "
                            f"joint") from None
        if torques.ndim == 0 and n == 1:
            torques = torques.reshape(1)
        if torques.shape != (n,):
            raise ValueError(f"{where}: it must return {n} torques [N m] (one per joint), got "
                             f"shape {torques.shape}")
        if not np.all(np.isfinite(torques)):
            raise ValueError(f"{where}: every torque must be a finite real [N m]")
        return torques

    @staticmethod
    def _scalar(t: float, u: Any) -> float:
        """The controller's output ``u`` as a float, or TypeError naming the time and value."""
        where = f"Feedback controller returned torque {u!r} at t = {t:.9g} s"
        if isinstance(u, (bool, np.bool_)) or not isinstance(u, (numbers.Real, np.ndarray)):
            raise TypeError(f"{where}: it must be a finite real scalar [N m], not "
                            f"{type(u).__name__}")
        if isinstance(u, np.ndarray):
            if u.ndim != 0 or u.dtype.kind not in "iuf":
                raise TypeError(f"{where}: it must be a finite real scalar [N m], not an array "
                                f"of shape {u.shape} and dtype {u.dtype} (return e.g. "
                                f"float(u[0]))")
            u = u.item()
        return float(u)

    def sample_times(self, t_end: float) -> np.ndarray:
        """All sample instants k T in [0, t_end) [s] (k T computed by multiplication: no drift)."""
        n = max(int(math.ceil(t_end / self.sample_time - 1e-9)), 0)
        times = np.arange(n) * self.sample_time
        return times[times < t_end * (1 - 1e-12)]

    def breakpoints(self, t_end):
        times = self.sample_times(t_end)
        return times[times > 0.0]

    def steps_per_sample(self, dt: float, owner: str = "the model") -> int:
        """Whole number of model time steps ``dt`` [s] per sample, or ValueError.

        For models with a fixed step: the sample instants must fall on the step grid (to a
        relative 1e-9), e.g. ``Feedback.sample_time = 1e-3`` with ``dt = 5e-4`` gives 2.
        """
        ratio = self.sample_time / dt
        steps = round(ratio)
        if steps < 1 or abs(ratio - steps) > 1e-9 * max(1.0, ratio):
            raise ValueError(f"Feedback.sample_time = {self.sample_time!r} s is off the time "
                             f"step of {owner} (dt = {dt!r} s): use a whole multiple of dt, "
                             f"e.g. {max(1, steps) * dt:.9g} s")
        return int(steps)

    def to_dict(self) -> dict[str, Any]:
        return {"type": "Feedback", "controller": _qualified_name(self.controller),
                "outputs": list(self.outputs), "sample_time": self.sample_time,
                "saturation": (list(self.saturation) if isinstance(self.saturation, tuple)
                               else self.saturation)}


def _qualified_name(fn: Any) -> str:
    """``module.qualname`` of a callable (its class's for a callable object)."""
    target = fn if hasattr(fn, "__qualname__") else type(fn)
    return f"{getattr(target, '__module__', '?')}.{getattr(target, '__qualname__', repr(fn))}"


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
        Final rate Ω [rad/s], finite with |Ω| < 1e100.
    t_ramp : float
        Ramp time T [s], 0 < T < 1e100.
    """

    omega: float = 4.0
    t_ramp: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "omega", _real("SpinUp", "omega", self.omega, unit="rad/s"))
        object.__setattr__(self, "t_ramp", _real("SpinUp", "t_ramp", self.t_ramp, low=0.0,
                                                 unit="s"))

    def angle(self, t):
        w, T = self.omega, self.t_ramp
        if type(t) is float:
            # the scalar path: Exudyn's constraint calls this at every Newton iteration,
            # where numpy's per-call cost was half the solve; same formula, same rounding
            if t <= T:
                return (w / T) * (0.5 * t**2 + (T / (2 * math.pi)) ** 2
                                  * (math.cos(2 * math.pi * t / T) - 1))
            return w * (t - 0.5 * T)
        t = np.asarray(t, dtype=float)
        ramp = (w / T) * (0.5 * t**2 + (T / (2 * np.pi)) ** 2 * (np.cos(2 * np.pi * t / T) - 1))
        out = np.where(t <= T, ramp, w * (t - 0.5 * T))
        return float(out) if out.ndim == 0 else out

    def rate(self, t):
        w, T = self.omega, self.t_ramp
        if type(t) is float:
            return (w / T) * (t - (T / (2 * math.pi)) * math.sin(2 * math.pi * t / T)) \
                if t <= T else w
        t = np.asarray(t, dtype=float)
        ramp = (w / T) * (t - (T / (2 * np.pi)) * np.sin(2 * np.pi * t / T))
        out = np.where(t <= T, ramp, w)
        return float(out) if out.ndim == 0 else out

    def acceleration(self, t):
        w, T = self.omega, self.t_ramp
        if type(t) is float:
            return (w / T) * (1 - math.cos(2 * math.pi * t / T)) if t <= T else 0.0
        t = np.asarray(t, dtype=float)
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
        Times where the motion is not smooth [s], each finite with |t| < 1e100.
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
                raise TypeError(f"CallableMotion.{key} must be a callable of time t [s], got "
                                f"{getattr(self, key)!r}")
        object.__setattr__(self, "breaks", _reals("CallableMotion", "breaks", self.breaks,
                                                  unit="s"))
        if not isinstance(self.label, str):
            raise TypeError(f"CallableMotion.label must be a str, got {self.label!r} "
                            f"({type(self.label).__name__})")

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


_DRIVES = {cls.__name__: cls for cls in (BangBang, TabulatedTorque, ShapedTorque, SpinUp)}


def drive_from_dict(data: dict[str, Any]) -> Drive:
    """Rebuild a drive from :meth:`Drive.to_dict`.

    Not possible for drives that hold code (:class:`CallableMotion`, :class:`Feedback`); a
    :class:`ShapedTorque`'s base is rebuilt from its nested dict.
    """
    data = dict(data)
    kind = data.pop("type", None)
    if kind in ("Feedback", "CallableMotion"):
        raise ValueError(f"cannot rebuild a {kind} drive from its dict: it holds code "
                         f"({data.get('controller', data.get('label'))!r}), not data")
    if kind == "ShapedTorque" and isinstance(data.get("base"), dict):
        data["base"] = drive_from_dict(data["base"])
    if kind not in _DRIVES:
        raise ValueError(f"cannot rebuild drive of type {kind!r}; known: {', '.join(_DRIVES)}")
    valid = {f.name for f in fields(_DRIVES[kind])}
    unknown = set(data) - valid
    if unknown:
        raise TypeError(f"{kind} has no field(s) {sorted(map(str, unknown))}; valid fields: "
                        f"{', '.join(sorted(valid))}")
    return _DRIVES[kind](**data)
