r"""Everything that imports Exudyn, shared by the two Exudyn models (``ancf`` and ``cms``).

The two models differ in their link (ANCF cable elements on a planar hub node, or a
floating-frame reduced-order body on a 3D frame node) but share the drive train, the solver
set-up, the failure checks and the energy bookkeeping. This module works on *rotation
coordinates*: a node number and the index of the hub's rotation about the z axis inside it
(coordinate 2 of a ``NodeRigidBody2D``; the z rotation of a ``NodeRigidBodyRxyz`` frame node).

Drive train (docs/design.md conventions, the same equations as :mod:`flm_exu.models.amm`)
-----------------------------------------------------------------------------
The rotor is modelled at the gearbox output: its coordinate is φ (the rotor itself turns by
α = G φ), its inertia is G² I_r, the motor torque appears there as G u, the Coulomb friction
as G T_f and the bearing damping as G² c_b. With a joint spring the rotor is its own 1-DOF body
(``Node1D`` + ``ObjectRotationalMass1D``) coupled to the hub coordinate by a
``CoordinateSpringDamper`` K_s. With a rigid joint there is no rotor body: the caller gives its
hub body the inertia :func:`hub_body_inertia` (I_h + G² I_r) and the loads act on the hub
coordinate (with friction, on a massless ``Node1D`` tied to it by a ``CoordinateConstraint``, so
that the friction torque can be read back from that node's equation, see below). Friction is
Coulomb's law with exact stiction, switched in PostNewton (:class:`_CoulombFriction`; Coulomb
torque = stiction torque G T_f), the bearing a ``CoordinateSpringDamper`` with damping G² c_b.
A prescribed motion (``drive.prescribed``) bypasses rotor, spring and bearing (an ideal drive,
as in the AMM): a ``CoordinateConstraint`` with an offset user function holds the hub on θ(t),
and the torque the drive applies is −λ, the negative constraint force.

Motor torque, sampled on the step grid
--------------------------------------
The torque is a ``LoadCoordinate`` whose value a ``preStepUserFunction`` sets once per step.
Exudyn 1.13.6 calls it with the step's *end* time t_{k+1} (measured: a load user function is
also only ever evaluated at t_{k+1}, 7.6 calls per step, with bit-identical results), so the
implicit integrators see the sample u_k at every grid point t_k — the trapezoidal rule thus
integrates the piecewise-linear interpolant of the samples. The time is rounded to the grid
(k = round(t/dt)) because accumulated time drifts by 1e-16 per step, and at a jump of the drive
the sample is the mean ½(u(t_k⁻) + u(t_k⁺)): the interpolant is then a ramp centred on the jump,
with the exact impulse and the exact first moment (no dt/2 delay). A breakpoint *off* the grid
(a shaped input's impulse times fall anywhere) makes the two samples around it the hat-weighted
means u_k = (1/dt) ∫ φ_k u dt (:func:`projected_sample`, φ_k the hat of t_k): the interpolant
then has the drive's exact impulse and first moment again (Σ φ_k = 1, Σ t_k φ_k = t; exact for
a piecewise-linear drive; test: a bang-bang with its switches off the grid is as accurate as
the on-grid one against a fine run). The mean at a jump is that rule's special case. Only a
prescribed motion's breakpoints must lie on the grid (:func:`check_time_step`).

A :class:`~flm_exu.drives.Feedback` drive is sampled by the same pre-step function: at each
sample instant it reads the outputs from the current state and holds the controller's torque
(:func:`_add_feedback_torque`: ZOH with each sample's impulse exact, second order in dt;
input work as for any torque). One Python call per step, with
Python kept out of the Newton loop; it works for any ``TorqueDrive``. The samples are tabulated
in blocks by one vectorised ``drive.torque`` call (bit-identical to :func:`sampled_torque`) and
the load is only re-set when its value changes (measured: the per-step call with two scalar
``torque`` evaluations and ``SetLoadParameter`` was 19 % of the ANCF paper case's solve time,
the table look-up is 1 %).

Any end time
------------
t_end need not be a multiple of dt (:func:`time_steps`): a t_end off the grid ends with one
shorter step, h = t_end − n dt. The run is then the one to the next grid point t_{n+1},
stopped at t_end: the same whole steps (one solver, initialised as for t_{n+1}, so the
histories agree with that run's to round-off at every common time), the same torque samples
and sample instants, and :func:`run_dynamic` takes the last step from the state the solver
holds (:func:`_solve_with_last_step`: generalized-α's algorithmic accelerations, the
friction's stick/slip state and a Feedback's held torque carry over). In that step a torque
drive's load is its sample at t_end (:func:`last_step_sample`: the step's impulse is exact
for a torque linear over [t_{n−1}, t_end], and, within the torque's range, with a
breakpoint inside the step), a Feedback's the value the whole step would end with
(a sample instant t_n < t_end is sampled, as the AMM samples every instant before t_end).
The trapezoidal work sums and the discrete structural dissipation take the step's own length,
so the energy balance holds as on the grid; the result's times end at t_end and
``stats["last_step"]`` (0 on the grid) and the message name the shorter step. Why not
t_end / ceil(t_end / dt): that grid would move a Feedback's sample instants, a motion's
breakpoints and the 1 ms output grid off their places, and change every step of the run.

Energies consistent with the integrator
---------------------------------------
Sensors are written every step (``solution.sensors.writePeriod = dt / 2``, see
:func:`sensor_write_period`; Exudyn's default is 0.01 s). The work of a force F on its coordinate q, and so the input work and the dissipation of
friction and bearing, is integrated as Σ ½(F_k + F_{k+1})(q_{k+1} − q_k): the trapezoidal rule
(Newmark γ = ½, β = ¼) satisfies exactly this discrete energy balance, so with it the residual
of the energy balance measures the Newton tolerance and the nonlinear terms only. The friction
torque in that sum is the one the rotor's own equation gives, G u − F_b + (spring or tie
torque) − J φ̈: the torque the step was solved with (stick's holding torque, or slip's ±G T_f,
whichever the accepted solve used), also across a stick/slip switch, where the friction
state already holds the next step's value. Generalized-α
with ρ∞ < 1 adds numerical dissipation in the high modes that no sensor sees; it shows up in
the residual.

Solver (measured on this machine, see the ANCF prototype notes)
--------------------------------------------------------------
Exudyn's default absolute Newton tolerance (1e-10) is below the round-off floor of a stiff
slender link: the adaptive step then shrinks silently to 1e-7 s and a 1 s run takes minutes while
``SolveDynamic`` reports success. :func:`solver_settings` therefore takes tolerances from the
model (scaled to its force level), switches the adaptive step *off* (a Newton failure then stops
the run at once with ``exudyn.SolverError`` instead of crawling), uses the ``EigenSparse`` linear
solver, and :func:`run_dynamic` checks the step and Newton counters after every run.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

import exudyn as exu
from exudyn.itemInterface import (CoordinateConstraint, CoordinateSpringDamper,
                                  LoadCoordinate, MarkerBodyPosition,
                                  MarkerNodeCoordinate, Node1D, NodePointGround,
                                  ObjectGround, ObjectRotationalMass1D, SensorLoad, SensorNode,
                                  SensorObject, SensorUserFunction)

from ..drives import Drive, PrescribedMotion, TorqueDrive
from ..params import LinkParams

__all__ = ["OV", "INTEGRATORS", "Ground", "DriveParts", "RunStatus", "new_system", "quiet",
           "stored_rows", "sensor_row_bytes",
           "hub_body_inertia", "add_drive", "check_time_step", "time_steps", "step_times",
           "step_lengths", "suggested_step", "solver_settings",
           "default_solver_settings", "run_dynamic", "sampled_torque", "grid_torque_samples",
           "projected_sample", "feedback_readers",
           "torque_scale", "newton_absolute_tolerance",
           "sensor_data", "work_integral", "drive_histories", "add_user_sensor",
           "eigenfrequencies", "linear_system", "ode2_index"]

OV = exu.OutputVariableType

#: integrator names of the settings dataclasses → Exudyn solver types
INTEGRATORS = {"generalized_alpha": exu.DynamicSolverType.GeneralizedAlpha,
               "trapezoidal": exu.DynamicSolverType.TrapezoidalIndex2}

#: sign of the CoordinateConstraint force on its first marker (measured, see drive_histories)
_TIE_SIGN = 1.0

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


#: relative time below which two instants are the same grid point
_GRID_EPS = 1e-9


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


def hub_body_inertia(params: LinkParams) -> float:
    """Inertia the model must give its hub body about the rotation axis [kg m²].

    I_h, plus the reflected rotor inertia G² I_r for a rigid joint (rotor and hub are then one
    body, and :func:`add_drive` adds no rotor body).
    """
    extra = params.reflected_rotor_inertia if params.rigid_joint else 0.0
    return params.hub_inertia + extra


@dataclass
class DriveParts:
    """The Exudyn items :func:`add_drive` created, and what is needed to read them back.

    Attributes
    ----------
    kind : {"torque", "prescribed", "none"}
        Motor torque, prescribed hub motion, or nothing (linearised model for eigenvalues).
    hub_node, hub_coordinate : int
        The hub's node and the index of its rotation coordinate.
    hub_marker : int
        ``MarkerNodeCoordinate`` on the hub rotation.
    drive_node, drive_coordinate, drive_marker : int
        Where torque, friction and bearing act: the rotor (gearbox output angle φ) with a joint
        spring, the hub otherwise.
    rotor_node : int or None
        ``Node1D`` of the rotor (joint spring only).
    spring, friction, bearing, load, constraint : int or None
        Object / load numbers of the joint spring, friction's stick constraint, bearing
        damper, torque load and prescribed-motion constraint (None when absent).
    sensors : dict
        Sensor numbers by name: ``hub`` (coordinates), ``hub_t`` (velocities), ``hub_tt``
        (accelerations), ``rotor``, ``rotor_t``, ``spring``, ``friction``, ``bearing``, ``load``,
        ``constraint`` (those that apply).
    dt : float
        Step the torque samples are taken on [s].
    pre_step : callable or None
        The installed ``preStepUserFunction`` (``pre_step(mbs, t) -> True``). A model that needs
        its own pre-step function must call this one from it.
    post_newton : callable or None
        The installed ``postNewtonUserFunction`` (Coulomb friction's stick/slip switch,
        ``post_newton(mbs, t) -> [error, -1]``); a model that needs its own must call it.
    last_step : callable or None
        ``last_step(n) -> pre_step``: the pre-step function of a last, shorter step after n
        whole steps (:func:`time_steps`), which :func:`run_dynamic` installs for that step:
        a torque drive's load is then its sample at t_end itself (``sampled_torque``), a
        Feedback's the value the whole step n → n+1 would end with (the same sample
        instants and held torques as a run to t_{n+1}). None: nothing to change (a
        prescribed motion is imposed at the solver's own times).
    load_excess, held_samples, steps_per_sample
        Feedback only: ``load_excess()`` [N m at the drive coordinate] the impulse
        correction in the load of the step being solved (the load minus the held G u_j),
        ``held_samples`` the held G u_j of every sample so far, m steps per sample.
    keep_alive : list
        User functions referenced by the system (must outlive it).
    errors : list
        Exceptions raised inside the pre-step function (a Feedback controller's bad torque):
        the run stops and :func:`run_dynamic` (given ``drive_parts``) re-raises the first.
    """

    kind: str
    params: LinkParams
    hub_node: int
    hub_coordinate: int
    hub_marker: int
    drive_node: int
    drive_coordinate: int
    drive_marker: int
    rotor_node: int | None = None
    spring: int | None = None
    friction: int | None = None
    bearing: int | None = None
    load: int | None = None
    constraint: int | None = None
    rotor_tie: int | None = None
    sensors: dict = field(default_factory=dict)
    dt: float = 0.0
    pre_step: Callable | None = None
    post_newton: Callable | None = None
    last_step: Callable | None = None
    load_excess: Callable | None = None
    held_samples: list | None = None
    steps_per_sample: int = 1
    keep_alive: list = field(default_factory=list)
    errors: list = field(default_factory=list)

    @property
    def drive_inertia(self) -> float:
        """Inertia at the drive coordinate's own body [kg m²] (rotor, or the whole rigid system)."""
        p = self.params
        return p.reflected_rotor_inertia if self.rotor_node is not None else p.rigid_inertia


def sampled_torque(drive: TorqueDrive, t_k: float, dt: float) -> float:
    """The grid sample u_k of a torque drive at t_k [N m]: ½(u(t_k⁻) + u(t_k⁺)).

    Equal to u(t_k) where u is continuous, the mean of both sides at a jump.
    """
    eps = 1e-6 * dt
    return 0.5 * (float(drive.torque(t_k - eps)) + float(drive.torque(t_k + eps)))


def _on_grid(fn: Callable, t: np.ndarray) -> np.ndarray:
    """fn at the times t, vectorised where fn takes arrays, point by point otherwise."""
    try:
        values = np.asarray(fn(t), dtype=float)
        if values.shape == t.shape:
            return values
    except (TypeError, ValueError):
        pass
    return np.array([float(fn(float(x))) for x in t])


def grid_torque_samples(drive: TorqueDrive, dt: float, k0: int, k1: int) -> np.ndarray:
    """The grid samples u_k the integrator sees for k = k0 … k1 − 1 [N m], in one call.

    Where no breakpoint of the drive lies off the step grid within (t_{k−1}, t_{k+1}), u_k is
    :func:`sampled_torque` (bit-identical: the same k·dt ± 1e-6 dt floats go in). Where one
    does, u_k is the hat-weighted mean of u over the step pair, :func:`projected_sample`:
    the trapezoidal rule then integrates an input whose impulse and first moment equal the
    drive's exactly (see the module docstring). A drive whose ``torque`` does not take arrays
    is sampled point by point.
    """
    t = np.arange(k0, k1, dtype=float) * dt
    eps = 1e-6 * dt
    u = 0.5 * (_on_grid(drive.torque, t - eps) + _on_grid(drive.torque, t + eps))
    if k1 <= k0:
        return u
    points = np.asarray(drive.breakpoints((k1 + 1) * dt), dtype=float)
    off = points[np.abs(np.round(points / dt) * dt - points) > _OFF_GRID * dt]
    if off.size:
        below = np.floor(off / dt).astype(np.int64)
        for k in np.unique(np.concatenate([below, below + 1])):
            if k0 <= k < k1:
                u[k - k0] = projected_sample(drive, dt, int(k), points)
    if k0 == 0 and _jumps_at_zero(drive, eps):
        # a jump at t = 0 (e.g. BangBang(t_on=0)): the run starts there, so the mean of both
        # sides would lose a quarter step of the impulse; the half hat on [0, dt] keeps it
        u[0] = projected_sample(drive, dt, 0, points)
    return u


def _jumps_at_zero(drive: TorqueDrive, eps: float) -> bool:
    """Whether the torque jumps at t = 0: its change across 0 (over 2 eps) is far larger than
    over the next 2 eps (a continuous torque changes by about as much in both)."""
    left, right, further = (float(drive.torque(x)) for x in (-eps, eps, 3 * eps))
    return abs(right - left) > 10.0 * abs(further - right) + 1e-300


#: a breakpoint farther than this fraction of dt from the nearest grid point is "off the grid"
_OFF_GRID = 1e-6

# 3-point Gauss-Legendre on [0, 1]: exact for polynomials of degree 5, i.e. for the hat
# function times any piecewise-quartic torque between the breakpoints
_GAUSS_X = 0.5 + 0.5 * np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
_GAUSS_W = np.array([5.0, 8.0, 5.0]) / 18.0


def projected_sample(drive: TorqueDrive, dt: float, k: int,
                     breakpoints: np.ndarray | None = None) -> float:
    """The grid value u_k = (1/dt) ∫ φ_k(t) u(t) dt of a torque drive [N m].

    φ_k is the hat function of t_k = k dt (1 at t_k, 0 at t_{k±1}); for k = 0 the run starts
    at t = 0 and the half hat on [0, dt] is weighted 2/dt. These are the values whose
    piecewise-linear interpolant, which the trapezoidal rule integrates, has the drive's own
    impulse ∫u dt and first moment ∫u t dt (Σ φ_k = 1 and Σ t_k φ_k = t). The integral is
    split at the drive's breakpoints and taken by 3-point Gauss on each piece: exact for a
    piecewise-linear drive (``drive.piecewise_linear``), and to the quadrature's order for
    any other. On a linear stretch it equals u(t_k); at a jump on the grid it is the mean of
    both sides (:func:`sampled_torque`).
    """
    t_k = k * dt
    lo = max(t_k - dt, 0.0)
    hi = t_k + dt
    if breakpoints is None:
        breakpoints = np.asarray(drive.breakpoints(hi + dt), dtype=float)
    inner = breakpoints[(breakpoints > lo) & (breakpoints < hi)]
    nodes = np.unique(np.concatenate([[lo, hi], inner, [t_k] if t_k > lo else []]))
    a, b = nodes[:-1], nodes[1:]
    x = (a[:, None] + (b - a)[:, None] * _GAUSS_X[None, :]).ravel()
    w = ((b - a)[:, None] * _GAUSS_W[None, :]).ravel()
    hat = 1.0 - np.abs(x - t_k) / dt
    value = float(np.sum(w * hat * _on_grid(drive.torque, x))) / dt
    return 2.0 * value if k == 0 else value


def last_step_sample(drive: TorqueDrive, t_n: float, t_end: float, u_n: float,
                     dt: float) -> float:
    """The load value u_e [N m] at t_end of a last, shorter step from t_n (load u_n there).

    The drive's sample at t_end (:func:`sampled_torque`), with which the trapezoidal impulse
    ½ h (u_n + u_e) is exact for a torque linear over the step. With a breakpoint inside
    (t_n, t_end) the value that makes the impulse exact, 2/h ∫ u dt − u_n (∫ by 3-point Gauss
    between the breakpoints, exact for a piecewise-linear drive), clipped to the range of the
    torque over the step: never farther from it than the sample at t_end, and never a torque
    the drive does not reach there (measured, paper case, a switch of ±0.3 N m 0.28 ms into a
    0.3 ms last step: the hub rate at t_end 5.5 % of its peak off a dt/5 run with the point
    sample, 0.02 % (ancf) and 0.09 % (cms) with this value; 0.6 % at the steps before)."""
    h = t_end - t_n
    inner = np.asarray(drive.breakpoints(t_end), dtype=float)
    inner = inner[(inner > t_n + _OFF_GRID * dt) & (inner < t_end - _OFF_GRID * dt)]
    if not inner.size:
        return sampled_torque(drive, t_end, dt)
    nodes = np.concatenate([[t_n], inner, [t_end]])
    a, b = nodes[:-1], nodes[1:]
    x = (a[:, None] + (b - a)[:, None] * _GAUSS_X[None, :]).ravel()
    w = ((b - a)[:, None] * _GAUSS_W[None, :]).ravel()
    eps = 1e-6 * dt
    reach = _on_grid(drive.torque, np.concatenate([x, a + eps, b - eps]))
    value = 2.0 / h * float(np.sum(w * _on_grid(drive.torque, x))) - u_n
    return float(np.clip(value, np.min(reach), np.max(reach)))


class _TorqueSamples:
    """The grid samples G u_k = G :func:`sampled_torque` (drive, k dt, dt), tabulated in blocks.

    A block of samples (from the first k asked for that lies outside the current block) is
    computed with one vectorised call of ``drive.torque``, bit-identical to the scalar
    :func:`sampled_torque` (the same k·dt ± 1e-6 dt floats go in); a drive whose ``torque``
    does not take arrays is sampled point by point. Only one block is kept (the solver asks
    for k in increasing order), so memory does not grow with the run length.
    """

    _BLOCK = 4096

    def __init__(self, drive: TorqueDrive, dt: float, gain: float):
        self.drive, self.dt, self.gain = drive, float(dt), float(gain)
        self.start = 0
        self.block: list[float] = []

    def _fill(self, k0: int) -> None:
        u = grid_torque_samples(self.drive, self.dt, k0, k0 + self._BLOCK)
        self.start, self.block = k0, (self.gain * u).tolist()

    def value(self, k: int) -> float:
        """G u_k."""
        i = k - self.start
        if not 0 <= i < len(self.block):
            self._fill(k)
            i = 0
        return self.block[i]


def add_drive(mbs, ground: Ground, hub_node: int, hub_coordinate: int, params: LinkParams,
              drive: Drive | None, dt: float, *,
              linear: bool = False, torque_sampling: str = "grid",
              readers: dict[str, Callable] | None = None,
              owner: str = "the model", plant: bool = False) -> DriveParts:
    """Add rotor, joint spring, motor torque, bearing friction and damping (or a prescribed
    hub motion) to a system whose hub rotation is coordinate ``hub_coordinate`` of ``hub_node``.

    Parameters
    ----------
    mbs : exudyn.MainSystem
        The system (not yet assembled).
    ground : Ground
        From :func:`new_system`.
    hub_node, hub_coordinate : int
        Hub node and the index of its rotation coordinate (2 for ``NodeRigidBody2D``).
        The hub body must have the inertia :func:`hub_body_inertia` (``params``).
    params : LinkParams
        Uses gear_ratio G, rotor_inertia I_r [kg m²], joint_stiffness K_s [N m/rad],
        friction_torque T_f [N m], bearing_damping c_b [N m s/rad].
    drive : Drive or None
        A ``TorqueDrive`` (torque G u on the drive coordinate), a ``PrescribedMotion``
        (hub follows θ(t)), or None for no input.
    dt : float
        Time step [s]; the torque is sampled at k·dt (see the module docstring).
    linear : bool
        Leave out friction, bearing damping and the input (for linearised eigenfrequencies:
        undamped, slip-free rest).
    torque_sampling : {"grid", "exact"}
        "grid": the sample u_k set once per step by a pre-step function (fixed steps only: a
        step that Exudyn's adaptive control retries with a smaller size keeps the load of the
        rejected step). "exact": a load user function evaluating u(t) at the solver's own times
        (for runs with adaptive steps, e.g. baselines with Exudyn's default settings).

    readers : dict, optional
        For a :class:`~flm_exu.drives.Feedback` drive: the model's own measured outputs, name
        → ``reader(mbs) -> float`` evaluated on the system's current state (at the pre-step
        call, the state at the sample instant t_k; accelerations are those solved with the
        torque held before). ``hub_angle`` and ``hub_rate`` are read here from the hub
        coordinate, and ``endpoint`` = L θ + ``tip_deflection`` when the model gives the
        latter; a reader given here takes precedence.
    owner : str
        Name of the model's time-step setting, for messages (e.g. ``"ANCFSettings.dt"``).
    plant : bool
        For a linear plant (:func:`linear_system`): rotor, joint spring and bearing damping,
        no friction (not differentiable at rest), no input (the plant's input vector is G on
        ``DriveParts.drive_coordinate``); ``drive`` is ignored.

    Returns
    -------
    DriveParts

    Raises
    ------
    ValueError
        For a Feedback drive whose sample time is not a multiple of ``dt``, or that asks for
        an output the model cannot measure (before anything is solved).
    """
    hub_marker = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=hub_node, coordinate=hub_coordinate))
    if plant:
        drive, linear = None, False
    prescribed = drive is not None and drive.prescribed and not linear
    parts = DriveParts(kind="none" if (drive is None or linear) else
                       ("prescribed" if prescribed else "torque"),
                       params=params, hub_node=hub_node, hub_coordinate=hub_coordinate,
                       hub_marker=hub_marker, drive_node=hub_node,
                       drive_coordinate=hub_coordinate, drive_marker=hub_marker, dt=float(dt))
    parts.sensors["hub"] = _sensor(mbs, SensorNode, hub_node, OV.Coordinates)
    parts.sensors["hub_t"] = _sensor(mbs, SensorNode, hub_node, OV.Coordinates_t)
    if prescribed:
        _add_prescribed_motion(mbs, ground, parts, drive)
        return parts
    if params.rigid_joint:
        _add_rigid_joint(mbs, parts)
    else:
        _add_spring_joint(mbs, parts)
    if plant and params.bearing_damping > 0:
        _add_bearing(mbs, ground, parts)
    if parts.kind != "torque":
        return parts
    if params.bearing_damping > 0:
        _add_bearing(mbs, ground, parts)
    if params.friction_torque > 0:
        _add_friction(mbs, ground, parts)
    if drive.feedback:
        _add_feedback_torque(mbs, parts, drive, float(dt), readers or {}, owner)
    elif torque_sampling == "exact":
        _add_exact_torque(mbs, parts, drive)
    elif torque_sampling == "grid":
        _add_grid_torque(mbs, parts, drive, float(dt))
    else:
        raise ValueError(f"torque_sampling = {torque_sampling!r}; valid: 'grid', 'exact'")
    return parts


