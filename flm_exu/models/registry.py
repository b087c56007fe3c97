"""The model registry and the one ``simulate`` / ``natural_frequencies`` for all models.

Each model is a :class:`~flm_exu.models.base.Model` subclass in its own subpackage (the
contract, documented in :mod:`flm_exu.models.base`). Subpackages are imported on first use,
so that the analytic model works without Exudyn installed.
"""

from __future__ import annotations

import importlib
import math
import os
import re
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _checks
from ..arm import ArmParams, check_drives, with_configuration
from ..drives import Drive
from ..outputs import OUTPUTS
from ..initial import check_initial
from ..params import LinkParams
from ..results import SimulationResult, ValidityWarning
from .base import HookMissing, Model

__all__ = ["ModelEntry", "MODELS", "simulate", "simulate_many", "CaseFailure",
           "natural_frequencies", "get_model",
           "memory_limit", "check_memory", "HookMissing", "Model"]

#: environment variable that overrides the memory a single run may plan to use
MEMORY_ENV = "FLM_EXU_MAX_MEMORY"
_UNITS = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}


@dataclass(frozen=True)
class ModelEntry:
    """A model known by name: the module of its :class:`~flm_exu.models.base.Model` class."""

    name: str
    module: str
    class_name: str
    description: str

    def load(self) -> Model:
        """The model (its subpackage imported on first use)."""
        return _instance(self.module, self.class_name)

    @property
    def settings_class(self) -> type:
        """The model's numerical settings dataclass."""
        return self.load().Settings

    def make_settings(self, settings: Any = None) -> Any:
        """Default settings, a dict of changes to them, or a settings instance checked for type."""
        return _checks.settings_instance(self.settings_class, settings, self.name)

    def simulate(self, params, drive, t_end, settings=None, initial=None) -> SimulationResult:
        model = self.load()
        settings = self.make_settings(settings)
        # checked before the memory estimate: a bad state is refused as such
        initial = check_initial(initial, params, drive, getattr(settings, "max_deflection",
                                                                None))
        check_memory(model, params, drive, t_end, settings)
        if initial is None:
            return model.simulate(params, drive, t_end, settings)
        return model.simulate(params, drive, t_end, settings, initial)

    def natural_frequencies(self, params, n, settings=None) -> np.ndarray:
        return self.load().natural_frequencies(params, n, settings)


_INSTANCES: dict[tuple[str, str], Model] = {}


def _instance(module: str, class_name: str) -> Model:
    key = (module, class_name)
    if key not in _INSTANCES:
        _INSTANCES[key] = getattr(importlib.import_module(module, __package__), class_name)()
    return _INSTANCES[key]


MODELS: dict[str, ModelEntry] = {
    "amm": ModelEntry("amm", ".amm.model", "AMM",
                      "assumed-modes Euler-Lagrange model (numpy/scipy/numba)"),
    "cms": ModelEntry("cms", ".cms.model", "CMS",
                      "floating-frame Craig-Bampton reduced-order body (Exudyn)"),
    "ancf": ModelEntry("ancf", ".ancf.model", "ANCF",
                       "nonlinear ANCF cable finite elements (Exudyn)"),
}


def get_model(name: str) -> ModelEntry:
    """Registry entry for ``name``, or ValueError listing the valid names."""
    try:
        return MODELS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown model {name!r}; valid models: {', '.join(MODELS)}") from None


def _parse_bytes(text: str) -> int:
    """``"2G"``, ``"512MiB"``, ``"1.5 GB"`` or plain bytes, as bytes (binary multiples)."""
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([kKmMgGtT]?)(?:i?[bB])?\s*",
                         text)
    if not match:
        raise ValueError(f"${MEMORY_ENV} = {text!r} is not a size: give bytes or a number "
                         f"with K, M, G or T (e.g. 2G)")
    value = float(match.group(1)) * _UNITS[match.group(2).lower()]
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"${MEMORY_ENV} = {text!r} is out of range: valid range is > 0 bytes")
    return int(value)


