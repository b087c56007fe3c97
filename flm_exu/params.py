"""The physical parameters of one flexible-link manipulator, in SI units.

One frozen :class:`LinkParams` is read by every model (``amm``, ``cms``, ``ancf``), so that
their curves describe the same physical system. Presets are TOML files in the package's
``models`` data folder (``LinkParams.from_preset("paper_table1")``); a path to a user's own
TOML file works the same way.
"""

from __future__ import annotations

import dataclasses
import math
import re
import stat
import sys
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any, Callable

from . import _checks

__all__ = ["LinkParams", "available_presets", "preset_path"]

_OWNER = "LinkParams"
_TINY = sys.float_info.min   # smallest normal float: below it a quantity has underflowed


@dataclass(frozen=True)
class LinkParams:
    """Physical parameters of a single flexible link driven at its hub (SI units).

    The link is a uniform Euler–Bernoulli beam clamped to the hub and moving in a horizontal
    plane (no gravity). ``thickness`` lies in the plane of motion (the bending direction),
    ``width`` along the rotation axis.

    **The section: one rule.** The beam models (``amm``, ``ancf``) use ``area`` A and
    ``second_moment`` I as they are; the CMS solid is the rectangle with that A and I,
    :attr:`section_rectangle` (t = √(12 I/A), w = A/t). Three ways to give the section:

    - ``width`` and ``thickness`` only: A = w t and I = w t³/12 are *derived* from them;
    - ``width``, ``thickness`` and A and/or I: a given A or I is *pinned* and used as given,
      even where it contradicts the rectangle (the paper's Table I pins I = 5.253e-11 m⁴
      against its 19 × 3.2 mm rectangle's 5.188e-11 m⁴); w and t then only document the link;
    - A and I only: ``width`` and ``thickness`` default to the equivalent rectangle
      (:attr:`section_rectangle`). Giving just one of ``width``/``thickness`` is refused.

    :meth:`replace` keeps this rule: changing ``width`` or ``thickness`` re-derives A and I
    where they equal the old rectangle, and is refused (ValueError naming the property) where
    A or I is pinned, unless that property is given too — a value to keep, or ``None`` to
    re-derive it from the new rectangle.

    Every quantity the models derive (A, I, the equivalent rectangle, ρA, EI, EA, ρAL,
    ρAL³/3, G² I_r, the rigid-body inertia and the clamped-frequency scale √(EI/(ρA L⁴)))
    must be finite and not underflow; a ValueError names the field(s) that make one of them
    overflow or vanish, with a sane range.

    Parameters
    ----------
    length : float
        Link length L [m], > 0.
    width : float, optional
        Section size along the rotation axis [m], > 0. Omitted (with ``thickness``): the
        equivalent rectangle of ``area`` and ``second_moment``.
    thickness : float, optional
        Section size in the plane of motion, the bending direction [m], > 0. Omitted (with
        ``width``): the equivalent rectangle of ``area`` and ``second_moment``.
    youngs_modulus : float
        E [Pa], > 0.
    density : float
        ρ [kg/m³], > 0.
    area : float, optional
        Section area A [m²], > 0; default ``width * thickness``.
    second_moment : float, optional
        Second moment of area for in-plane bending I [m⁴], > 0; default
        ``width * thickness**3 / 12``.
    hub_inertia : float
        Hub inertia about the rotation axis I_h [kg m²], ≥ 0 (> 0 with a joint spring).
    rotor_inertia : float
        Motor rotor inertia on the motor side I_r [kg m²], ≥ 0 (> 0 with a joint spring).
    joint_stiffness : float or None
        Torsional joint spring K_s between gearbox output and hub [N m/rad], > 0;
        ``None`` means a rigid joint (rotor and hub move as one body).
    gear_ratio : float
        G = rotor angle / gearbox output angle [-], > 0. The rotor's inertia appears at the
        hub side as G² I_r, the motor torque as G u.
    payload_mass : float
        Point mass at the free tip m_p [kg], ≥ 0.
    payload_inertia : float
        Rotary inertia of the payload about its own centre of mass J_p [kg m²], ≥ 0.
    payload_offset : float
        Distance e of the payload's centre of mass beyond the link's tip, along the link's
        tangent there [m], 0 ≤ e ≤ 10 L (a body clamped to the tip, such as a second motor,
        whose centre lies outboard: the body moves rigidly with the tip's position and slope).
        0 (default): the centre is at the tip. Needs ``payload_mass > 0``.
    friction_torque : float
        Coulomb friction torque at the rotor bearing, equal to the stiction (breakaway) torque
        T_s of the paper's eq. (9) [N m], ≥ 0; acts on the rotor against ground.
    bearing_damping : float
        Viscous damping at the rotor bearing c_b [N m s/rad], ≥ 0; torque −c_b α̇ on the rotor.
    damping_ratio : float
        Structural (Kelvin–Voigt, stiffness-proportional) damping, given as the damping ratio ζ₁
        of the first flexible mode [-], 0 ≤ ζ₁ < 1.

    Raises
    ------
    TypeError
        A required field (``length``, ``youngs_modulus``, ``density``, the section) is
        missing, or a value is not a real number (numpy scalars are accepted, bools are not).
    ValueError
        A value, or a quantity derived from it, is out of range; the message names the
        field(s) and the valid (or sane) range.
    """

    length: float
    width: float | None = None
    thickness: float | None = None
    youngs_modulus: float = None  # type: ignore[assignment]  (required: checked below)
    density: float = None  # type: ignore[assignment]  (required: checked below)
    area: float | None = None
    second_moment: float | None = None
    hub_inertia: float = 0.0
    rotor_inertia: float = 0.0
    joint_stiffness: float | None = None
    gear_ratio: float = 1.0
    payload_mass: float = 0.0
    payload_inertia: float = 0.0
    payload_offset: float = 0.0
    friction_torque: float = 0.0
    bearing_damping: float = 0.0
    damping_ratio: float = 0.0

    def __post_init__(self) -> None:
        setv = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        positive = lambda k, v, unit: _checks.real(  # noqa: E731
            _OWNER, k, v, low=0.0, low_open=True, unit=unit)
        for key in ("youngs_modulus", "density"):
            if getattr(self, key) is None:
                raise TypeError(f"{_OWNER}.{key} is required ({_UNITS[key]}), got None")
        for key in ("length", "youngs_modulus", "density"):
            setv(key, positive(key, getattr(self, key), _UNITS[key]))

        # the section (class docstring: derived, pinned, or A and I only)
        given_dims = [k for k in ("width", "thickness") if getattr(self, k) is not None]
        if len(given_dims) == 1:
            other = "thickness" if given_dims[0] == "width" else "width"
            raise TypeError(
                f"{_OWNER}.{other} is missing: give width and thickness together (the "
                f"rectangle), or neither, with area and second_moment (the equivalent "
                f"rectangle t = sqrt(12 I/A), w = A/t is then used)")
        for key in given_dims:
            setv(key, positive(key, getattr(self, key), "m"))
        for key in ("area", "second_moment"):
            if getattr(self, key) is not None:
                setv(key, positive(key, getattr(self, key), _UNITS[key]))
        sources = self._section_sources(given_dims)
        if not given_dims:
            missing = [k for k in ("area", "second_moment") if getattr(self, k) is None]
            if missing:
                raise TypeError(
                    f"{_OWNER} needs the section: width and thickness (the rectangle), or "
                    f"area and second_moment; {' and '.join(missing)} missing")
            setv("width", _derived("width (equivalent rectangle, A/t)",
                                   lambda: self.section_rectangle[0], self, sources["rect"]))
            setv("thickness", _derived("thickness (equivalent rectangle, sqrt(12 I/A))",
                                       lambda: self.section_rectangle[1], self, sources["rect"]))
        if self.area is None:
            setv("area", _derived("area = w t", lambda: self.width * self.thickness, self,
                                  sources["A"]))
        if self.second_moment is None:
            setv("second_moment", _derived("second_moment = w t^3/12",
                                           lambda: self.width * self.thickness**3 / 12, self,
                                           sources["I"]))

        for key in ("hub_inertia", "rotor_inertia", "payload_mass", "payload_inertia",
                    "friction_torque", "bearing_damping"):
            setv(key, _checks.real(_OWNER, key, getattr(self, key), low=0.0, unit=_UNITS[key]))
        setv("gear_ratio", positive("gear_ratio", self.gear_ratio, "(-)"))
        setv("payload_offset", _checks.real(_OWNER, "payload_offset", self.payload_offset,
                                            low=0.0, high=10.0 * self.length,
                                            unit="m (0 to 10 x length)"))
        if self.payload_offset > 0.0 and self.payload_mass == 0.0:
            raise ValueError(f"{_OWNER}.payload_offset = {self.payload_offset!r} m needs a "
                             f"payload: payload_mass is 0 kg; give payload_mass > 0, or "
                             f"payload_offset = 0")
        setv("damping_ratio", _checks.real(_OWNER, "damping_ratio", self.damping_ratio,
                                           low=0.0, high=1.0, high_open=True))
        if self.joint_stiffness is not None:
            setv("joint_stiffness", positive("joint_stiffness", self.joint_stiffness,
                                             "N m/rad (or None for a rigid joint)"))
            for key in ("hub_inertia", "rotor_inertia"):
                if getattr(self, key) <= 0.0:
                    raise ValueError(
                        f"{_OWNER}.{key} = {getattr(self, key)!r} is out of range: with a joint "
                        f"spring (joint_stiffness = {self.joint_stiffness:g} N m/rad) it must be "
                        f"> 0 kg m^2, since a massless body on a spring has no dynamics; "
                        f"set joint_stiffness=None for a rigid joint")
        self._check_derived(sources)

    def _section_sources(self, given_dims: list[str]) -> dict[str, tuple[str, ...]]:
        """The input fields each section property comes from (for the messages)."""
        dims = ("width", "thickness") if given_dims else ("area", "second_moment")
        a = ("area",) if self.area is not None else dims
        i = ("second_moment",) if self.second_moment is not None else dims
        return {"rect": tuple(dict.fromkeys(a + i)), "A": a, "I": i}

    def _check_derived(self, sources: dict[str, tuple[str, ...]]) -> None:
        """Every derived quantity the models use is finite and has not underflowed."""
        a, i = sources["A"], sources["I"]
        hub = ("hub_inertia", "rotor_inertia", "gear_ratio", "payload_mass", "payload_inertia",
               "payload_offset")
        checks: tuple[tuple[str, Callable[[], float], tuple[str, ...]], ...] = (
            ("the equivalent rectangle's thickness sqrt(12 I/A)",
             lambda: self.section_rectangle[1], sources["rect"]),
            ("the equivalent rectangle's width A/t", lambda: self.section_rectangle[0],
             sources["rect"]),
            ("mass_per_length = rho A", lambda: self.mass_per_length, ("density",) + a),
            ("bending_stiffness = E I", lambda: self.bending_stiffness,
             ("youngs_modulus",) + i),
            ("axial_stiffness = E A", lambda: self.axial_stiffness, ("youngs_modulus",) + a),
            ("link_mass = rho A L", lambda: self.link_mass, ("density", "length") + a),
            ("link_inertia = rho A L^3/3", lambda: self.link_inertia,
             ("density", "length") + a),
            ("the clamped-frequency scale sqrt(E I/(rho A L^4))",
             lambda: math.sqrt(self.bending_stiffness
                               / (self.mass_per_length * self.length**4)),
             ("youngs_modulus", "density", "length") + tuple(dict.fromkeys(a + i))),
            ("rigid_inertia = I_h + G^2 I_r + rho A L^3/3 + m_p (L + e)^2 + J_p",
             lambda: self.rigid_inertia, hub + ("length", "density") + a),
        )
        for what, fn, names in checks:
            _derived(what, fn, self, names)
        # G^2 I_r and m_p L^2 only add to inertias that are checked above (rigid_inertia ≥
        # ρAL³/3 > 0): they may be 0 or underflow (a subnormal term adds nothing, harmlessly),
        # but must not overflow
        _derived("reflected_rotor_inertia = G^2 I_r", lambda: self.reflected_rotor_inertia,
                 self, ("gear_ratio", "rotor_inertia"), additive=True)
        _derived("the payload's inertia m_p (L + e)^2",
                 lambda: self.payload_mass * self.payload_radius**2,
                 self, ("payload_mass", "length", "payload_offset"), additive=True)

    # ----------------------------------------------------------------- derived quantities
    @property
    def mass_per_length(self) -> float:
        """ρA [kg/m]."""
        return self.density * self.area

    @property
    def bending_stiffness(self) -> float:
        """EI [N m²]."""
        return self.youngs_modulus * self.second_moment

    @property
    def axial_stiffness(self) -> float:
        """EA [N]."""
        return self.youngs_modulus * self.area

    @property
    def link_mass(self) -> float:
        """ρAL [kg]."""
        return self.mass_per_length * self.length

    @property
    def link_inertia(self) -> float:
        """Inertia of the undeformed link about the pivot, ρAL³/3 [kg m²]."""
        return self.mass_per_length * self.length**3 / 3.0

    @property
    def reflected_rotor_inertia(self) -> float:
        """Rotor inertia seen at the gearbox output, G² I_r [kg m²]."""
        return self.gear_ratio**2 * self.rotor_inertia

    @property
    def rigid_joint(self) -> bool:
        """True when rotor and hub are one body (``joint_stiffness is None``)."""
        return self.joint_stiffness is None

    @property
    def rigid_inertia(self) -> float:
        """Inertia of the whole undeformed system about the pivot [kg m²].

        I_h + G² I_r + ρAL³/3 + m_p (L + e)² + J_p: what a rigid link would have.
        """
        return (self.hub_inertia + self.reflected_rotor_inertia + self.link_inertia
                + self.payload_mass * self.payload_radius**2 + self.payload_inertia)

    @property
    def payload_radius(self) -> float:
        """Distance of the payload's centre of mass from the pivot, L + e [m]."""
        return self.length + self.payload_offset

    @property
    def section_rectangle(self) -> tuple[float, float]:
        """(width, thickness) [m] of the rectangle with this ``area`` and ``second_moment``.

        The one documented rule for the CMS solid (class docstring): it is this rectangle.
        Equal to ``(width, thickness)`` for a rectangular section (A and I derived); for A and
        I given explicitly, the equivalent rectangle t = √(12 I / A), w = A / t.
        """
        t = math.sqrt(12.0 * self.second_moment / self.area)
        return self.area / t, t

    @property
    def is_rectangle(self) -> bool:
        """True when ``area`` and ``second_moment`` are those of ``width`` × ``thickness``."""
        return (_close(self.area, self.width * self.thickness)
                and _close(self.second_moment, self.width * self.thickness**3 / 12))

    # ---------------------------------------------------------------- construction & I/O
    def replace(self, **changes: Any) -> "LinkParams":
        """Return a validated copy with some fields changed.

        Changing ``width`` or ``thickness`` re-derives ``area`` and ``second_moment`` where
        they equal the old rectangle. Where one is pinned (given explicitly, different from
        the old rectangle) the change is refused with a ValueError naming it, unless that
        property is given too: a value (kept as given), or ``None`` (re-derived from the new
        rectangle). Example: ``p.replace(thickness=0.0064, second_moment=None)``.
        """
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise TypeError(f"{_OWNER} has no field(s) {sorted(unknown)}; valid fields: "
                            f"{', '.join(f.name for f in fields(self))}")
        moved = [k for k in ("width", "thickness")
                 if k in changes and changes[k] is not None and not _same(changes[k],
                                                                          getattr(self, k))]
        if moved:
            old = {"area": (self.width * self.thickness, "m^2"),
                   "second_moment": (self.width * self.thickness**3 / 12, "m^4")}
            pinned = []
            for key, (rect, unit) in old.items():
                if key in changes:
                    continue
                if _close(getattr(self, key), rect):
                    changes[key] = None          # derived: follows the new rectangle
                else:
                    pinned.append(f"{key} = {getattr(self, key):.4g} {unit} (the old "
                                  f"{1e3 * self.width:g} x {1e3 * self.thickness:g} mm "
                                  f"rectangle gives {rect:.4g})")
            if pinned:
                names = [text.split(" = ")[0] for text in pinned]
                raise ValueError(
                    f"{_OWNER}.replace({', '.join(f'{k}={changes[k]!r}' for k in moved)}): "
                    f"{'; '.join(pinned)} {'is' if len(pinned) == 1 else 'are'} pinned and "
                    f"would no longer match the section; give "
                    f"{' and '.join(names)} too: a value to keep, or None to re-derive "
                    f"{'it' if len(pinned) == 1 else 'them'} from the new rectangle "
                    f"(e.g. replace({', '.join(f'{k}={changes[k]!r}' for k in moved)}, "
                    f"{', '.join(f'{n}=None' for n in names)}))")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields (JSON/TOML friendly)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "LinkParams":
        """Build from a dict such as :meth:`to_dict` gives; unknown keys raise TypeError.

        A value of the wrong type raises TypeError naming the field (``LinkParams.length``).
        """
        if not isinstance(data, Mapping):
            raise TypeError(f"{_OWNER}.from_dict needs a dict of fields, got "
                            f"{type(data).__name__}")
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise TypeError(f"{_OWNER} has no field(s) {sorted(map(str, unknown))}; valid "
                            f"fields: {', '.join(f.name for f in fields(cls))}")
        if "length" not in data:
            raise TypeError(f"{_OWNER}.length is required (m)")
        return cls(**data)

    @classmethod
    def from_preset(cls, name: str | Path) -> "LinkParams":
        """Load a preset by name (see :func:`available_presets`) or from a TOML file path.

        The TOML file holds the fields at top level or under a ``[params]`` table; other
        tables (``[notes]``, ``[sources]``) are documentation and ignored. Every error names
        the file.
        """
        path, data = read_preset(name)
        field_names = {f.name for f in fields(cls)}
        if "segments" in data or "arm" in data:
            raise ValueError(f"preset {path}: an arm preset ([arm] and [[segments]] tables); "
                             f"LinkParams holds one link: load it with "
                             f"flm_exu.arm.ArmParams.from_preset({path.stem!r}) (the command "
                             f"line's simulate runs single links)")
        if "params" in data:
            values = data["params"]
            if not isinstance(values, dict):
                raise ValueError(f"preset {path}: 'params' must be a table of LinkParams "
                                 f"fields, got {type(values).__name__}")
            stray = sorted(k for k in data if k in field_names)
            if stray:
                raise ValueError(f"preset {path}: field(s) {stray} stand outside the [params] "
                                 f"table; put every LinkParams field in it")
        else:
            # fields at top level: tables beside them ([notes], [sources]) are documentation
            values = {k: v for k, v in data.items()
                      if not (isinstance(v, dict) and k not in field_names)}
        for key, value in values.items():
            if isinstance(value, (dict, list)):
                kind = "table" if isinstance(value, dict) else "array"
                if key in field_names:
                    unit = f" [{_UNITS[key]}]" if key in _UNITS else ""
                    raise ValueError(f"preset {path}: LinkParams.{key} must be a "
                                     f"number{unit}, got a {kind}")
                raise ValueError(f"preset {path}: [params] has a nested {kind} {key!r}; it "
                                 f"holds LinkParams fields only (valid fields: "
                                 f"{', '.join(sorted(field_names))})")
        # TOML has no null: a rigid joint is written as joint_stiffness = "rigid"
        if isinstance(values.get("joint_stiffness"), str):
            if values["joint_stiffness"].lower() not in ("rigid", "none"):
                raise ValueError(f"preset {path}: LinkParams.joint_stiffness must be a number "
                                 f"[N m/rad] or \"rigid\", got {values['joint_stiffness']!r}")
            values["joint_stiffness"] = None
        try:
            return cls.from_dict(values)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"preset {path}: {exc}") from None