def _sensor(mbs, kind, number: int, output) -> int:
    """A stored-internally sensor of a node (``SensorNode``) or an object (``SensorObject``)."""
    key = "nodeNumber" if kind is SensorNode else "objectNumber"
    return mbs.AddSensor(kind(**{key: number}, storeInternal=True, outputVariableType=output))


def _add_prescribed_motion(mbs, ground: Ground, parts: DriveParts,
                           drive: PrescribedMotion) -> None:
    """The hub follows θ(t): a coordinate constraint with the drive's angle and rate as
    offsets; its force (−τ, the torque the motion needs) is recorded."""
    assert isinstance(drive, PrescribedMotion)

    def offset(mbs, t, itemNumber, lOffset):
        return float(drive.angle(t))

    def offset_t(mbs, t, itemNumber, lOffset):
        return float(drive.rate(t))

    parts.keep_alive += [offset, offset_t]
    parts.constraint = mbs.AddObject(CoordinateConstraint(
        markerNumbers=[ground.coordinate_marker, parts.hub_marker],
        offsetUserFunction=offset, offsetUserFunction_t=offset_t))
    parts.sensors["constraint"] = _sensor(mbs, SensorObject, parts.constraint, OV.Force)


def _add_spring_joint(mbs, parts: DriveParts) -> None:
    """A rotor (``Node1D`` with the reflected inertia G² I_r) coupled to the hub by the joint
    spring K_s; torque, friction and bearing then act on the rotor."""
    p, S = parts.params, parts.sensors
    rotor = mbs.AddNode(Node1D(referenceCoordinates=[0.0], initialCoordinates=[0.0],
                               initialVelocities=[0.0]))
    mbs.AddObject(ObjectRotationalMass1D(nodeNumber=rotor, inertia=p.reflected_rotor_inertia))
    rotor_marker = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=rotor, coordinate=0))
    # force output K (theta - phi): the torque on the hub is -Force
    parts.spring = mbs.AddObject(CoordinateSpringDamper(
        markerNumbers=[rotor_marker, parts.hub_marker], stiffness=p.joint_stiffness,
        damping=0.0))
    parts.rotor_node, parts.drive_node, parts.drive_coordinate = rotor, rotor, 0
    parts.drive_marker = rotor_marker
    S["rotor"] = _sensor(mbs, SensorNode, rotor, OV.Coordinates)
    S["rotor_t"] = _sensor(mbs, SensorNode, rotor, OV.Coordinates_t)
    S["spring"] = _sensor(mbs, SensorObject, parts.spring, OV.Force)
    if parts.kind == "torque":
        S["rotor_tt"] = _sensor(mbs, SensorNode, rotor, OV.Coordinates_tt)


