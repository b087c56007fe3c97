"""The ANCF model's numerical settings (:class:`ANCFSettings`) and what they depend on: the
residual's round-off floor and the first flexible frequency."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ... import _checks as C
from .. import exudyn_adapter as X
from ..beam_modes import BeamProblem, solve_modes
from ...drives import Drive
from ...params import LinkParams
from ...checks.validity import ValidityLimits

__all__ = ["ANCFSettings", "residual_roundoff_floor", "SettingsTypeError"]

_INTEGRATORS = tuple(X.INTEGRATORS)
_NEWTON = ("auto", "modified", "full")
_MAX_ELEMENTS = 1024
# the aluminium link of Table I: where abs. tolerance 1e-6 N and modified Newton were measured
_EA_REF = 71e9 * 0.019 * 0.0032
# omega_1 dt above which modified Newton may accept a wrong step (measured in the rigid limit:
# E x 1e3, omega_1 dt = 2.7, fine; E x 1e4, omega_1 dt = 8.4, 3e-3 wrong without any error)
_MODIFIED_NEWTON_LIMIT = 1.0


#: the settings' wrong-type error (a TypeError and a ValueError), shared with the other models
SettingsTypeError = C.SettingsTypeError
_field = C.settings_field


@dataclass(frozen=True)
class ANCFSettings:
    """Numerical options of the ANCF model.

    Parameters
    ----------
    n_elements : int
        Number of ANCF cable elements, 1 ≤ n ≤ 1024. The default 8 puts f₁ … f₄ within
        2e-5, 1.2e-4, 5.8e-4, 2.2e-3 of the frequency equation (error ∝ h⁴), and the paper
        case's histories (ζ₁ = 0.01, step-converged, against 32 elements) within 4.5e-5 (hub
        angle) and 6.5e-4 (tip deflection) of their peaks: a fifth of the time-step error at
        the default ``dt``, so more elements buy nothing there (16 elements: 2.3e-6 and
        3.5e-5; undamped, 8 elements: 1.0e-3 and 1.5e-2, use 16 with a small dt).
    dt : float
        Fixed time step [s], > 0. Must divide a prescribed motion's breakpoints and a
        Feedback's sample time, and resolve the first flexible mode (see
        ``max_step_fraction``); t_end may be any (a t_end off the step grid ends with one
        shorter step, named in ``stats["last_step"]`` and the message: the run is the one to
        the next grid point stopped at t_end, :func:`flm_exu.models.exudyn_adapter.time_steps`); a
        torque's breakpoints may lie anywhere (the samples around them keep its impulse and first
        moment, :func:`flm_exu.models.exudyn_adapter.projected_sample`). The light hub lets the
        torque steps ring the 35–116 Hz modes, whose phase drifts by (ωΔt)²/12 per period, so the
        step sets the accuracy of the tip history. Paper case, 1 s bang-bang, 8 elements, largest
        error against 32 elements at dt = 2.5e-5 s, in % of the peak:

        ==========  ===================  ===================  ==================
        dt [s]      hub, ζ₁ = 0.01       tip, ζ₁ = 0.01       tip, undamped
        ==========  ===================  ===================  ==================
        2.5e-4      0.003                0.04                 0.6
        5e-4        0.025                0.35                 7.4
        1e-3        0.11                 1.6                  26
        ==========  ===================  ===================  ==================

        The default 5e-4 s is the largest step on the 1 ms output grid that keeps the damped
        paper case's tip within 0.5 % (the same step and accuracy as the ``cms`` model); for
        undamped or lightly damped tip histories use 2.5e-4 s or less.
    integrator : {"generalized_alpha", "trapezoidal"}
        Exudyn's generalized-α (``spectral_radius`` ρ∞) or ``TrapezoidalIndex2``
        (energy-conserving: use it when the energy balance is the point).
    spectral_radius : float or None
        ρ∞ of generalized-α, 0 ≤ ρ∞ ≤ 1 (1: no numerical dissipation). None (default):
        :meth:`resolved_spectral_radius`: 1.0 for a torque drive (with or without Coulomb
        friction), 0.8 for a prescribed hub motion.
        Measured against a converged run (16 elements, dt 5e-5 s; ``benchmarks/bench_ancf.py``
        section 4): without friction ρ∞ = 1 is as fast as 0.8 and as accurate or more (tip
        error damped 3.3e-3 against 3.5e-3 of the peak, undamped 7.0e-2 against 7.4e-2) and
        leaves a tenth of the energy residual (3e-6 against 3e-5). With stick/slip friction
        (exact stiction, :class:`flm_exu.models.exudyn_adapter.drives._CoulombFriction`) ρ∞ = 1 too:
        against 16 elements at dt 5e-5 s, ``paper_table1_full`` hub error 9.8e-4 against 1.2e-3 with
        0.8 (G = 3: 3.0e-4 against 3.1e-4), the same Newton iterations, residual 7e-7 against 6e-5;
        on 300 random friction runs (4 elements) ρ∞ = 0.8 took up to 1.3 % of the input work out of
        the balance (the stick's rate jumps excite the rotor's stiff modes), ρ∞ = 1 at most 3e-4.
    relative_tolerance : float
        Newton relative tolerance, 0 < value ≤ 1e-2. The default 1e-8 costs ~8 % more Newton
        iterations than 1e-6, but 1e-6 let a stiff link (rigid limit, E × 1e6) converge to a
        wrong solution without any error.
    absolute_tolerance : float or None
        Newton absolute tolerance on the residual [N]; None: 3e-3 of the run's force scale
        (:func:`flm_exu.models.exudyn_adapter.newton_absolute_tolerance` with
        ``ANCF_NEWTON_FORCE_FRACTION``: the peak drive torque over L; with Coulomb friction a
        fixed 1e-6), at least 1e-6 and at least ten times the residual's round-off floor
        (:func:`residual_roundoff_floor`, EA ε_mach √(Σ i²) over the n nodes). Paper case: 1e-3 N,
        3.16 Newton iterations per step against 3.49 at 1e-3 of the scale (3.3e-4 N) and 4.88 at
        1e-6 N, histories within 1.3e-5 (hub) and 7.6e-5 (tip) of their peaks of the 1e-6 N run (the
        default dt's own error is 3.3e-3 of the tip peak).
    newton : {"auto", "modified", "full"}
        Modified Newton (Jacobian reused) or full Newton. "auto" takes full Newton when
        ω₁ dt > 1, i.e. the step does not resolve the first flexible mode (only possible with
        ``max_step_fraction=None``): for such stiff links modified Newton was seen to accept a
        wrong solution without any error (rigid limit E × 1e4: 3e-3 rad off).
    output_step : float or None
        Sampling interval of the result [s]: every max(1, round(output_step/dt))-th step (the
        same 1 ms grid as the other models by default), and the run's last step, at t_end;
        None: every step.
    max_step_fraction : float or None
        dt must not exceed this fraction of the first flexible period (from the beam's
        frequency equation), 0 < value ≤ 1; None switches the check off (e.g. a rigid-limit run
        that does not mean to resolve the link's vibration).
    stick_deflection : float
        Not used (accepted, > 0, so that settings written before still load): it was the
        bristle deflection of Exudyn's friction model, which friction no longer uses; the
        stick is now exact (:class:`flm_exu.models.exudyn_adapter.drives._CoulombFriction`).
    reduced_integration : bool
        The cable's ``useReducedOrderIntegration`` (default True): axial work on 4 Gauss
        points and bending on 2 instead of 5 and 3 (the energies follow the element's own
        quadrature, :func:`gauss_points`, so the energy balance stays exact). Measured on four
        cases (damped, undamped, 0.2 kg payload, friction): 7-8 % less solve time, histories
        as accurate or more against the converged run (the reduced element is less stiff in
        bending, as the exact one is).
    max_energy_residual : float or None
        Largest |energy residual| of a valid run, as a fraction of its peak |input work|,
        0 < value ≤ 1; None switches the check off (:func:`flm_exu.checks.validity.finalize`). The
        default 0.01 is far above what the discretisation itself leaves at the defaults
        (paper case 3.3e-5: generalized-α's numerical dissipation of the high modes, the
        Newton tolerance and the O(dt²) error of the nonlinear elastic forces), so a run
        beyond it is one the step or the mesh does not resolve. Remedies: a smaller ``dt``,
        ``spectral_radius=1`` or ``integrator="trapezoidal"``, more ``n_elements``.
    n_stations : int
        Number of equally spaced stations, clamp and tip included, at which the result gives
        the link's ``deflection`` (:func:`flm_exu.results.default_stations`), 2 ≤ n ≤ 1e5;
        the cable's own Hermite interpolation between the nodes.
    max_mesh_error : float or None
        Largest estimated mesh error of the tip deflection, as a fraction of its peak,
        0 < value ≤ 10; None switches the check off. After each run a companion with half as
        many elements (2 for a 1-element mesh) runs the same case, and the tip's change d(t)
        bounds the error: e_n ≤ d/2 when the error falls at least 3-fold per halving (Hermite
        cubics fall 4-fold in the asymptotic range; a calibration set of 53 random links at
        dt 1e-4 s needed 0.53: long lightly damped runs and large deflections converge more
        slowly). An estimate beyond half the bound is confirmed against a companion of twice
        the elements at the observed rate, e = d_fine / (1 − 2^−p) (4/3 … 2 d_fine). A run
        whose estimate exceeds the bound fails from that time on, with advice to raise
        ``n_elements``: the energy balance cannot see a coarse mesh (a coarse cable is still a
        consistent conservative system). Measured d/3 against the error e from 64 elements,
        8 elements, in % of the tip peak: paper case 0.40 (e 0.07), undamped 7.7 (1.8), 0.2 kg
        payload 0.32 (0.04), 1.5 m link 2.4 (0.35), ±3 N m bang-bang 3.7 (1.3), ±10 N m 21
        (11), 8 m link 20 (15), a 0.8 mm thin strip 37 (47: before the asymptotic range the
        error falls only 3.4-fold; the check still fails the run). Cost: the companion run,
        about half the run's own (``stats["mesh_time"]``).
    mesh_indicator : bool
        Let the run's own curvature decide the mesh check where it can (default False): the
        a-posteriori indicator (:func:`flm_exu.models.ancf.checks.mesh_indicator`: the
        curvature's jumps between the elements at the nodes and at the free tip, their
        energy norm and the period error they cause over the run), times a constant
        calibrated on 221 random links (docs/calibration.md), is the tip's estimate; within
        half the bound (and of 0.1) no companion runs (``stats["mesh_note"]`` says so),
        beyond it the companion above decides as without it. It estimates the tip only: the
        root strain, the tip acceleration and the hub torque of a run it decides are not
        vouched for (on the set where it decides their mesh errors reached 0.15 and 0.37 of
        their peaks, the hub torque's on the full drive train 50 times the tip's estimate).
        Only an open loop from rest, 4 elements or more, without a rigid payload body (what
        the calibration covered); a single link (an arm runs its companion).
    max_phase_error : float or None
        Largest phase error [rad] the fixed step may leave in the first flexible mode over
        the run, 0 < value ≤ 10 (:func:`flm_exu.models.exudyn_adapter.phase_error`: the trapezoidal
        rule lengthens the period by (ω dt)²/12, and the lag grows while the mode rings); checked
        before anything is solved, with the largest valid dt in the message. The energy balance
        cannot see it (the trapezoidal rule conserves energy at any step). Default 0.1; None
        switches the check off (as ``max_step_fraction=None`` does; also for a mode above the
        output's Nyquist frequency, whose phase the samples do not show). The same check as
        ``CMSSettings.max_phase_error``.
    max_step_error : float or None
        The largest estimated error of the time step, as a fraction of the tip's peak (and
        of each other output's, which then vouches for them), 0 < value ≤ 10; None switches
        the check off. The phase rule above knows only the first mode, not what a short
        pulse or a closed loop excites, so after every run a companion runs the same case
        (under feedback the same loop) at twice the step and 0.6 of its change bounds the
        error; beyond the bound (or where twice the step cannot run) a companion at half
        the step decides at the observed rate (:mod:`flm_exu.checks.step`). Default 0.1.
        Cost: the companion, about half the run (twice it at half the step).
    step_indicator : bool
        Let the run's own tip decide the step check where it can (default False): the
        a-posteriori indicator (:func:`flm_exu.models.ancf.checks.step_indicator`: (dt²/12)
        ∫|d³w/dt³| dt over the tip's peak, the trapezoidal rule's period error summed over
        the modes the tip shows), times a constant calibrated on random links
        (docs/calibration.md), is the tip's estimate; within half the bound (and of 0.1) no
        step companion runs, beyond it they decide as without it. It estimates the tip only:
        the root strain, the tip acceleration and the hub torque of a run it decides are not
        vouched for. Only where ``mesh_indicator`` may decide (an open loop from rest, 4
        elements or more, no rigid payload body; a single link).
    max_momentum_error : float or None
        Largest hub-angle drift the angular momentum balance's residual implies, as a
        fraction of the hub's travel, 0 < value ≤ 10; None switches the check off. A free
        hub's angular momentum about the pivot changes only by the torques on it, H(t) −
        H(0) = ∫τ dt; a Newton residual left in every step acts as a torque the energy
        balance cannot see (an independent tester's short bang-bang on a light hub, then 4 s
        coasting, drifted the hub by 16 % of its travel at a tolerance of 1.3e-3 N). The
        residual, integrated over the run and divided by the rigid inertia, is the hub's
        drift; default 0.01. The default Newton tolerance keeps it far below (the paper
        case: 8e-6); the advice is a tighter ``absolute_tolerance``.
    """

    n_elements: int = 8
    dt: float = 5e-4
    integrator: str = "generalized_alpha"
    spectral_radius: float | None = None
    relative_tolerance: float = 1e-8
    absolute_tolerance: float | None = None
    newton: str = "auto"
    output_step: float | None = 1e-3
    max_step_fraction: float | None = 0.05
    stick_deflection: float = 1e-5
    max_energy_residual: float | None = 0.01
    reduced_integration: bool = True
    n_stations: int = 21
    max_mesh_error: float | None = 0.1
    mesh_indicator: bool = False
    max_phase_error: float | None = 0.1
    max_step_error: float | None = 0.1
    step_indicator: bool = False
    max_momentum_error: float | None = 0.01

    def __post_init__(self) -> None:
        owner = "ANCFSettings"

        def setv(name, check, optional=False, **limits):
            object.__setattr__(self, name, _field(check, owner, name, getattr(self, name),
                                                  optional=optional, **limits))

        setv("n_elements", C.integer, low=1, high=_MAX_ELEMENTS)
        setv("integrator", C.choice, options=_INTEGRATORS)
        setv("newton", C.choice, options=_NEWTON)
        positive = dict(low=0.0, low_open=True)
        setv("dt", C.real, unit="s", **positive)
        setv("spectral_radius", C.real, optional=True, low=0.0, high=1.0)
        setv("relative_tolerance", C.real, high=1e-2, **positive)
        setv("absolute_tolerance", C.real, optional=True, unit="N", **positive)
        setv("output_step", C.real, optional=True, unit="s", **positive)
        setv("max_step_fraction", C.real, optional=True, high=1.0, **positive)
        setv("stick_deflection", C.real, unit="rad", **positive)
        setv("max_energy_residual", C.real, optional=True, high=1.0, **positive)
        setv("reduced_integration", C.boolean)
        setv("n_stations", C.integer, low=2, high=100_000)
        setv("max_mesh_error", C.real, optional=True, high=10.0, **positive)
        setv("mesh_indicator", C.boolean)
        setv("step_indicator", C.boolean)
        setv("max_phase_error", C.real, optional=True, high=10.0, **positive)
        setv("max_step_error", C.real, optional=True, high=10.0, **positive)
        setv("max_momentum_error", C.real, optional=True, high=10.0, **positive)

    def validity_limits(self) -> ValidityLimits:
        """The validity range every run of this model is checked against (no deflection
        limit: the element is geometrically exact)."""
        return ValidityLimits(
            max_deflection=None, max_energy_residual=self.max_energy_residual,
            owner="ANCFSettings", range_advice="",
            residual_advice=("reduce ANCFSettings.dt, use spectral_radius=1 or "
                             "integrator='trapezoidal' (generalized-alpha with rho < 1 "
                             "dissipates the high modes numerically), or raise n_elements"),
            divergence_advice=("reduce ANCFSettings.dt, use full Newton (newton='full'), or "
                               "raise n_elements (Newton may fail on a strongly bent link "
                               "that the mesh resolves too coarsely); a drive this strong "
                               "may be beyond the link's strength"),
            max_momentum_error=self.max_momentum_error,
            momentum_advice=("tighten ANCFSettings.absolute_tolerance (the Newton residual "
                             "acts as a torque; e.g. a tenth of stats['absolute_tolerance']), "
                             "or set max_momentum_error=None to accept the drift"))

    def newton_tolerance(self, params: LinkParams, drive: Drive | None, t_end: float) -> float:
        """The absolute Newton tolerance used for a run of ``params`` under ``drive`` [N]."""
        if self.absolute_tolerance is not None:
            return float(self.absolute_tolerance)
        floor = residual_roundoff_floor(params, self.n_elements)
        return X.newton_absolute_tolerance(params, drive, t_end, self.dt, floor=10.0 * floor,
                                           fraction=X.ANCF_NEWTON_FORCE_FRACTION)

    def resolved_spectral_radius(self, params: LinkParams, drive: Drive | None = None
                                 ) -> float:
        """``spectral_radius``, or when None: 1.0 (no numerical dissipation) for a torque
        drive (with or without Coulomb friction), 0.8 for a prescribed hub motion
        (``drive.prescribed``).

        A prescribed motion is an index-3 constraint whose multiplier (the drive torque) is
        the integrator's least damped variable: with ρ∞ = 1 Kane's spin-up beam (8 m, 8
        elements, dt 1e-2 s) lost its energy balance at t = 10.5 s (residual 177 times the
        input work); with 0.8 (or 0.9) it succeeds, 0.11 % of the peak from the converged
        reference. On the paper link's spin-up the cost of 0.8 is nil (tip error 2.32e-4
        against 2.30e-4 of the peak at ρ∞ = 1, against dt/4).
        """
        if self.spectral_radius is not None:
            return self.spectral_radius
        if drive is not None and drive.prescribed:
            return 0.8
        return 1.0

    def modified_newton(self, params: LinkParams) -> bool:
        """Whether modified Newton is used for ``params``."""
        if self.newton != "auto":
            return self.newton == "modified"
        return 2.0 * math.pi * _first_frequency(params) * self.dt <= _MODIFIED_NEWTON_LIMIT


def residual_roundoff_floor(params: LinkParams, n_elements: int) -> float:
    """Round-off floor of the Newton residual's L2 norm for a link of ``n_elements`` [N].

    The cable elements compute the axial strain from the nodes' absolute positions (reference
    + displacement): at node i, a distance i·l_e from the hub, the positions carry a round-off
    of ε_mach i l_e, so the strain, a difference over l_e, carries ε_mach i and the nodal
    axial force EA ε_mach i, whatever the length, the density or the step. Over the n nodes
    the residual's L2 norm is then EA ε_mach √(Σ i²) = EA ε_mach √(n (n+1) (2n+1) / 6).

    Measured (the plateau Newton reaches on a link at rest with no input, full Newton, no
    tolerance; L = 1…20 m, n = 4…16, EA = 2.8e7…7.1e8 N, ρ = 271…27100 kg/m³, dt = 1e-4…2e-3
    s): 0.2 to 2.7 times this value (the 9 m aluminium link of 0.1 m square section at 8
    elements: 2.4e-6 to 3.6e-6 N against 2.06e-6), independent of ρ and L at fixed n. The
    rule used before, EA ε_mach n / L, fell below it for long links (1.4e-7 here, so its
    tenfold 1.4e-6 N was under the plateau: Newton never converged at rest).
    """
    n = int(n_elements)
    return params.axial_stiffness * np.finfo(float).eps * math.sqrt(n * (n + 1) * (2 * n + 1) / 6)


@lru_cache(maxsize=64)
def _first_frequency(params: LinkParams) -> float:
    """First flexible frequency of the beam on the hub (frequency equation) [Hz]."""
    return float(solve_modes(BeamProblem.from_params(params, "hub"), 1).frequency_hz[0])
