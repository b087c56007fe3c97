"""The model contract: what every model of the package provides, and the frame of its run.

A *model* is one way of computing how a system described by a parameter object (a
:class:`~flm_exu.params.LinkParams`, one hub-driven flexible link, or an
:class:`~flm_exu.arm.ArmParams`, a serial arm of them, for the models whose ``systems``
include it) moves under a :class:`~flm_exu.drives.Drive` (an arm: one per joint, or one
Feedback). Each model is a subclass of :class:`Model` in its own
subpackage of :mod:`flm_exu.models` (``amm``, ``cms``, ``ancf``) and is registered by name in
:mod:`flm_exu.models.registry`. The rest of the package (``simulate``, ``linearize``, the
figures, the study runner) talks to a model through this contract only: it never imports a
model's module, never asks whether a hook exists, and never branches on a model's name (the
one exception: the stiffening check, :mod:`flm_exu.checks.stiffening`, runs the AMM itself
as the companion of the linear models).

The contract
------------
Class attributes
    ``name`` (the registry name), ``description`` (one line), ``Settings`` (the model's
    numerical settings, a frozen dataclass whose defaults are valid and whose
    ``__post_init__`` checks every field, naming it and its valid range), ``systems`` (the
    parameter classes the model accepts; a chain of links is a second system description
    for the same models, not a second code path), ``memory_advice`` (what a memory refusal
    tells the user to change), ``initial_states`` (True: :meth:`Model.build` takes
    ``initial=``, an :class:`~flm_exu.initial.InitialState` not at rest, and the run and its
    companion checks start from it; False: only runs from rest).

Required (abstract) methods
    :meth:`Model.build`, :meth:`Model.run`, :meth:`Model.validity_limits` (the three steps
    of a run, see below) and :meth:`Model.natural_frequencies`.

Optional hooks, declared here once
    :meth:`Model.linear_plant` and :meth:`Model.mode_shapes` (a model that lacks one raises
    :class:`HookMissing`, from :meth:`Model.missing`, naming the model, the hook and what to
    use instead); :meth:`Model.memory_estimate` (default None: the run is not checked
    against the memory); :meth:`Model.preparation` and :meth:`Model.prepare` (default: no
    one-off work worth scheduling apart from the runs); :meth:`Model.simulate_many`
    (default: a loop of :meth:`Model.simulate`; a model that shares work between the cases
    of a sweep overrides it with the same results).

The frame every run follows
---------------------------
:meth:`Model.simulate` is written once, here, and no model overrides it:

1. **check inputs**: :func:`flm_exu.simulate` has checked the parameter object, the drive
   and ``t_end``, and the settings are an instance of ``Settings`` (checked when built);
   :meth:`Model.build` checks what depends on the model (a time step against the drive's
   sample time, say) and raises ValueError naming the setting and its valid range;
2. **build**: :meth:`Model.build` returns the model's *run plan*, a named object of the
   model's own (the assumed-modes system and its time grid, the Exudyn system and its
   sensors) that carries everything the later steps need: no step passes data through
   hidden attributes of a result;
3. **run and collect**: :meth:`Model.run` solves the plan and collects a
   :class:`~flm_exu.results.SimulationResult` (``success`` False with the solver's message
   when it stops early, the arrays up to where it stopped);
4. **finalize**: :meth:`Model.validity_limits` gives the model's validity range for this run
   (:class:`~flm_exu.checks.validity.ValidityLimits`, with its companion checks) and
   :func:`~flm_exu.checks.validity.finalize` cuts the result to its valid part, failing it
   with advice when it left the range. ``wall_time`` then includes the checks, and one-off
   costs (first imports, numba's compilation) are moved to ``setup_time``.

How to add ...
--------------
a model (2 files, 3 for a subpackage, and its tests)
    A subpackage ``flm_exu/models/<name>/`` whose ``model.py`` subclasses :class:`Model`
    (``Settings``, ``build``, ``run``, ``validity_limits``, ``natural_frequencies``; the
    optional hooks it can give), and one line in :data:`flm_exu.models.registry.MODELS`.
    ``tests/test_layout.py`` builds a whole model this way in 60 lines; the study runner,
    ``compare``, the command line and ``linearize``'s refusal then serve it unchanged. A new
    subpackage also goes into ``pyproject.toml``'s package list (a test says so when it is
    missing; a wheel would leave it out). The shipped studies name their models (their
    top-level ``models``), so a new model joins a study only where it is added.
a drive (3 files)
    The drive class in :mod:`flm_exu.drives` (a :class:`~flm_exu.drives.TorqueDrive` or
    :class:`~flm_exu.drives.PrescribedMotion` subclass with ``to_dict``, and its entry in
    ``drive_from_dict``), and a case in each of the two drive dispatches:
    :func:`flm_exu.models.amm.drives.kind_of` / ``drive_plan`` (the AMM's integrators) and
    :func:`flm_exu.models.exudyn_adapter.drives.kind_of` (a :class:`DriveKind` subclass: what
    both Exudyn models add to their system). A torque drive that is linear between its
    ``breakpoints`` (``piecewise_linear = True``, ``torque(t)``) needs neither: every model
    takes it as it is (the AMM integrates such torques exactly, and refuses others with
    advice to tabulate them; the Exudyn models take any ``torque(t)``).
an output (1 file, or 1 + a reading and a plant row per model)
    An output derived from others (as ``endpoint`` = L θ + v(L)) is its entry in
    :data:`flm_exu.outputs.OUTPUT_INFO` only: every model's Feedback readers and linear
    plant derive it. A newly measured quantity also needs its reading and its plant row in
    each model (listed in :mod:`flm_exu.outputs`).
a check (1 to 2 files)
    A companion check is a :class:`~flm_exu.checks.validity.CompanionCheck` that the model's
    :meth:`Model.validity_limits` adds to its limits, its estimate written with
    :func:`flm_exu.checks.companion.companion_estimate` (the one shell every companion check
    uses: the model supplies only how to run its companion, a label and a factor); a check
    of another kind is a step of :func:`~flm_exu.checks.validity.finalize` with its name in
    :data:`~flm_exu.checks.validity.CHECK_NAMES`.
"""