def _add_rigid_joint(mbs, parts: DriveParts) -> None:
    """Rotor and hub are one body (the hub body carries G² I_r): for a torque drive the hub
    acceleration is recorded (the transmitted torque needs it), and with friction a massless
    rotor node tied to the hub carries the drive."""
    if parts.kind != "torque":
        return
    p, S = parts.params, parts.sensors
    S["hub_tt"] = _sensor(mbs, SensorNode, parts.hub_node, OV.Coordinates_tt)
    if p.friction_torque > 0:
        # friction acts on a massless rotor node tied rigidly to the hub (the rotor's
        # inertia stays in the hub body): its equation 0 = G u - F_f - F_b + lambda gives
        # the friction torque the integrator really applied (see drive_histories)
        rotor = mbs.AddNode(Node1D(referenceCoordinates=[0.0], initialCoordinates=[0.0],
                                   initialVelocities=[0.0]))
        mbs.AddObject(ObjectRotationalMass1D(nodeNumber=rotor, inertia=0.0))
        rotor_marker = mbs.AddMarker(MarkerNodeCoordinate(nodeNumber=rotor, coordinate=0))
        parts.rotor_tie = mbs.AddObject(CoordinateConstraint(
            markerNumbers=[rotor_marker, parts.hub_marker]))
        parts.drive_node, parts.drive_coordinate = rotor, 0
        parts.drive_marker = rotor_marker
        S["rotor_tie"] = _sensor(mbs, SensorObject, parts.rotor_tie, OV.Force)


def _add_bearing(mbs, ground: Ground, parts: DriveParts) -> None:
    """Viscous bearing damping G² c_b on the drive coordinate (force output G² c_b φ̇: the
    torque on the drive coordinate is −Force)."""
    G = parts.params.gear_ratio
    parts.bearing = mbs.AddObject(CoordinateSpringDamper(
        markerNumbers=[ground.coordinate_marker, parts.drive_marker], stiffness=0.0,
        damping=G**2 * parts.params.bearing_damping))
    parts.sensors["bearing"] = _sensor(mbs, SensorObject, parts.bearing, OV.Force)


#: discontinuous error returned by the friction's PostNewton function after a switch: above
#: every iteration tolerance the models set (1e-4 of the friction force, or 1e-6)
_SWITCHED = 1.0


