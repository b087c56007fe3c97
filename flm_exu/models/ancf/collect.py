"""Solving an assembled ANCF system and collecting its result: the histories, the energies
(from the element's own formulas, see the package) and the link's shape and sensors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import exudyn_adapter as X
from ...drives import Drive
from ...params import LinkParams
from ...results import EnergyRecord, SimulationResult
from .elements import curvature_residuals, link_fields, link_sensors, link_shape
from .settings import ANCFSettings
from .system import ANCFModel, _all_sensors, link_history

__all__ = ["ANCFPlan", "RunOutcome", "run_model", "run_outcome"]


@dataclass
class RunOutcome:
    """What solving an ANCF system gives (:func:`run_outcome`).

    Attributes
    ----------
    result : SimulationResult
        Collected, not yet finalized (sampled at ``ANCFSettings.output_step``).
    full_tip : (ndarray, ndarray) or None
        (t [s], tip deflection [m]) at every step of the run, for the mesh check (its
        companion is compared on the step grid, not the output grid); None when no step
        was recorded.
    mesh_fields : dict or None
        The curvature residuals of every step (:func:`~flm_exu.models.ancf.elements.
        curvature_residuals`), for the mesh check's a-posteriori indicator
        (``ANCFSettings.mesh_indicator``); None without it.
    """

    result: SimulationResult
    full_tip: tuple[np.ndarray, np.ndarray] | None = None
    mesh_fields: dict | None = None


@dataclass
class ANCFPlan:
    """The run plan of the ``ancf`` model (:meth:`flm_exu.models.ancf.model.ANCF.build`).

    Attributes
    ----------
    params : LinkParams
    drive : Drive
    t_end : float
        End time [s].
    settings : ANCFSettings
    model : ANCFModel
        The assembled Exudyn system (:func:`~flm_exu.models.ancf.system.build_model`).
    outcome : RunOutcome or None
        Set by the run (:meth:`~flm_exu.models.ancf.model.ANCF.run`): its result and
        every step's tip, which the validity limits' mesh check needs.
    initial : InitialState or None
        The state the run and its mesh companion start from (None: rest).
    """

    params: LinkParams
    drive: Drive
    t_end: float
    settings: ANCFSettings
    model: ANCFModel
    outcome: RunOutcome | None = None
    initial: object = None


def _empty_result(params, settings, drive, message, wall=0.0, stats=None):
    z = np.zeros(0)
    energy = EnergyRecord(kinetic=z, strain=z, joint=z, dissipated=z, input_work=z)
    return SimulationResult(model="ancf", t=z, hub_angle=z, hub_rate=z, rotor_angle=z,
                            tip_deflection=z, tip_position=np.zeros((0, 2)), hub_torque=z,
                            energy=energy, success=False, message=message, wall_time=wall,
                            params=params, settings=settings, drive=drive.to_dict(),
                            stats=stats or {})


def run_model(model: ANCFModel, params: LinkParams, settings: ANCFSettings, drive: Drive,
              t_end: float) -> SimulationResult:
    """Solve a model from :func:`build_model` to ``t_end`` and collect the result.

    No validation of dt here (:func:`simulate` does it), and no validity check
    (:func:`simulate` ends with it); ``wall_time`` is the solve time. When the solver stops
    early the result holds the steps the sensors recorded before the failure, with
    ``success`` False and the solver's message.
    """
    return run_outcome(model, params, settings, drive, t_end).result


def run_outcome(model: ANCFModel, params: LinkParams, settings: ANCFSettings, drive: Drive,
                t_end: float) -> RunOutcome:
    """:func:`run_model`, with every step's tip for the mesh check (:class:`RunOutcome`)."""
    p, dt = params, settings.dt
    whole, last = X.time_steps(dt, t_end)          # a t_end off the grid: one shorter step
    steps = whole + (1 if last else 0)
    atol = settings.newton_tolerance(p, drive, t_end)
    sim, solver = X.solver_settings(
        dt, t_end, integrator=settings.integrator, spectral_radius=settings.resolved_spectral_radius(p, drive),
        relative_tolerance=settings.relative_tolerance, absolute_tolerance=atol,
        modified_newton=settings.modified_newton(p),
        discontinuous_tolerance=1e-4 * max(p.gear_ratio * p.friction_torque, 1e-2))
    status = X.run_dynamic(model.mbs, sim, solver, owner="ANCFSettings",
                           drive_parts=model.drive, dt=dt)
    rows = steps + 1
    if not status.ok:       # the converged steps before the failure
        rows = min(rows, X.stored_rows(model.mbs, _all_sensors(model)))
    if rows == 0:
        return RunOutcome(_empty_result(p, settings, drive, status.message, status.wall_time,
                                        status.stats))
    outcome = _collect(model, p, settings, drive, rows, status, atol, t_end)
    outcome.result.wall_time = status.wall_time
    outcome.result.stats["solve_time"] = status.wall_time
    return outcome


