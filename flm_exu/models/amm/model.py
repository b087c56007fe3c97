"""The ``amm`` model as a :class:`~flm_exu.models.base.Model` (the contract): its run plan
(:class:`AMMPlan`), :meth:`AMM.build`, :meth:`AMM.run` (with the automatic step's
refinement) and :meth:`AMM.validity_limits`, and the model's module-level functions
(:func:`simulate`, :func:`natural_frequencies`, :func:`mode_shapes`,
:func:`memory_estimate`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import eigh

from .. import base
from ..._checks import integer, settings_instance
from ...arm import ArmParams
from ...drives import Drive
from ...params import LinkParams
from ...results import SimulationResult
from .checks import divergence_advice, validity_limits
from .drives import DrivePlan, drive_plan, integrate, kind_of
from .integrators import _CHUNK_STEPS, _status_message
from .settings import _MAX_MODES, AMMSettings
from .stepping import (_MAX_REFINEMENTS, _MAX_STEPS, _REFINE_TARGET, _check_step_count,
                       _rk4_steps, _step_error, _step_memo)
from .system import AMMSystem, _require_free_hub, build_system, resolve_shapes

__all__ = ["AMM", "AMMPlan", "simulate", "natural_frequencies", "mode_shapes",
           "memory_estimate"]


@dataclass
class AMMPlan:
    """An AMM run, built and checked (:meth:`AMM.build`).

    Attributes
    ----------
    params : LinkParams
    settings : AMMSettings
    t_end : float
        End time [s].
    drive_plan : DrivePlan
        The drive, its kind and its time grid (:mod:`flm_exu.models.amm.drives`).
    shapes : str
        The mode basis used, "hub" or "clamped".
    system : AMMSystem
        The model's matrices in that basis.
    step : float or None
        The RK4 step [s] before any refinement (None: the adaptive integrator).
    rule : str or None
        What set the step ("stability", "accuracy", "output", "dt").
    replay_grid : tuple or None
        Filled by :meth:`AMM.run` under feedback: the torques the controller held (knots,
        output index, torque per knot interval [N m], zero slopes), which the companion
        checks replay open loop.
    initial : InitialState or None
        The state the run and its companions start from (None: rest).
    """

    params: LinkParams
    settings: AMMSettings
    t_end: float
    drive_plan: DrivePlan
    shapes: str
    system: AMMSystem
    step: float | None = None
    rule: str | None = None
    replay_grid: tuple | None = None
    initial: object = None
    #: the first integration, done already for many cases at once (TorqueSamples at
    #: ``step``; :mod:`flm_exu.models.amm.many`), consumed by :meth:`AMM.run`
    presolved: object = None


class AMM(base.Model):
    """The ``amm`` model: assumed-modes Euler-Lagrange model (numpy/scipy/numba)."""

    name = "amm"
    description = "assumed-modes Euler-Lagrange model (numpy/scipy/numba)"
    Settings = AMMSettings
    initial_states = True
    #: a single link, or a serial arm of them (:mod:`flm_exu.models.amm.arm`)
    systems = (LinkParams, ArmParams)

    def build(self, params, drive, t_end, settings, initial=None) -> AMMPlan:
        """The basis, the system, the drive's plan and the RK4 step (ValueError naming the
        setting when the run cannot be done as asked); for an ArmParams, ``drive`` one per
        joint (:func:`~flm_exu.models.amm.arm.build_arm_plan`)."""
        if isinstance(params, ArmParams):
            from .arm import build_arm_plan

            if initial is not None:
                raise self.missing("initial state for an arm", "start it from "
                                   "ArmParams.joint_angles at rest")
            return build_arm_plan(params, drive, t_end, settings, simulate)
        prescribed = kind_of(drive) == "prescribed"
        shapes = resolve_shapes(settings, prescribed)
        system = build_system(params, settings, shapes)
        if not prescribed:
            _require_free_hub(system)
        dplan = drive_plan(drive, settings, t_end)
        h = rule = None
        if settings.integrator == "rk4":
            h, rule = _step_memo(system, settings, drive, t_end, dplan.grid[0])
            _check_step_count(_rk4_steps(dplan.grid[0], h), h, rule, t_end)
        return AMMPlan(params, settings, t_end, dplan, shapes, system, h, rule,
                       initial=initial)

    def run(self, plan: AMMPlan) -> SimulationResult:
        """Integrate the plan; with the automatic RK4 step, halve it while the energy
        residual shows a step error (see ``AMMSettings.dt``)."""
        if not isinstance(plan, AMMPlan):
            from .arm import run_arm

            return run_arm(plan)
        settings, system, dplan, t_end = plan.settings, plan.system, plan.drive_plan, plan.t_end
        h = plan.step
        samples, plan.presolved = plan.presolved, None
        run = integrate(plan.drive_plan, system, settings, t_end, h, plan.initial, samples)
        plan.replay_grid = run.replay_grid
        result = run.result
        del run
        if settings.integrator == "rk4":
            refinements = 0
            error = _step_error(result, settings)
            # the a-priori rule sees the spectrum at rest only: if the residual still shows a
            # step error, halve the automatic step (RK4: ~16 x less error per halving)
            # (not under feedback: a rerun would call the controller again for the same
            # samples)
            while (settings.dt is None and dplan.refinable and refinements < _MAX_REFINEMENTS
                   and error is not None
                   and error > _REFINE_TARGET * settings.max_energy_residual
                   and _rk4_steps(dplan.grid[0], 0.5 * h) <= _MAX_STEPS):
                h, refinements = 0.5 * h, refinements + 1
                del result       # the finer run replaces it: never hold two runs' arrays
                finer = integrate(dplan, system, settings, t_end, h, plan.initial).result
                finer_error = _step_error(finer, settings)
                result, improved = finer, (finer_error is not None and finer_error < 0.5 * error)
                error = finer_error
                if not improved:
                    break
            result.stats = dict(result.stats, step_rule=plan.rule, refinements=refinements)
        result.stats = dict(result.stats, shapes=plan.shapes)
        if plan.initial is not None:
            result.stats["initial"] = plan.initial.to_dict()
        if result.success:
            result.message = _status_message(0, settings, result.stats, "")
        if not result.success and result.message.startswith("integration failed"):
            result.message += "; " + divergence_advice(settings)
        return result

    def validity_limits(self, plan: AMMPlan, result: SimulationResult):
        if not isinstance(plan, AMMPlan):
            from .arm import arm_validity_limits

            return arm_validity_limits(plan)
        return validity_limits(plan, result, simulate)

    def simulate_many(self, cases, t_end, settings, precheck=None, stop_on_error=False):
        """Many runs sharing the compiled integration (:func:`flm_exu.models.amm.many.
        simulate_many`); the same results as :meth:`simulate` per case."""
        from .many import simulate_many as many

        return many(self, cases, t_end, settings, precheck, stop_on_error, AMMPlan)

    def _single(self, params, hook: str) -> None:
        if isinstance(params, ArmParams):
            raise self.missing(f"{hook} for an arm", "arms are simulated and their "
                               "natural frequencies given only yet")

    def natural_frequencies(self, params, n, settings):
        if isinstance(params, ArmParams):
            from .arm import arm_frequencies, routes_single

            if routes_single(params):
                return natural_frequencies(params.segments[0], n, settings)
            return arm_frequencies(params, n, settings)
        return natural_frequencies(params, n, settings)

    def mode_shapes(self, params, n, settings, stations):
        self._single(params, "mode shapes")
        return mode_shapes(params, n, settings, stations)

    def memory_estimate(self, params, drive, t_end, settings):
        if isinstance(params, ArmParams):
            from .arm import memory_estimate as arm_memory, routes_single

            if routes_single(params, drive):
                return memory_estimate(params.segments[0], tuple(drive)[0], t_end, settings)
            return arm_memory(params, drive, t_end, settings)
        return memory_estimate(params, drive, t_end, settings)

    def linear_arm_plant(self, arm, settings):
        from .arm_plant import linear_arm_plant

        return linear_arm_plant(arm, settings)

    def arm_equilibrium(self, arm, settings):
        from .arm_plant import arm_equilibrium

        return arm_equilibrium(arm, settings)

    def linear_plant(self, params, settings):
        self._single(params, "linear plant")
        from .plant import linear_plant

        return linear_plant(params, settings)


#: the model's instance behind the module-level :func:`simulate`
MODEL = AMM()


def simulate(params: LinkParams, drive: Drive, t_end: float,
             settings: AMMSettings | None = None, initial=None) -> SimulationResult:
    """Simulate the AMM model from rest or from ``initial`` (an
    :class:`~flm_exu.initial.InitialState`; use :func:`flm_exu.simulate` as the entry
    point).

    Parameters
    ----------
    params : LinkParams
        The physical system.
    drive : Drive
        Piecewise-linear motor torque or prescribed hub motion.
    t_end : float
        End time [s].
    settings : AMMSettings, optional

    Returns
    -------
    SimulationResult
        Checked by :func:`flm_exu.checks.validity.finalize`: a run that leaves
        ``max_deflection``, diverges, or exceeds ``max_energy_residual`` is ``success=False``
        with the valid part only and a message that says what to change. ``stats`` holds the
        basis used (``"shapes"``) and, for RK4, the step, the rule that set it and the number
        of step halvings. ``extra`` holds the modal coordinates, and for torque drives the
        friction torque at the rotor [N m] and a stick flag.
    """
    return MODEL.simulate(params, drive, t_end, settings_instance(AMMSettings, settings, "amm"),
                          initial)


def natural_frequencies(params: LinkParams, n: int = 4,
                        settings: AMMSettings | None = None) -> np.ndarray:
    """First ``n`` flexible natural frequencies [Hz] of the AMM linearised about rest.

    Without settings the model gets ``n`` modes, enough for ``n`` frequencies.
    """
    if settings is None:
        settings = AMMSettings(n_modes=n)
    system = build_system(params, settings, resolve_shapes(settings, False))
    _require_free_hub(system)
    M, _, K = system.linear_matrices()
    omega2 = eigh(K, M, eigvals_only=True)[1:]     # [0] is the free hub's rigid-body mode
    if len(omega2) < n:
        raise ValueError(f"the amm model with AMMSettings.n_modes = {settings.n_modes} has "
                         f"{len(omega2)} flexible frequencies; ask for n <= {len(omega2)} or "
                         f"raise n_modes")
    return np.sqrt(np.clip(omega2[:n], 0.0, None)) / (2 * np.pi)




def mode_shapes(params: LinkParams, n: int = 4, settings: AMMSettings | dict | None = None,
                stations=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The AMM's first ``n`` flexible modes about rest: frequencies, hub angles, shapes.

    The eigenvectors of the model's own linearised equations (:meth:`AMMSystem.
    linear_matrices`, the free hub; the joint spring's rotor included), so the frequencies
    are :func:`natural_frequencies`'; with the default ``shapes="hub"`` basis these are the
    beam's own modes. Used by :func:`flm_exu.shapes.mode_shapes`.

    Parameters
    ----------
    params : LinkParams
    n : int
        Number of flexible modes, ≥ 1.
    settings : AMMSettings or dict, optional
        Without settings the model gets ``n`` modes (as :func:`natural_frequencies`).
    stations : array_like, optional
        Positions along the link [m], within [0, L]; default ``settings.n_stations``.

    Returns
    -------
    frequencies : ndarray (n,)
        [Hz], ascending.
    hub_angles : ndarray (n,)
        Hub angle θ of each mode [rad per unit of its shape's scale].
    shapes : ndarray (n, n_x)
        Hub-frame deflection v(x) of each mode at ``stations`` [m, same scale], v(0) = 0.
    """
    n = integer("mode_shapes", "n", n, low=1, high=_MAX_MODES)
    settings = settings_instance(AMMSettings, settings, "amm", default=AMMSettings(n_modes=n))
    system = build_system(params, settings, resolve_shapes(settings, False))
    _require_free_hub(system)
    M, _, K = system.linear_matrices()
    omega2, vectors = eigh(K, M)
    omega2, vectors = omega2[1:], vectors[:, 1:]        # [0]: the free hub's rigid-body mode
    if len(omega2) < n:
        raise ValueError(f"the amm model with AMMSettings.n_modes = {settings.n_modes} has "
                         f"{len(omega2)} flexible modes; ask for n <= {len(omega2)} or raise "
                         f"n_modes")
    if stations is None:
        values = system.station_shapes(settings.n_stations)[1]
    else:
        x = np.asarray(stations, dtype=float)
        if x.ndim != 1 or not np.all(np.isfinite(x)) or np.any(x < 0) \
                or np.any(x > params.length * (1 + 1e-12)):
            raise ValueError(f"mode_shapes: stations must be positions in [0, L = "
                             f"{params.length:g}] m, got {stations!r}")
        values = system.modes.frame_shape(np.minimum(x, params.length))
    h = 1 if system.has_rotor else 0
    hub, delta = vectors[h, :n], vectors[h + 1:, :n]
    return (np.sqrt(np.clip(omega2[:n], 0.0, None)) / (2 * np.pi), hub, delta.T @ values)