class _CoulombFriction:
    """Coulomb friction with exact stiction at the drive coordinate, switched in PostNewton.

    Stick: a velocity-level ``CoordinateConstraint`` holds the drive coordinate's rate at
    zero; its force is the holding torque F_f. Slip in direction σ = ±1: the constraint is
    off and a ``LoadCoordinate`` applies the Coulomb torque −σ f_c (f_c = G T_f). After each
    Newton solve of a step (Exudyn's PostNewton loop, the step is re-solved while the error
    exceeds the tolerance) the state is checked at the step's end:

    - stick with |F_f| > f_c: slip in the direction of F_f (against the holding torque);
    - slip σ with σ φ̇ < 0 (the rate reversed within the step): stick.

    A state already tried in the step is not tried again: a rotor that cannot decide between
    slip and stick within the step is held (it sticks, whatever the holding torque).

    Why not Exudyn's bristle model (``CoordinateSpringDamperExt``): measured on random
    friction runs, its switching generated energy where the step does not resolve the
    bristle (√(k/J) dt up to 30) or the rotor on the joint spring: after a reversal it
    re-sticks with the bristle preloaded to the old slip force, and at breakaway it slips
    in the direction of the (near-zero, noisy) rate rather than against the holding torque.
    The friction work then went negative (down to −4 times the input work) and ρ∞ = 0.8
    dissipated part of that energy numerically: energy residuals up to 3 of the input work.
    Here, with the trapezoidal rule, a step's friction work ½(F_k + F_{k+1})(φ_{k+1} − φ_k) is
    ≥ 0 whenever the accepted state obeys the rules: slip moves along σ at both ends against
    f_c; stick holds φ̇ = 0; a breakaway step starts at rest with |F_k| ≤ f_c; a stop step
    starts in slip along σ. Only a held cycle can break it (measured: the friction work never
    went below zero on 600 random runs, residual ≤ 3e-4 of the input work with ρ∞ = 1;
    tests/test_ancf_features.py).
    """

    def __init__(self, parts: DriveParts, f_c: float, constraint: int, load: int):
        self.parts = parts
        self.node, self.coordinate = parts.drive_node, parts.drive_coordinate
        self.f_c, self.constraint, self.load = float(f_c), constraint, load
        self.mode = 0            # 0: stick; ±1: slip direction σ
        self.t = None            # end time of the step being solved
        self.tried: set[int] = set()

    def _set(self, mbs, mode: int) -> None:
        if (mode == 0) != (self.mode == 0):
            mbs.SetObjectParameter(self.constraint, "activeConnector", mode == 0)
        mbs.SetLoadParameter(self.load, "load", -mode * self.f_c)
        self.mode = mode

    def __call__(self, mbs, t):
        # called after every Newton solve, so kept lean (measured 3 µs a call); the outputs
        # of the Node1D and of the constraint are plain floats
        if t != self.t:          # a new step (every PostNewton call of a step has its t)
            self.t, self.tried = t, {self.mode}
        if self.mode == 0:
            # holding torque F_f in J φ'' = ... − F_f: the constraint's force output is the
            # force on its first marker (ground), the drive gets its negative
            hold = _scalar(mbs.GetObjectOutput(self.constraint, OV.Force), 0)
            if self.parts.load_excess is not None:
                # a Feedback's impulse-correcting grid value is a quadrature weight, not a
                # torque: the stick test holds the sample's held torque
                hold -= self.parts.load_excess()
            if abs(hold) <= self.f_c * (1.0 + 1e-12):
                return [0.0, -1.0]
            new = 1 if hold > 0 else -1
        else:
            rate = _scalar(mbs.GetNodeOutput(self.node, OV.Coordinates_t), self.coordinate)
            if self.mode * rate >= 0:
                return [0.0, -1.0]
            new = 0
        if new in self.tried:
            # a cycle (no state is consistent at the step's end, e.g. a rotor at the
            # breakaway threshold): hold the rotor, which does no work on a rotor at rest
            if self.mode == 0:
                return [0.0, -1.0]
            new = 0
            self.tried.update((-1, 1))
        self.tried.add(new)
        self._set(mbs, new)
        return [max(_SWITCHED, self.f_c), -1.0]


def _scalar(value, index: int) -> float:
    """An Exudyn output as a float: a 1-coordinate item's output is already one."""
    return float(value) if isinstance(value, float) else float(value[index])


def _add_friction(mbs, ground: Ground, parts: DriveParts) -> None:
    """Coulomb friction G T_f with stiction (breakaway torque = Coulomb torque) at the drive
    coordinate: :class:`_CoulombFriction` (exact stick, switched in PostNewton)."""
    f_c = parts.params.gear_ratio * parts.params.friction_torque
    parts.friction = mbs.AddObject(CoordinateConstraint(
        markerNumbers=[ground.coordinate_marker, parts.drive_marker], velocityLevel=True,
        activeConnector=True))
    load = mbs.AddLoad(LoadCoordinate(markerNumber=parts.drive_marker, load=0.0))
    parts.sensors["friction"] = mbs.AddSensor(SensorLoad(loadNumber=load, storeInternal=True))
    friction = _CoulombFriction(parts, f_c, parts.friction, load)
    mbs.variables[_FRICTION_KEY] = True
    parts.post_newton = _interruptible(friction)
    parts.keep_alive += [friction, parts.post_newton]
    mbs.SetPostNewtonUserFunction(parts.post_newton)


def _add_exact_torque(mbs, parts: DriveParts, drive: TorqueDrive) -> None:
    """The motor torque G u(t) as a load user function evaluated at the solver's own times
    (for adaptive steps)."""
    assert isinstance(drive, TorqueDrive)
    G = parts.params.gear_ratio

    @_interruptible
    def load_uf(mbs, t, load):
        return G * float(drive.torque(t))

    parts.keep_alive.append(load_uf)
    parts.load = mbs.AddLoad(LoadCoordinate(markerNumber=parts.drive_marker, load=0.0,
                                            loadUserFunction=load_uf))
    parts.sensors["load"] = mbs.AddSensor(SensorLoad(loadNumber=parts.load, storeInternal=True))


def _add_grid_torque(mbs, parts: DriveParts, drive: TorqueDrive, dt: float) -> None:
    """The motor torque as the grid samples G u_k, set once per step by a pre-step function
    (:func:`sampled_torque`; fixed steps only)."""
    assert isinstance(drive, TorqueDrive)
    G = parts.params.gear_ratio
    parts.load = mbs.AddLoad(LoadCoordinate(markerNumber=parts.drive_marker,
                                            load=G * grid_torque_samples(drive, dt, 0, 1)[0]))
    parts.sensors["load"] = mbs.AddSensor(SensorLoad(loadNumber=parts.load, storeInternal=True))
    load = parts.load
    samples = _TorqueSamples(drive, dt, G)
    state = {"load": float(mbs.GetLoadParameter(load, "load"))}    # the value the load holds

    @_interruptible
    def pre_step(mbs, t):
        # t is the end time t_{k+1} of the step about to be solved (Exudyn 1.13.6). The
        # samples are tabulated (vectorised) and the load is only touched when its value
        # changes: the per-step Python cost is then one call and a list look-up.
        value = samples.value(round(t / dt))
        if value != state["load"]:
            mbs.SetLoadParameter(load, "load", value)
            state["load"] = value
        return True

    def last_step(n):
        @_interruptible
        def pre_step_last(mbs, t):
            # a last, shorter step ends at t_end, off the grid: the drive's sample there
            # (last_step_sample: with a breakpoint inside the step, its impulse)
            value = G * last_step_sample(drive, n * dt, t, state["load"] / G, dt)
            if value != state["load"]:
                mbs.SetLoadParameter(load, "load", value)
                state["load"] = value
            return True
        return pre_step_last

    parts.pre_step, parts.last_step = pre_step, last_step
    parts.keep_alive.append(pre_step)
    mbs.SetPreStepUserFunction(pre_step)


def feedback_readers(parts: DriveParts, readers: dict[str, Callable] | None = None
                     ) -> dict[str, Callable]:
    """Every output a model can measure for a Feedback drive: name → ``reader(mbs)``.

    ``hub_angle`` and ``hub_rate`` from the hub coordinate (any model), then the model's own
    ``readers`` (which take precedence), and ``endpoint`` = L θ + ``tip_deflection`` when the
    model reads the tip deflection.
    """
    node, c = parts.hub_node, parts.hub_coordinate
    out: dict[str, Callable] = {
        "hub_angle": lambda mbs: mbs.GetNodeOutput(node, OV.Coordinates)[c],
        "hub_rate": lambda mbs: mbs.GetNodeOutput(node, OV.Coordinates_t)[c]}
    out.update(readers or {})
    if "tip_deflection" in out and "endpoint" not in out:
        length, angle, tip = parts.params.length, out["hub_angle"], out["tip_deflection"]
        out["endpoint"] = lambda mbs: length * angle(mbs) + tip(mbs)
    return out


def _add_feedback_torque(mbs, parts: DriveParts, drive, dt: float, readers: dict,
                         owner: str) -> None:
    """A sampled-data controller (``drive.feedback``): the torque G u_j, u_j =
    ``drive.evaluate(t_j, y(t_j))``, set by the pre-step function of the step that starts at
    the sample instant t_j = j T and held until the next sample (zero-order hold).

    The pre-step call before the step t_k → t_{k+1} sees the converged state at t_k (Exudyn
    1.13.6, measured), so the controller reads the outputs at t_j itself, once per sample in
    increasing time. The load is a value per grid point, and the trapezoidal rule integrates
    its piecewise-linear interpolant; the value at t_j itself entered the step before, when
    y(t_j) was not known, and holds the previous sample's torque (or its boundary value b).
    Setting u_j at t_{k+1} … t_{k+m} (m steps per sample) would move the ZOH jump by dt/2, a
    first-order error in dt. So with m ≥ 2 the first grid point of the sample gets
    u_j − (b − u_j)/2 and the others u_j: the trapezoidal impulse over each sample is then
    exactly T u_j, and the remaining error, a ±(u_j − u_{j−1})/4 dipole over the first two
    steps, is of second order (like the integrator's own). With m = 1 (a sample every step)
    no such correction exists without growing alternations, and the dt/2 delay stays. The
    input work is the trapezoidal work of the load actually applied, as for any torque.
    A controller's exception stops the run and is re-raised by :func:`run_dynamic`.
    """
    m = drive.steps_per_sample(dt, owner)
    available = feedback_readers(parts, readers)
    missing = [name for name in drive.outputs if name not in available]
    if missing:
        raise ValueError(f"Feedback.outputs {missing}: the model ({owner.split('.')[0]}) "
                         f"cannot measure {'it' if len(missing) == 1 else 'them'}; it gives "
                         f"{', '.join(sorted(available))}")
    chosen = tuple((name, available[name]) for name in drive.outputs)
    G, T = parts.params.gear_ratio, float(drive.sample_time)
    parts.load = mbs.AddLoad(LoadCoordinate(markerNumber=parts.drive_marker, load=0.0))
    parts.sensors["load"] = mbs.AddSensor(SensorLoad(loadNumber=parts.load, storeInternal=True))
    load = parts.load
    held = []                              # G u_j of every sample so far
    state = {"load": 0.0}                  # the value the load holds
    parts.held_samples, parts.steps_per_sample = held, m
    parts.load_excess = lambda: state["load"] - (held[-1] if held else 0.0)
    # run_dynamic finds the errors here even when the model does not pass drive_parts
    mbs.variables[_ERRORS_KEY] = parts.errors

    def set_load(value):
        if value != state["load"]:
            mbs.SetLoadParameter(load, "load", value)
            state["load"] = value

    @_interruptible
    def pre_step(mbs, t):
        # the step about to be solved starts at t_k, k = j m + step: step 0 of sample j
        j, step = divmod(round(t / dt) - 1, m)
        if step or j != len(held):
            if step == 1 and j == len(held) - 1:
                set_load(held[-1])         # the sample's second step: the held torque
            return True
        try:
            y = {name: float(reader(mbs)) for name, reader in chosen}
            value = G * drive.evaluate(j * T, y)
        except BaseException as error:     # noqa: BLE001 - re-raised after the solver stops
            parts.errors.append(error)
            return False
        held.append(value)
        # with m >= 2: the trapezoidal impulse of the sample is exactly T u_j (see above)
        set_load(value - 0.5 * (state["load"] - value) if m >= 2 else value)
        return True

    def last_step(n):
        grid_end = (n + 1) * dt

        def pre_step_last(mbs, t):
            # the last, shorter step from t_n: what the whole step n -> n+1 would set (a
            # sample at t_n < t_end is taken, as the AMM samples every instant before t_end)
            return pre_step(mbs, grid_end)
        return pre_step_last

    parts.pre_step, parts.last_step = pre_step, last_step
    parts.keep_alive.append(pre_step)
    mbs.SetPreStepUserFunction(pre_step)


