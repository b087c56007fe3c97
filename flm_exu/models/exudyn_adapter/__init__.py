r"""Everything that imports Exudyn, shared by the two Exudyn models (``ancf`` and ``cms``).

The two models differ in their link (ANCF cable elements on a planar hub node, or a
floating-frame reduced-order body on a 3D frame node) but share the drive train, the solver
set-up, the failure checks and the energy bookkeeping. This package works on *rotation
coordinates*: a node number and the index of the hub's rotation about the z axis inside it
(coordinate 2 of a ``NodeRigidBody2D``; the z rotation of a ``NodeRigidBodyRxyz`` frame node).
It is the one place where Exudyn's camelCase API and its solver settings are used; a model
imports it as ``from .. import exudyn_adapter as ex`` and calls ``ex.<name>``.

Modules, lowest layer first (each imports only those above it)
-------------------------------------------------------------
:mod:`~.system`
    Exudyn itself: ``exu``, ``OV``, ``INTEGRATORS``, :func:`new_system` and
    :class:`Ground`, :func:`quiet`, the interruptible user functions, user sensors.
:mod:`~.sampling`
    The motor torque's samples on the step grid (:func:`sampled_torque`,
    :func:`grid_torque_samples`, :func:`projected_sample`, :func:`last_step_sample`).
:mod:`~.drives`
    The drive train (:func:`add_drive`, :class:`DriveParts`: rotor, joint spring, bearing,
    Coulomb friction, torque loads, Feedback, prescribed motion) and the one dispatch on
    drive kinds (:func:`kind_of`, :class:`DriveKind`).
:mod:`~.solver`
    Time steps and their checks (:func:`time_steps`, :func:`check_time_step`,
    :func:`suggested_step`, :func:`phase_check`), Newton tolerances, the solver settings and
    the checked run (:func:`run_dynamic`, :class:`RunStatus`, the last shorter step).
:mod:`~.sensors`
    Reading the sensors back (:func:`sensor_data`, :func:`stored_rows`,
    :func:`drive_histories`, :func:`work_integral`, :func:`applied_torque_table`) and their
    memory (:func:`sensor_row_bytes`).
:mod:`~.joints`
    An arm's joints 2 … n, between two moving bodies (:func:`add_joint_drive`: the
    relative motor torque with its reaction, the rotor riding on the parent, the relative
    bearing damping; :func:`add_joint_motion`: a prescribed joint motion, a coordinate
    constraint), one pre-step for all joints (:func:`chain_pre_step`) and their
    histories (:func:`joint_histories`).
:mod:`~.linear`
    The linearised system (:func:`linear_system`, :func:`eigenfrequencies`,
    :func:`ode2_index`; about a loaded equilibrium held by given inputs, the constraint
    forces' and loads' stiffness included: :func:`loaded_equilibrium`,
    :func:`loaded_linear_system`, :func:`output_rows`).
"""

from .system import INTEGRATORS, OV, Ground, add_user_sensor, exu, new_system, quiet
from .sampling import (grid_torque_samples, last_step_sample, projected_sample,
                       sampled_torque)
from .drives import (DriveKind, DriveParts, add_drive, feedback_readers, hub_body_inertia,
                     kind_of, place_drive_initial)
from .solver import (ANCF_NEWTON_FORCE_FRACTION, NEWTON_FORCE_FRACTION, RunStatus,
                     check_time_step, default_solver_settings, newton_absolute_tolerance,
                     phase_check, phase_error, run_dynamic, sensor_write_period,
                     solver_settings, step_lengths, step_times, suggested_step, time_steps,
                     torque_scale)
from .sensors import (applied_torque_table, drive_histories, momentum_histories, sensor_data,
                      sensor_row_bytes, stored_rows, work_integral)
from .linear import (LoadedEquilibrium, StaticResidual, eigenfrequencies, linear_system,
                     loaded_equilibrium, loaded_linear_system, ode2_index, output_rows,
                     rotor_angles)
from .joints import (ChainDrive, JointParts, add_joint_drive, add_joint_motion,
                     chain_feedback, chain_pre_step, joint_histories)

__all__ = ["OV", "INTEGRATORS", "Ground", "DriveParts", "DriveKind", "RunStatus", "exu",
           "new_system", "quiet", "place_drive_initial", "stored_rows", "sensor_row_bytes", "kind_of",
           "hub_body_inertia", "add_drive", "check_time_step", "time_steps", "step_times",
           "step_lengths", "suggested_step", "solver_settings", "sensor_write_period",
           "default_solver_settings", "run_dynamic", "sampled_torque", "grid_torque_samples",
           "projected_sample", "last_step_sample", "feedback_readers", "phase_error",
           "phase_check", "torque_scale", "newton_absolute_tolerance",
           "NEWTON_FORCE_FRACTION", "ANCF_NEWTON_FORCE_FRACTION",
           "sensor_data", "work_integral", "drive_histories", "applied_torque_table",
           "momentum_histories",
           "add_user_sensor", "eigenfrequencies", "linear_system", "ode2_index",
           "StaticResidual", "LoadedEquilibrium", "loaded_equilibrium", "loaded_linear_system",
           "output_rows", "rotor_angles",
           "ChainDrive", "JointParts", "add_joint_drive", "add_joint_motion", "chain_feedback",
           "chain_pre_step", "joint_histories"]
