"""Solving a ``cms`` system and collecting its result; the model's validity range.

Speed (paper case, 1 s bang-bang, cached basis, one core)
--------------------------------------------------------
Real-time factor (best of 3 on a quiet machine; a busy one gives up to 40 % less; run
benchmarks/bench_cms.py): default dt = 5e-4 s 16.5 (the former code at this step: 9.8);
dt = 1e-4 s 3.3 (former code, then the default: 2.1); dt = 1e-3 s 29 (former: 19). What a
step costs is Exudyn's Newton loop (FFRF mass matrix and right-hand side ≈ 75 % of the solve,
≈ 28 µs per step); what was cut around it:

- one recording path for every drive: C++ sensors written every step (tip marker,
  modal coordinates and rates, the drive train's), no Python in the time loop but the torque
  sample of the pre-step function; the every-step work integrals (input work, friction,
  bearing and structural dissipation) are the trapezoidal rule's discrete work, so the
  energy balance stays exact, and the energies are evaluated at the output times only, in
  numpy from the reduced matrices (:func:`_energies`, equal to Exudyn's own outputs to
  round-off, tests/test_cms.py), and so is the tip position (:func:`.shapes._tip_positions`, the
  tip-face marker's weighted sum applied to the modal coordinates: a marker sensor costs
  3-4 µs a step). It replaced a Python pre-step recorder of all coordinates (frictionless
  torque runs) and a Python energy sensor (friction, prescribed motion), with results equal
  to 1.4e-14; CPU time of a 1 s run (min of 5, 3 rounds): paper case 44 → 38.5 ms, at
  dt = 1e-4 s 199 → 184 ms, stick/slip friction 77.5 → 58 ms, spin-up 112 → 92 ms;
- the Newton relative tolerance is 1e-5 without friction (2.7 instead of 3.4 iterations per
  step, see :class:`CMSSettings`);
- the linear solver is EXUdense (≈ 20 coordinates with a dense FFRF block; −10 % against
  EigenSparse, identical results) up to 30 modes;
- the default step is 5e-4 s (accuracy table at :class:`CMSSettings`).

Cheaper still, not the default: fewer modes (at dt = 5e-4 s, 6 modes run 1.25× and 4 modes
1.6× as fast as 8, with tip errors of 0.40 % and 0.33 % against the 8-mode dt = 2.5e-5 s run;
their frequencies are in tests/test_cms.py), or dt = 1e-3 s (RTF ≈ 29, tip error 1.6 %).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ...drives import Drive
from ...params import LinkParams
from ...results import EnergyRecord, SimulationResult
from ...checks.validity import CompanionEstimate, ValidityLimits, time_step_coverage
from .basis import ModeBasis
from .settings import CMSSettings
from .stations import _sensors, _tip_positions, station_operator
from .system import HUB_COORDINATE, _HUB_MASS, CMSModel, _Body, _first_in_plane


#: up to this many modes the linear solver is EXUdense, above EigenSparse
_DENSE_MAX_MODES = 30


def run_model(model: CMSModel, params: LinkParams, settings: CMSSettings, drive: Drive,
              t_end: float):
    """Solve a model from :func:`build_model` to ``t_end``.

    Returns the :class:`flm_exu.models.exudyn_adapter.RunStatus` (its ``stats`` with the Newton
    tolerances used) and the number of valid step rows (all steps + 1, or the rows stored before a
    solver failure).
    """
    from .. import exudyn_adapter as ex

    dt = settings.dt
    rtol = settings.newton_relative_tolerance(params)
    atol = settings.newton_absolute_tolerance(params, drive, t_end)
    sim, solver_type = ex.solver_settings(
        dt, t_end, integrator=settings.integrator,
        spectral_radius=settings.spectral_radius,
        relative_tolerance=rtol, absolute_tolerance=atol,
        modified_newton=settings.newton == "modified",
        # 6 + n_modes + (rotor, tie) + 5-6 constraint coordinates: with the dense FFRF
        # block, EXUdense is faster (paper case: -10 % solve time, identical results)
        sparse=settings.n_modes > _DENSE_MAX_MODES)
    status = ex.run_dynamic(model.mbs, sim, solver_type, owner="CMSSettings",
                            drive_parts=model.drive, dt=dt)
    status.stats = dict(status.stats, relative_tolerance=rtol, absolute_tolerance=atol)
    return status, valid_rows(model, settings, t_end, status.ok)


def valid_rows(model: CMSModel, settings: CMSSettings, t_end: float, complete: bool) -> int:
    """The number of valid step rows of a solved model: all steps + 1 for a ``complete``
    run (a t_end off the step grid adds one shorter step), else the rows its sensors stored
    before the solver stopped (at least 1)."""
    from .. import exudyn_adapter as ex

    whole, last = ex.time_steps(settings.dt, t_end)  # a t_end off the grid: one shorter step
    rows = whole + (2 if last else 1)
    if not complete:    # keep the valid part of the run: the rows stored before it
        rows = max(1, ex.stored_rows(model.mbs, [*model.sensors.values(),
                                                 *model.drive.sensors.values()]))
    return rows


def _output_rows(rows: int, settings: CMSSettings, complete: bool) -> np.ndarray:
    """Step rows on the output grid (and the last step of a complete run)."""
    every = (1 if settings.output_step is None
             else max(1, int(round(settings.output_step / settings.dt))))
    pick = np.arange(0, rows, every)
    return np.append(pick, rows - 1) if complete and pick[-1] != rows - 1 else pick


def _collect(model: CMSModel, params: LinkParams, settings: CMSSettings, drive: Drive,
             status, rows: int, t_end: float | None = None) -> SimulationResult:
    """The result from the first ``rows`` stored sensor rows (steps + 1 for a full run; its
    last row at t_end, after a shorter step where t_end is off the grid; None: on it)."""
    from .. import exudyn_adapter as ex

    mbs, b, S, basis = model.mbs, model.body, model.sensors, model.basis
    t_end = (rows - 1) * settings.dt if t_end is None else t_end
    times = ex.step_times(settings.dt, t_end, rows)
    # a last shorter step: differences on the actual times (numpy's non-uniform formula)
    spacing = settings.dt if not ex.time_steps(settings.dt, t_end)[1] else times
    hist = ex.drive_histories(mbs, model.drive, rows)
    q_all = ex.sensor_data(mbs, S["q"], None, rows)
    qt_all = ex.sensor_data(mbs, S["q_t"], None, rows)
    # structural damping: work of the modal damping forces beta K q_dot, trapezoidal in q
    damping_force = model.beta * qt_all @ basis.interface.stiffnessMatrixReduced
    structural = np.concatenate([[0.0], np.cumsum(
        0.5 * np.sum((damping_force[1:] + damping_force[:-1]) * np.diff(q_all, axis=0),
                     axis=1))])
    pick = _output_rows(rows, settings, status.ok)
    # accelerations for the tip accelerometer: differences of the every-step rates
    # (second-order central; see _sensors)
    qtt = _time_derivative(qt_all, spacing)[pick]
    hub_acceleration = _time_derivative(hist["hub_rate"], spacing)[pick]
    momentum = {} if drive.prescribed else {
        k: v[pick] for k, v in ex.momentum_histories(
            _momentum(b, basis.interface, q_all, qt_all, hist["hub_rate"]),
            hist["external_torque"], times).items()}
    hist = {k: v[pick] for k, v in hist.items()}
    q, qt = q_all[pick], qt_all[pick]
    theta = hist["hub_angle"]
    tip = _tip_positions(basis, q, theta)
    frame_velocity = ex.sensor_data(mbs, model.drive.sensors["hub_t"], None, rows)[pick]
    en = _energies(b, basis.interface, q, qt, frame_velocity)
    deflection = -np.sin(theta) * tip[:, 0] + np.cos(theta) * tip[:, 1]   # frame origin: pivot
    energy = EnergyRecord(kinetic=en[:, 0] + en[:, 2] + hist["rotor_kinetic"], strain=en[:, 1],
                          joint=hist["joint_energy"],
                          dissipated=(hist["friction_dissipated"] + hist["bearing_dissipated"]
                                      + structural[pick]),
                          input_work=hist["input_work"])
    stats = dict(status.stats, dt=settings.dt, basis_source=basis.source,
                 basis_time=basis.build_time,
                 mesh_nodes=basis.n_nodes, n_modes=settings.n_modes,
                 kelvin_voigt_beta=model.beta, solve_time=status.wall_time)
    shape = station_operator(basis, params, settings)
    sensors = _sensors(shape, params, q, qt, qtt, hist["hub_rate"], hub_acceleration)
    message = status.message
    if basis.source == "built":
        message += f"; mode basis built in {basis.build_time:.2f} s"
    return SimulationResult(
        model="cms", t=times[pick], hub_angle=theta, hub_rate=hist["hub_rate"],
        rotor_angle=hist["rotor_angle"], tip_deflection=deflection,
        tip_position=tip[:, :2], hub_torque=hist["hub_torque"], energy=energy,
        success=status.ok, message=message, params=params, settings=settings,
        drive=drive.to_dict(), stats=stats, stations=shape.stations,
        deflection=q @ shape.deflection.T + shape.offset, **sensors,
        extra={"modal_coordinates": q, "tip_z": tip[:, 2],
               "applied_torque": hist["applied_torque"],
               "friction_torque": hist["friction_torque"], **momentum})


def _time_derivative(values: np.ndarray, dt) -> np.ndarray:
    """d/dt of every-step histories (rows = steps): second-order central differences inside,
    second-order one-sided at the ends (first order with 2 rows, 0 with 1); ``dt`` the step
    [s] or the rows' times (a last, shorter step)."""
    if len(values) < 2:
        return np.zeros_like(values)
    return np.gradient(values, dt, axis=0, edge_order=2 if len(values) > 2 else 1)