from __future__ import annotations

import abc
import time
from typing import Any, ClassVar

import numpy as np

from .. import _oneoff
from ..params import LinkParams
from ..results import SimulationResult

__all__ = ["Model", "HookMissing"]


class HookMissing(NotImplementedError):
    """A model does not provide an optional hook of the contract (a linear plant, say)."""


class Model(abc.ABC):
    """A model of the flexible link: the contract of :mod:`flm_exu.models.base`.

    Subclasses set the class attributes and implement the abstract methods; instances hold
    no state (one instance per model lives in the registry).
    """

    #: registry name ("amm")
    name: ClassVar[str]
    #: one line for listings
    description: ClassVar[str]
    #: the numerical settings dataclass
    Settings: ClassVar[type]
    #: parameter classes the model accepts
    systems: ClassVar[tuple[type, ...]] = (LinkParams,)
    #: what a refusal for memory advises
    memory_advice: ClassVar[str] = "shorten t_end or coarsen the output step"
    #: whether build() takes initial= (a run from a state other than rest)
    initial_states: ClassVar[bool] = False

    # ------------------------------------------------------------------ the run's frame
    def simulate(self, params: Any, drive: Any, t_end: float, settings: Any,
                 initial: Any = None) -> SimulationResult:
        """Run the model to ``t_end`` [s] from rest, or from ``initial`` (an
        :class:`~flm_exu.initial.InitialState` not at rest, for a model whose
        :attr:`initial_states` is True): build, run, finalize (see the module).

        Parameters are checked by :func:`flm_exu.simulate`; ``settings`` is a ``Settings``
        instance; ``initial`` is checked here (:func:`flm_exu.initial.check_initial`, against
        the settings' ``max_deflection`` where they have one; a state at rest is None). The
        result is finalized (cut to its valid part, failed with advice when it left the
        model's range); ``wall_time`` [s] includes the checks, ``setup_time`` [s] holds the
        one-off costs.
        """
        from ..checks.validity import finalize
        from ..initial import check_initial

        start, one_off = time.perf_counter(), _oneoff.mark()
        initial = check_initial(initial, params, drive,
                                getattr(settings, "max_deflection", None))
        if initial is None:
            plan = self.build(params, drive, t_end, settings)
        elif self.initial_states:
            plan = self.build(params, drive, t_end, settings, initial=initial)
        else:
            raise self.missing("initial state", "start it from rest")
        result = self.run(plan)
        result = finalize(result, self.validity_limits(plan, result))
        result.wall_time = time.perf_counter() - start       # the checks included
        return _oneoff.split(result, one_off)

    def simulate_many(self, cases: list, t_end: float, settings: Any,
                      precheck: Any = None, stop_on_error: bool = False) -> list:
        """Many runs of this model, from rest, one per ``(params, drive)`` in ``cases``:
        for each the result :meth:`simulate` returns, or the exception it raises (raised at
        once with ``stop_on_error``). ``precheck(params, drive)`` (the memory check of
        :func:`flm_exu.simulate`) runs first for each case. Optional: by default a loop of
        :meth:`simulate`; a model that can share work between cases overrides it with the
        same results (:func:`flm_exu.models.registry.simulate_many`)."""
        out = []
        for params, drive in cases:
            try:
                if precheck is not None:
                    precheck(params, drive)
                out.append(self.simulate(params, drive, t_end, settings))
            except Exception as exc:   # the study runner's rule: one case stops no other
                if stop_on_error:
                    exc.add_note(f"simulate_many: in case {len(out)} (params_list"
                                 f"[{len(out)}]); the cases before it ran")
                    raise
                out.append(exc)
        return out

    @abc.abstractmethod
    def build(self, params: Any, drive: Any, t_end: float, settings: Any) -> Any:
        """The run plan: everything the run needs, checked (ValueError naming the setting)."""

    @abc.abstractmethod
    def run(self, plan: Any) -> SimulationResult:
        """Solve the plan and collect the result (not yet finalized)."""

    @abc.abstractmethod
    def validity_limits(self, plan: Any, result: SimulationResult):
        """The model's validity range for this run, a ``ValidityLimits``."""

    @abc.abstractmethod
    def natural_frequencies(self, params: Any, n: int, settings: Any | None) -> np.ndarray:
        """First ``n`` flexible natural frequencies [Hz] about rest, ascending (settings
        None: the model's choice for ``n`` frequencies)."""

    # ------------------------------------------------------------------ optional hooks
    def missing(self, hook: str, advice: str = "") -> HookMissing:
        """The one error for an optional hook a model does not provide."""
        return HookMissing(f"the {self.name!r} model has no {hook} yet"
                           + (f"; {advice}" if advice else ""))

    def linear_plant(self, params: Any, settings: Any):
        """The model linearised about rest: a ``SecondOrderPlant`` (or a python-control
        StateSpace with input ``torque`` and named outputs). Optional."""
        raise self.missing("linear plant", "use linearize('amm', ...) meanwhile")

    def linear_arm_plant(self, arm: Any, settings: Any):
        """An arm (:class:`~flm_exu.arm.ArmParams`) linearised about its static equilibrium
        at rest in ``arm.joint_angles``: an :class:`~flm_exu.models.plant.ArmPlant`.
        Optional."""
        raise self.missing("linear plant of an arm", "use linearize('amm', arm, ...)")

    def arm_equilibrium(self, arm: Any, settings: Any):
        """An arm's static equilibrium at rest in ``arm.joint_angles`` (holding torques,
        static deflections): an :class:`~flm_exu.models.plant.ArmEquilibrium`. Optional."""
        raise self.missing("arm equilibrium", "use flm_exu.control.arm_equilibrium('amm', "
                           "arm, ...)")

    def mode_shapes(self, params: Any, n: int, settings: Any | None, stations: np.ndarray):
        """``(frequencies [Hz] (n,), hub angles (n,), shapes in the hub frame (n, n_x))`` of
        the first ``n`` flexible modes about rest at ``stations`` [m] (any common scale per
        mode). Optional."""
        raise self.missing("mode shapes")

    def memory_estimate(self, params: Any, drive: Any, t_end: float, settings: Any
                        ) -> int | None:
        """Memory the run's arrays will need [bytes], or None (not checked)."""
        return None

    def preparation(self, params: Any, settings: Any) -> dict | None:
        """One-off work a run of these parameters needs first (a mode basis, say), for a
        scheduler to do once and apart: ``{"group", "key", "cost"}`` (cost an estimate [s]),
        or None (nothing worth scheduling; the default)."""
        return None

    def prepare(self, params: Any, settings: Any) -> None:
        """Do the work :meth:`preparation` announced (its result cached, e.g. on disk)."""
        return None

    def __repr__(self) -> str:
        return f"<model {self.name!r}: {self.description}>"
