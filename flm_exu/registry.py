"""The model registry and the one ``simulate`` / ``natural_frequencies`` for all models.

Each model lives in its own module with a settings dataclass and two functions,
``simulate(params, drive, t_end, settings)`` and ``natural_frequencies(params, n, settings)``.
Modules are imported on first use, so that the analytic model works without Exudyn installed.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .drives import Drive
from .params import LinkParams
from .results import SimulationResult

__all__ = ["ModelEntry", "MODELS", "simulate", "natural_frequencies", "get_model"]


@dataclass(frozen=True)
class ModelEntry:
    """A model known by name: where it lives and what its settings class is called."""

    name: str
    module: str
    settings_name: str
    description: str

    def load(self):
        """The model's module (imported on first use)."""
        return importlib.import_module(self.module, __package__)

    @property
    def settings_class(self) -> type:
        """The model's numerical settings dataclass."""
        return getattr(self.load(), self.settings_name)

    def make_settings(self, settings: Any = None) -> Any:
        """Default settings, a dict of changes to them, or a settings instance checked for type."""
        cls = self.settings_class
        if settings is None:
            return cls()
        if isinstance(settings, dict):
            known = {f.name for f in dataclasses.fields(cls)}
            unknown = set(settings) - known
            if unknown:
                raise TypeError(f"{cls.__name__} has no field(s) {sorted(unknown)}; valid: "
                                f"{', '.join(sorted(known))}")
            return cls(**settings)
        if not isinstance(settings, cls):
            raise TypeError(f"settings for model {self.name!r} must be {cls.__name__}, a dict "
                            f"or None, got {type(settings).__name__}")
        return settings

    def simulate(self, params, drive, t_end, settings=None) -> SimulationResult:
        return self.load().simulate(params, drive, t_end, self.make_settings(settings))

    def natural_frequencies(self, params, n, settings=None) -> np.ndarray:
        return self.load().natural_frequencies(params, n, settings)


MODELS: dict[str, ModelEntry] = {
    "amm": ModelEntry("amm", ".amm", "AMMSettings",
                      "assumed-modes Euler-Lagrange model (numpy/scipy/numba)"),
    "cms": ModelEntry("cms", ".cms", "CMSSettings",
                      "floating-frame Craig-Bampton reduced-order body (Exudyn)"),
    "ancf": ModelEntry("ancf", ".ancf", "ANCFSettings",
                       "nonlinear ANCF cable finite elements (Exudyn)"),
}


def get_model(name: str) -> ModelEntry:
    """Registry entry for ``name``, or ValueError listing the valid names."""
    try:
        return MODELS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown model {name!r}; valid models: {', '.join(MODELS)}") from None


def _check_common(params: Any, t_end: Any = None) -> None:
    if not isinstance(params, LinkParams):
        raise TypeError(f"params must be a LinkParams (e.g. LinkParams.from_preset("
                        f"'paper_table1')), got {type(params).__name__}")
    if t_end is not None:
        if isinstance(t_end, bool) or not isinstance(t_end, (int, float)) \
                or not math.isfinite(t_end) or t_end <= 0:
            raise ValueError(f"t_end = {t_end!r} is out of range: valid range is (0, inf) s")


def simulate(model_name: str, params: LinkParams, drive: Drive, t_end: float,
             settings: Any = None) -> SimulationResult:
    """Simulate one model of the flexible link.

    Parameters
    ----------
    model_name : str
        ``"amm"``, ``"cms"`` or ``"ancf"`` (see ``MODELS``).
    params : LinkParams
        The physical system.
    drive : Drive
        A motor torque (``BangBang``, ``TabulatedTorque``) or a prescribed hub motion
        (``SpinUp``, ``CallableMotion``).
    t_end : float
        End time [s], > 0; the run starts at rest at t = 0.
    settings : dataclass, dict or None
        The model's numerical settings (``AMMSettings``, ``ANCFSettings``, ``CMSSettings``), a
        dict of changes to the defaults, or None for the defaults.

    Returns
    -------
    SimulationResult
        With ``success`` False and a ``message`` saying what to change when the solver failed.
    """
    entry = get_model(model_name)
    _check_common(params, t_end)
    if not isinstance(drive, Drive):
        raise TypeError(f"drive must be a Drive (BangBang(), SpinUp(...), ...), got "
                        f"{type(drive).__name__}")
    return entry.simulate(params, drive, float(t_end), settings)


def natural_frequencies(model_name: str, params: LinkParams, n: int = 4,
                        settings: Any = None) -> np.ndarray:
    """First ``n`` flexible natural frequencies [Hz] of a model linearised about rest, ascending.

    The rigid-body mode of the free hub is excluded; friction is ignored (linearised at
    slip-free rest) and damping is left out (undamped frequencies).
    """
    entry = get_model(model_name)
    _check_common(params)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n = {n!r} is out of range: valid range is integers >= 1")
    if settings is not None:
        settings = entry.make_settings(settings)
    return entry.natural_frequencies(params, int(n), settings)