def add_user_sensor(mbs, function: Callable) -> int:
    """A ``SensorUserFunction`` (stored internally) calling ``function(mbs, t, configuration)``.

    ``function`` returns a list of floats; it is evaluated at every written step.
    """
    @_interruptible
    def uf(mbs, t, sensorNumbers, factors, configuration):
        return function(mbs, t, configuration)

    return mbs.AddSensor(SensorUserFunction(sensorNumbers=[], storeInternal=True,
                                            sensorUserFunction=uf))


def phase_error(f1: float, damping_ratio: float, dt: float, t_end: float) -> float:
    """Upper estimate of the phase error [rad] a fixed step ``dt`` leaves in the first
    flexible mode (``f1`` [Hz], ``damping_ratio`` ζ) over a run of ``t_end`` [s].

    The trapezoidal rule (generalized-α with ρ∞ = 1) lengthens a period by (ω dt)²/12; the
    phase lag ω t (ω dt)²/12 grows while the mode rings, e^{−ζωt}: the product t e^{−ζωt}
    peaks at 1/(e ζ ω). So ε = ω τ (ω dt)²/12 with τ = t_end, or 1/(e ζ ω) if that is
    shorter: the error of the tip in units of the mode's amplitude (an upper estimate: the
    amplitude is at most the tip's peak; ρ∞ < 1 adds to the period error). Measured, CMS
    against dt/20, tip error in % of the peak and ε: paper link 0.4 % (ε 0.005), undamped
    2.3 % (0.012); 0.5 m link 0.9 % (0.03), undamped 2.7 % (0.17); a 19 mm thick section
    (f1 = 79 Hz) 14 % (0.19), undamped 111 % (2.5).
    """
    omega = 2.0 * math.pi * f1
    decay = damping_ratio * omega
    tau = t_end if decay * t_end <= 1.0 else 1.0 / (math.e * decay)
    return omega * tau * (omega * dt) ** 2 / 12.0


#: Southwell coefficient of a uniform cantilever's first mode bending in the plane of its
#: rotation, ω² = ω₀² + (α₁ − 1) Ω², α₁ = 1.193 (zero hub radius; out of the plane it is α₁:
#: the spin's tension stiffens both, the in-plane rotation also softens by Ω²)
_SOUTHWELL = 1.193 - 1.0


def phase_check(params: LinkParams, drive: Drive, dt: float, t_end: float,
                output_step: float | None, bound: float | None, setting: str) -> tuple | None:
    """The ``phase`` argument of :func:`check_time_step` for a run of ``params``, or None.

    The first flexible frequency from the frequency equation: with the hub free for a torque
    drive; with it held (lower) for a prescribed motion, raised by the spin at the motion's
    peak rate Ω (Southwell, in the plane of rotation: ω² = ω₀² + 0.193 Ω²). None: no
    ``bound``, or a first mode above the Nyquist frequency of an output sampled coarser than
    the step (its phase is not in the samples, as for the AMM's step rule, and such a stiff
    link's vibration is tiny: static deflection ∝ 1/f1²)."""
    if bound is None:
        return None
    from .beam_modes import BeamProblem, solve_modes

    root = "clamped" if drive.prescribed else "hub"
    f1 = float(solve_modes(BeamProblem.from_params(params, root), 1).frequency_hz[0])
    if drive.prescribed:
        times = np.concatenate([np.linspace(0.0, t_end, 2001), drive.breakpoints(t_end)])
        spin = float(np.max(np.abs(np.asarray(drive.rate(times), dtype=float)), initial=0.0))
        f1 = math.sqrt(f1**2 + _SOUTHWELL * (spin / (2.0 * math.pi)) ** 2)
    if output_step is not None and output_step > dt and f1 > 0.5 / output_step:
        # (the step itself must resolve the mode: a dt beyond it is no sampling choice)
        return None
    return f1, float(params.damping_ratio), float(bound), setting


def time_steps(dt: float, t_end: float) -> tuple[int, float]:
    """How a fixed step ``dt`` reaches ``t_end``: (n, last), n whole steps of dt and then one
    last, shorter step of ``last`` [s] (0.0 when t_end lies on the step grid, to
    ``_GRID_EPS`` of t_end or 1e-6 dt: the run then takes n steps of t_end / n, as before).

    0 < last < dt: the run is the one to the next grid point t_{n+1}, with the same steps,
    torque samples and sample instants, stopped at t_end (:func:`run_dynamic`)."""
    n = int(round(t_end / dt))
    if n >= 1 and abs(n * dt - t_end) <= _GRID_EPS * max(1.0, t_end) + 1e-6 * dt:
        return n, 0.0
    n = int(math.floor(t_end / dt))
    return n, float(t_end - n * dt)


def step_times(dt: float, t_end: float, rows: int) -> np.ndarray:
    """Times [s] of the first ``rows`` stored steps of a run to ``t_end``: k dt, and t_end
    itself for the row of a last, shorter step (:func:`time_steps`)."""
    t = np.arange(rows) * dt
    n, last = time_steps(dt, t_end)
    if last and rows == n + 2:
        t[-1] = t_end
    return t


def step_lengths(dt: float, t_end: float, rows: int) -> np.ndarray:
    """Lengths [s] of the steps between the first ``rows`` stored rows: dt, and the last,
    shorter step's where the rows reach it (:func:`time_steps`)."""
    h = np.full(max(rows - 1, 0), float(dt))
    n, last = time_steps(dt, t_end)
    if last and rows == n + 2:
        h[-1] = last
    return h


def _round_down(x: float, digits: int = 2) -> float:
    """``x`` > 0 rounded down to ``digits`` significant digits (an advised step never rounds
    up to the refused one: 4.996e-4 gives 4.9e-4, not 5e-4)."""
    scale = 10.0 ** (math.floor(math.log10(x)) - digits + 1)
    value = math.floor(x / scale * (1 + 1e-12)) * scale
    return float(f"{value:.{digits}g}") if value <= x else float(f"{value - scale:.{digits}g}")


def suggested_step(limit: float, drive: Drive, t_end: float) -> tuple[float, str]:
    """A step ≤ ``limit`` [s] the model takes for this drive, for advice: (dt, what it keeps).

    A prescribed motion's breakpoints and a Feedback's sample instants must lie on the step
    grid (:func:`check_time_step`): dt = b / k for the first breakpoint b (all others checked),
    or T / k for the sample time T, k the least that reaches ``limit``. Otherwise ``limit``
    rounded down to two significant digits (t_end need not be a multiple: a run ends with a
    shorter step). The result is always below a refused step that ``limit`` lies below."""
    if drive.feedback:
        T = float(drive.sample_time)
        return T / max(1, math.ceil(T / limit - 1e-9)), "keeps the sample instants on the grid"
    points = np.asarray(drive.breakpoints(t_end), dtype=float) if drive.prescribed else ()
    if len(points):
        k0 = max(1, math.ceil(points[0] / limit - 1e-9))
        for k in range(k0, 1000 * k0 + 1):
            dt = points[0] / k
            if all(abs(round(b / dt) * dt - b) <= _OFF_GRID * dt for b in points):
                return dt, "puts the motion's breakpoints on the grid"
    return _round_down(limit), ""


def check_time_step(owner: str, dt: float, drive: Drive, t_end: float,
                    f_max: float | None = None, steps_per_period: float = 20.0,
                    phase: tuple | None = None) -> int:
    """Validate a fixed time step against the run and the drive; return the number of steps.

    Parameters
    ----------
    owner : str
        Name used in error messages (e.g. ``"ANCFSettings.dt"``).
    dt : float
        Time step [s].
    drive : Drive
        A prescribed motion's breakpoints must be multiples of ``dt``; a torque drive's may
        lie anywhere (:func:`grid_torque_samples`); a :class:`~flm_exu.drives.Feedback`'s
        sample time must be a multiple of ``dt`` (``drive.steps_per_sample``).
    t_end : float
        End time [s], > 0: any, a multiple of ``dt`` or not (a run to a t_end off the step
        grid ends with one shorter step, :func:`time_steps`).
    f_max : float, optional
        Highest frequency the run must resolve [Hz]: dt ≤ 1 / (steps_per_period f_max).
    steps_per_period : float
        Steps per period of ``f_max`` required.
    phase : tuple, optional
        (f1 [Hz], damping ratio ζ, bound [rad], name of the bound's setting): dt must keep
        :func:`phase_error` of the first flexible mode within the bound.

    Returns
    -------
    int
        The number of steps, a last shorter one included.

    Raises
    ------
    ValueError
        Naming the step, the limit it broke, and a valid value (never the refused one).
    """
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) \
            or dt <= 0:
        raise ValueError(f"{owner} = {dt!r} is out of range: valid range is (0, inf) s")
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end = {t_end!r} is out of range: valid range is (0, inf) s")
    n, last = time_steps(dt, t_end)
    if drive.feedback:
        drive.steps_per_sample(dt, owner)        # the sample instants on the step grid
    elif drive.prescribed:
        # a torque drive's breakpoints may fall anywhere (grid_torque_samples integrates it
        # exactly); a prescribed motion is imposed at the grid points, so its kinks must be
        for b in drive.breakpoints(t_end):
            k = round(b / dt)
            if abs(k * dt - b) > _OFF_GRID * dt:
                fit, _ = suggested_step(dt * (1 - 1e-9), drive, t_end)
                raise ValueError(
                    f"{owner} = {dt:g} s does not resolve the drive: its breakpoint at t = "
                    f"{b:g} s is not on the step grid; use a dt that divides all breakpoints "
                    f"{list(np.round(drive.breakpoints(t_end), 12))} s (e.g. {fit:.12g} s)")
    if f_max is not None and dt > 1.0 / (steps_per_period * f_max):
        limit = 1.0 / (steps_per_period * f_max)
        fit, keeps = suggested_step(limit, drive, t_end)
        raise ValueError(f"{owner} = {dt:g} s is too large: it must resolve the first flexible "
                         f"mode ({f_max:.4g} Hz) with at least {steps_per_period:g} steps per "
                         f"period, i.e. dt <= {_round_down(limit, 3):.3g} s (e.g. {fit:.12g} s"
                         f"{', which ' + keeps if keeps else ''})")
    if phase is not None:
        f1, zeta, bound, setting = phase
        error = phase_error(f1, zeta, dt, t_end)
        if error > bound:
            limit = dt * math.sqrt(bound / error)
            largest, keeps = suggested_step(limit, drive, t_end)
            raise ValueError(
                f"{owner} = {dt:g} s is too coarse for this run: the step lengthens the "
                f"period of the first flexible mode ({f1:.4g} Hz, damping ratio {zeta:g}) by "
                f"(ω dt)²/12 = {(2 * math.pi * f1 * dt) ** 2 / 12:.2g}, a phase error of up "
                f"to {error:.3g} rad over the run's {t_end:g} s, beyond {setting} = "
                f"{bound:g} rad (the energy balance cannot see it); use dt <= "
                f"{_round_down(limit, 3):.3g} s (e.g. {largest:.12g} s"
                f"{', which ' + keeps if keeps else ''}), or {setting}=None to accept the "
                f"phase error")
    return n + (1 if last else 0)


