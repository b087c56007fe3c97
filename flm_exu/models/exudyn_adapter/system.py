r"""Exudyn itself: the system container, ground, quiet output, interruptible user functions.

The lowest layer of :mod:`flm_exu.models.exudyn_adapter`: every other module of the adapter
(and through it every Exudyn model) gets Exudyn's names, the output types and the integrator
table from here.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from dataclasses import dataclass
from typing import Any, Callable

import exudyn as exu
from exudyn.itemInterface import (MarkerBodyPosition, MarkerNodeCoordinate, NodePointGround,
                                  ObjectGround, SensorNode, SensorUserFunction)

__all__ = ["exu", "OV", "INTEGRATORS", "Ground", "new_system", "quiet", "add_user_sensor"]

OV = exu.OutputVariableType

#: integrator names of the settings dataclasses → Exudyn solver types
INTEGRATORS = {"generalized_alpha": exu.DynamicSolverType.GeneralizedAlpha,
               "trapezoidal": exu.DynamicSolverType.TrapezoidalIndex2}

#: key of ``mbs.variables`` under which a Feedback pre-step stores its exceptions
_ERRORS_KEY = "flm_exu_pre_step_errors"
_FRICTION_KEY = "flm_exu_coulomb_friction"     # set when the system has Coulomb friction


#: what stops a run from outside (Ctrl-C, a study's SIGTERM, SystemExit), not a model error
_STOPS = (KeyboardInterrupt, SystemExit)


def _stops(errors: list) -> list:
    """The interrupts among the errors user functions stored (:func:`_interruptible`)."""
    return [e for e in errors if isinstance(e, _STOPS)]


def _interruptible(function: Callable) -> Callable:
    """``function`` as an Exudyn user function that keeps an interrupt for the caller.

    Exudyn turns any exception raised in a user function into an error of its own (a plain
    ``Exception``), so a Ctrl-C (KeyboardInterrupt), a study's SIGTERM (its
    ``StudyInterrupted``) or a SystemExit arriving during a solve would come back as a failed
    run. Python delivers a signal at the next bytecode, i.e. inside one of these functions
    (one runs every step), so they store it (``mbs.variables``) and :func:`run_dynamic`
    raises it again once the solver has stopped.
    """
    def call(mbs, *args):
        try:
            return function(mbs, *args)
        except _STOPS as stop:       # a model error is an Exception
            mbs.variables.setdefault(_ERRORS_KEY, []).append(stop)
            raise

    return call

@contextlib.contextmanager
def _signals_kept(interrupts: list):
    """While Exudyn solves, an interrupt signal's exception is also kept in ``interrupts``.

    A signal is delivered at the next Python bytecode, which may lie in Exudyn's own Python
    code around the C++ solver rather than in one of our user functions; Exudyn catches
    what it raises there and returns as if the run had ended (found by CI: the run one
    step short and no KeyboardInterrupt). The handlers (SIGINT, and SIGTERM where a Python
    handler is set, e.g. the study runner's) are wrapped to record the exception they raise
    before it is raised; :func:`run_dynamic` raises it again. Main thread only (Python's
    rule for signal handlers); a default or ignored SIGTERM is left alone."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}

    def keep(signum, frame):
        try:
            previous[signum](signum, frame)
        except BaseException as exc:
            interrupts.append(exc)
            raise

    for signum in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(signum)
        if callable(handler):
            previous[signum] = handler
            signal.signal(signum, keep)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)



@contextlib.contextmanager
def quiet():
    """Silence Exudyn's console output (``exudyn.Print``) inside the block.

    A failed ``SolveDynamic`` prints a "DYNAMIC SOLVER FAILED" banner to stdout before it
    raises; our result's message already says what failed and what to change, so the banner
    is only noise in a study's output. ``exudyn.config.printToConsole`` is the switch that
    ``exudyn.Print`` reads (``SetWriteToConsole`` is its deprecated alias); the previous value
    is restored on exit.
    """
    config = exu.config
    previous = config.printToConsole
    config.printToConsole = False
    try:
        yield
    finally:
        config.printToConsole = previous


@dataclass(frozen=True)
class Ground:
    """Ground items every model needs.

    Attributes
    ----------
    object : int
        ``ObjectGround`` at the origin.
    node : int
        ``NodePointGround`` at the origin.
    coordinate_marker : int
        ``MarkerNodeCoordinate`` on the ground node: the fixed "zero" coordinate that friction,
        bearing and prescribed-motion connectors act against.
    position_marker : int
        ``MarkerBodyPosition`` of the ground object at the origin (for the hub's pivot joint).
    """

    object: int
    node: int
    coordinate_marker: int
    position_marker: int


def new_system() -> tuple[Any, Any, Ground]:
    """A fresh ``SystemContainer``, its ``MainSystem`` and the ground items.

    Keep the returned container alive as long as the system is used.

    Returns
    -------
    SC : exudyn.SystemContainer
    mbs : exudyn.MainSystem
    ground : Ground
    """
    SC = exu.SystemContainer()
    mbs = SC.AddSystem()
    o = mbs.AddObject(ObjectGround(referencePosition=[0.0, 0.0, 0.0]))
    n = mbs.AddNode(NodePointGround(referenceCoordinates=[0.0, 0.0, 0.0]))
    mc = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=n, coordinate=0))
    mp = mbs.AddMarker(MarkerBodyPosition(bodyNumber=o, localPosition=[0.0, 0.0, 0.0]))
    return SC, mbs, Ground(object=o, node=n, coordinate_marker=mc, position_marker=mp)


def _sensor(mbs, kind, number: int, output) -> int:
    """A stored-internally sensor of a node (``SensorNode``) or an object (``SensorObject``)."""
    key = "nodeNumber" if kind is SensorNode else "objectNumber"
    return mbs.AddSensor(kind(**{key: number}, storeInternal=True, outputVariableType=output))


def add_user_sensor(mbs, function: Callable) -> int:
    """A ``SensorUserFunction`` (stored internally) calling ``function(mbs, t, configuration)``.

    ``function`` returns a list of floats; it is evaluated at every written step.
    """
    @_interruptible
    def uf(mbs, t, sensorNumbers, factors, configuration):
        return function(mbs, t, configuration)

    return mbs.AddSensor(SensorUserFunction(sensorNumbers=[], storeInternal=True,
                                            sensorUserFunction=uf))
