r"""Time steps, their checks, Newton tolerances, solver settings and the checked run.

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

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ...drives import Drive
from ...params import LinkParams
from .drives import DriveParts, kind_of
from .system import (INTEGRATORS, _ERRORS_KEY, _FRICTION_KEY, _signals_kept, _stops, exu,
                     quiet)

__all__ = ["RunStatus", "time_steps", "step_times", "step_lengths", "suggested_step",
           "check_time_step", "phase_error", "phase_check", "torque_scale",
           "newton_absolute_tolerance", "solver_settings", "sensor_write_period",
           "default_solver_settings", "run_dynamic", "NEWTON_FORCE_FRACTION",
           "ANCF_NEWTON_FORCE_FRACTION"]

#: relative time below which two instants are the same grid point
_GRID_EPS = 1e-9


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
    f1 = kind_of(drive).phase_frequency(params, drive, t_end)   # DriveKind.phase_frequency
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
    on_grid = kind_of(drive).grid_step(limit, drive, t_end)      # DriveKind.grid_step
    return on_grid if on_grid is not None else (_round_down(limit), "")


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
    # a Feedback's sample instants and a motion's breakpoints on the grid (DriveKind.off_grid)
    b = kind_of(drive).off_grid(drive, dt, t_end, owner)
    if b is not None:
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
#: the Newton residual's impulse over a run, L t_end tol, at most this fraction of the drive's
#: ∫ G |u| dt (see newton_absolute_tolerance)
NEWTON_MOMENTUM_FRACTION = 1e-2
#: the ANCF model's fraction: 1e-3 N on the paper case (0.3 N m over 0.9 m), 10 % fewer Newton
#: iterations than 1e-3 of the scale at the same accuracy (benchmarks/bench_ancf.py)
ANCF_NEWTON_FORCE_FRACTION = 3e-3


def torque_scale(params: LinkParams, drive: Drive | None, t_end: float, dt: float) -> float:
    """The peak torque that drives a run [N m] (0 when nothing drives it).

    G |u_k| over the grid samples the solver sees, or for a prescribed motion the rigid
    system's J |θ̈| over the step grid.
    """
    peak = kind_of(drive).torque_peak(params, drive, t_end, dt)   # DriveKind.torque_peak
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

    Nor above ``NEWTON_MOMENTUM_FRACTION`` (1e-2) of the drive's impulse ∫ G|u| dt over
    L t_end, where that impulse is known before the run (a torque given in time): the
    residual acts as a spurious torque for the whole run, which the angular momentum
    balance sees and the energy balance does not (:func:`flm_exu.checks.validity.finalize`).
    """
    friction = params.friction_torque > 0 and not kind_of(drive).imposed
    scale = 0.0 if friction else torque_scale(params, drive, t_end, dt) / params.length
    tolerance = max(fraction * scale, float(floor), 1e-6)
    impulse = kind_of(drive).torque_impulse(params, drive, t_end, dt) if drive else None
    if impulse is not None and impulse > 0 and t_end > 0:
        # the residual, a force up to the tolerance at up to L from the pivot, acts as a
        # torque over the whole run: keep its impulse L t_end tol below 1e-2 of the drive's
        # (a short bang-bang on a light hub, then 4 s coasting: 1.3e-3 N drifted the hub by
        # 16 % of its travel; 5e-5 N by 0.07 %). The paper case is far inside (the cap is
        # 2e-3 N against its 1e-3 N)
        cap = NEWTON_MOMENTUM_FRACTION * impulse / (params.length * t_end)
        tolerance = min(tolerance, max(cap, float(floor), 1e-6))
    return tolerance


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