def _available_memory() -> int | None:
    """Memory the kernel can give without swapping [bytes] (MemAvailable), None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        import psutil

        return int(psutil.virtual_memory().available)
    except Exception:  # psutil missing or unsupported platform: fall back to sysconf
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def memory_limit() -> int | None:
    """Largest memory one run may plan to allocate [bytes].

    ``$FLM_EXU_MAX_MEMORY`` (bytes, or with a suffix: ``"2G"``, ``"512M"``) if set, else half
    of the memory available now (a study runs several cases side by side, and the arrays are
    not the only allocation). None if neither is known (then nothing is refused).
    """
    text = os.environ.get(MEMORY_ENV, "").strip()
    if text:
        return _parse_bytes(text)
    available = _available_memory()
    return None if available is None else available // 2


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g} GiB" if n >= 2**28 else f"{n / 2**20:.3g} MiB"


#: planned arrays up to this size [bytes] are not checked against the available memory
#: (unless $FLM_EXU_MAX_MEMORY is set): the check guards against runs that would exhaust the
#: machine, and a run this small cannot
_NEVER_REFUSED = 32 * 2**20


def check_memory(model: Model, params, drive, t_end, settings) -> int | None:
    """Refuse a run whose planned arrays exceed :func:`memory_limit`, before it starts.

    Estimates up to 32 MiB pass without reading the available memory (unless
    ``$FLM_EXU_MAX_MEMORY`` is set). Uses the model's
    :meth:`~flm_exu.models.base.Model.memory_estimate` [bytes] (None: not checked) and its
    ``memory_advice`` (what to change) for the message.

    Returns
    -------
    int or None
        The estimate [bytes], None if the model gives none.

    Raises
    ------
    ValueError
        Naming ``t_end``, the estimate and the limit, when the estimate exceeds the limit.
    """
    estimate = model.memory_estimate(params, drive, t_end, settings)
    if estimate is None:
        return None
    estimate = int(estimate)
    if estimate <= _NEVER_REFUSED and not os.environ.get(MEMORY_ENV, "").strip():
        return estimate        # not worth reading /proc/meminfo (~40 µs, 10 % of an AMM run)
    limit = memory_limit()
    if limit is not None and estimate > limit:
        source = f"set by ${MEMORY_ENV}" if os.environ.get(MEMORY_ENV, "").strip() \
            else f"half the available memory; set ${MEMORY_ENV} to change it"
        advice = model.memory_advice
        raise ValueError(f"t_end = {t_end:g} s needs an estimated {_gib(estimate)} of memory, "
                         f"more than the limit of {_gib(limit)} ({source}): {advice}")
    return estimate


_NO_T_END = object()        # natural_frequencies has no end time to check


def _check_common(params: Any, t_end: Any = _NO_T_END,
                  systems: tuple[type, ...] = (LinkParams,),
                  model_name: str = "this model") -> float | None:
    """Check the arguments every model shares (``params`` one of the model's ``systems``);
    return t_end as a float (numpy scalars too)."""
    if isinstance(params, ArmParams) and ArmParams not in systems:
        with_arms = sorted(name for name, entry in MODELS.items()
                           if ArmParams in entry.load().systems)
        raise TypeError(f"{model_name!r} has no arm (ArmParams) yet: arms run in "
                        f"{', '.join(repr(m) for m in with_arms)}; a one-segment arm is "
                        f"its LinkParams (ArmParams.segments[0]), which every model takes")
    if not isinstance(params, systems):
        accepted = " or ".join(s.__name__ for s in systems)
        raise TypeError(f"params must be a {accepted} (e.g. LinkParams.from_preset("
                        f"'paper_table1')), got {type(params).__name__}")
    if t_end is _NO_T_END:
        return None
    return _checks.real("simulate", "t_end", t_end, low=0.0, low_open=True, high=1e100,
                        high_open=True, unit="s")


def simulate(model_name: str, params: LinkParams, drive: Drive, t_end: float,
             settings: Any = None, initial: Any = None) -> SimulationResult:
    """Simulate one model of the flexible link.

    Parameters
    ----------
    model_name : str
        ``"amm"``, ``"cms"`` or ``"ancf"`` (see ``MODELS``).
    params : LinkParams or ArmParams
        The physical system: one link, or a serial arm of them (the models whose
        ``systems`` include ArmParams: ``"ancf"``, ``"amm"``, ``"cms"``).
    drive : Drive, or a tuple of Drive for an arm
        A motor torque (``BangBang``, ``TabulatedTorque``) or a prescribed hub motion
        (``SpinUp``, ``CallableMotion``); for an arm one per joint (motor torques only yet).
    t_end : float
        End time [s], > 0; the run starts at t = 0.
    settings : dataclass, dict or None
        The model's numerical settings (``AMMSettings``, ``ANCFSettings``, ``CMSSettings``), a
        dict of changes to the defaults, or None for the defaults.
    initial : InitialState or None
        The state at t = 0: hub angle and rate, the link deflected in its first clamped mode
        (:class:`~flm_exu.initial.InitialState`); None: at rest. Torque and Feedback drives
        only.

    Returns
    -------
    SimulationResult, or ArmResult for an arm (:class:`flm_exu.arm_results.ArmResult`)
        Always look at ``success``: when a validity check fails it is False, ``message`` says
        which limit the run left and what to change, and the arrays end where the model
        stops vouching for them (``valid_until``, before ``t_end``). ``r.check()`` raises
        :class:`~flm_exu.SimulationError` instead.

    Warns
    -----
    ValidityWarning
        When the result failed (see :class:`~flm_exu.results.ValidityWarning` to silence it
        where failures are expected).
    """
    entry = get_model(model_name)
    t_end = _check_common(params, t_end, entry.load().systems, model_name)
    drive = _check_drive(params, drive, initial)
    result = entry.simulate(params, drive, t_end, settings, initial)
    if not result.success:
        warnings.warn(f"{model_name} run failed its checks; it is valid until "
                      f"t = {result.valid_until:g} s of the {t_end:g} s asked for (the "
                      f"arrays end there): {result.message}", ValidityWarning, stacklevel=2)
    return result


def _check_drive(params, drive, initial=None):
    """The drive of one run checked against its parameter object (an arm: one per joint,
    checked by :func:`~flm_exu.arm.check_drives`); returns it."""
    if isinstance(params, ArmParams):
        # an arm: one drive per joint (what kinds the model takes, it checks itself)
        drive = check_drives(params, drive)
        if initial is not None:
            raise ValueError("simulate: an arm starts at rest in ArmParams.joint_angles "
                             "(initial states are for a single link only yet)")
        return drive
    if not isinstance(drive, Drive):
        raise TypeError(f"drive must be a Drive (BangBang(), SpinUp(...), ...), got "
                        f"{type(drive).__name__}")
    if getattr(drive, "feedback", False) and (
            drive.for_arm or isinstance(drive.saturation, tuple)):
        raise ValueError(f"simulate: this Feedback is an arm's (outputs "
                         f"{drive.outputs!r}, saturation {drive.saturation!r}); a single "
                         f"link's reads {', '.join(OUTPUTS)} with one saturation [N m]")
    drive.to_dict()     # a drive the result cannot record is refused before any solver
    return drive


@dataclass
class CaseFailure:
    """A case of :func:`simulate_many` that raised instead of returning a result (with
    ``errors="collect"``): it stands in the result list at the case's place.

    A case that fails its *checks* is not one of these: it returns its
    :class:`~flm_exu.results.SimulationResult` with ``success`` False, as :func:`simulate`
    does. A CaseFailure is what :func:`simulate` would have raised for that case (a
    refusal of the case's build, a solver's exception).

    Attributes
    ----------
    index : int
        The case's position in ``params_list``.
    params, drive
        The case's inputs.
    exception : Exception
        What :func:`simulate` raised for the case.
    success : bool
        Always False (so that ``[r.success for r in results]`` reads every entry).
    message : str
        ``"TypeName: text"`` of the exception.
    """

    index: int
    params: Any
    drive: Any
    exception: BaseException
    success: bool = False

    @property
    def message(self) -> str:
        return f"{type(self.exception).__name__}: {self.exception}"

    def check(self):
        """Raise the case's exception again (as :meth:`SimulationResult.check` raises for a
        failed run)."""
        raise self.exception

    def __repr__(self) -> str:
        return f"CaseFailure(index={self.index}, {self.message[:120]!r})"


_ERRORS = ("collect", "raise")


def simulate_many(model_name: str, params_list, drive_or_drives, t_end: float,
                  settings: Any = None, *, errors: str = "collect") -> list:
    """Simulate many cases of one model in one call: the same results as one
    :func:`simulate` per case.

    Each entry is what ``simulate(model_name, params_list[i], drive_i, t_end, settings)``
    returns: the same arrays, ``success``, ``message``, ``valid_until``, ``stats`` and
    ``coverage`` (bit for bit; only the timings ``wall_time``, ``setup_time`` and the
    checks' ``*_time`` stats differ). The ``amm`` model shares work between the cases (their
    mode shapes' roots polished together, the compiled RK4 of large groups of open-loop
    torque runs in one parallel call: :mod:`flm_exu.models.amm.many`); the Exudyn models
    run them one after another. Measured on a 1000-case sweep: 0.81 of the wall time of one
    :func:`simulate` per case (``benchmarks/bench_many.py``; docs/design.md, "Sweeps: what
    they cost").

    Parameters
    ----------
    model_name : str
        ``"amm"``, ``"cms"`` or ``"ancf"`` (see ``MODELS``).
    params_list : sequence of LinkParams or ArmParams
        The cases' physical systems, at least one.
    drive_or_drives : Drive, or list of Drive
        One drive for every case, or a ``list`` of one per case (same length as
        ``params_list``); an arm's per-joint tuple counts as one drive. A ``Feedback``
        controller with ``reset()`` (a LinearController) starts anew in every case, as in
        every run; one that keeps state without it (a closure's or a global's) carries that
        state from case to case, as consecutive :func:`simulate` calls do: give a list of
        Feedbacks with a controller each to start every case anew.
    t_end : float
        End time of every case [s], > 0.
    settings : dataclass, dict or None
        The model's numerical settings for every case (as :func:`simulate`).
    errors : {"collect", "raise"}
        What a case that raises does: ``"collect"`` (default) puts a :class:`CaseFailure`
        in its place and the other cases still run, as the study runner does;
        ``"raise"`` raises it (the ``amm`` model builds every case before it integrates
        any, so a case's refusal is raised before any solver runs).

    Returns
    -------
    list
        One entry per case, in order: a :class:`~flm_exu.results.SimulationResult` (an
        :class:`~flm_exu.arm_results.ArmResult` for an arm), or a :class:`CaseFailure`.
        Always look at each ``success``.

    Raises
    ------
    ValueError, TypeError
        Before any case runs, for bad input: an unknown model, an empty ``params_list``,
        a drive list of another length, a case's parameters or drive of the wrong kind
        (the message names ``params_list[i]`` or ``drive_or_drives[i]``), a bad ``t_end``,
        ``settings`` or ``errors``.

    Warns
    -----
    ValidityWarning
        Once, naming the cases that failed their checks or raised.
    """
    entry = get_model(model_name)
    if errors not in _ERRORS:
        raise ValueError(f"simulate_many: errors must be one of {_ERRORS}, got {errors!r}")
    if isinstance(params_list, (LinkParams, ArmParams)) or not isinstance(
            params_list, (list, tuple)):
        raise TypeError(f"simulate_many: params_list must be a list of LinkParams (or "
                        f"ArmParams), one per case, got {type(params_list).__name__}; for "
                        f"one case use simulate")
    if len(params_list) == 0:
        raise ValueError("simulate_many: params_list is empty; give at least one case")
    n = len(params_list)
    if isinstance(drive_or_drives, list):
        if len(drive_or_drives) != n:
            raise ValueError(f"simulate_many: drive_or_drives has {len(drive_or_drives)} "
                             f"drives for {n} cases in params_list; give one drive for all "
                             f"or a list of {n}")
        drives = list(drive_or_drives)
    else:
        drives = [drive_or_drives] * n
    model = entry.load()
    t_end = _checks.real("simulate_many", "t_end", t_end, low=0.0, low_open=True,
                         high=1e100, high_open=True, unit="s")
    settings = entry.make_settings(settings)
    cases = []
    for i, (params, drive) in enumerate(zip(params_list, drives)):
        try:
            _check_common(params, t_end, model.systems, model_name)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"simulate_many: params_list[{i}]: {exc}") from None
        try:
            drive = _check_drive(params, drive)
        except (TypeError, ValueError) as exc:
            where = "drive_or_drives" + (f"[{i}]" if isinstance(drive_or_drives, list)
                                         else "")
            raise type(exc)(f"simulate_many: {where} (case {i}): {exc}") from None
        cases.append((params, drive))
    results = model.simulate_many(cases, t_end, settings,
                                  lambda params, drive: check_memory(model, params, drive,
                                                                     t_end, settings),
                                  errors == "raise")
    out = []
    for i, ((params, drive), result) in enumerate(zip(cases, results)):
        if isinstance(result, BaseException):
            if errors == "raise":
                result.add_note(f"simulate_many: in case {i} (params_list[{i}])")
                raise result
            result = CaseFailure(i, params, drive, result)
        out.append(result)
    failed = [i for i, r in enumerate(out) if not r.success]
    if failed:
        raised = [i for i in failed if isinstance(out[i], CaseFailure)]
        shown = ", ".join(map(str, failed[:20])) + (", ..." if len(failed) > 20 else "")
        warnings.warn(f"simulate_many: {len(failed)} of {n} {model_name} cases failed "
                      f"(cases {shown}; {len(raised)} of them raised, a CaseFailure in "
                      f"their place, its message the exception's); each failed result's "
                      f"message says why and valid_until where its arrays end",
                      ValidityWarning, stacklevel=2)
    return out


def natural_frequencies(model_name: str, params: LinkParams, n: int = 4,
                        settings: Any = None, configuration: Any = None) -> np.ndarray:
    """First ``n`` flexible natural frequencies [Hz] of a model linearised about rest, ascending.

    The rigid-body mode of the free hub is excluded; friction is ignored (linearised at
    slip-free rest) and damping is left out (undamped frequencies). For an arm
    (:class:`~flm_exu.arm.ArmParams`), about rest in ``configuration`` (its n joint angles
    [rad]; default ``ArmParams.joint_angles``), joints free and gravity left out: the
    undamped flexible poles of ``linearize(model, arm, configuration=...)`` of the arm
    without gravity (under gravity, the plant about the loaded equilibrium is
    ``linearize(model, arm)``: its poles carry the sag, the pendulum and, in the ``ancf``,
    gravity's prestress).
    """
    entry = get_model(model_name)
    _check_common(params, systems=entry.load().systems, model_name=model_name)
    if configuration is not None:
        if not isinstance(params, ArmParams):
            raise TypeError("natural_frequencies.configuration is an arm's joint angles: "
                            "give an ArmParams, or leave it None")
        params = with_configuration(params, configuration, "natural_frequencies")
    n = _checks.integer("natural_frequencies", "n", n, low=1)
    if settings is not None:
        settings = entry.make_settings(settings)
    return entry.natural_frequencies(params, int(n), settings)