def _energies(b: "_Body", interface, q: np.ndarray, qt: np.ndarray,
              frame_velocity: np.ndarray) -> np.ndarray:
    """Kinetic energy of the body, its strain energy and the hub's kinetic energy at the
    given states, as columns (rows, 3).

    ``q``, ``qt`` (rows, m) modal coordinates and rates, ``frame_velocity`` (rows, 6) the frame
    node's velocities (translations, then the Rxyz angle rates; the hub rate is the last).
    What Exudyn's ``KineticEnergy`` / ``PotentialEnergy`` outputs of the two objects give,
    evaluated on all rows at once (checked against them to 1e-12, tests/test_cms.py):
    the floating body in its frame, r = x̄ + Ψq, v = ω × r + Ψq̇ with ω = θ̇ e_z (rot_x, rot_y
    and the translations are fixed), T = ½ θ̇² J(q) − θ̇ c(q)·q̇ + ½ q̇ᵀ M_ΨΨ q̇ with
    J(q) = Θ̄_zz + 2 q·(x̄̃ᵀMΨ̃)_z + qᵀ(Ψ̃ᵀMΨ̃)_zz q and c(q) = (x̄̃ᵀMΨ)_z + qᵀ(Ψ̃ᵀMΨ)_z, from the
    reduced matrices of ``ObjectFFRFreducedOrderInterface``; strain energy ½ qᵀ K q; hub
    ½ (m |v|² + J_h |ψ̇|²) (isotropic J_h).
    """
    rate = frame_velocity[:, HUB_COORDINATE]
    a = np.asarray(interface.mXRefTildePsiTilde)[2, 2::3]
    bb = np.asarray(interface.mPsiTildePsiTilde)[2::3, 2::3]
    inertia = (float(np.asarray(interface.inertiaLocal)[2, 2]) + 2.0 * q @ a
               + np.einsum("ij,jk,ik->i", q, bb, q))
    coupling = np.asarray(interface.mXRefTildePsi)[2] + q @ np.asarray(interface.mPsiTildePsi)[2::3]
    out = np.zeros((len(q), 3))
    out[:, 0] = (0.5 * rate**2 * inertia - rate * np.sum(coupling * qt, axis=1)
                 + 0.5 * np.einsum("ij,jk,ik->i", qt, np.asarray(interface.massMatrixReduced),
                                   qt))
    out[:, 1] = 0.5 * np.einsum("ij,jk,ik->i", q, np.asarray(interface.stiffnessMatrixReduced),
                                q)
    if b.hub is not None:
        v = frame_velocity
        out[:, 2] = 0.5 * (_HUB_MASS * np.sum(v[:, :3]**2, axis=1)
                           + b.hub_inertia * np.sum(v[:, 3:]**2, axis=1))
    return out