def _close(a: float, b: float) -> bool:
    """Equal up to round-off (a section property equal to its rectangle is 'derived')."""
    return math.isclose(a, b, rel_tol=1e-12)


def _same(new: Any, old: float) -> bool:
    """True when ``new`` is the number ``old`` (then a dimension has not changed)."""
    try:
        return float(new) == old
    except (TypeError, ValueError, OverflowError):
        return False   # not a number: __post_init__ names the field


def _derived(what: str, fn: Callable[[], float], params: LinkParams,
             names: tuple[str, ...], *, additive: bool = False) -> float:
    """Evaluate a derived quantity; raise ValueError naming the responsible fields if it
    overflows (inf, or OverflowError) or underflows (below the smallest normal float).

    ``additive``: a term that is only ever added to a checked, positive quantity (an inertia
    term): it may be 0 or underflow (then it contributes nothing), only overflow is refused.
    Products that must be > 0 themselves (E I, ρA, E A, ...) are not additive."""
    try:
        value = float(fn())
    except (OverflowError, ZeroDivisionError):
        value = math.inf
    if math.isfinite(value) and (value >= _TINY or (additive and value >= 0.0)):
        return value
    problem = "overflow" if not math.isfinite(value) else "underflow to 0"
    names = tuple(dict.fromkeys(names))
    # blame the fields outside their sane range; if none is, the combination is at fault
    culprits = [n for n in names if not _in_sane_range(n, getattr(params, n))] or list(names)
    values = ", ".join(f"{_OWNER}.{n} = {getattr(params, n)!r} {_UNITS.get(n, '')}".rstrip()
                       for n in culprits)
    ranges = "; ".join(f"{n} in [{_SANE[n][0]:g}, {_SANE[n][1]:g}] {_UNITS.get(n, '')}".rstrip()
                       for n in culprits)
    raise ValueError(f"{values} make{'s' if len(culprits) == 1 else ''} {what} {problem} "
                     f"(out of range for a double); a sane range is {ranges}")


