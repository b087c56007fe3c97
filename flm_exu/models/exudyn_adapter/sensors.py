r"""Reading the stored sensors back: histories, drive-train torques, work and energies.

Energies consistent with the integrator
---------------------------------------
Sensors are written every step (``solution.sensors.writePeriod = dt / 2``, see
:func:`sensor_write_period`; Exudyn's default is 0.01 s). The work of a force F on its coordinate q,
and so the input work and the dissipation of friction and bearing, is integrated as Σ ½(F_k +
F_{k+1})(q_{k+1} − q_k): the trapezoidal rule (Newmark γ = ½, β = ¼) satisfies exactly this discrete
energy balance, so with it the residual of the energy balance measures the Newton tolerance and the
nonlinear terms only. The friction torque in that sum is the one the rotor's own equation gives, G u
− F_b + (spring or tie torque) − J φ̈: the torque the step was solved with (stick's holding torque,
or slip's ±G T_f, whichever the accepted solve used), also across a stick/slip switch, where the
friction state already holds the next step's value. Generalized-α with ρ∞ < 1 adds numerical
dissipation in the high modes that no sensor sees; it shows up in the residual.
"""

from __future__ import annotations

import numpy as np

from ...params import LinkParams
from .drives import DriveParts

__all__ = ["sensor_data", "stored_rows", "sensor_row_bytes", "work_integral",
           "drive_histories", "applied_torque_table"]

#: sign of the CoordinateConstraint force on its first marker (measured, see drive_histories)
_TIE_SIGN = 1.0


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
        ``bearing_dissipated``, ``input_work`` [J] (∫ u α̇ dt; ∫ τ θ̇ dt prescribed),
        ``external_torque`` [N m] (the torque about the pivot on the hub side, the rotor
        included for a rigid joint, as the integrator applied it: K_s(φ − θ), or
        G u + G T_f − G² c_b θ̇; the constraint's torque is not in it).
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
    # the torque about the pivot on the hub side (hub, link, payload; with a rigid joint the
    # rotor too), as the integrator applied it: the spring's, or the load less friction and
    # bearing; with it the angular momentum balance H(t) − H(0) = ∫ τ dt is checked
    out["external_torque"] = (-spring if parts.rotor_node is not None
                              else load - fric - bear)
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


def momentum_histories(momentum: np.ndarray, torque: np.ndarray, times: np.ndarray) -> dict:
    """The angular momentum balance's histories on the step grid: ``angular_momentum`` H
    [kg m²/s] of the hub side about the pivot and ``external_impulse`` ∫ τ dt [N m s] of the
    torque about the pivot on it (the trapezoidal rule on the steps, as the integrator
    applied it; :func:`flm_exu.checks.validity.finalize` holds H(t) − H(0) to it)."""
    torque = np.asarray(torque, dtype=float)
    times = np.asarray(times, dtype=float)
    impulse = np.zeros(len(times))
    if len(times) > 1:
        impulse[1:] = np.cumsum(0.5 * (torque[1:] + torque[:-1]) * np.diff(times))
    return {"angular_momentum": np.asarray(momentum, dtype=float), "external_impulse": impulse}