def _momentum(b: "_Body", interface, q: np.ndarray, qt: np.ndarray,
              rate: np.ndarray) -> np.ndarray:
    """Angular momentum of the body and the hub about the pivot [kg m²/s] at the given
    states: ∂T/∂θ̇ of :func:`_energies`' kinetic energy, θ̇ J(q) − c(q)·q̇ (+ J_h θ̇)."""
    a = np.asarray(interface.mXRefTildePsiTilde)[2, 2::3]
    bb = np.asarray(interface.mPsiTildePsiTilde)[2::3, 2::3]
    inertia = (float(np.asarray(interface.inertiaLocal)[2, 2]) + 2.0 * q @ a
               + np.einsum("ij,jk,ik->i", q, bb, q))
    coupling = np.asarray(interface.mXRefTildePsi)[2] + q @ np.asarray(interface.mPsiTildePsi)[2::3]
    momentum = rate * inertia - np.sum(coupling * qt, axis=1)
    if b.hub is not None:
        momentum = momentum + b.hub_inertia * rate
    return momentum


def _validity_limits(settings: CMSSettings, basis: ModeBasis, hub_rate, params: LinkParams,
                     drive: Drive, t_end: float, initial=None,
                     step_checked: bool = False) -> ValidityLimits:
    """The model's validity range, with advice that names this run's hub rate
    (``step_checked``: a step companion will compare the outputs beside the tip)."""
    from ...checks import stiffening

    def stiffening_estimate(t, tip, threshold):
        # the AMM's rule: no companion runs where the first-order estimate is far below
        # the bound (a slow hub, a stiff link: the rig's strip at 2 rad/s is 1e-4)
        from ...checks.companion import coarse_output

        start = time.perf_counter()
        # (a few samples of the rate underestimate its integral and peak: no skip then)
        first = math.inf if coarse_output(t) else stiffening.first_order(params, t, hub_rate)
        if first <= stiffening.FIRST_ORDER_SKIP * threshold:
            return CompanionEstimate(math.nan, None, time.perf_counter() - start,
                                     f"skipped: first-order estimate {first:.3g} <= "
                                     f"{stiffening.FIRST_ORDER_SKIP:g} x max_stiffening_error")
        return stiffening.estimate(params, drive, t_end, t, threshold=threshold,
                                   initial=initial, outputs=True)

    rate = np.abs(np.asarray(hub_rate, dtype=float))
    rate = rate[np.isfinite(rate)]
    omega_c = 2 * np.pi * _first_in_plane(basis)
    unvouched, exact = time_step_coverage(params, drive, step_checked)
    return ValidityLimits(
        max_deflection=settings.max_deflection,
        max_energy_residual=settings.max_energy_residual, owner="CMSSettings",
        range_advice=(f"the floating-frame body has constant reduced matrices (no geometric "
                      f"stiffening) and softens as the hub rate (max "
                      f"{float(np.max(rate, initial=0.0)):.3g} rad/s) approaches the first "
                      f"clamped frequency {omega_c:.3g} rad/s. Use the 'ancf' model or a "
                      f"gentler drive (raise CMSSettings.max_deflection only to accept the "
                      f"linear result)"),
        residual_advice=("reduce CMSSettings.dt, use spectral_radius=1 or "
                         "integrator='trapezoidal', or raise n_modes"),
        divergence_advice=("reduce CMSSettings.dt or use full Newton (newton='full'); a "
                           "diverging floating-frame body has usually left its range first "
                           "(max_deflection)"),
        max_stiffening_error=settings.max_stiffening_error,
        stiffening_estimate=stiffening_estimate,
        max_momentum_error=settings.max_momentum_error,
        momentum_advice=("tighten CMSSettings.absolute_tolerance (the Newton residual acts "
                         "as a torque), or set max_momentum_error=None to accept the drift"),
        stiffening_advice=("the floating-frame body has constant reduced matrices; use the "
                           "'ancf' model (geometrically exact) for this tip history, or set "
                           "CMSSettings.max_stiffening_error=None to accept the linear result "
                           "(hub angles stay accurate)"),
        exact=exact, unvouched={**unvouched, "root_strain": (
            "no check estimates the solid's mesh error at the clamp, where the strain is "
            "read (a wide strip bends there as a plate: 4.7 % above the beam's on the "
            "Quanser strip, tests/test_rig_outputs.py); read it from the 'ancf' or 'amm' "
            "model, whose checks estimate it")})