def _in_sane_range(name: str, value: Any) -> bool:
    if value is None or name not in _SANE:
        return True
    low, high = _SANE[name]
    return (value == 0.0 and low == 0.0) or low <= value <= high


_UNITS = {"length": "m", "width": "m", "thickness": "m", "youngs_modulus": "Pa",
          "density": "kg/m^3", "area": "m^2", "second_moment": "m^4",
          "hub_inertia": "kg m^2", "rotor_inertia": "kg m^2", "gear_ratio": "(-)",
          "payload_mass": "kg", "payload_inertia": "kg m^2", "payload_offset": "m",
          "friction_torque": "N m",
          "bearing_damping": "N m s/rad"}

# Broad ranges a flexible-link manipulator lies in, quoted in the messages of quantities that
# overflow or underflow (they are advice, not limits: only the derived quantities are checked).
_SANE = {"length": (1e-3, 1e3), "width": (1e-6, 1.0), "thickness": (1e-6, 1.0),
         "youngs_modulus": (1e3, 1e13), "density": (1.0, 1e5), "area": (1e-12, 1.0),
         "second_moment": (1e-24, 1.0), "hub_inertia": (0.0, 1e6), "rotor_inertia": (0.0, 1e6),
         "gear_ratio": (1e-3, 1e4), "payload_mass": (0.0, 1e6), "payload_inertia": (0.0, 1e6)}


