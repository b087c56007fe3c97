"""The ``ancf`` model as a :class:`~flm_exu.models.base.Model` (the contract): its run's three
steps (:meth:`ANCF.build`, :meth:`ANCF.run`, :meth:`ANCF.validity_limits`; the frame is
:meth:`flm_exu.models.base.Model.simulate`), its hooks and its memory estimate."""

from __future__ import annotations

import math

from .. import base
from .. import exudyn_adapter as X
from ...arm import ArmParams, check_drives, is_feedback
from ...drives import Drive
from ...params import LinkParams
from ...results import SimulationResult
from .arm import ArmPlan, arm_validity_limits, build_arm, check_arm_run, run_arm
from .checks import validity_limits as mesh_and_limits
from .collect import ANCFPlan, run_outcome
from .plant import linear_plant, mode_shapes, natural_frequencies
from .settings import ANCFSettings, _first_frequency
from .system import build_model
from ..._checks import settings_instance

__all__ = ["ANCF", "MODEL", "simulate", "MEMORY_ADVICE", "memory_estimate"]


#: what the registry's memory refusal advises (Exudyn keeps every step's sensor rows until
#: the run ends, whatever the output step)
MEMORY_ADVICE = ("shorten t_end or enlarge dt (Exudyn keeps every step until the run ends: "
                 "a coarser output step does not help)")


def memory_estimate(params: LinkParams, drive: Drive, t_end: float,
                    settings: ANCFSettings | dict | None = None) -> int:
    """Peak memory of the time histories of a run [bytes], without building the model.

    Exudyn stores every sensor row of every step (``storeInternal``; nodal coordinates and
    rates of the n + 1 link nodes, the drive-train sensors, each with its time column) until
    the run ends, and :func:`_collect` then holds copies of the nodal histories and the Gauss-
    point fields of all steps at once. The sum is linear in the number of steps; the fixed
    part (the system itself, a few MB) is not counted. For a registry or a command line to
    refuse a run that cannot fit (``t_end = 1e6`` s at the default dt is 2e9 steps).

    Parameters
    ----------
    params : LinkParams
    drive : Drive
    t_end : float
        End time [s].
    settings : ANCFSettings, dict of changes, or None

    Returns
    -------
    int
        Estimated peak bytes.
    """
    settings = settings_instance(ANCFSettings, settings, "ancf")
    rows = float(t_end) / settings.dt + 1.0
    n = settings.n_elements
    kind = X.kind_of(drive).parts_kind
    payload = 4 if params.payload_inertia > 0 or params.payload_offset > 0 else 0
    # Exudyn: 2 (n + 1) node sensors of 1 + 4 columns, payload rates, drive train
    stored = 8 * (10 * (n + 1) + 5 + payload) + X.sensor_row_bytes(kind, params)
    # post-processing, all steps at once: the sensor copies and q, qd (n + 1 nodes x 4),
    # the element coordinates (2 x 8 n), the shape-function products (30 n) and the strain
    # and curvature fields with their temporaries (about 32 n), the drive histories
    work = 8 * (18 * (n + 1) + 78 * n + 40 + 4 * settings.n_stations)
    if settings.mesh_indicator:
        work += 8 * 12 * n       # the curvature residuals' fields (checks.mesh_indicator)
    return int(math.ceil(rows * (stored + work)))