def _collect(model: ANCFModel, p: LinkParams, settings: ANCFSettings, drive: Drive, rows: int,
             status: X.RunStatus, absolute_tolerance: float, t_end: float) -> RunOutcome:
    """The result from the first ``rows`` stored sensor rows (steps + 1 for a full run; its
    last row at t_end, after a shorter step where t_end is off the grid), and every step's
    tip (:class:`RunOutcome`)."""
    mbs, dt = model.mbs, settings.dt
    h = X.drive_histories(mbs, model.drive, rows)
    t = X.step_times(dt, t_end, rows)
    S = model.sensors
    q, qd = link_history(model, rows)
    pos = q[:, -1, :2].copy()
    theta = h["hub_angle"]
    tip_deflection = -np.sin(theta) * pos[:, 0] + np.cos(theta) * pos[:, 1]
    fields = link_fields(q, qd, model.link.element_length, model.link.reduced_integration)
    EA, EI = p.axial_stiffness, p.bending_stiffness
    strain = (0.5 * EA * (fields["eps"] ** 2 @ fields["eps_w"]).sum(axis=1)
              + 0.5 * EI * (fields["kappa"] ** 2 @ fields["kappa_w"]).sum(axis=1))
    kinetic = (p.mass_per_length * fields["ke_density"] + 0.5 * model.hub_inertia
               * h["hub_rate"] ** 2 + h["rotor_kinetic"])
    # angular momentum about the pivot of the hub side (hub, link, payload)
    momentum = p.mass_per_length * fields["am_density"] + model.hub_inertia * h["hub_rate"]
    pay_node, m_p, J_p = model.payload
    if pay_node is not None:
        v = X.sensor_data(mbs, S["payload_t"], None, rows)
        kinetic = kinetic + 0.5 * m_p * (v[:, 0] ** 2 + v[:, 1] ** 2) + 0.5 * J_p * v[:, 2] ** 2
        r = (X.sensor_data(mbs, S["payload"], None, rows)[:, :2]
             + np.asarray(mbs.GetNodeParameter(pay_node, "referenceCoordinates"))[:2])
        momentum = momentum + m_p * (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0]) + J_p * v[:, 2]
    elif m_p > 0:
        kinetic = kinetic + 0.5 * m_p * (qd[:, -1, 0] ** 2 + qd[:, -1, 1] ** 2)
        momentum = momentum + m_p * (q[:, -1, 0] * qd[:, -1, 1] - q[:, -1, 1] * qd[:, -1, 0])
    structural = np.zeros(rows)
    if model.beta > 0:
        # Kelvin-Voigt: the trapezoidal rule's discrete dissipation of a linear damper,
        # sum over Gauss points of w * beta * (EA d_eps^2 + EI d_kappa^2) / dt per step
        d_eps = (np.diff(fields["eps"], axis=0) ** 2 @ fields["eps_w"]).sum(axis=1)
        d_kap = (np.diff(fields["kappa"], axis=0) ** 2 @ fields["kappa_w"]).sum(axis=1)
        structural = np.concatenate([[0.0], np.cumsum(model.beta * (EA * d_eps + EI * d_kap)
                                                      / X.step_lengths(dt, t_end, rows))])
    dissipated = h["friction_dissipated"] + h["bearing_dissipated"] + structural
    series = dict(t=t, hub_angle=theta, hub_rate=h["hub_rate"], rotor_angle=h["rotor_angle"],
                  tip_deflection=tip_deflection, hub_torque=h["hub_torque"])
    extra = dict(friction_torque=h["friction_torque"], bearing_torque=h["bearing_torque"],
                 applied_torque=h["applied_torque"], rotor_rate=h["rotor_rate"],
                 dissipated_friction=h["friction_dissipated"],
                 dissipated_bearing=h["bearing_dissipated"], dissipated_structural=structural)
    if not drive.prescribed:
        extra.update(X.momentum_histories(momentum, h["external_torque"], t))
    energy = dict(kinetic=kinetic, strain=strain, joint=h["joint_energy"],
                  dissipated=dissipated, input_work=h["input_work"])
    full_tip = (t, tip_deflection)
    # the mesh indicator's fields, every step (a few numpy operations on the nodes)
    mesh_fields = (curvature_residuals(q, model.link.element_length, pay_node is None, t)
                   if settings.mesh_indicator and settings.max_mesh_error is not None
                   else None)
    pick = np.arange(rows)
    if settings.output_step is not None:
        k = max(1, int(round(settings.output_step / dt)))
        pick = np.arange(0, rows, k)
        if status.ok and pick[-1] != rows - 1:
            pick = np.append(pick, rows - 1)          # the run's end, t_end, as the AMM's
        series = {key: v[pick] for key, v in series.items()}
        energy = {key: v[pick] for key, v in energy.items()}
        extra = {key: v[pick] for key, v in extra.items()}
        pos = pos[pick]
    stations, shape = link_shape(q[pick], theta[pick], model.link, p.length,
                                 settings.n_stations)
    shape[:, -1] = series["tip_deflection"]         # the same tip, bit for bit
    sensors = link_sensors(q[pick], X.sensor_data(mbs, S["tip_tt"], None, rows)[pick],
                           model.link, p.thickness)
    stats = dict(status.stats, n_elements=settings.n_elements, dt=dt,
                 integrator=settings.integrator,
                 absolute_tolerance=absolute_tolerance,
                 modified_newton=settings.modified_newton(p))
    # non-finite values (a diverged state) are cut off by validity.finalize in simulate
    result = SimulationResult(model="ancf", tip_position=pos, energy=EnergyRecord(**energy),
                              success=status.ok, message=status.message, params=p,
                              settings=settings,
                              drive=drive.to_dict(), stats=stats, extra=extra,
                              stations=stations, deflection=shape, **sensors, **series)
    return RunOutcome(result, full_tip, mesh_fields)   # every step's, for the mesh check
