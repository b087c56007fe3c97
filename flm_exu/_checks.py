"""Checks of user input shared by the parameter object, the drives and the model settings.

Each returns the value converted to a plain Python type, or raises TypeError / ValueError with
a message that names the field (``Owner.name``), the value and the valid range. numpy scalars
(``np.float32``, ``np.int64``) are accepted as the numbers they are; ``bool`` is not a number
here, and a string is never a bool.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np

__all__ = ["real", "integer", "boolean", "choice", "SettingsTypeError", "settings_field",
           "settings_instance"]


def _interval(low, high, low_open, high_open) -> str:
    lo = "-inf" if low is None else f"{low:g}"
    hi = "inf" if high is None else f"{high:g}"
    return (f"{'(' if low_open or low is None else '['}{lo}, {hi}"
            f"{')' if high_open or high is None else ']'}")


def real(owner: str, name: str, value: Any, *, low: float | None = None,
         high: float | None = None, low_open: bool = False, high_open: bool = False,
         unit: str = "") -> float:
    """A finite real number within [low, high] (ends open as flagged), as a float.

    Parameters
    ----------
    owner, name : str
        Class and field, for the message (``"LinkParams"``, ``"length"``).
    value : Any
        What the user gave.
    low, high : float or None
        Range ends (None: unbounded).
    low_open, high_open : bool
        Whether the ends are excluded.
    unit : str
        Unit for the message.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{owner}.{name} must be a real number, got {value!r} "
                        f"({type(value).__name__})")
    number = float(value)
    ok = math.isfinite(number)
    if ok and low is not None:
        ok = number > low if low_open else number >= low
    if ok and high is not None:
        ok = number < high if high_open else number <= high
    if not ok:
        raise ValueError(f"{owner}.{name} = {value!r} is out of range: valid range is "
                         f"{_interval(low, high, low_open, high_open)}"
                         f"{' ' + unit if unit else ''}")
    return number


def integer(owner: str, name: str, value: Any, *, low: int | None = None,
            high: int | None = None) -> int:
    """An integer within [low, high], as an int (2.0 is not an integer here)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{owner}.{name} must be an integer, got {value!r} "
                        f"({type(value).__name__})")
    number = int(value)
    if (low is not None and number < low) or (high is not None and number > high):
        raise ValueError(f"{owner}.{name} = {value!r} is out of range: valid range is "
                         f"integers {'-inf' if low is None else low}.."
                         f"{'inf' if high is None else high}")
    return number


def boolean(owner: str, name: str, value: Any) -> bool:
    """True or False (numpy bools too); anything else, "no" and 0 included, is refused."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{owner}.{name} must be True or False, got {value!r} "
                        f"({type(value).__name__})")
    return bool(value)


def choice(owner: str, name: str, value: Any, options: tuple) -> Any:
    """One of ``options``."""
    if not isinstance(value, str) or value not in options:
        raise ValueError(f"{owner}.{name} = {value!r}; valid: "
                         f"{', '.join(repr(o) for o in options)}")
    return value


class SettingsTypeError(TypeError, ValueError):
    """A settings field of the wrong type (``use_cache="no"``, ``n_modes=2.5``).

    A TypeError as the checks above raise it, and a ValueError, as the model settings raised
    it before, so that callers catching either see it.
    """


def settings_field(check, owner: str, name: str, value: Any, *, optional: bool = False,
                   **limits) -> Any:
    """``check(owner, name, value, **limits)`` for a model's settings field: None passes when
    ``optional`` (the message then says so), a wrong type raises :class:`SettingsTypeError`."""
    if value is None and optional:
        return None
    try:
        return check(owner, name, value, **limits)
    except TypeError as exc:
        raise SettingsTypeError(f"{exc}{' or None' if optional else ''}") from None
    except ValueError as exc:
        raise ValueError(f"{exc}{' or None' if optional else ''}") from None


def settings_instance(cls: type, settings: Any, model: str, default: Any = None) -> Any:
    """A model's settings from what a caller gave: ``default`` (or ``cls()``) for None, a
    dict of changes to the defaults (unknown fields refused, naming the valid ones), or an
    instance of ``cls`` (any other type refused, naming what is accepted)."""
    if settings is None:
        return cls() if default is None else default
    if isinstance(settings, dict):
        import dataclasses

        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(settings) - known
        if unknown:
            raise TypeError(f"{cls.__name__} has no field(s) {sorted(unknown)}; valid: "
                            f"{', '.join(sorted(known))}")
        return cls(**settings)
    if not isinstance(settings, cls):
        raise TypeError(f"settings for model {model!r} must be {cls.__name__}, a dict or "
                        f"None, got {type(settings).__name__}")
    return settings