class ANCF(base.Model):
    """The ``ancf`` model: nonlinear ANCF cable finite elements (Exudyn)."""

    name = "ancf"
    description = "nonlinear ANCF cable finite elements (Exudyn)"
    Settings = ANCFSettings
    #: a single link, or a serial arm of them (:mod:`flm_exu.models.ancf.arm`)
    systems = (LinkParams, ArmParams)
    memory_advice = MEMORY_ADVICE
    initial_states = True

    def build(self, params: LinkParams | ArmParams, drive: Drive, t_end: float,
              settings: ANCFSettings, initial=None) -> ANCFPlan | ArmPlan:
        """Check the step against the drive and the first flexible mode, then assemble the
        Exudyn system (:func:`~flm_exu.models.ancf.system.build_model`; for an ArmParams,
        ``drive`` one drive per joint: :func:`~flm_exu.models.ancf.arm.check_arm_run` and
        :func:`~flm_exu.models.ancf.arm.build_arm`).

        Raises
        ------
        ValueError
            When dt does not divide a prescribed motion's breakpoints or a Feedback's
            sample time, does not resolve the first flexible mode, the output step exceeds
            t_end, or a Feedback asks for an output the model cannot give (checked before
            anything is solved).
        """
        if isinstance(params, ArmParams):
            if initial is not None:
                raise self.missing("initial state for an arm", "start it from "
                                   "ArmParams.joint_angles at rest")
            drives = check_arm_run(params, drive, t_end, settings)
            return ArmPlan(params=params, drive=drives, t_end=t_end, settings=settings,
                           model=build_arm(params, settings, drives))
        p, dt = params, settings.dt
        f1 = _first_frequency(p) if settings.max_step_fraction is not None else None
        X.check_time_step("ANCFSettings.dt", dt, drive, t_end, f_max=f1,
                          steps_per_period=(1.0 / settings.max_step_fraction
                                            if f1 is not None else 20.0),
                          phase=X.phase_check(p, drive, dt, t_end, settings.output_step,
                                              settings.max_phase_error if f1 is not None
                                              else None, "ANCFSettings.max_phase_error"))
        if settings.output_step is not None and settings.output_step > t_end:
            raise ValueError(f"ANCFSettings.output_step = {settings.output_step:g} s exceeds "
                             f"t_end = {t_end:g} s")
        return ANCFPlan(params=p, drive=drive, t_end=t_end, settings=settings,
                        model=build_model(p, settings, drive, initial=initial),
                        initial=initial)

    def run(self, plan: ANCFPlan) -> SimulationResult:
        """Solve the plan's system and collect the result; the plan keeps the outcome (every
        step's tip, for the mesh check). A Feedback controller's error is raised here. An
        arm's plan gives an :class:`~flm_exu.arm_results.ArmResult`."""
        if isinstance(plan, ArmPlan):
            plan.result = run_arm(plan)
            return plan.result
        plan.outcome = run_outcome(plan.model, plan.params, plan.settings, plan.drive,
                                   plan.t_end)
        if plan.initial is not None:
            plan.outcome.result.stats["initial"] = plan.initial.to_dict()
        return plan.outcome.result

    def validity_limits(self, plan: ANCFPlan, result: SimulationResult):
        """The settings' limits and the mesh check
        (:func:`flm_exu.models.ancf.checks.validity_limits`); for an arm, the same per
        link (:func:`flm_exu.models.ancf.arm.arm_validity_limits`)."""
        if isinstance(plan, ArmPlan):
            return arm_validity_limits(plan, simulate)
        return mesh_and_limits(plan, simulate, result)

    def _single(self, params, hook: str) -> None:
        if isinstance(params, ArmParams):
            raise self.missing(f"{hook} for an arm", "arms are simulated only yet")

    def natural_frequencies(self, params, n, settings):
        if isinstance(params, ArmParams):
            from .arm_plant import arm_frequencies

            return arm_frequencies(params, n, settings)
        return natural_frequencies(params, n, settings)

    def linear_arm_plant(self, arm, settings):
        from .arm_plant import linear_arm_plant

        return linear_arm_plant(arm, settings)

    def arm_equilibrium(self, arm, settings):
        from .arm_plant import arm_equilibrium

        return arm_equilibrium(arm, settings)

    def mode_shapes(self, params, n, settings, stations):
        self._single(params, "mode shapes")
        return mode_shapes(params, n, settings, stations)

    def memory_estimate(self, params, drive, t_end, settings):
        if isinstance(params, ArmParams):
            # each link's sensors and post-processing as the single link's (the joints'
            # few columns besides)
            drives = check_drives(params, drive)
            if is_feedback(drives):
                drives = (drives,) * params.n_joints
            return int(sum(memory_estimate(s, d, t_end, settings)
                           for s, d in zip(params.segments, drives)))
        return memory_estimate(params, drive, t_end, settings)

    def linear_plant(self, params, settings):
        self._single(params, "linear plant")
        return linear_plant(params, settings)


#: the one instance (the registry holds its own; companion runs use this one)
MODEL = ANCF()


def simulate(params: LinkParams, drive: Drive, t_end: float,
             settings: ANCFSettings | None = None, initial=None) -> SimulationResult:
    """Simulate the ANCF model from rest or from ``initial`` (an
    :class:`~flm_exu.initial.InitialState`; use :func:`flm_exu.simulate` as the entry
    point).

    Parameters
    ----------
    params : LinkParams
        The physical system.
    drive : Drive
        Motor torque (any ``TorqueDrive``) or prescribed hub motion.
    t_end : float
        End time [s], > 0; a t_end off the step grid ends with one shorter step
        (``ANCFSettings.dt``). The result's last time is t_end.
    settings : ANCFSettings, optional

    Returns
    -------
    SimulationResult
        ``success`` False, with a message saying what to change, when Newton failed, the step
        count differs from the plan, a state is not finite or the energy residual exceeds
        ``settings.max_energy_residual``; the arrays then hold the finite, valid part of the
        run before the failure (:func:`flm_exu.checks.validity.finalize`). ``extra``
        holds ``friction_torque``, ``bearing_torque``, ``applied_torque`` [N m], the
        dissipation parts ``dissipated_friction``, ``dissipated_bearing``,
        ``dissipated_structural`` [J], and ``rotor_rate`` α̇ [rad/s].

    Raises
    ------
    ValueError
        As :meth:`ANCF.build`. A Feedback controller's error (a non-finite or non-scalar
        torque) is raised from the run.
    """
    return MODEL.simulate(params, drive, t_end,
                          settings_instance(ANCFSettings, settings, "ancf"), initial)