def package_data_dir(name: str) -> Path:
    """The data folder ``name`` (``presets``, ``studies``) of the package.

    ``presets`` lives inside the package; the top-level ``studies`` folder is mapped to the
    package ``flm_exu.studies`` by wheels and editable installs, and a bare source checkout
    finds it beside the package.
    """
    try:
        folder = Path(str(resources.files(f"flm_exu.{name}")))
        if folder.is_dir():
            return folder
    except (ModuleNotFoundError, TypeError):  # pragma: no cover
        pass
    return Path(__file__).resolve().parent.parent / name


#: a preset file's largest size [bytes] (the shipped ones are about 2 KB)
MAX_PRESET_BYTES = 1 << 20
_PRESET_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_\-]*")


def _preset_dir() -> Path:
    return package_data_dir("presets")


def available_presets() -> list[str]:
    """Names of the presets shipped with the package."""
    return sorted(p.stem for p in _preset_dir().glob("*.toml"))


def read_preset(name: str | Path) -> tuple[Path, dict]:
    """A preset's path and its whole TOML document, read as untrusted input: a regular file
    of at most :data:`MAX_PRESET_BYTES`, valid TOML, not nested beyond the parser's depth;
    every error a ValueError naming the file."""
    path = preset_path(name)
    try:
        if not stat.S_ISREG(path.stat().st_mode):      # a FIFO would block for ever
            raise ValueError(f"preset {path}: not a regular file")
        if path.stat().st_size > MAX_PRESET_BYTES:      # a 1 GB file took 2 GB to parse
            raise ValueError(f"preset {path}: {path.stat().st_size} bytes, more than a "
                             f"parameter file holds ({MAX_PRESET_BYTES} at most)")
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"preset {path}: not a valid TOML file ({exc})") from None
    except RecursionError:
        # tomllib recurses into nested arrays and inline tables: a crafted file of
        # thousands of '[' is bad input, not an internal error
        raise ValueError(f"preset {path}: nested too deeply to be a parameter file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"preset {path}: cannot be read "
                         f"({getattr(exc, 'strerror', None) or exc})") from None
    return path, data


def preset_path(name: str | Path) -> Path:
    """Resolve a preset name or a TOML path to an existing file, or raise ValueError."""
    candidate = Path(name)
    if candidate.suffix == ".toml" or candidate.is_file():
        if not candidate.is_file():
            raise ValueError(f"preset file {str(candidate)!r} does not exist")
        return candidate
    if not _PRESET_NAME.fullmatch(str(name)):
        # a name is a name: '../presets/x' must not resolve inside (or outside) the folder
        raise ValueError(f"preset {str(name)!r} is neither a preset name (letters, digits, "
                         f"'_', '-'; available: {', '.join(available_presets())}) nor an "
                         f"existing .toml file")
    path = _preset_dir() / f"{name}.toml"
    if not path.is_file():
        raise ValueError(f"unknown preset {str(name)!r}; available presets: "
                         f"{', '.join(available_presets())} (or give a path to a .toml file)")
    return path