def memory_estimate(params: LinkParams, drive: Drive, t_end: float,
                    settings: AMMSettings | None = None) -> int:
    """Bytes of the arrays a run will hold at its peak (for refusing runs that cannot fit).

    Counted from the number of output samples, which is what grows with ``t_end``: the
    integrated states at the outputs (2 n_q + 2 floats, n_q = n_modes + 1, + 1 with a joint
    spring), the result's histories (t, angles, rates, tip deflection and position, torque,
    five energies, modal coordinates, friction and stick flags, the deflection at the stations
    and the sensors), and the temporaries of their assembly (energies, tip position, the
    outputs' product, the stiffening companion's states) at the same time; the
    prescribed-motion RK4's step tables are bounded per chunk. Cheap: no mode shapes are computed.

    Parameters
    ----------
    params : LinkParams
    drive : Drive
    t_end : float
        End time [s].
    settings : AMMSettings, optional

    Returns
    -------
    int
        Estimated peak bytes (an upper estimate; the modal matrices and the compiled code are
        not counted, they do not grow with the run).

    Raises
    ------
    ValueError
        For a given ``AMMSettings.dt`` that needs more than ``_MAX_STEPS`` RK4 steps (the run
        would take hours; :func:`simulate` refuses it too, and checks the automatic step).
    """
    settings = settings_instance(AMMSettings, settings, "amm")
    if settings.integrator == "rk4" and settings.dt is not None:
        # t_end/dt steps at least (the breakpoints add a few): refused here before any set-up
        _check_step_count(t_end / settings.dt, settings.dt, "dt", t_end)
    n = settings.n_modes
    n_q = n + 1 + (0 if params.rigid_joint else 1)
    n_out = math.floor(t_end / settings.output_step + 1e-9) + 2
    n_break = len(drive.breakpoints(t_end))
    samples = n_out + n_break
    state = 2 * n_q + 2
    # knots and their index (2), integrated states (state), the result's series (~16 + n),
    # assembly temporaries (coordinates copies, energy terms, trig: ~2 state + 12)
    per_sample = 2 + state + (16 + n) + (2 * state + 12)
    # the link's outputs: the deflection (n_x) and sensors (2), the product Y @ W behind them
    # (n + 8 + n_x) and the tip acceleration's temporaries (~12); the stiffening companion's
    # states and tip (state + 2) while the result is held
    n_x = settings.n_stations
    per_sample += (n_x + 2) + (n + 8 + n_x) + 12 + (state + 2)
    if settings.max_form_error is not None:
        # the model-form check's stand-in (the stiffened companion on the run's grid): its
        # states, its sensors and their temporaries while the run's result is held (the ANCF
        # companion's own rows are its model's, at most 8 elements)
        per_sample += 2 * state + 24
    if settings.integrator == "adaptive":
        per_sample += state + 1      # solve_ivp's own copy of the outputs (sol.y, sol.t)
    chunk = 0
    if kind_of(drive) == "prescribed" and settings.integrator == "rk4":
        chunk = _CHUNK_STEPS * (state + 16)   # one chunk's states, step times, rates, stages
    return int(8 * (samples * per_sample + chunk))