#: Newton absolute tolerance as a fraction of the run's force scale (see newton_absolute_tolerance)
NEWTON_FORCE_FRACTION = 1e-3
#: the ANCF model's fraction: 1e-3 N on the paper case (0.3 N m over 0.9 m), 10 % fewer Newton
#: iterations than 1e-3 of the scale at the same accuracy (benchmarks/bench_ancf.py)
ANCF_NEWTON_FORCE_FRACTION = 3e-3


def torque_scale(params: LinkParams, drive: Drive | None, t_end: float, dt: float) -> float:
    """The peak torque that drives a run [N m] (0 when nothing drives it).

    G |u_k| over the grid samples the solver sees, or for a prescribed motion the rigid
    system's J |θ̈| over the step grid.
    """
    if drive is None:
        return 0.0
    n = int(round(t_end / dt)) + 1
    if drive.prescribed:
        inertia = params.rigid_inertia - params.reflected_rotor_inertia
        peak = inertia * np.max(np.abs(_on_grid(drive.acceleration, np.arange(n) * dt)))
    elif drive.feedback:
        # the torque depends on the state: only a saturation bounds it beforehand (without
        # one the tolerance falls back to its floor, 1e-6)
        limit = getattr(drive, "saturation", None)
        peak = params.gear_ratio * limit if limit is not None else 0.0
    else:
        peak = params.gear_ratio * np.max(np.abs(grid_torque_samples(drive, dt, 0, n)))
    return float(peak) if math.isfinite(peak) and peak > 0 else 0.0


def newton_absolute_tolerance(params: LinkParams, drive: Drive | None, t_end: float,
                              dt: float, floor: float = 0.0,
                              fraction: float = NEWTON_FORCE_FRACTION) -> float:
    """Absolute Newton tolerance on the residual for a run [N, N m].

    ``fraction`` (default ``NEWTON_FORCE_FRACTION``, 1e-3; the ANCF model uses
    ``ANCF_NEWTON_FORCE_FRACTION``) of the force scale :func:`torque_scale` / L, and not below
    ``floor`` (the round-off floor of the model's stiffest terms) or 1e-6, the fixed tolerance
    both models used before (a weakly driven run is never asked for more). The residual is a
    force (N on positions, N m on rotations and slopes), so a fixed tolerance is far too strict
    for a strongly driven link: extra Newton iterations that change nothing. Measured on the
    paper case (both Exudyn models): the histories move by < 1e-4 of their peaks against
    1e-6 N, 1/100 of the time-step error of the default dt, with 15–30 % fewer iterations.

    With Coulomb friction (a torque drive on a bearing with ``friction_torque > 0``) it stays
    at 1e-6 (or ``floor``): the stick/slip switches are decided on the Newton solution, and on
    ``paper_table1_full`` a tolerance of 1e-3 G T_f / L = 2.2e-5 moved the tip history by 2.5 %
    of its peak (1e-6: 0.9 %, against 1e-8, which is the spread of the regularised friction
    model itself) and took more Newton iterations, not fewer. (Measured with Exudyn's bristle
    friction. With the exact stiction of :class:`_CoulombFriction` the same case moves by
    6e-5 of the tip peak at 3.3e-4 N against 2e-7 N, with 29 % fewer iterations: the drive's
    scale would now do; kept until the models' tolerance tests follow.)
    """
    friction = params.friction_torque > 0 and not (drive is not None and drive.prescribed)
    scale = 0.0 if friction else torque_scale(params, drive, t_end, dt) / params.length
    return max(fraction * scale, float(floor), 1e-6)


