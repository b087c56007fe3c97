"""The physical parameters of one flexible-link manipulator, in SI units.

One frozen :class:`LinkParams` is read by every model (``amm``, ``cms``, ``ancf``), so that
their curves describe the same physical system. Presets are TOML files in the package's
``models`` data folder (``LinkParams.from_preset("paper_table1")``); a path to a user's own
TOML file works the same way.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = ["LinkParams", "available_presets", "preset_path"]


def _check(name: str, value: Any, *, low: float | None = None, high: float | None = None,
           low_open: bool = False, high_open: bool = True, unit: str = "") -> float:
    """Return ``value`` as float, or raise ValueError naming the field and its valid range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"LinkParams.{name} must be a real number, got {value!r}")
    value = float(value)
    lo_txt = "-inf" if low is None else f"{low:g}"
    hi_txt = "inf" if high is None else f"{high:g}"
    interval = f"{'(' if low_open or low is None else '['}{lo_txt}, {hi_txt}{')' if high_open else ']'}"
    ok = math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        raise ValueError(f"LinkParams.{name} = {value!r} is out of range: valid range is "
                         f"{interval}{' ' + unit if unit else ''}")
    return value


@dataclass(frozen=True)
class LinkParams:
    """Physical parameters of a single flexible link driven at its hub (SI units).

    The link is a uniform Euler–Bernoulli beam clamped to the hub and moving in a horizontal
    plane (no gravity). ``thickness`` lies in the plane of motion (the bending direction),
    ``width`` along the rotation axis.

    Parameters
    ----------
    length : float
        Link length L [m], > 0.
    width : float
        Section size along the rotation axis [m], > 0.
    thickness : float
        Section size in the plane of motion, the bending direction [m], > 0.
    youngs_modulus : float
        E [Pa], > 0.
    density : float
        ρ [kg/m³], > 0.
    area : float, optional
        Section area A [m²]; default ``width * thickness``.
    second_moment : float, optional
        Second moment of area for in-plane bending I [m⁴]; default ``width * thickness**3 / 12``.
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
        Rotary inertia of the payload about its own centre J_p [kg m²], ≥ 0.
    friction_torque : float
        Coulomb friction torque at the rotor bearing, equal to the stiction (breakaway) torque
        T_s of the paper's eq. (9) [N m], ≥ 0; acts on the rotor against ground.
    bearing_damping : float
        Viscous damping at the rotor bearing c_b [N m s/rad], ≥ 0; torque −c_b α̇ on the rotor.
    damping_ratio : float
        Structural (Kelvin–Voigt, stiffness-proportional) damping, given as the damping ratio ζ₁
        of the first flexible mode [-], 0 ≤ ζ₁ < 1.
    """

    length: float
    width: float
    thickness: float
    youngs_modulus: float
    density: float
    area: float | None = None
    second_moment: float | None = None
    hub_inertia: float = 0.0
    rotor_inertia: float = 0.0
    joint_stiffness: float | None = None
    gear_ratio: float = 1.0
    payload_mass: float = 0.0
    payload_inertia: float = 0.0
    friction_torque: float = 0.0
    bearing_damping: float = 0.0
    damping_ratio: float = 0.0

    def __post_init__(self) -> None:
        setv = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        for key in ("length", "width", "thickness", "youngs_modulus", "density"):
            setv(key, _check(key, getattr(self, key), low=0.0, low_open=True,
                             unit=_UNITS[key]))
        setv("area", self.width * self.thickness if self.area is None else
             _check("area", self.area, low=0.0, low_open=True, unit="m^2"))
        setv("second_moment", self.width * self.thickness**3 / 12 if self.second_moment is None
             else _check("second_moment", self.second_moment, low=0.0, low_open=True, unit="m^4"))
        for key in ("hub_inertia", "rotor_inertia", "payload_mass", "payload_inertia",
                    "friction_torque", "bearing_damping"):
            setv(key, _check(key, getattr(self, key), low=0.0, unit=_UNITS[key]))
        setv("gear_ratio", _check("gear_ratio", self.gear_ratio, low=0.0, low_open=True))
        setv("damping_ratio", _check("damping_ratio", self.damping_ratio, low=0.0, high=1.0))
        if self.joint_stiffness is not None:
            setv("joint_stiffness", _check("joint_stiffness", self.joint_stiffness, low=0.0,
                                           low_open=True, unit="N m/rad (or None for a rigid joint)"))
            for key in ("hub_inertia", "rotor_inertia"):
                if getattr(self, key) <= 0.0:
                    raise ValueError(
                        f"LinkParams.{key} = {getattr(self, key)!r} is out of range: with a joint "
                        f"spring (joint_stiffness = {self.joint_stiffness:g} N m/rad) it must be "
                        f"> 0 kg m^2, since a massless body on a spring has no dynamics; "
                        f"set joint_stiffness=None for a rigid joint")
        elif self.rigid_inertia <= 0.0:  # pragma: no cover - the link itself has inertia
            raise ValueError("LinkParams: total inertia about the pivot must be > 0")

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

        I_h + G² I_r + ρAL³/3 + m_p L² + J_p: what a rigid link would have.
        """
        return (self.hub_inertia + self.reflected_rotor_inertia + self.link_inertia
                + self.payload_mass * self.length**2 + self.payload_inertia)

    @property
    def section_rectangle(self) -> tuple[float, float]:
        """(width, thickness) [m] of a rectangle with this ``area`` and ``second_moment``.

        Equal to the given width and thickness for a rectangular section; for a section given
        by A and I only, the equivalent rectangle has t = √(12 I / A), w = A / t.
        """
        t = math.sqrt(12.0 * self.second_moment / self.area)
        return self.area / t, t

    # ---------------------------------------------------------------- construction & I/O
    def replace(self, **changes: Any) -> "LinkParams":
        """Return a validated copy with some fields changed.

        Changing ``width`` or ``thickness`` of a rectangular link recomputes ``area`` and
        ``second_moment`` unless they are given too.
        """
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise TypeError(f"LinkParams has no field(s) {sorted(unknown)}; valid fields: "
                            f"{', '.join(f.name for f in fields(self))}")
        if {"width", "thickness"} & set(changes):
            if math.isclose(self.area, self.width * self.thickness, rel_tol=1e-12):
                changes.setdefault("area", None)
            if math.isclose(self.second_moment, self.width * self.thickness**3 / 12,
                            rel_tol=1e-12):
                changes.setdefault("second_moment", None)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields (JSON/TOML friendly)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "LinkParams":
        """Build from a dict such as :meth:`to_dict` gives; unknown keys raise TypeError."""
        unknown = set(data) - {f.name for f in fields(cls)}
        if unknown:
            raise TypeError(f"LinkParams has no field(s) {sorted(unknown)}; valid fields: "
                            f"{', '.join(f.name for f in fields(cls))}")
        return cls(**data)

    @classmethod
    def from_preset(cls, name: str | Path) -> "LinkParams":
        """Load a preset by name (see :func:`available_presets`) or from a TOML file path.

        The TOML file holds the fields at top level or under a ``[params]`` table; other
        tables (``[notes]``, ``[sources]``) are documentation and ignored.
        """
        path = preset_path(name)
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
        values = dict(data.get("params", data))
        values = {k: v for k, v in values.items() if not isinstance(v, dict)}
        # TOML has no null: a rigid joint is written as joint_stiffness = "rigid"
        if isinstance(values.get("joint_stiffness"), str):
            if values["joint_stiffness"].lower() not in ("rigid", "none"):
                raise ValueError(f"{path}: joint_stiffness must be a number or \"rigid\"")
            values["joint_stiffness"] = None
        try:
            return cls.from_dict(values)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"preset {path}: {exc}") from None


_UNITS = {"length": "m", "width": "m", "thickness": "m", "youngs_modulus": "Pa",
          "density": "kg/m^3", "hub_inertia": "kg m^2", "rotor_inertia": "kg m^2",
          "payload_mass": "kg", "payload_inertia": "kg m^2", "friction_torque": "N m",
          "bearing_damping": "N m s/rad"}


def package_data_dir(name: str) -> Path:
    """The data folder ``name`` (``models``, ``studies``) of the package.

    Wheels and editable installs map the top-level folder to the package ``flm_exu.<name>``;
    a bare source checkout finds it beside the package.
    """
    try:
        folder = Path(str(resources.files(f"flm_exu.{name}")))
        if folder.is_dir():
            return folder
    except (ModuleNotFoundError, TypeError):  # pragma: no cover
        pass
    return Path(__file__).resolve().parent.parent / name


def _preset_dir() -> Path:
    return package_data_dir("models")


def available_presets() -> list[str]:
    """Names of the presets shipped with the package."""
    return sorted(p.stem for p in _preset_dir().glob("*.toml"))


def preset_path(name: str | Path) -> Path:
    """Resolve a preset name or a TOML path to an existing file, or raise ValueError."""
    candidate = Path(name)
    if candidate.suffix == ".toml" or candidate.is_file():
        if not candidate.is_file():
            raise ValueError(f"preset file {str(candidate)!r} does not exist")
        return candidate
    path = _preset_dir() / f"{name}.toml"
    if not path.is_file():
        raise ValueError(f"unknown preset {str(name)!r}; available presets: "
                         f"{', '.join(available_presets())} (or give a path to a .toml file)")
    return path