def solver_settings(dt: float, t_end: float, *, integrator: str = "generalized_alpha",
                    spectral_radius: float = 0.8, relative_tolerance: float = 1e-6,
                    absolute_tolerance: float = 1e-6, modified_newton: bool = True,
                    max_newton_iterations: int = 25, sparse: bool = True,
                    adaptive_step: bool = False, discontinuous_tolerance: float = 1e-6,
                    discontinuous_iterations: int = 20):
    """Exudyn ``SimulationSettings`` for a fixed-step implicit run, and the solver type.

    Parameters
    ----------
    dt, t_end : float
        Step and end time [s]; the run has round(t_end/dt) steps of t_end / round(t_end/dt),
        or, for a t_end off the step grid, floor(t_end/dt) steps of dt and a last shorter one
        (:func:`time_steps`; ``numberOfSteps`` counts it, and :func:`run_dynamic`, given
        ``dt``, takes it).
    integrator : {"generalized_alpha", "trapezoidal"}
        Generalized-α (with ``spectral_radius`` ρ∞ ∈ [0, 1]; 1 is the trapezoidal rule) or
        Exudyn's ``TrapezoidalIndex2`` (energy-conserving, index-2 constraints).
    relative_tolerance, absolute_tolerance : float
        Newton tolerances; the absolute one is in the units of the residual (force) and must
        lie above the problem's round-off floor (Exudyn's 1e-10 does not, for a stiff link).
    modified_newton : bool
        Reuse the Jacobian across steps (much cheaper; for very stiff links it can accept a
        wrong solution with a loose absolute tolerance, use full Newton there).
    sparse : bool
        ``EigenSparse`` linear solver (else ``EXUdense``, faster only below ~40 coordinates).
    adaptive_step : bool
        Let Exudyn halve the step after a Newton failure. Off by default: a failure then stops
        the run at once and :func:`run_dynamic` says what to change.
    discontinuous_tolerance, discontinuous_iterations
        Tolerance [force units] and iteration limit of the stick/slip (PostNewton) loop;
        Exudyn's default tolerance is 1, which accepts switches without iterating.

    Returns
    -------
    settings : exudyn.SimulationSettings
    solver_type : exudyn.DynamicSolverType
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator = {integrator!r}; valid: {', '.join(INTEGRATORS)}")
    s = exu.SimulationSettings()
    ti = s.timeIntegration
    n, last = time_steps(dt, t_end)
    ti.numberOfSteps = n + (1 if last else 0)
    ti.endTime = float(t_end)
    ti.startTime = 0.0
    ti.verboseMode = 0
    ti.adaptiveStep = bool(adaptive_step)
    ti.automaticStepSize = bool(adaptive_step)
    ti.generalizedAlpha.spectralRadius = float(spectral_radius)
    ti.newton.relativeTolerance = float(relative_tolerance)
    ti.newton.absoluteTolerance = float(absolute_tolerance)
    ti.newton.useModifiedNewton = bool(modified_newton)
    ti.newton.maxIterations = int(max_newton_iterations)
    ti.discontinuous.iterationTolerance = float(discontinuous_tolerance)
    ti.discontinuous.maxIterations = int(discontinuous_iterations)
    s.linearSolver.solverType = (exu.LinearSolverType.EigenSparse if sparse
                                 else exu.LinearSolverType.EXUdense)
    s.solution.file.write = False
    s.solution.sensors.writePeriod = sensor_write_period(dt)
    s.show.statistics = False
    s.show.computationTime = False
    return s, INTEGRATORS[integrator]


def sensor_write_period(dt: float) -> float:
    """Exudyn's ``solution.sensors.writePeriod`` for a row every step of ``dt`` [s]: half a
    step. Exactly dt lost the last row of long runs to the write time's round-off (60 s at
    dt = 5e-4 s: 120000 of 120001 rows, found by CI); a sensor is written at most once a step,
    so any period below dt writes every step."""
    return 0.5 * float(dt)


def default_solver_settings(dt: float, t_end: float):
    """Exudyn's own default ``SimulationSettings`` (for baseline benchmarks), and the solver type.

    Only what a run needs is set: end time, initial step count, no solution file, sensors
    every ``dt``. Everything else (Newton tolerances 1e-8 / 1e-10, dense linear solver,
    adaptive step, generalized-α ρ∞ = 0.9) stays at Exudyn's defaults.
    """
    s = exu.SimulationSettings()
    ti = s.timeIntegration
    ti.numberOfSteps = int(round(t_end / dt))
    ti.endTime = float(t_end)
    ti.verboseMode = 0
    s.solution.file.write = False
    s.solution.sensors.writePeriod = sensor_write_period(dt)
    s.show.statistics = False
    s.show.computationTime = False
    return s, exu.DynamicSolverType.GeneralizedAlpha


@dataclass
class RunStatus:
    """Outcome of :func:`run_dynamic`.

    Attributes
    ----------
    ok : bool
    message : str
        "ok (…counters…)" or what failed and what to change.
    wall_time : float
        Wall-clock time of ``SolveDynamic`` [s].
    stats : dict
        Exudyn's counters: steps, newton_iterations, jacobian_updates,
        discontinuous_iterations, reached_time.
    """

    ok: bool
    message: str
    wall_time: float
    stats: dict

    def __iter__(self):  # allows ``ok, message = run_dynamic(...)[:2]``-style unpacking
        return iter((self.ok, self.message, self.wall_time, self.stats))


def run_dynamic(mbs, settings, solver_type, *, owner: str = "settings",
                max_newton_per_step: float = 12.0, check: Callable | None = None,
                drive_parts: DriveParts | None = None, dt: float | None = None) -> RunStatus:
    """Run ``SolveDynamic`` and check that it really did what was asked.

    A run fails when Exudyn raises ``exudyn.SolverError``, when fewer (or more: silent step
    reduction) steps than planned were taken, when the end time was not reached, when Newton
    needed more than ``max_newton_per_step`` iterations per step on average, or when the system
    state is not finite.

    Parameters
    ----------
    mbs : exudyn.MainSystem
        Assembled system.
    settings, solver_type
        From :func:`solver_settings`.
    owner : str
        Name of the model's settings class, used in the advice ("raise ANCFSettings.…").
    max_newton_per_step : float
        Average Newton iterations per step above which the run counts as failed.
    check : callable, optional
        ``check() -> str`` returning an extra failure reason ("" when fine).
    drive_parts : DriveParts, optional
        The drive's parts: an exception raised in its pre-step function (a Feedback
        controller's error, which stopped the run) is re-raised here. Without it the
        errors are found in ``mbs.variables`` (where :func:`add_drive` also puts them).
    dt : float, optional
        The model's step [s]. For an end time off its grid (:func:`time_steps`) the run
        takes the whole steps of dt and then one last, shorter step to t_end
        (:func:`_solve_with_last_step`); on the grid, or without ``dt``, one
        ``SolveDynamic`` of numberOfSteps equal steps, as always.

    Returns
    -------
    RunStatus
        ``stats["last_step"]``: the last step's length [s] where it is shorter than dt
        (0.0 otherwise), also named in the message.
    """
    ti = settings.timeIntegration
    planned = int(ti.numberOfSteps)
    t_end = float(ti.endTime)
    whole, last = time_steps(dt, t_end) if dt is not None else (planned, 0.0)
    steps_taken = None
    error = ""
    # Exudyn warns of "memory allocations in every time step" when Python functions run per
    # step: ours do by design (the pre-step torque), so the warning is only noise in studies
    import exudyn.solver as exu_solver
    threshold = exu_solver.solverCheckMemoryAllocationsThreshold
    exu_solver.solverCheckMemoryAllocationsThreshold = float("inf")
    start = time.perf_counter()
    interrupts = mbs.variables.setdefault(_ERRORS_KEY, [])
    try:
        with quiet(), _signals_kept(interrupts):   # quiet: our message says it all
            if last:
                steps_taken = _solve_with_last_step(mbs, settings, solver_type, float(dt),
                                                    whole, drive_parts)
            else:
                mbs.SolveDynamic(settings, solverType=solver_type)
    except exu.SolverError as exc:
        error = str(exc) or "SolveDynamic terminated"
    except Exception:
        # a user function's interrupt, turned into Exudyn's error: the interrupt goes on
        for stop in _stops(interrupts):
            raise stop from None
        raise
    finally:
        exu_solver.solverCheckMemoryAllocationsThreshold = threshold
    wall = time.perf_counter() - start
    errors = _stops(interrupts) or (drive_parts.errors if drive_parts is not None
                                    else interrupts)
    if errors:
        raise errors[0]
    it = mbs.sys["dynamicSolver"].it
    steps = int(it.currentStepIndex) - 1 if steps_taken is None else steps_taken
    if last and steps_taken is None and it.startTime > 0:
        steps += whole                   # failed in the last step, after the whole ones
    stats = {"steps": steps, "planned_steps": planned,
             "newton_iterations": int(it.newtonStepsCount),
             "jacobian_updates": int(it.newtonJacobiCount),
             "discontinuous_iterations": int(it.discontinuousIterationsCount),
             "reached_time": float(it.currentTime), "last_step": last}
    advice = (f"reduce {owner}.dt, or loosen the Newton tolerances (absolute_tolerance must lie "
              f"above the residual's round-off floor), or use full Newton "
              f"({owner}.newton='full')")
    dt = t_end / planned if dt is None else dt
    if error:
        return RunStatus(False, f"Newton did not converge at t = {it.currentTime:.6g} s "
                                f"(Exudyn: {error}); {advice}", wall, stats)
    reached = abs(float(it.currentTime) - t_end) <= 1e-6 * dt + 1e-12 * t_end
    if not reached or steps != planned:
        return RunStatus(False, f"the solver took {steps} steps to t = {it.currentTime:.6g} s "
                                f"instead of {planned} steps to {t_end:g} s (the step was "
                                f"reduced); {advice}", wall, stats)
    # every stick/slip (discontinuous) iteration re-solves the step: count per solve
    solves = max(planned, int(it.discontinuousIterationsCount))
    if it.newtonStepsCount > max_newton_per_step * solves:
        return RunStatus(False, f"{it.newtonStepsCount / solves:.1f} Newton iterations per "
                                f"step solve (limit {max_newton_per_step:g}); {advice}",
                         wall, stats)
    state = np.asarray(mbs.systemData.GetODE2Coordinates())
    if not np.all(np.isfinite(state)):
        return RunStatus(False, f"non-finite coordinates at the end of the run; {advice}",
                         wall, stats)
    if check is not None:
        reason = check()
        if reason:
            return RunStatus(False, reason, wall, stats)
    per_step = it.newtonStepsCount / max(planned, 1)
    # Exudyn counts one discontinuous iteration a step even with no PostNewton function:
    # name them only where friction switches stick and slip
    switched = (f", {it.discontinuousIterationsCount} stick/slip iterations"
                if mbs.variables.get(_FRICTION_KEY) else "")
    shorter = f", the last one {last:.3g} s to end at t_end" if last else ""
    return RunStatus(True, f"ok ({steps} steps{shorter}, {per_step:.2f} Newton iterations/step, "
                           f"{it.newtonJacobiCount} Jacobians{switched})", wall, stats)


def _solve_with_last_step(mbs, settings, solver_type, dt: float, whole: int,
                          drive_parts: DriveParts | None) -> int:
    """Solve to ``settings.timeIntegration.endTime`` = t_end off the step grid: ``whole``
    steps of ``dt``, then one shorter step to t_end; return the number of steps taken.

    One implicit solver runs both parts (Exudyn's ``InitializeSolver``, ``SolveSteps``
    twice, ``FinalizeSolver``, the pattern of ``exudyn.interactive``): it is initialised as
    the run to the next grid point t_{n+1} (step size h = (n+1) dt / (n+1), that run's to
    round-off), stopped at t_n = n h; then its start time and step size are set to t_n and
    t_end − t_n, and ``SolveSteps`` takes the one last step from the state it holds:
    generalized-α's algorithmic accelerations, Coulomb friction's stick/slip state and a
    Feedback's held torque carry over, the Jacobian is updated for the new step (modified
    Newton), and the sensors store t_end as their last row (the row of t_n is not stored
    twice). The drive's pre-step for that step is :attr:`DriveParts.last_step`. As
    ``exudyn.solver.SolveDynamic``, a solver failure raises ``exudyn.SolverError`` and the
    solver is kept as ``mbs.sys["dynamicSolver"]``.
    """
    ti = settings.timeIntegration
    ga = ti.generalizedAlpha
    t_end, planned = float(ti.endTime), int(ti.numberOfSteps)
    kept = (ti.solverType, ga.useNewmark, ga.useIndex2Constraints)
    ti.solverType = solver_type
    if solver_type == exu.DynamicSolverType.TrapezoidalIndex2:
        ga.useNewmark = ga.useIndex2Constraints = True      # as SolveDynamic sets them
    solver = exu.MainSolverImplicitSecondOrder()
    mbs.sys["dynamicSolver"], mbs.sys["simulationSettings"] = solver, settings
    try:
        ti.numberOfSteps, ti.endTime = whole + 1, (whole + 1) * dt
        if not solver.InitializeSolver(mbs, settings):
            raise exu.SolverError("InitializeSolver failed")
        try:
            it = solver.it
            if whole:
                ti.endTime = it.endTime = whole * it.maxStepSize
                if not solver.SolveSteps(mbs, settings):
                    raise exu.SolverError("SolveSteps terminated")
                reached = float(it.currentTime)
                if reached < ti.endTime - 1e-10 or (drive_parts is not None
                                                    and drive_parts.errors):
                    return int(it.currentStepIndex) - 1        # stopped early
            reached = float(it.currentTime)
            step = t_end - reached
            last_step = (drive_parts.last_step(whole)
                         if drive_parts is not None and drive_parts.last_step else None)
            if last_step is not None:
                drive_parts.keep_alive.append(last_step)
                mbs.SetPreStepUserFunction(last_step)
            it.startTime, it.maxStepSize = reached, step
            ti.endTime = it.endTime = t_end
            if whole:
                solver.output.lastSensorsWritten = reached + 0.5 * step   # t_n is stored
            try:
                if not solver.SolveSteps(mbs, settings):
                    raise exu.SolverError("SolveSteps terminated in the last step")
            finally:
                if last_step is not None and drive_parts.pre_step is not None:
                    mbs.SetPreStepUserFunction(drive_parts.pre_step)
            return whole + int(it.currentStepIndex) - 1
        finally:
            solver.FinalizeSolver(mbs, settings)
    finally:
        ti.solverType, ga.useNewmark, ga.useIndex2Constraints = kept
        ti.numberOfSteps, ti.endTime = planned, t_end


def sensor_data(mbs, sensor: int, column: int | None = None, n_rows: int | None = None
                ) -> np.ndarray:
    """Stored values of a sensor, without the time column.

    Parameters
    ----------
    sensor : int
        Sensor number (created with ``storeInternal=True``).
    column : int, optional
        Return only this value column (0-based, time excluded).
    n_rows : int, optional
        Expected number of rows (steps + 1); the rows are checked, then cut to it.

    Returns
    -------
    ndarray
        (rows, values), or (rows,) with ``column``.
    """
    data = np.asarray(mbs.GetSensorStoredData(sensor), dtype=float)
    if data.ndim == 1:
        data = data.reshape(1, -1)
    values = data[:, 1:]
    if n_rows is not None:
        if len(values) < n_rows:
            raise RuntimeError(f"sensor {sensor} stored {len(values)} rows, expected {n_rows}; "
                               f"solution.sensors.writePeriod must be below dt "
                               f"(sensor_write_period)")
        values = values[:n_rows]
    return values[:, column] if column is not None else values


def stored_rows(mbs, sensors) -> int:
    """Number of rows that every one of ``sensors`` has stored (0 if none has any).

    After a solver failure the sensors hold the converged steps up to the failure (measured:
    a failure in step k leaves rows for t_0 … t_{k-1}); this is the valid part of the run.
    """
    rows = None
    for sensor in sensors:
        data = np.asarray(mbs.GetSensorStoredData(sensor))
        n = 0 if data.size == 0 else (1 if data.ndim == 1 else data.shape[0])
        rows = n if rows is None else min(rows, n)
    return int(rows or 0)


def sensor_row_bytes(parts_kind: str, params: LinkParams, hub_coordinates: int = 3) -> int:
    """Bytes Exudyn stores per written step for the drive-train sensors of :func:`add_drive`
    (time column included), without building anything: for memory estimates.
    ``hub_coordinates``: coordinates of the hub node (3 for ``NodeRigidBody2D``, 6 for an
    Rxyz frame node)."""
    hub = hub_coordinates + 1
    columns = 2 * hub                                # hub, hub_t
    if parts_kind == "prescribed":
        columns += 2                                 # constraint force
    else:
        if not params.rigid_joint:
            columns += 3 * 2 + (2 if parts_kind == "torque" else 0)    # rotor, rotor_t, spring
        elif parts_kind == "torque":
            columns += hub + (2 if params.friction_torque > 0 else 0)  # hub_tt, rotor_tie
        if parts_kind == "torque":
            columns += 2                                               # load
            columns += 2 if params.bearing_damping > 0 else 0
            columns += 2 if params.friction_torque > 0 else 0
    return 8 * columns


def work_integral(force, coordinate) -> np.ndarray:
    """Cumulative work Σ ½(F_k + F_{k+1})(q_{k+1} − q_k) [J] on the step grid, starting at 0.

    The discrete work that the trapezoidal rule (Newmark γ = ½, β = ¼) balances exactly.
    """
    force = np.asarray(force, dtype=float)
    coordinate = np.asarray(coordinate, dtype=float)
    if force.size < 2:
        return np.zeros(force.size)
    return np.concatenate([[0.0], np.cumsum(0.5 * (force[1:] + force[:-1]) * np.diff(coordinate))])


def drive_histories(mbs, parts: DriveParts, n_rows: int) -> dict[str, np.ndarray]:
    """Read the drive-train sensors into arrays on the step grid (n_rows = steps + 1).

    Returns
    -------
    dict of ndarray
        ``hub_angle`` θ [rad], ``hub_rate`` θ̇ [rad/s], ``rotor_angle`` α = G φ [rad] (motor
        side; G θ for a rigid joint or a prescribed motion), ``rotor_rate`` α̇ [rad/s],
        ``hub_torque`` [N m] (spring torque K_s(φ − θ); transmitted torque of a rigid joint
        G u + G T_f − G² c_b θ̇ − G² I_r θ̈; −λ of a prescribed motion), ``applied_torque`` u [N m]
        (motor side; the drive's torque τ at the hub for a prescribed motion),
        ``friction_torque`` T_f [N m] (motor side, acting on the rotor), ``bearing_torque`` [N m]
        (motor side), ``joint_energy`` ½ K_s(θ − φ)² [J], ``rotor_kinetic`` ½ G² I_r φ̇² [J] (0
        for a rigid joint: it is in the hub body), ``friction_dissipated``,
        ``bearing_dissipated``, ``input_work`` [J] (∫ u α̇ dt; ∫ τ θ̇ dt prescribed).
    """
    p, S, G = parts.params, parts.sensors, parts.params.gear_ratio
    c = parts.hub_coordinate
    hub = sensor_data(mbs, S["hub"], c, n_rows)
    hub_t = sensor_data(mbs, S["hub_t"], c, n_rows)
    zero = np.zeros(n_rows)
    out = {"hub_angle": hub, "hub_rate": hub_t}
    if parts.rotor_node is not None:
        phi = sensor_data(mbs, S["rotor"], 0, n_rows)
        phi_t = sensor_data(mbs, S["rotor_t"], 0, n_rows)
        spring = sensor_data(mbs, S["spring"], 0, n_rows)      # K (theta - phi)
        out["hub_torque"] = -spring
        out["joint_energy"] = 0.5 * spring**2 / p.joint_stiffness
        out["rotor_kinetic"] = 0.5 * p.reflected_rotor_inertia * phi_t**2
    else:
        phi, phi_t = hub, hub_t
        out["joint_energy"] = zero.copy()
        out["rotor_kinetic"] = zero.copy()
    out["rotor_angle"], out["rotor_rate"] = G * phi, G * phi_t
    bear = sensor_data(mbs, S["bearing"], 0, n_rows) if "bearing" in S else zero
    load = sensor_data(mbs, S["load"], 0, n_rows) if "load" in S else zero      # G u
    # Feedback: the torques are reported with the held G u_j of the step ending at each row
    # (as the AMM reports them); the work integrals use the applied grid values, whose first
    # in each sample corrects the impulse of the jump
    applied = load if parts.held_samples is None else _held_rows(parts, n_rows)
    fric = reported = zero
    if "friction" in S:
        # The friction state is switched after the solve (PostNewton), so at a switch the
        # stick constraint's force / the slip load hold the next step's values, not the force
        # the step was solved with. The rotor's own equation gives the force the integrator
        # applied: J phi'' = G u - F_f - F_b + (spring or tie torque).
        if parts.rotor_node is not None:
            acc = sensor_data(mbs, S["rotor_tt"], 0, n_rows)
            spring = sensor_data(mbs, S["spring"], 0, n_rows)
            fric = load - bear + spring - p.reflected_rotor_inertia * acc
        else:
            tie = sensor_data(mbs, S["rotor_tie"], 0, n_rows)
            fric = load - bear + _TIE_SIGN * tie
        # where the rotor sticks (its rate exactly 0) friction holds a Feedback's correction
        reported = fric - np.where(phi_t == 0.0, load - applied, 0.0)
    out["friction_torque"] = -reported / G
    out["bearing_torque"] = -bear / G
    out["friction_dissipated"] = work_integral(fric, phi)
    out["bearing_dissipated"] = work_integral(bear, phi)
    if parts.kind == "prescribed":
        tau = -sensor_data(mbs, S["constraint"], 0, n_rows)
        out["hub_torque"] = tau
        out["applied_torque"] = tau
        out["input_work"] = work_integral(tau, hub)
    elif parts.kind == "torque":
        out["input_work"] = work_integral(load, phi)
        out["applied_torque"] = applied / G
        if parts.rotor_node is None:
            hub_tt = sensor_data(mbs, S["hub_tt"], c, n_rows)
            out["hub_torque"] = applied - reported - bear - p.reflected_rotor_inertia * hub_tt
    else:
        out["applied_torque"] = zero.copy()
        out["input_work"] = zero.copy()
        out.setdefault("hub_torque", zero.copy())
    return out


def applied_torque_table(mbs, parts: DriveParts, times: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray] | None:
    """(t_k [s], u_k [N m]): the motor torque the load held at the stored rows' ``times``
    (:func:`step_times`; the trapezoidal rule integrated their piecewise-linear
    interpolant, a Feedback's impulse correction included), or None for a run without a
    torque load."""
    if parts.kind != "torque" or "load" not in parts.sensors:
        return None
    times = np.asarray(times, dtype=float)
    load = sensor_data(mbs, parts.sensors["load"], 0, len(times))
    return times, load / parts.params.gear_ratio


def _held_rows(parts: DriveParts, n_rows: int) -> np.ndarray:
    """A Feedback's held torque G u_j on the step ending at each row of the step grid (row
    i: the step from t_{i-1}, sample (i − 1) // m; row 0: before any sample, 0)."""
    held = np.zeros(n_rows)
    samples = np.asarray(parts.held_samples, dtype=float)
    if n_rows > 1 and samples.size:
        index = np.minimum(np.arange(n_rows - 1) // parts.steps_per_sample, samples.size - 1)
        held[1:] = samples[index]
    return held


def ode2_index(mbs, node: int, coordinate: int = 0) -> int:
    """Index of a node's coordinate in the system's ODE2 vector (assembled system)."""
    return int(mbs.GetNodeODE2Index(node)) + int(coordinate)


def linear_system(mbs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The assembled system linearised about its initial state: M, C, K and the constraints.

    ``exudyn.solver.ComputeLinearizedSystem`` (the static solver's mass matrix and the ODE2
    Jacobians: K = −∂f/∂q, C = −∂f/∂q̇, so structural, bearing and spring damping are in C)
    with the constraint Jacobian, dense. The constraints are returned, not eliminated, so
    that a model can build its input and output rows on the full coordinates first
    (:meth:`flm_exu.control.SecondOrderPlant.from_constrained` then projects all of it).

    Returns
    -------
    M, C, K : ndarray (n, n)
        On the n ODE2 coordinates (displacements from the reference configuration).
    G : ndarray (n_c, n)
        Position-level constraint Jacobian (G q = 0 to first order); (0, n) without
        constraints.
    """
    from exudyn.solver import ComputeLinearizedSystem

    settings = exu.SimulationSettings()
    settings.linearSolver.solverType = exu.LinearSolverType.EXUdense
    with quiet():
        out = ComputeLinearizedSystem(mbs, settings, returnConstraintJacobian=True,
                                      autoAssemble=False)
    M, K, C = (np.asarray(a, dtype=float) for a in out[:3])
    n = M.shape[0]
    G = np.asarray(out[3], dtype=float).T if len(out) > 3 and np.size(out[3]) else \
        np.zeros((0, n))
    return M, C, K, G


def eigenfrequencies(mbs, drop_below: float) -> np.ndarray:
    """Undamped eigenfrequencies [Hz] of the assembled system about its initial state.

    ``ComputeODE2Eigenvalues`` (dense, constraints removed by the SVD nullspace projection);
    the rigid-body mode(s) are dropped by frequency: entries below ``drop_below`` [Hz] (use a
    fraction of the expected first flexible frequency, not "drop the first", since a system
    held by a constraint has no rigid mode).

    Returns
    -------
    ndarray
        Ascending frequencies above ``drop_below`` [Hz].
    """
    f, _ = mbs.ComputeODE2Eigenvalues(convert2Frequencies=True, useSparseSolver=False)
    f = np.sort(np.real(np.asarray(f, dtype=complex)))
    return f[f > drop_below]
