r"""Assumed-modes Euler–Lagrange model of the flexible link (``"amm"``).

Coordinates
-----------
With a joint spring: q = [φ, θ, δ₁ … δₙ], φ the gearbox output angle of the rotor (the rotor
itself turns by α = G φ), θ the hub angle and δᵢ the modal coordinates of the deflection
v(x, t) = Σ vᵢ(x) δᵢ(t) in the frame clamped to the hub (v(0) = v'(0) = 0). With a rigid joint
φ ≡ θ and q = [θ, δ₁ … δₙ].

Energies (the paper's eqs. (2)–(7) with the ½ and the integral restored)
------------------------------------------------------------------------
A point at x of the link moves with velocity (−v θ̇, v̇ + x θ̇) in the hub frame, so

    T_link = ½ ∫ ρA [(x² + v²) θ̇² + v̇² + 2 x θ̇ v̇] dx,
    T_payload = ½ m_p [(L² + v_L²) θ̇² + v̇_L² + 2 L θ̇ v̇_L] + ½ J_p (θ̇ + v̇'_L)²,
    T_hub = ½ I_h θ̇²,   T_rotor = ½ I_r α̇² = ½ G² I_r φ̇²,
    V = ½ ∫ EI v''² dx + ½ K_s (φ − θ)².

With the modal integrals of :mod:`flm_exu.models.beam_modes` (mass M, centrifugal mass M̃, coupling b,
stiffness K) T = ½ (I₀ + δᵀM̃δ) θ̇² + θ̇ bᵀδ̇ + ½ δ̇ᵀMδ̇ + ½ G²I_r φ̇², and Lagrange's equations are

    G² I_r φ̈ = G (u + T_f − c_b α̇) − K_s (φ − θ)
    (I₀ + δᵀM̃δ) θ̈ + bᵀδ̈ + 2 θ̇ δᵀM̃δ̇ = K_s (φ − θ)
    b θ̈ + M δ̈ − θ̇² M̃ δ + K δ + β K δ̇ = 0

(rigid joint: the first two rows add up, with G² I_r in I₀). β K δ̇ is Kelvin–Voigt damping,
½ β ∫ EI v̇''² dx as dissipation function, β = 2ζ₁/ω₁ so that the first flexible mode has the
damping ratio ζ₁ (every mode i then has ζᵢ = β ωᵢ / 2).

Geometric (centrifugal) stiffening, off by default as in the paper: the axial foreshortening
u_f(x) = −½ ∫₀ˣ v'² ds of a point turning at θ̇ lowers its kinetic energy by ½ θ̇² δᵀK_gδ with
K_g = ∫ N(x) vᵢ' vⱼ' dx, N(x) = ρA (L² − x²)/2 + m_p L. Kept to second order in δ, this is the
replacement M̃ → M̃ − K_g in T above: the δ equation gains the stiffening force +θ̇² K_g δ and the
energy stays consistent (the kinetic energy reported includes the correction).

Mode shapes
-----------
``shapes="hub"``: vᵢ = wᵢ − x wᵢ'(0) with wᵢ the eigenmodes of the beam clamped to the
hub (hub, rotor and joint spring, payload in the boundary conditions). Together with θ (and φ)
they span the first n+1 exact eigenmodes of the linear system, so the linearised AMM reproduces
the frequency equation's first n frequencies exactly. ``shapes="clamped"``: the clamped-free
modes with the payload; a Ritz basis whose frequencies converge from above as n grows, and the
exact modes when the hub is a constraint. ``shapes="auto"`` (default) takes the hub modes for a
torque drive and the clamped modes for a prescribed hub motion: a kinematically driven hub is
a constraint, and the hub modes of a light hub have nearly zero curvature at the root, where
the bending moment is largest (Kane, Ryan & Banerjee's spin-up beam: 31 % low in the peak tip
deflection with 2 hub modes, 0.05 % off a converged ANCF beam with 2 clamped modes).

Validity
--------
The model is linear in the deformation (to second order with stiffening). Every result goes
through :func:`flm_exu.checks.validity.finalize`: a tip deflection beyond ``max_deflection`` · L
(default 0.15 L), a non-finite state, or an energy residual beyond ``max_energy_residual``
(default 1 % of the peak input work) marks it failed, keeps the part before the event, and says
what to change (``geometric_stiffening``, the ``ancf`` model, the step).

Friction (the paper's eq. (9), at the rotor bearing)
----------------------------------------------------
Coulomb friction with stiction is resolved as a switched (hybrid) system, not regularised:
while the rotor slips, T_f = −T_s sign(α̇); when α̇ crosses zero, the step is cut at the
crossing (located on the integrator's own solution by a secant/bisection search to 1e-13 s)
and the rotor sticks if the torque needed to hold it is within ±T_s. While it sticks, α̇ = 0 is
imposed exactly, the holding torque follows from the rotor's equation, and the stick ends at
the located instant where it reaches T_s. So a link at rest stays exactly at rest under
|u| < T_s, and the only error of the friction model is that of the integrator itself: the
switching instants are located on the numerical solution to round-off, which keeps RK4's
fourth order and the adaptive integrator's tolerance (no smoothing error, no chattering).

Integrators
-----------
``"rk4"``: fixed-step classical Runge–Kutta as in the paper, compiled with numba (the kernel
without friction is separate from the stick/slip one, so a run without friction never
compiles the switching logic). Steps end exactly on every output time and every breakpoint
of the drive. The automatic step
(:func:`step_size`) is the smallest of the stability step ``step_safety / max|λ|`` (λ the
eigenvalues of the linearised damped system; RK4 is stable up to |hλ| ≈ 2.8), an accuracy step
that holds RK4's phase error ωτ (hω)⁴/120 of every oscillating mode below ``max_phase_error``
over its ringing time τ, and the output step; if the run's energy residual still exceeds a
tenth of ``max_energy_residual`` (nonlinear transients the spectrum at rest does not show),
the step is halved and the run repeated (at most 4 times; a run whose residual is below
that, as the paper case's is, runs once). ``"adaptive"``:
``scipy.integrate.solve_ivp`` (DOP853 by default) with the switching instants as terminal
events. The dissipated energy and the input work are integrated as extra states by the same
integrator, so the energy balance measures the integrator's error alone.

Under a :class:`~flm_exu.drives.Feedback` drive the RK4 steps end at every sample instant.
A :class:`flm_exu.control.LinearController` (PD, LQR, LQG, any discrete linear law on outputs
linear in the state) runs inside the compiled sample loop, at about the cost of a plain
torque; any other controller is called from Python once a sample (~4 µs a call, several
times the RK4 work between two samples of the paper case). Both give the same history.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields, replace
from functools import cached_property, lru_cache, wraps

import numpy as np
from numba import njit
from scipy.linalg import eigh, eigvals

from ... import _oneoff
from ..._checks import boolean, choice, integer, real
from ..beam_modes import BeamProblem, kelvin_voigt_coefficient, modal_integrals, solve_modes
from ...drives import Drive, PrescribedMotion, TorqueDrive
from ...params import LinkParams
from ...results import EnergyRecord, SimulationResult
from ...checks.validity import (CompanionCheck, CompanionEstimate, ValidityLimits, compare_tips,
                       finalize, finite_length)

_oneoff.watch_numba()   # the kernels' compilation is a one-off cost (result.setup_time)

__all__ = ["AMMSettings", "AMMSystem", "simulate", "natural_frequencies", "memory_estimate",
           "step_size", "mode_shapes"]

_SHAPES = ("auto", "hub", "clamped")
_INTEGRATORS = ("rk4", "adaptive")
_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
_MAX_MODES = 40
#: smallest rtol solve_ivp uses as given (100 machine epsilons)
_MIN_RTOL = 100 * float(np.finfo(float).eps)
#: halvings of the automatic RK4 step allowed when a run's energy residual shows an error
#: the a-priori step rule did not foresee (each halving cuts RK4's error ~16 x)
_MAX_REFINEMENTS = 4
#: the automatic step is refined until the residual is below this fraction of
#: ``max_energy_residual``, so that an accepted run passes the validity check with margin
_REFINE_TARGET = 0.1
#: steps of the prescribed-motion RK4 integrated per compiled call (bounds its scratch arrays)
_CHUNK_STEPS = 1 << 15
#: most RK4 steps one run may take; a run that needs more is refused before it starts. 1e8
#: steps take ~12 s with the default 2 modes (0.12 µs per step measured on the paper case,
#: dt = 1e-6 s) and grow ~ n_modes² per step (minutes to hours with many modes); it also
#: keeps every step count an exact integer and every step well above the rounding of t
#: (t_end/1e8 ≫ 2.2e-16 t_end: a step below it would not advance the time)
_MAX_STEPS = 10**8
#: a diverging run overflows to inf/nan (in solve_ivp, in the outputs' assembly, and in the
#: kernels run uncompiled under NUMBA_DISABLE_JIT) before :func:`flm_exu.checks.validity.finalize`
#: cuts it to its finite part and says so: no RuntimeWarning for what the result reports
def _divergence_quiet(fn):
    """``fn`` under ``np.errstate(over="ignore", invalid="ignore")`` (a fresh one per call:
    the companion's run nests inside the stiffening estimate)."""
    @wraps(fn)
    def quiet(*args, **kwargs):
        with np.errstate(over="ignore", invalid="ignore"):
            return fn(*args, **kwargs)
    return quiet


@dataclass(frozen=True)
class AMMSettings:
    """Numerical options of the assumed-modes model.

    Parameters
    ----------
    n_modes : int
        Number of flexible modes n, 1 ≤ n ≤ 40 (the paper: 2).
    shapes : {"auto", "hub", "clamped"}
        Mode shapes: ``"hub"``, eigenmodes of the beam on the free hub (exact frequencies of the
        torque-driven system); ``"clamped"``, clamped-free modes with the payload (the exact
        basis when the hub is a constraint); ``"auto"`` (default): ``"hub"`` for torque drives,
        ``"clamped"`` for prescribed hub motions. Under a prescribed motion the hub modes of a
        light hub have almost no curvature at the root, where the bending moment is largest
        (Kane, Ryan & Banerjee's spin-up beam: peak tip deflection 31 % low with 2 hub modes,
        0.05 % off the converged ANCF beam with 2 clamped modes). The basis used is in
        ``result.stats["shapes"]``.
    geometric_stiffening : bool
        Include the centrifugal stiffening of the modes (see the module docstring).
    integrator : {"rk4", "adaptive"}
        Fixed-step RK4 (compiled) or scipy's adaptive ``solve_ivp``.
    dt : float or None
        RK4 step [s], > 0. None (default) chooses it automatically (:func:`step_size`): the
        smallest of the stability step ``step_safety / max|λ|``, the accuracy step that keeps
        the phase error of every retained mode below ``max_phase_error``, and the output step;
        then, if the run's energy residual still exceeds a tenth of ``max_energy_residual``
        (fast transients of the nonlinear terms that the spectrum at rest does not show), the
        step is halved and the run repeated, up to 4 times. A given dt is used as it is; it must
        be within RK4's stability limit for the highest retained mode, and a run whose residual
        then exceeds ``max_energy_residual`` is reported as failed.
    step_safety : float
        |h λ_max| of the automatic RK4 step, 0 < value ≤ 2 (stability ends near 2.8).
    max_phase_error : float
        Largest phase error [rad] the automatic RK4 step may give any retained, oscillating
        mode over its ringing time, 0 < value ≤ 1. RK4 turns a mode of angular frequency ω by
        z − z⁵/120 + O(z⁷) per step instead of z = hω, so the phase error accumulated over
        the time τ is ωτ · z⁴/120; τ = min(t_end, 1/(ζω)), the mode's amplitude decay time.
        The bound gives h ≤ (120 ε / (ω τ))^(1/4) / ω, for the modes below the output
        grid's Nyquist frequency π/output_step (see :func:`step_size`). The default 0.01 rad leaves the paper
        case at the 1 ms output step (its 35 Hz mode, ζ = 0.026, accumulates 8e-4 rad).
    output_step : float
        Sampling interval of the result [s], 0 < value < inf.
    method : str
        ``solve_ivp`` method for the adaptive integrator (RK45, RK23, DOP853, Radau, BDF,
        LSODA).
    rtol, atol : float
        Tolerances of the adaptive integrator, 100 eps = 2.22e-14 ≤ rtol ≤ 1e-2 (the
        smallest ``solve_ivp`` honours), 0 < atol ≤ 1 (atol on states in rad, rad/s, J).
    max_events : int
        Most stick/slip switches allowed in one run before it is reported as failed, ≥ 1.
    max_deflection : float or None
        Largest tip deflection of a valid run, as a fraction of the link length L, 0 < value
        ≤ 1; None switches the range check off. The model is linear in the deformation: for a
        cantilever under a tip load the linear tip deflection exceeds the elastica's by 0.26 %
        at w/L = 0.05, 1.0 % at w/L = 0.1, 4 % at 0.2 and 9 % at 0.3 (shooting solution of the
        inextensible elastica, θ'' = −(PL²/EI) cos θ; the foreshortening is 0.6 % of L at
        w/L = 0.1). The default 0.15 (about 2 %, growing as (w/L)²) is the same bound as the
        ``cms`` model's, the other linear-in-deformation model: one criterion for the same
        physics. The dynamic error of the missing stiffening is checked separately
        (``max_stiffening_error``).
    max_energy_residual : float
        Largest |energy residual| of a valid run, as a fraction of its peak |input work|,
        0 < value ≤ 1 (default 0.01). The residual is the integrator's error alone (the
        dissipated energy and input work are integrated with the state).
    n_stations : int
        Stations along the link at which ``result.deflection`` is given, ≥ 2 (default 21,
        equally spaced from the clamp to the tip: :func:`flm_exu.results.default_stations`).
    max_stiffening_error : float or None
        Largest estimated tip-deflection error from the centrifugal stiffening a run without
        ``geometric_stiffening`` lacks, as a fraction of the tip peak, 0 < value ≤ 1; None
        switches the check off (it never runs with ``geometric_stiffening=True``). The
        estimate (:mod:`flm_exu.checks.stiffening`) is max|w − w_s| / max|w_s|, w this run's tip and
        w_s the same run with the stiffening (same modes, step and grid; with more than 4
        modes, the 4-mode pair of :func:`flm_exu.checks.stiffening.estimate`). Table I link, the
        paper's bang-bang: L = 0.5 m 0.25 (fails; with the stiffening 0.7 % off the converged
        ANCF), payload 0.2 kg 0.28 (fails), the paper's 0.9 m 0.042 (passes). The companion
        is skipped when the first-order estimate κ (ω₁ ∫θ̇² dt + max θ̇²) is below a fifth of
        the bound (κ the largest eigenvalue of K⁻¹K_g, ω₁ the modes' first frequency with the
        hub held; measured 1.0 … 5.5 x the companion's value on the cases above, 0.8 x with
        a 1.5 m link): the stiffening cannot matter there. ``stats["stiffening_error"]``
        (None when skipped) and ``stats["stiffening_time"]`` record it.
    max_truncation_error : float or None
        Largest estimated tip-deflection error of the mode truncation, as a fraction of the
        tip's peak, 0 < value ≤ 10; None switches the check off. A companion with twice the
        modes up to 4, then 4 more (at most 40; the same basis kind, stiffening and drive, on
        the run's grid with the run's step or its own stability limit) runs the case, and
        e_n ≤ 4d/3 with d its tip's change (for an error that falls at least 4-fold with the
        added modes). Measured against 24 stiffened modes,
        2 modes: the paper case 0.060 (estimate 0.080, passes), a 2 m link 0.21 (0.25, fails:
        its hub angle was 22 % off as a success); 4 modes 8e-4 and 0.055. The default 2
        modes are the paper's: the check says where they stop being enough.
        ``stats["truncation_error"]`` and ``stats["truncation_time"]`` record it.
    """

    n_modes: int = 2
    shapes: str = "auto"
    geometric_stiffening: bool = False
    integrator: str = "rk4"
    dt: float | None = None
    step_safety: float = 0.5
    max_phase_error: float = 0.01
    output_step: float = 1e-3
    method: str = "DOP853"
    rtol: float = 1e-9
    atol: float = 1e-12
    max_events: int = 100_000
    max_deflection: float | None = 0.15
    max_energy_residual: float = 0.01
    max_stiffening_error: float | None = 0.1
    n_stations: int = 21
    max_truncation_error: float | None = 0.1

    def __post_init__(self) -> None:
        # the class defaults themselves are valid: the registry builds AMMSettings() for
        # every default run, and checking them again cost 5 µs of a 0.4 ms run
        if all(getattr(self, name) is value for name, value in _DEFAULT_SETTINGS):
            return
        owner = "AMMSettings"
        setv = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        setv("n_modes", integer(owner, "n_modes", self.n_modes, low=1, high=_MAX_MODES))
        setv("shapes", choice(owner, "shapes", self.shapes, _SHAPES))
        setv("geometric_stiffening", boolean(owner, "geometric_stiffening",
                                             self.geometric_stiffening))
        setv("integrator", choice(owner, "integrator", self.integrator, _INTEGRATORS))
        if self.dt is not None:
            setv("dt", real(owner, "dt", self.dt, low=0.0, low_open=True, unit="s"))
        setv("step_safety", real(owner, "step_safety", self.step_safety, low=0.0,
                                 low_open=True, high=2.0))
        setv("max_phase_error", real(owner, "max_phase_error", self.max_phase_error, low=0.0,
                                     low_open=True, high=1.0, unit="rad"))
        setv("output_step", real(owner, "output_step", self.output_step, low=0.0,
                                 low_open=True, unit="s"))
        setv("method", choice(owner, "method", self.method, _METHODS))
        # solve_ivp replaces an rtol below 100 eps by 100 eps (with a warning): the run would
        # not be what was asked
        setv("rtol", real(owner, "rtol", self.rtol, low=_MIN_RTOL, high=1e-2))
        setv("atol", real(owner, "atol", self.atol, low=0.0, low_open=True, high=1.0))
        setv("max_events", integer(owner, "max_events", self.max_events, low=1))
        if self.max_deflection is not None:
            setv("max_deflection", real(owner, "max_deflection", self.max_deflection,
                                        low=0.0, low_open=True, high=1.0))
        setv("max_energy_residual", real(owner, "max_energy_residual",
                                         self.max_energy_residual, low=0.0, low_open=True,
                                         high=1.0))
        setv("n_stations", integer(owner, "n_stations", self.n_stations, low=2,
                                   high=100_000))
        if self.max_stiffening_error is not None:
            setv("max_stiffening_error", real(owner, "max_stiffening_error",
                                              self.max_stiffening_error, low=0.0,
                                              low_open=True, high=1.0))
        if self.max_truncation_error is not None:
            setv("max_truncation_error", real(owner, "max_truncation_error",
                                              self.max_truncation_error, low=0.0,
                                              low_open=True, high=10.0))


#: (field, default) of AMMSettings: an instance holding exactly these objects needs no checks
_DEFAULT_SETTINGS = tuple((f.name, f.default) for f in fields(AMMSettings))


# ------------------------------------------------------------------------------------------
# The model's matrices
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AMMSystem:
    """Constant matrices of the AMM equations for one parameter set and mode basis.

    Attributes
    ----------
    mass, mass_centrifugal, coupling, stiffness, damping : ndarray
        M [kg], M̃ (− K_g with stiffening) [kg], b [kg m], K [N/m], βK [N s/m] of the modal
        coordinates (modal units: v in m per unit δ).
    shapes : str
        The mode basis, "hub" or "clamped".
    geometric_stiffness : ndarray
        K_g [kg] (per unit θ̇²), whether or not it is included in M̃.
    hub_side_inertia : float
        I₀ = I_h + link + payload inertia about the pivot (+ G² I_r for a rigid joint) [kg m²].
    hub_own_inertia : float
        I₀ − bᵀM⁻¹b, the hub angle's inertia with the modes held [kg m²] (0: no free hub).
    link_inertia : float
        Link and payload inertia about the pivot, ρAL³/3 + m_p L² + J_p [kg m²].
    rotor_inertia : float
        G² I_r [kg m²], the rotor's inertia at the gearbox output.
    tip_value : ndarray
        vᵢ(L), to get the tip deflection [m per unit δ].
    modes : BeamModes or None
        The basis' mode shapes (:mod:`flm_exu.models.beam_modes`), for the link's shape and strain.
    tip_slope : ndarray or None
        vᵢ'(L) [1 per unit δ], the slope of the link at the tip.
    """

    params: LinkParams
    settings: AMMSettings
    shapes: str
    mass: np.ndarray
    mass_centrifugal: np.ndarray
    coupling: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    geometric_stiffness: np.ndarray
    hub_side_inertia: float
    hub_own_inertia: float
    link_inertia: float
    rotor_inertia: float
    tip_value: np.ndarray
    modes: object = None
    tip_slope: np.ndarray | None = None

    @property
    def has_rotor(self) -> bool:
        return not self.params.rigid_joint

    @property
    def n_coordinates(self) -> int:
        return self.mass.shape[0] + (2 if self.has_rotor else 1)

    def linear_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mass, damping and stiffness matrices linearised about rest (no friction)."""
        n, p = self.mass.shape[0], self.params
        h = 1 if self.has_rotor else 0
        size = n + h + 1
        M, C, K = np.zeros((size, size)), np.zeros((size, size)), np.zeros((size, size))
        M[h, h] = self.hub_side_inertia
        M[h, h + 1:] = M[h + 1:, h] = self.coupling
        M[h + 1:, h + 1:] = self.mass
        K[h + 1:, h + 1:] = self.stiffness
        C[h + 1:, h + 1:] = self.damping
        C[0, 0] += p.gear_ratio**2 * p.bearing_damping
        if self.has_rotor:
            M[0, 0] = self.rotor_inertia
            K[:2, :2] += p.joint_stiffness * np.array([[1.0, -1.0], [-1.0, 1.0]])
        return M, C, K

    @cached_property
    def kernel_arrays(self) -> tuple[np.ndarray, ...]:
        """Arguments of the compiled kernels: (M̃, K, βK, M⁻¹, g = M⁻¹b, b, consts).

        consts = (I₀, G²I_r, K_s, G, c_b, T_s, has_rotor, bᵀg). Flat arrays, contiguous.
        """
        inverse = np.linalg.inv(self.mass)
        inverse = 0.5 * (inverse + inverse.T)
        g = inverse @ self.coupling
        p = self.params
        consts = np.array([self.hub_side_inertia, self.rotor_inertia, p.joint_stiffness or 0.0,
                           p.gear_ratio, p.bearing_damping, p.friction_torque,
                           1.0 if self.has_rotor else 0.0, self.coupling @ g])
        return tuple(np.ascontiguousarray(a, dtype=float) for a in (
            self.mass_centrifugal, self.stiffness, self.damping, inverse, g, self.coupling,
            consts))

    @cached_property
    def root_curvature(self) -> np.ndarray:
        """vᵢ''(0), the curvature at the clamp per unit δ [1/m per unit δ]."""
        return np.ascontiguousarray(self.modes.frame_shape(0.0, 2)[:, 0])

    def station_shapes(self, n_stations: int) -> tuple[np.ndarray, np.ndarray]:
        """(stations (n_x,) [m], hub-frame shapes vᵢ at them (n, n_x)), remembered per n_x.

        The clamp's column is exactly 0 and the tip's is ``tip_value``, so that
        ``deflection``'s first column is 0 and its last is ``tip_deflection``.
        """
        memo = self._station_memo
        if n_stations not in memo:
            from ...results import default_stations

            x = default_stations(self.params.length, n_stations)
            shapes = self.modes.frame_shape(x)
            shapes[:, 0] = 0.0
            shapes[:, -1] = self.tip_value
            memo[n_stations] = (x, np.ascontiguousarray(shapes))
        return memo[n_stations]

    @cached_property
    def _station_memo(self) -> dict:
        return {}

    @cached_property
    def step_memo(self) -> dict:
        """RK4 steps already chosen for this system, by end time (see ``_step_memo``)."""
        return {}

    @cached_property
    def max_eigenvalue_modulus(self) -> float:
        """max |λ| of the linearised damped system with a free hub [1/s]."""
        return float(np.max(np.abs(self.eigenvalues())))

    @cached_property
    def first_clamped_omega(self) -> float:
        """First clamped-free angular frequency of the link with its payload [rad/s]."""
        p = self.params
        return float(solve_modes(BeamProblem(
            length=p.length, bending_stiffness=p.bending_stiffness,
            mass_per_length=p.mass_per_length, root="clamped", tip_mass=p.payload_mass,
            tip_inertia=p.payload_inertia), 1).omega[0])

    @cached_property
    def stiffened_companion(self) -> "AMMSystem":
        """This system with ``geometric_stiffening=True`` (and the range and stiffening checks
        off): the companion of the stiffening check, built once per system."""
        from ...checks.stiffening import companion_settings

        # the stiffening changes M̃ alone (M̃ − K_g): no second solve of the mode shapes
        settings = companion_settings(self.settings, geometric_stiffening=True)
        if self.settings.geometric_stiffening:
            return replace(self, settings=settings)
        return replace(self, settings=settings,
                       mass_centrifugal=self.mass_centrifugal - self.geometric_stiffness)

    @cached_property
    def stiffening_sensitivity(self) -> tuple[float, float]:
        """(κ, ω₁): the largest eigenvalue of K⁻¹K_g [s²] (the relative change of a modal
        stiffness per unit θ̇², from the centrifugal stiffening) and the first frequency of
        the modes with the hub held, √min eig(M⁻¹K) [rad/s]."""
        kappa = float(eigh(self.geometric_stiffness, self.stiffness, eigvals_only=True)[-1])
        omega = float(np.sqrt(max(eigh(self.stiffness, self.mass, eigvals_only=True)[0], 0.0)))
        return max(kappa, 0.0), omega

    @cached_property
    def _free_hub_eigenvalues(self) -> np.ndarray:
        return self._eigenvalues(False, 0.0)

    def eigenvalues(self, prescribed: bool = False, rate: float = 0.0) -> np.ndarray:
        """Eigenvalues λ of the linearised damped system [1/s].

        Parameters
        ----------
        prescribed : bool
            False: the free hub about rest (all coordinates). True: the modes alone under a
            prescribed hub turning steadily at ``rate``, M δ̈ + βK δ̇ + (K − rate² M̃) δ = 0
            (M̃ includes −K_g with stiffening: the spin softens, or stiffens, the modes).
        rate : float
            Hub rate [rad/s] of the prescribed case.
        """
        if not prescribed:
            return self._free_hub_eigenvalues.copy()
        return self._eigenvalues(prescribed, rate)

    def _eigenvalues(self, prescribed: bool, rate: float) -> np.ndarray:
        if prescribed:
            M, C = self.mass, self.damping
            K = self.stiffness - rate**2 * self.mass_centrifugal
        else:
            M, C, K = self.linear_matrices()
        size = M.shape[0]
        A = np.zeros((2 * size, 2 * size))
        A[:size, size:] = np.eye(size)
        A[size:, :size] = -np.linalg.solve(M, K)
        A[size:, size:] = -np.linalg.solve(M, C)
        return eigvals(A)


def resolve_shapes(settings: AMMSettings, prescribed: bool) -> str:
    """The mode basis a run uses: ``settings.shapes``, with "auto" resolved.

    "auto" is the free-hub basis for a torque drive (the hub is a degree of freedom, and its
    eigenmodes give the exact frequencies) and the clamped basis for a prescribed hub motion
    (the hub is a constraint: the exact modes of the constrained link are clamped-free).
    """
    if settings.shapes != "auto":
        return settings.shapes
    return "clamped" if prescribed else "hub"


@lru_cache(maxsize=64)
def build_system(params: LinkParams, settings: AMMSettings,
                 shapes: str | None = None) -> AMMSystem:
    """Mode shapes and modal integrals for ``params`` (cached: all arguments are frozen).

    ``shapes`` is the resolved basis ("hub" or "clamped"); None resolves ``settings.shapes``
    for a torque drive.
    """
    p = params
    shapes = resolve_shapes(settings, False) if shapes is None else shapes
    if shapes == "hub":
        problem = BeamProblem.from_params(p, root="hub")
    else:
        problem = BeamProblem(length=p.length, bending_stiffness=p.bending_stiffness,
                              mass_per_length=p.mass_per_length, root="clamped",
                              tip_mass=p.payload_mass, tip_inertia=p.payload_inertia)
    modes = solve_modes(problem, settings.n_modes)
    integrals = modal_integrals(modes)
    centrifugal = integrals.mass_centrifugal
    if settings.geometric_stiffening:
        centrifugal = centrifugal - integrals.geometric_stiffness
    if p.damping_ratio == 0.0:
        beta = 0.0
    elif shapes == "hub":
        # kelvin_voigt_coefficient's 2 ζ₁/ω₁ on the hub problem just solved (solving it
        # again took half of the set-up time of a new parameter set)
        beta = 2.0 * float(p.damping_ratio) / float(modes.omega[0])
    else:
        beta = kelvin_voigt_coefficient(p)
    inertia = p.hub_inertia + integrals.link_inertia
    if p.rigid_joint:
        inertia += p.reflected_rotor_inertia
    # the hub angle's own inertia once the modes are accounted for: zero for a massless hub,
    # where θ would be a constraint rather than a degree of freedom (checked for torque drives)
    try:
        schur = inertia - integrals.coupling @ np.linalg.solve(integrals.mass,
                                                               integrals.coupling)
    except np.linalg.LinAlgError:
        # the modal mass matrix is singular to double precision: a payload so heavy that the
        # link's own mass is lost to rounding beside it
        payload = _payload_blame(p)
        raise ValueError(
            f"{payload or 'LinkParams'} leaves the amm model's modal mass matrix singular to "
            f"double precision (link_mass = {p.link_mass:g} kg is lost to rounding); keep "
            f"payload_mass below 1e12 x link_mass (the rounding grows as 2.2e-16 x the "
            f"ratio)") from None
    return AMMSystem(params=p, settings=settings, shapes=shapes, mass=integrals.mass,
                     mass_centrifugal=centrifugal, coupling=integrals.coupling,
                     stiffness=integrals.stiffness, damping=beta * integrals.stiffness,
                     geometric_stiffness=integrals.geometric_stiffness,
                     hub_side_inertia=inertia, hub_own_inertia=float(schur),
                     link_inertia=integrals.link_inertia,
                     rotor_inertia=p.reflected_rotor_inertia,
                     tip_value=integrals.tip_value, modes=modes,
                     tip_slope=integrals.tip_slope)


def _require_free_hub(system: AMMSystem) -> None:
    """A torque-driven (free) hub needs inertia of its own in the modal basis."""
    p = system.params
    if not system.hub_own_inertia > 1e-9 * system.hub_side_inertia:
        payload = _payload_blame(p)
        if payload:
            # the hub's own inertia (≥ I_h + G² I_r) is lost to rounding beside the payload's
            own = p.hub_inertia + (p.reflected_rotor_inertia if p.rigid_joint else 0.0)
            bound = max(0.0, 1e9 * own - own - p.link_inertia)
            raise ValueError(
                f"{payload} outweighs the hub's own inertia (I_h = {p.hub_inertia:g} kg m^2) "
                f"by more than 1e9, beyond double precision in the amm model (the hub would "
                f"be left without inertia of its own); keep m_p L^2 + J_p <= {bound:.3g} "
                f"kg m^2 with this hub (payload_mass <= {bound / p.length**2:.3g} kg), or "
                f"raise hub_inertia")
        raise ValueError(f"LinkParams.hub_inertia = {p.hub_inertia:g} kg m^2 leaves the hub "
                         f"without inertia of its own in the amm model; use hub_inertia "
                         f"(+ G^2 rotor_inertia for a rigid joint) > 0")


def _payload_blame(p: LinkParams) -> str:
    """The payload fields, if the payload's inertia m_p L² + J_p dominates the system's
    (I_h + G² I_r + ρAL³/3), for the messages: else ''."""
    m_l2 = p.payload_mass * p.length**2
    rest = p.hub_inertia + p.reflected_rotor_inertia + p.link_inertia
    if not m_l2 + p.payload_inertia > rest:
        return ""
    names = [f"LinkParams.{k} = {getattr(p, k):g} {u}" for k, u, v in
             (("payload_mass", "kg", m_l2), ("payload_inertia", "kg m^2", p.payload_inertia))
             if v > 0.0]
    return " and ".join(names) + f" (m_p L^2 + J_p = {m_l2 + p.payload_inertia:.3g} kg m^2)"


# ------------------------------------------------------------------------------------------
# Compiled kernels. Layout of the state y = [q (nq), q̇ (nq), E_dissipated, W_input].
# Rotor coordinate index 0 (the hub itself for a rigid joint); hub index h; modes from h+1.
# The model enters as flat arrays (AMMSystem.kernel_arrays): Mc = M̃, K, C = βK, Minv = M⁻¹
# (n × n), g = M⁻¹b, b (n), c = (I0, Jr, Ks, G, c_b, T_s, has_rotor, bᵀg).
#
# Written for compile time as much as for speed (measured in benchmarks/bench_amm.py): each
# kernel is one flat function that allocates nothing (the caller passes its output and
# scratch arrays) and returns only scalars; the equations live once, in ``_accel``, inlined
# one level deep (numba IR inlining). Array allocation, slicing and tuples of arrays inside a
# kernel cost ~2 s of compile time, and a call to another kernel on every RK4 stage tripled
# the run time, so the RK4 stage loop is written out in each stepping kernel. Each kernel
# compiles (or loads from numba's cache) on its first call, so a run pays only for its own
# path: the default run (no friction) needs ``_integrate_smooth`` alone (~1.5 s from an
# empty cache); friction adds ``_integrate_friction`` with ``_locate`` and
# ``_dynamics``; a prescribed motion ``_integrate_prescribed`` and
# ``_prescribed_torques``; the adaptive integrator ``_derivative`` and ``_output_accel``.
# ------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _accel(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd):
    """Accelerations (into qdd); returns friction torque (motor side), input and dissipated power.

    ``stick``: the rotor is held by stiction (its rate is zero and stays zero); otherwise the
    rotor slips with kinetic friction −T_s·slip_sign. The mass matrix [[m(δ), bᵀ], [b, M]]
    is solved by block elimination with the constant M⁻¹ and g = M⁻¹b precomputed: only the
    scalar m(δ) − bᵀg changes with the state (a rotor row, if any, is uncoupled in the mass).
    ``fd`` is scratch of length n.
    """
    I0, Jr, Ks, G, cb, Ts, bg = c[0], c[1], c[2], c[3], c[4], c[5], c[7]
    n = Mc.shape[0]
    h = 1 if c[6] > 0.5 else 0
    d0 = h + 1
    nq = d0 + n
    th_d = y[nq + h]
    dmd = 0.0
    dmv = 0.0
    p_struct = 0.0
    gf = 0.0
    for i in range(n):
        a = 0.0
        cv = 0.0
        ks = 0.0
        cs = 0.0
        for j in range(n):
            a += Mc[i, j] * y[d0 + j]
            cv += Mc[i, j] * y[nq + d0 + j]
            ks += K[i, j] * y[d0 + j]
            cs += C[i, j] * y[nq + d0 + j]
        dmd += y[d0 + i] * a
        dmv += y[d0 + i] * cv
        fd[i] = th_d * th_d * a - ks - cs
        gf += g[i] * fd[i]
        p_struct += y[nq + d0 + i] * cs
    schur = I0 + dmd - bg
    f_hub = -2.0 * th_d * dmv
    motor_rate = G * y[nq]
    drive = u - cb * motor_rate          # motor-side torque on the rotor, friction aside
    if h == 1:
        spring = Ks * (y[0] - y[1])
        f_hub += spring
        if stick:
            qdd[0] = 0.0
            friction = spring / G - drive
        else:
            friction = -Ts * slip_sign
            qdd[0] = (G * (drive + friction) - spring) / Jr
        th_dd = (f_hub - gf) / schur
    elif stick:
        th_dd = 0.0
        friction = -f_hub / G - drive
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += Minv[i, j] * fd[j]
            friction += b[i] * s / G
    else:
        friction = -Ts * slip_sign
        th_dd = (f_hub + G * (drive + friction) - gf) / schur
    qdd[h] = th_dd
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += Minv[i, j] * fd[j]
        qdd[d0 + i] = s - g[i] * th_dd
    p_in = u * motor_rate
    p_diss = -friction * motor_rate + cb * motor_rate * motor_rate + p_struct
    return friction, p_in, p_diss


@njit(cache=True)
def _integrate_smooth(y, knots, out_index, u_a, slope, h_max, Mc, K, C, Minv, g, b, c, Y,
                      u_out, k, yt, qdd, fd):
    """Fixed-step RK4 over the intervals between ``knots``, without friction (T_s = 0).

    ``y`` (the initial state) is advanced in place. Fills Y[i] (the state) and u_out[i] (the
    input on the interval that ends there: the state was reached under it) at the output
    knots; k (4 × len(y)), yt (len(y)), qdd (nq), fd (n) are scratch. Returns (outputs
    filled, status 0 ok / 1 non-finite state, steps).
    """
    m = y.shape[0]
    nq = (m - 2) // 2
    n_out = out_index.shape[0]
    steps = 0
    status = 0
    for i in range(m):
        Y[0, i] = y[i]
    u_out[0] = u_a[0]
    k_out = 1
    for kk in range(knots.shape[0] - 1):
        t, t_end, t_a = knots[kk], knots[kk + 1], knots[kk]
        n_sub = max(1, int(math.ceil((t_end - t) / h_max - 1e-9)))
        h_nom = (t_end - t) / n_sub
        ua, sl = u_a[kk], slope[kk]
        while t_end - t > 1e-14:
            h = min(h_nom, t_end - t)
            # one classical RK4 step; u(t) = u_a + slope (t − t_a) on the interval
            u0 = ua + sl * (t - t_a)
            um = u0 + 0.5 * h * sl
            for s in range(4):
                if s == 0:
                    us = u0
                    for i in range(m):
                        yt[i] = y[i]
                elif s == 3:
                    us = u0 + h * sl
                    for i in range(m):
                        yt[i] = y[i] + h * k[2, i]
                else:
                    us = um
                    for i in range(m):
                        yt[i] = y[i] + 0.5 * h * k[s - 1, i]
                _, p_in, p_diss = _accel(yt, us, False, 0.0, Mc, K, C, Minv, g, b, c, qdd, fd)
                for i in range(nq):
                    k[s, i] = yt[nq + i]
                    k[s, nq + i] = qdd[i]
                k[s, 2 * nq] = p_diss
                k[s, 2 * nq + 1] = p_in
            for i in range(m):
                y[i] = y[i] + (h / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
            steps += 1
            t += h
        finite = True
        for i in range(m):
            finite = finite and math.isfinite(y[i])
        if not finite:
            status = 1
            break
        if k_out < n_out and out_index[k_out] == kk + 1:
            for i in range(m):
                Y[k_out, i] = y[i]
            u_out[k_out] = ua + sl * (knots[kk + 1] - knots[kk])
            k_out += 1
    return k_out, status, steps


@njit(cache=True)
def _output_accel(Y, u, stuck, Mc, K, C, Minv, g, b, c, a0, friction, qdd, fd):
    """Acceleration of coordinate 0 and friction torque at the stored states (into a0,
    friction), for the hub torque; qdd (nq), fd (n) are scratch."""
    nq = (Y.shape[1] - 2) // 2
    for i in range(Y.shape[0]):
        rate = Y[i, nq]
        sign = 1.0 if rate > 0.0 else (-1.0 if rate < 0.0 else 0.0)
        fr, _, _ = _accel(Y[i], u[i], stuck[i], sign, Mc, K, C, Minv, g, b, c, qdd, fd)
        friction[i] = fr
        a0[i] = qdd[0]


@njit(cache=True)
def _derivative(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd, dy):
    """dy/dt of y = [q, q̇, E_diss, W_in] (into dy): the adaptive integrator's right-hand side."""
    nq = (y.shape[0] - 2) // 2
    _, p_in, p_diss = _accel(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd)
    for i in range(nq):
        dy[i] = y[nq + i]
        dy[nq + i] = qdd[i]
    dy[2 * nq] = p_diss
    dy[2 * nq + 1] = p_in


# ---- stick/slip friction: compiled on the first run with friction_torque > 0 --------------
# The friction kernel steps like ``_integrate_smooth`` (the same RK4 stage loop, written out
# for speed); the holding torque and the switch location are separate, not inlined
# functions: they run only while the rotor sticks or at a switch, and each inlined copy of
# the equations would cost compile time on every first run with friction.
@njit(cache=True)
def _dynamics(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd):
    """``_accel`` as a function of its own, for what runs only while the rotor sticks or at a
    switch (an inlined copy there would cost compile time, not run time): accelerations into
    qdd; returns (friction torque [N m, motor side], input power, dissipated power). With
    ``stick``, the friction torque is the one that keeps the rotor at rest (the holding
    torque)."""
    return _accel(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd)


@njit(cache=True, inline="always")
def _switch_fn(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd):
    """Switching function: > 0 while the current friction state holds, crosses 0 at a switch.

    Slip: slip_sign · α̇ (the rotor rate reaching zero). Stick: T_s − |holding torque|.
    """
    if stick:
        return c[5] - abs(_dynamics(y, u, True, 0.0, Mc, K, C, Minv, g, b, c, qdd, fd)[0])
    return slip_sign * y[(y.shape[0] - 2) // 2]


@njit(cache=True, inline="always")
def _friction_at_step_start(y, u, stick, slip_sign, check_stick, Mc, K, C, Minv, g, b, c,
                            qdd, fd):
    """Friction state for the step starting at state y: (stick, slip_sign).

    Sticking is decided only where the rotor came to rest (``check_stick``); a rotor that
    sticks, or is at rest, slips once the holding torque exceeds T_s (also when the input
    jumps), against that torque. The rotor rate of a rotor that sticks is set to zero in y.
    """
    fr = _dynamics(y, u, True, 0.0, Mc, K, C, Minv, g, b, c, qdd, fd)[0]
    if abs(fr) <= c[5]:
        if check_stick:
            y[(y.shape[0] - 2) // 2] = 0.0
            return True, slip_sign
        return stick, slip_sign
    return False, (-1.0 if fr > 0.0 else 1.0)


@njit(cache=True, inline="always")
def _friction_after_switch(y, u, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd):
    """Friction state after a located switch at state y: (stick, slip_sign, check_stick).

    A sticking rotor whose holding torque reached T_s slips against it; a slipping rotor whose
    rate reached zero is set exactly at rest, to stick or reverse as the next step decides.
    """
    if stick:
        fr = _dynamics(y, u, True, 0.0, Mc, K, C, Minv, g, b, c, qdd, fd)[0]
        return False, (-1.0 if fr > 0.0 else 1.0), False
    y[(y.shape[0] - 2) // 2] = 0.0
    return False, slip_sign, True


@njit(cache=True)
def _locate(y, t, h, u_a, slope, t_a, stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd,
            k, yt, y_try):
    """Step size τ in (0, h] at which the switching function of an RK4 step from y vanishes.

    Illinois-modified regula falsi on τ ↦ g(RK4(y, τ)), g(0) ≥ 0 > g(h), to |Δτ| < 1e-13 s
    (at most 200 trials). The state at τ is left in y_try. One loop takes every RK4 step (the
    full step, the trials, the final step at the bracket's end), so the stage loop, the same
    as ``_integrate_smooth``'s, is compiled once, with the equations called, not inlined.
    """
    m = y.shape[0]
    nq = (m - 2) // 2
    lo, hi = 0.0, h
    g_lo = _switch_fn(y, u_a + slope * (t - t_a), stick, slip_sign, Mc, K, C, Minv, g, b, c,
                      qdd, fd)
    g_hi = 0.0
    side = 0
    trials = 0
    phase = 0                  # 0: the full step h; 1: the trials; 2: the final step at hi
    hs = h
    while True:
        u0 = u_a + slope * (t - t_a)
        um = u0 + 0.5 * hs * slope
        for s in range(4):
            if s == 0:
                us = u0
                for i in range(m):
                    yt[i] = y[i]
            elif s == 3:
                us = u0 + hs * slope
                for i in range(m):
                    yt[i] = y[i] + hs * k[2, i]
            else:
                us = um
                for i in range(m):
                    yt[i] = y[i] + 0.5 * hs * k[s - 1, i]
            _, p_in, p_diss = _dynamics(yt, us, stick, slip_sign, Mc, K, C, Minv, g, b, c,
                                        qdd, fd)
            for i in range(nq):
                k[s, i] = yt[nq + i]
                k[s, nq + i] = qdd[i]
            k[s, 2 * nq] = p_diss
            k[s, 2 * nq + 1] = p_in
        for i in range(m):
            y_try[i] = y[i] + (hs / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
        if phase == 2:
            return hi
        gv = _switch_fn(y_try, u_a + slope * (t + hs - t_a), stick, slip_sign, Mc, K, C, Minv,
                        g, b, c, qdd, fd)
        if phase == 0:
            g_hi = gv
            phase = 1
        else:
            trials += 1
            if gv > 0.0:
                lo, g_lo = hs, gv
                if side == 1:
                    g_hi *= 0.5
                side = 1
            elif gv < 0.0:
                hi, g_hi = hs, gv
                if side == -1:
                    g_lo *= 0.5
                side = -1
            else:
                return hs
        if trials >= 200 or hi - lo < 1e-13:
            phase, hs = 2, hi
        else:
            tau = (lo * g_hi - hi * g_lo) / (g_hi - g_lo) if g_lo != g_hi else 0.5 * (lo + hi)
            if not lo < tau < hi:
                tau = 0.5 * (lo + hi)
            hs = tau


@njit(cache=True)
def _integrate_friction(y, knots, out_index, u_a, slope, h_max, Mc, K, C, Minv, g, b, c,
                        max_events, Y, u_out, stuck, friction, a0, k, yt, qdd, fd, y_new,
                        y_try, fstate):
    """Fixed-step RK4 with located stick/slip switches over the intervals between ``knots``.

    As ``_integrate_smooth`` (``y`` advanced in place, Y and u_out filled at the outputs),
    with the stick flags, the friction torque and the acceleration of coordinate 0 (for the
    hub torque) at the outputs into ``stuck``, ``friction`` and ``a0``; y_new, y_try
    (len(y)) are scratch. ``fstate`` = (stick, slip_sign, check_stick) is the friction
    state at the start (from rest: (0, 0, 1)), and at the end on return (a feedback run
    continues from it at the next sample). Returns (outputs filled, status 0 ok / 1
    non-finite state / 2 too many friction switches, steps, events).
    """
    m = y.shape[0]
    nq = (m - 2) // 2
    n_out = out_index.shape[0]
    Ts = c[5]
    stick = fstate[0] > 0.5
    slip_sign = fstate[1]
    check_stick = Ts > 0.0 and fstate[2] > 0.5    # from rest: does the rotor start stuck
    steps = 0
    events = 0
    status = 0
    for i in range(m):
        Y[0, i] = y[i]
    u_out[0] = u_a[0]
    stuck[0] = stick
    k_out = 1
    for kk in range(knots.shape[0] - 1):
        t, t_end, t_a = knots[kk], knots[kk + 1], knots[kk]
        n_sub = max(1, int(math.ceil((t_end - t) / h_max - 1e-9)))
        h_nom = (t_end - t) / n_sub
        ua, sl = u_a[kk], slope[kk]
        while t_end - t > 1e-14:
            h = min(h_nom, t_end - t)
            u_now = ua + sl * (t - t_a)
            if Ts > 0.0 and (stick or check_stick):
                # _friction_at_step_start, written out (an inlined call with array arguments
                # costs ~0.2 µs per step)
                fr = _dynamics(y, u_now, True, 0.0, Mc, K, C, Minv, g, b, c, qdd, fd)[0]
                if abs(fr) <= Ts:
                    if check_stick:
                        y[nq] = 0.0
                        stick = True
                else:
                    stick, slip_sign = False, (-1.0 if fr > 0.0 else 1.0)
                check_stick = False
                if t == knots[0]:
                    stuck[0] = stick
            # one RK4 step into y_new (the stage loop of _integrate_smooth)
            u0 = ua + sl * (t - t_a)
            um = u0 + 0.5 * h * sl
            for s in range(4):
                if s == 0:
                    us = u0
                    for i in range(m):
                        yt[i] = y[i]
                elif s == 3:
                    us = u0 + h * sl
                    for i in range(m):
                        yt[i] = y[i] + h * k[2, i]
                else:
                    us = um
                    for i in range(m):
                        yt[i] = y[i] + 0.5 * h * k[s - 1, i]
                _, p_in, p_diss = _accel(yt, us, stick, slip_sign, Mc, K, C, Minv, g, b, c,
                                         qdd, fd)
                for i in range(nq):
                    k[s, i] = yt[nq + i]
                    k[s, nq + i] = qdd[i]
                k[s, 2 * nq] = p_diss
                k[s, 2 * nq + 1] = p_in
            for i in range(m):
                y_new[i] = y[i] + (h / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i]
                                               + k[3, i])
            steps += 1
            # _switch_fn at the step's end, written out
            if stick:
                switch = Ts - abs(_dynamics(y_new, u_now + h * sl, True, 0.0, Mc, K, C, Minv,
                                            g, b, c, qdd, fd)[0])
            else:
                switch = slip_sign * y_new[nq]
            if Ts > 0.0 and switch < 0.0:
                tau = _locate(y, t, h, ua, sl, t_a, stick, slip_sign, Mc, K, C, Minv, g, b, c,
                              qdd, fd, k, yt, y_try)
                for i in range(m):
                    y[i] = y_try[i]
                t += tau
                events += 1
                stick, slip_sign, check_stick = _friction_after_switch(
                    y, ua + sl * (t - t_a), stick, slip_sign, Mc, K, C, Minv, g, b, c, qdd, fd)
                if events > max_events:
                    status = 2
                    break
            else:
                for i in range(m):
                    y[i] = y_new[i]
                t += h
        if status != 0:
            break
        finite = True
        for i in range(m):
            finite = finite and math.isfinite(y[i])
        if not finite:
            status = 1
            break
        if k_out < n_out and out_index[k_out] == kk + 1:
            for i in range(m):
                Y[k_out, i] = y[i]
            u_out[k_out] = ua + sl * (knots[kk + 1] - knots[kk])
            stuck[k_out] = stick
            k_out += 1
    # friction and acceleration at the outputs, as _output_accel gives them: the holding
    # torque while stuck, −T_s sign(α̇) while slipping (the acceleration only where the hub
    # torque needs it: a rigid joint with rotor inertia)
    need_accel = c[6] < 0.5 and c[1] != 0.0
    for i in range(k_out):
        rate = Y[i, nq]
        sign = 1.0 if rate > 0.0 else (-1.0 if rate < 0.0 else 0.0)
        if stuck[i] or need_accel:
            friction[i] = _dynamics(Y[i], u_out[i], stuck[i], sign, Mc, K, C, Minv, g, b, c,
                                    qdd, fd)[0]
            a0[i] = qdd[0]
        else:
            friction[i] = -Ts * sign
            a0[i] = 0.0
    fstate[0] = 1.0 if stick else 0.0
    fstate[1] = slip_sign
    fstate[2] = 1.0 if check_stick else 0.0
    return k_out, status, steps, events


# ---- a linear controller in the loop (Feedback with a LinearController) ------------------
@njit(cache=True, inline="always")
def _linear_law(y, Cm, r, z, Ac, Bc, Cc, Dc, saturation, e, z_new):
    """The torque of the discrete law z⁺ = A z + B e, u = C z + D e, e = Cm y − r at a sample
    (z advanced in place; e, z_new scratch), clipped to ±saturation [N m]."""
    for i in range(Cm.shape[0]):
        s = 0.0
        for j in range(Cm.shape[1]):
            s += Cm[i, j] * y[j]
        e[i] = s - r[i]
    u = 0.0
    for i in range(z.shape[0]):
        u += Cc[i] * z[i]
    for i in range(e.shape[0]):
        u += Dc[i] * e[i]
    for i in range(z.shape[0]):
        s = 0.0
        for j in range(z.shape[0]):
            s += Ac[i, j] * z[j]
        for j in range(e.shape[0]):
            s += Bc[i, j] * e[j]
        z_new[i] = s
    for i in range(z.shape[0]):
        z[i] = z_new[i]
    return min(max(u, -saturation), saturation)


@njit(cache=True)
def _integrate_linear_feedback(y, knots, bounds, out_index, first, last, h, Mc, K, C, Minv, g,
                               b, c, max_events, law, Cm, r, z, Ac, Bc, Cc, Dc, held, zero, Y,
                               u_out, stuck, friction, a0, Ys, us, ss, fs, a0s, index, k4, yt,
                               qdd, fd, y_new, y_try, fstate, e, z_new):
    """:func:`_integrate_feedback`'s sample loop compiled, for a linear controller (the
    Python call of a controller costs ~4 µs a sample, 8 x the RK4 work between two samples
    of the paper case). ``law`` = (saturation, friction-free flag); the controller's state z
    is advanced in place. Returns (outputs filled, status (0 ok, 1 non-finite state, 2 too
    many friction switches, 3 non-finite controller torque: held[a] holds it), steps, events)."""
    m = y.shape[0]
    saturation, friction_free = law[0], law[1] > 0.5
    filled, status, steps, events = 1, 0, 0, 0
    for k in range(bounds.shape[0] - 1):
        a, bk = bounds[k], bounds[k + 1]
        u_k = _linear_law(y, Cm, r, z, Ac, Bc, Cc, Dc, saturation, e, z_new)
        if not math.isfinite(u_k):
            held[a] = u_k                  # a non-finite torque: said as such by the caller
            status = 3
            break
        for i in range(a, bk):
            held[i] = u_k
        count = last[k] - first[k]
        index[0] = 0
        for i in range(count):
            index[i + 1] = out_index[first[k] + i] - a
        if friction_free:
            got, status, done = _integrate_smooth(
                y, knots[a:bk + 1], index[:count + 1], held[a:bk], zero[a:bk], h, Mc, K, C,
                Minv, g, b, c, Ys, us, k4, yt, qdd, fd)
        else:
            got, status, done, switches = _integrate_friction(
                y, knots[a:bk + 1], index[:count + 1], held[a:bk], zero[a:bk], h, Mc, K, C,
                Minv, g, b, c, max_events - events, Ys, us, ss, fs, a0s, k4, yt, qdd, fd,
                y_new, y_try, fstate)
            events += switches
            for i in range(1, got):
                stuck[filled + i - 1] = ss[i]
                friction[filled + i - 1] = fs[i]
                a0[filled + i - 1] = a0s[i]
        for i in range(1, got):
            for j in range(m):
                Y[filled + i - 1, j] = Ys[i, j]
            u_out[filled + i - 1] = us[i]
        filled += got - 1
        steps += done
        if status != 0:
            break
    return filled, status, steps, events

# ---- prescribed hub motion: y = [δ (n), δ̇ (n), E_diss, W_in] ------------------------------
@njit(cache=True, inline="always")
def _prescribed_rate(y, rate, accel, Mc, K, C, Minv, b, I0, dy):
    """dy/dt under a prescribed hub motion (into dy[:2n+2]); returns the hub torque [N m].

    M δ̈ = −b θ̈ + θ̇² M̃ δ − K δ − βK δ̇ (with the constant M⁻¹), and the torque that drives
    the hub, (I₀ + δᵀM̃δ) θ̈ + 2 θ̇ δᵀM̃δ̇ + bᵀδ̈. ``dy`` has n more entries, scratch.
    """
    n = Mc.shape[0]
    dmd = 0.0
    dmv = 0.0
    p_struct = 0.0
    for i in range(n):
        a = 0.0
        cv = 0.0
        ks = 0.0
        cs = 0.0
        for j in range(n):
            a += Mc[i, j] * y[j]
            cv += Mc[i, j] * y[n + j]
            ks += K[i, j] * y[j]
            cs += C[i, j] * y[n + j]
        dmd += y[i] * a
        dmv += y[i] * cv
        p_struct += y[n + i] * cs
        dy[2 * n + 2 + i] = -b[i] * accel + rate * rate * a - ks - cs     # the modal force
        dy[i] = y[n + i]
    bdd = 0.0
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += Minv[i, j] * dy[2 * n + 2 + j]
        dy[n + i] = s
        bdd += b[i] * s
    torque = (I0 + dmd) * accel + 2.0 * rate * dmv + bdd
    dy[2 * n] = p_struct
    dy[2 * n + 1] = torque * rate
    return torque


@njit(cache=True)
def _integrate_prescribed(y, times, rates, accels, Mc, K, C, Minv, b, I0, Y, k, yt):
    """RK4 on the step grid ``times``; rates/accels at t, t+h/2, t+h of each step (3 per step).

    ``y`` is advanced in place; Y[i] is the state at times[i]; k (4 × (len(y) + n)) and yt
    (len(y)) are scratch. Returns (rows filled, status 0 ok / 1 non-finite state: the rows
    stop before it).
    """
    m = y.shape[0]
    for j in range(m):
        Y[0, j] = y[j]
    for i in range(times.shape[0] - 1):
        h = times[i + 1] - times[i]
        for s in range(4):
            if s == 0:
                for j in range(m):
                    yt[j] = y[j]
            elif s == 3:
                for j in range(m):
                    yt[j] = y[j] + h * k[2, j]
            else:
                for j in range(m):
                    yt[j] = y[j] + 0.5 * h * k[s - 1, j]
            stage = 3 * i + (s + 1) // 2
            _prescribed_rate(yt, rates[stage], accels[stage], Mc, K, C, Minv, b, I0, k[s])
        finite = True
        for j in range(m):
            y[j] = y[j] + (h / 6.0) * (k[0, j] + 2.0 * k[1, j] + 2.0 * k[2, j] + k[3, j])
            finite = finite and math.isfinite(y[j])
        if not finite:
            return i + 1, 1          # the valid part only, never a non-finite row
        for j in range(m):
            Y[i + 1, j] = y[j]
    return times.shape[0], 0


@njit(cache=True)
def _prescribed_torques(Y, rates, accels, Mc, K, C, Minv, b, I0, torque, dy):
    """Hub torque [N m] at the stored states under the prescribed motion (into torque)."""
    for i in range(Y.shape[0]):
        torque[i] = _prescribed_rate(Y[i], rates[i], accels[i], Mc, K, C, Minv, b, I0, dy)


# ------------------------------------------------------------------------------------------
# Python side: time grids, drive segments, the adaptive integrator, results
# ------------------------------------------------------------------------------------------
def _output_times(t_end: float, step: float) -> np.ndarray:
    n = int(math.floor(t_end / step + 1e-9))
    times = np.arange(n + 1) * step
    return times if times[-1] >= t_end - 1e-12 else np.append(times, t_end)


def _knots(t_end: float, output_step: float, drive: Drive) -> tuple[np.ndarray, np.ndarray]:
    """Union of output times and drive breakpoints, and the knot index of each output."""
    outputs = _output_times(t_end, output_step)
    knots = np.union1d(outputs, drive.breakpoints(t_end))
    # merge knots closer than round-off so that no step is vanishingly small
    keep = np.concatenate([[True], np.diff(knots) > 1e-12 * max(1.0, t_end)])
    knots = knots[keep]
    index = np.searchsorted(knots, outputs - 1e-12 * max(1.0, t_end))
    return knots, index


def _time_grid(t_end: float, settings: AMMSettings, drive: Drive) -> tuple:
    """(knots, output index, u_a, slope): :func:`_knots` and, for a torque drive,
    :func:`_torque_segments` (None for a prescribed motion).

    Cached for hashable (frozen) drives: a study runs many parameter sets on one drive and
    end time, and the grid depends on neither the parameters nor the basis. The arrays are
    shared between runs: nothing may write to them (the kernels only read them).
    """
    try:
        return _time_grid_cached(float(t_end), settings.output_step, drive)
    except TypeError:                       # an unhashable drive: build the grid each time
        return _time_grid_cached.__wrapped__(float(t_end), settings.output_step, drive)


@lru_cache(maxsize=16)
def _time_grid_cached(t_end: float, output_step: float, drive: Drive) -> tuple:
    knots, index = _knots(t_end, output_step, drive)
    if drive.prescribed or drive.feedback:     # no torque table: a motion, or a controller
        return knots, index, None, None
    return (knots, index) + _torque_segments(drive, knots)


def _torque_segments(drive: TorqueDrive, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u(t) = u_a + slope (t − knot) on each interval between knots (exact for these drives)."""
    # any drive that says it is linear between its breakpoints (BangBang, TabulatedTorque,
    # a ShapedTorque of those): the knots hold every breakpoint, so two samples per interval
    # give it exactly
    if not drive.piecewise_linear:
        raise ValueError(f"the amm model takes piecewise-linear torques (drive."
                         f"piecewise_linear True: BangBang, TabulatedTorque, ShapedTorque of "
                         f"them); tabulate {type(drive).__name__} with "
                         f"TabulatedTorque(times, torques)")
    span = np.diff(knots)
    # values a quarter and three quarters into each interval: both off the breakpoints
    u1 = np.asarray(drive.torque(knots[:-1] + 0.25 * span), dtype=float)
    u3 = np.asarray(drive.torque(knots[:-1] + 0.75 * span), dtype=float)
    slope = (u3 - u1) / (0.5 * span)
    return u1 - 0.25 * span * slope, slope


def _peak_rate(drive: Drive, knots: np.ndarray) -> float:
    """Largest |θ̇| of a prescribed motion on the knots [rad/s] (0 for a torque drive)."""
    if not drive.prescribed:
        return 0.0
    return float(np.max(np.abs(np.asarray(drive.rate(knots), float)), initial=0.0))


def _spectrum(system: AMMSystem, drive: Drive, knots: np.ndarray) -> np.ndarray:
    """Eigenvalues the RK4 step must resolve: at rest, and at the peak prescribed rate."""
    if not drive.prescribed:
        return system.eigenvalues()
    rate = _peak_rate(drive, knots)
    return np.concatenate([system.eigenvalues(True, 0.0), system.eigenvalues(True, rate)])


def step_size(system: AMMSystem, settings: AMMSettings, drive: Drive, t_end: float,
              knots: np.ndarray | None = None) -> tuple[float, str]:
    """The RK4 step [s] and the rule that set it ("stability", "accuracy", "output", "dt").

    Automatic step (``settings.dt`` None): the smallest of

    - stability: ``step_safety / max|λ|`` (RK4 is stable up to |hλ| ≈ 2.8 on the imaginary
      axis);
    - accuracy: for each oscillating eigenvalue λ = −ζω ± iω√(1−ζ²) (ω = |λ|), RK4's phase
      error over the mode's ringing time τ = min(t_end, 1/(ζω)) is ωτ (hω)⁴/120 (the RK4
      amplification factor's phase is z − z⁵/120 + O(z⁷), z = hω; its modulus error
      z⁶/144 is of higher order), bounded by ``max_phase_error``:
      h ≤ (120 ε / (ωτ))^(1/4) / ω;
      Only modes below the output grid's Nyquist frequency π/output_step count: a faster
      mode's phase is not represented in the sampled result (e.g. the 13 kHz mode of a
      near-rigid link), and it only needs stability;
    - the output step.

    λ are those of the linearised system with the hub free (torque drives), or of the modes
    alone at rest and at the peak rate of a prescribed motion. The drive's jumps cost no
    accuracy: steps end exactly on every breakpoint, so no step straddles a jump. What the
    spectrum at rest cannot foresee (fast transients of the nonlinear terms, e.g. a light hub
    whipping under a heavy payload) is caught by the energy residual after the run
    (:func:`simulate` halves the automatic step while it exceeds a tenth of the bound).
    """
    knots = np.array([0.0, t_end]) if knots is None else knots
    lam = _spectrum(system, drive, knots)
    lam_max = float(np.max(np.abs(lam)))
    if settings.dt is not None:
        if settings.dt * lam_max > 2.5:
            raise ValueError(
                f"AMMSettings.dt = {settings.dt:g} s is beyond RK4's stability limit for the "
                f"highest retained mode (|lambda| = {lam_max:.4g} 1/s, about "
                f"{lam_max / 2 / np.pi:.4g} Hz): use dt <= {2.5 / lam_max:.3g} s, fewer "
                f"modes, or dt=None for the automatic step")
        return settings.dt, "dt"
    bounds = {"output": settings.output_step,
              "stability": settings.step_safety / lam_max if lam_max > 0 else math.inf}
    # oscillating modes the output grid resolves: above its Nyquist frequency a mode's phase
    # is not represented in the sampled result, and RK4 needs only to stay stable there
    osc = lam[(lam.imag > 1e-9 * max(lam_max, 1.0))
              & (np.abs(lam) <= math.pi / settings.output_step)]
    if osc.size:
        omega = np.abs(osc)
        decay = np.maximum(-osc.real, 0.0)
        tau = np.minimum(t_end, 1.0 / np.maximum(decay, 1e-300))
        h_acc = (120.0 * settings.max_phase_error / (omega * tau)) ** 0.25 / omega
        bounds["accuracy"] = float(np.min(h_acc))
    rule = min(bounds, key=bounds.get)
    return float(bounds[rule]), rule


def _rk4_steps(knots: np.ndarray, h: float) -> float:
    """RK4 steps of a run on ``knots`` with the step ``h`` [s] (a float: 1e-30 s would
    overflow an integer count)."""
    return float(np.sum(np.maximum(1.0, np.ceil(np.diff(knots) / h - 1e-9))))


def _check_step_count(steps: float, h: float, rule: str, t_end: float) -> None:
    """Refuse a run of more than ``_MAX_STEPS`` RK4 steps, naming the setting behind it."""
    if steps <= _MAX_STEPS:
        return
    limit = f"more than the limit of {_MAX_STEPS:.0e} steps (about 12 s with 2 modes, twice " \
            f"that with the stiffening check, more with more modes)"
    if rule == "dt":
        raise ValueError(f"AMMSettings.dt = {h:g} s needs {steps:.3g} RK4 steps for t_end = "
                         f"{t_end:g} s, {limit}: use dt >= {t_end / _MAX_STEPS:.3g} s, or "
                         f"dt=None for the automatic step")
    raise ValueError(f"the automatic RK4 step {h:.3g} s (set by {rule}) needs {steps:.3g} "
                     f"steps for t_end = {t_end:g} s, {limit}: use fewer AMMSettings.n_modes, "
                     f"a shorter t_end, a larger AMMSettings.step_safety/max_phase_error, or "
                     f"AMMSettings.integrator='adaptive'")


def _step_memo(system: AMMSystem, settings: AMMSettings, drive: Drive, t_end: float,
               knots: np.ndarray) -> tuple[float, str]:
    """:func:`step_size`, remembered on the system for the end time (and a prescribed
    motion's peak rate, which sets its spectrum)."""
    key = (float(t_end), _peak_rate(drive, knots) if drive.prescribed else None)
    memo = system.step_memo
    if key not in memo:
        if len(memo) > 64:
            memo.clear()
        memo[key] = step_size(system, settings, drive, t_end, knots)
    return memo[key]


def _integrate_adaptive(system: AMMSystem, settings: AMMSettings, y0, knots, out_index,
                        u_a, slope, breaks):
    """solve_ivp between the drive's breakpoints, restarted at every stick/slip switch."""
    # imported here: scipy.integrate is 0.3 s of the module's import and only this path uses it
    from scipy.integrate import solve_ivp

    arrays = system.kernel_arrays
    nq, Ts = system.n_coordinates, arrays[-1][5]
    scratch = (np.zeros(nq), np.zeros(system.mass.shape[0]))
    model = arrays + scratch          # the kernels' trailing arguments
    out_t = knots[out_index]
    Y = np.zeros((len(out_t), len(y0)))
    stuck = np.zeros(len(out_t), dtype=bool)
    Y[0] = y0
    filled = 1
    # the drive is one polynomial between breakpoints: integrate breakpoint to breakpoint
    scale = 1e-12 * max(1.0, knots[-1])
    seg_ends = [i for i in range(1, len(knots))
                if i == len(knots) - 1 or np.min(np.abs(breaks - knots[i]), initial=1.0) < scale]
    y, t, stick, slip_sign, check_stick = y0.copy(), 0.0, False, 0.0, Ts > 0
    nfev, events, start = 0, 0, 0
    for end in seg_ends:
        ua, sl, ta, t_seg_end = u_a[start], slope[start], knots[start], knots[end]
        while t_seg_end - t > 1e-14:
            if Ts > 0 and (stick or check_stick):
                stick, slip_sign = _friction_at_step_start(y, ua + sl * (t - ta), stick,
                                                           slip_sign, check_stick, *model)
                check_stick = False
                if t == 0.0:
                    stuck[0] = stick

            def rhs(tt, yy, stick=stick, slip_sign=slip_sign):
                dy = np.empty_like(yy)
                _derivative(yy, ua + sl * (tt - ta), stick, slip_sign, *model, dy)
                return dy

            def event(tt, yy, stick=stick, slip_sign=slip_sign):
                return _switch_fn(yy, ua + sl * (tt - ta), stick, slip_sign, *model)

            event.terminal, event.direction = True, -1
            wanted = out_t[(out_t > t + 1e-14) & (out_t < t_seg_end - 1e-14)]
            sol = solve_ivp(rhs, (t, t_seg_end), y, method=settings.method,
                            t_eval=np.append(wanted, t_seg_end), rtol=settings.rtol,
                            atol=settings.atol, events=event if Ts > 0 else None)
            nfev += sol.nfev
            if sol.status < 0:
                return Y[:filled], stuck[:filled], 1, nfev, events, sol.message
            states = np.asarray(sol.y).reshape(len(y0), -1).T
            times = np.asarray(sol.t)
            is_output = np.isin(times, out_t)   # t_seg_end may be a breakpoint only
            m = int(is_output.sum())
            Y[filled:filled + m] = states[is_output]
            stuck[filled:filled + m] = stick
            filled += m
            if sol.status == 1:
                t, y = float(sol.t_events[0][0]), sol.y_events[0][0].copy()
                events += 1
                stick, slip_sign, check_stick = _friction_after_switch(
                    y, ua + sl * (t - ta), stick, slip_sign, *model)
                if events > settings.max_events:
                    return Y[:filled], stuck[:filled], 2, nfev, events, ""
            else:
                t, y = t_seg_end, states[-1].copy()
            if not np.all(np.isfinite(y)):
                return Y[:filled], stuck[:filled], 1, nfev, events, ""
        start = end
    return Y[:filled], stuck[:filled], 0, nfev, events, ""


@_divergence_quiet
def _torque_drive_result(system, settings, drive, t_end, grid, h):
    knots, out_index, u_a, slope = grid
    model = system.kernel_arrays
    nq = system.n_coordinates
    m, n_out = 2 * nq + 2, len(out_index)
    y = np.zeros(m)                                    # from rest
    scratch = (np.zeros(nq), np.zeros(system.mass.shape[0]))      # qdd, fd
    friction_free = system.params.friction_torque == 0.0
    if drive.feedback:
        Y, u, stuck, friction, a0, status, steps, events, replay = _integrate_feedback(
            system, settings, drive, knots, out_index, h, friction_free)
        stats = {"integrator": "rk4", "step": h, "steps": int(steps), "events": int(events),
                 "samples": int(len(replay[2]))}
        detail = ""
    elif settings.integrator == "rk4":
        Y, u = np.zeros((n_out, m)), np.zeros(n_out)
        if friction_free:      # the default path: no stick/slip logic compiled or run
            filled, status, steps = _integrate_smooth(
                y, knots, out_index, u_a, slope, h, *model, Y, u, np.zeros((4, m)),
                np.zeros(m), *scratch)
            stuck, events = np.zeros(filled, dtype=bool), 0
        else:
            stuck, friction, a0 = np.zeros(n_out, dtype=bool), np.zeros(n_out), np.zeros(n_out)
            filled, status, steps, events = _integrate_friction(
                y, knots, out_index, u_a, slope, h, *model, settings.max_events, Y, u, stuck,
                friction, a0, np.zeros((4, m)), np.zeros(m), *scratch, np.zeros(m),
                np.zeros(m), np.array([0.0, 0.0, 1.0]))
            stuck, friction, a0 = stuck[:filled], friction[:filled], a0[:filled]
        Y, u = Y[:filled], u[:filled]
        stats = {"integrator": "rk4", "step": h, "steps": int(steps), "events": int(events)}
        detail = ""
    else:
        Y, stuck, status, nfev, events, detail = _integrate_adaptive(
            system, settings, y, knots, out_index, u_a, slope, drive.breakpoints(t_end))
        stats = {"integrator": settings.method, "rhs_evaluations": int(nfev),
                 "events": int(events)}
        # the input on the interval that ends at each output: the state there was reached
        # under it (at a jump of the input the new value only acts from the next step on)
        t = knots[out_index][:len(Y)]
        seg = np.clip(np.searchsorted(knots, t, side="left") - 1, 0, len(u_a) - 1)
        u = u_a[seg] + slope[seg] * (t - knots[seg])
    t = knots[out_index][:len(Y)]
    rigid_rotor = not system.has_rotor and system.rotor_inertia != 0.0
    if settings.integrator == "rk4" and not friction_free:
        pass                     # the friction kernel gave them (also under feedback)
    elif friction_free and not rigid_rotor:
        # nothing to evaluate: the friction torque is zero and the hub torque needs no
        # acceleration (the paper case: a rigid joint without rotor inertia)
        a0, friction = np.zeros(len(Y)), np.zeros(len(Y))
    else:
        a0, friction = np.zeros(len(Y)), np.zeros(len(Y))
        _output_accel(np.ascontiguousarray(Y), u, stuck, *model, a0, friction, *scratch)
    p = system.params
    h_idx = 1 if system.has_rotor else 0
    if system.has_rotor:
        hub_torque = p.joint_stiffness * (Y[:, 0] - Y[:, 1])
        joint = 0.5 * p.joint_stiffness * (Y[:, 0] - Y[:, 1]) ** 2
    else:
        hub_torque = (p.gear_ratio * (u + friction - p.bearing_damping * p.gear_ratio
                                      * Y[:, nq]) - system.rotor_inertia * a0)
        joint = np.zeros(len(t))
    message = _status_message(status, settings, stats, detail)
    link, outputs = _torque_link_histories(system, settings, Y, u, friction, stuck)
    result = _assemble(system, drive, t, Y[:, :nq], Y[:, nq:2 * nq], Y[:, 2 * nq],
                       Y[:, 2 * nq + 1], hub_torque, joint, h_idx, status == 0, message,
                       stats, {"friction_torque": friction, "stuck": stuck.astype(float)},
                       link, outputs)
    if drive.feedback:
        result._replay_grid = replay      # the held torques, for the stiffening companion
    return result


def _measurement_rows(system: AMMSystem, names: tuple) -> np.ndarray:
    """Rows c with value = c · y of the outputs in ``names`` that are linear in the RK4 state
    y (all but ``tip_acceleration``, whose row is left zero)."""
    p = system.params
    h = 1 if system.has_rotor else 0
    nq = system.n_coordinates
    rows = np.zeros((len(names), 2 * nq + 2))
    for i, name in enumerate(names):
        if name in ("hub_angle", "endpoint"):
            rows[i, h] = p.length if name == "endpoint" else 1.0
        if name == "hub_rate":
            rows[i, nq + h] = 1.0
        elif name in ("tip_deflection", "endpoint"):
            rows[i, h + 1:nq] = system.tip_value
        elif name == "root_strain":
            rows[i, h + 1:nq] = 0.5 * p.thickness * system.root_curvature
    return rows


def _feedback_measure(system: AMMSystem, settings: AMMSettings, names: tuple):
    """measure(y, u, stuck) -> {name: value} of the Feedback drive's outputs at a state y
    (the held torque u and stick flag for ``tip_acceleration``), as Python floats."""
    p = system.params
    nq = system.n_coordinates
    rows = _measurement_rows(system, names)
    acceleration = "tip_acceleration" in names

    def measure(y, u, stuck):
        values = dict(zip(names, (rows @ y).tolist()))
        if acceleration:
            row = y[None, :]
            friction = np.zeros(1)
            if p.friction_torque > 0.0 and not stuck:
                rate = y[nq]
                friction[0] = -p.friction_torque * (1.0 if rate > 0 else
                                                    -1.0 if rate < 0 else 0.0)
            values["tip_acceleration"] = float(_torque_link_histories(
                system, settings, row, np.array([u]), friction,
                np.array([bool(stuck)]))[1]["tip_acceleration"][0])
        return values

    return measure


def _compiled_law(drive):
    """The Feedback's controller as (outputs, r, A, B, C, D) if the compiled loop can run it
    (a :class:`flm_exu.control.LinearController` on outputs linear in the state), else None."""
    from ...controllers import LinearController

    controller = drive.controller
    if (not isinstance(controller, LinearController)
            or type(controller).__call__ is not LinearController.__call__
            or type(controller).reset is not LinearController.reset
            or "tip_acceleration" in controller.outputs
            or not set(controller.outputs) <= set(drive.outputs)):
        # an overridden call or reset, or outputs the Feedback does not hand over (the
        # Python loop then raises the KeyError that names them): the controller's own call
        return None
    return controller.law()


def _integrate_feedback(system, settings, drive, knots, out_index, h, friction_free):
    """RK4 under a sampled controller (zero-order hold): steps end at every sample instant
    t_k; at each t_k, in order, ``drive.evaluate(t_k, y)`` is called once with the outputs
    of the state reached there (under the torque held before: t_k⁻), and its torque is held
    on [t_k, t_{k+1}). Between samples the compiled kernels integrate the constant torque
    (with friction: the stick/slip kernel, its stick state decided afresh from the state at
    each sample). Returns the outputs' states and inputs like the other RK4 paths, and the
    replay grid (knots, output index, held torque per knot interval, zero slopes)."""
    model = system.kernel_arrays
    nq, n = system.n_coordinates, system.mass.shape[0]
    m, n_out = 2 * nq + 2, len(out_index)
    t_end = float(knots[-1])
    samples = drive.sample_times(t_end)
    scale = 1e-12 * max(1.0, t_end)
    bounds = np.append(np.searchsorted(knots, samples - scale), len(knots) - 1)
    # outputs of interval k: knot index in (bounds[k], bounds[k+1]]; each call's output
    # index starts with 0 (the kernel stores the initial state there, in scratch)
    first = np.searchsorted(out_index, bounds[:-1], side="right")
    last = np.searchsorted(out_index, bounds[1:], side="right")
    counts = last - first
    width = int(counts.max(initial=0)) + 1
    Y, u = np.zeros((n_out, m)), np.zeros(n_out)
    stuck, friction, a0 = np.zeros(n_out, bool), np.zeros(n_out), np.zeros(n_out)
    Ys, us = np.zeros((width, m)), np.zeros(width)
    ss, fs, a0s = np.zeros(width, bool), np.zeros(width), np.zeros(width)
    index = np.zeros(width, dtype=np.int64)
    held, zero = np.zeros(len(knots) - 1), np.zeros(len(knots) - 1)
    k4, yt, y_new, y_try = np.zeros((4, m)), np.zeros(m), np.zeros(m), np.zeros(m)
    qdd, fd = np.zeros(nq), np.zeros(n)
    fstate = np.array([0.0, 0.0, 1.0])     # friction state (stick, slip sign, check) at rest
    y = np.zeros(m)
    law = _compiled_law(drive)
    if law is not None:
        names, r, A, B, C, D = law
        z = np.zeros(A.shape[0])           # the controller's reset state (Feedback at t = 0)
        saturation = math.inf if drive.saturation is None else drive.saturation
        filled, status, steps, events = _integrate_linear_feedback(
            y, knots, bounds, out_index, first, last, h, *model, settings.max_events,
            np.array([saturation, 1.0 if friction_free else 0.0]),
            _measurement_rows(system, names), r, z, A, B, C, D, held, zero, Y, u, stuck,
            friction, a0, Ys, us, ss, fs, a0s, index, k4, yt, qdd, fd, y_new, y_try, fstate,
            np.zeros(len(names)), np.zeros(A.shape[0]))
        drive.controller.set_state(z)      # where the Python loop would have left it
        bad = np.flatnonzero(~np.isfinite(held))
        if status == 3:
            # the controller's torque is not finite: say so as the Python path and the
            # Exudyn models do (not as a diverging plant)
            raise ValueError(f"Feedback controller returned torque {float(held[bad[0]])!r} at "
                             f"t = {float(knots[bad[0]]):.9g} s: it must be a finite real "
                             f"scalar [N m]")
        return (Y[:filled], u[:filled], stuck[:filled], friction[:filled], a0[:filled],
                status, steps, events, (knots, out_index, held, zero))
    measure = _feedback_measure(system, settings, drive.outputs)
    filled, status, steps, events = 1, 0, 0, 0
    u_prev, stuck_prev = 0.0, False
    evaluate = drive.evaluate
    for k in range(len(samples)):
        a, b = int(bounds[k]), int(bounds[k + 1])
        u_k = evaluate(float(samples[k]), measure(y, u_prev, stuck_prev))
        held[a:b] = u_k
        count = int(counts[k])
        index[1:count + 1] = out_index[first[k]:last[k]] - a
        if friction_free:
            got, status, done = _integrate_smooth(
                y, knots[a:b + 1], index[:count + 1], held[a:b], zero[a:b], h, *model, Ys,
                us, k4, yt, qdd, fd)
        else:
            got, status, done, switches = _integrate_friction(
                y, knots[a:b + 1], index[:count + 1], held[a:b], zero[a:b], h, *model,
                settings.max_events - events, Ys, us, ss, fs, a0s, k4, yt, qdd, fd, y_new,
                y_try, fstate)
            events += switches
            stuck[filled:filled + got - 1] = ss[1:got]
            friction[filled:filled + got - 1] = fs[1:got]
            a0[filled:filled + got - 1] = a0s[1:got]
            stuck_prev = bool(ss[got - 1]) if got > 1 else stuck_prev
        Y[filled:filled + got - 1] = Ys[1:got]
        u[filled:filled + got - 1] = us[1:got]
        filled += got - 1
        steps += done
        u_prev = u_k
        if status != 0:
            break
    return (Y[:filled], u[:filled], stuck[:filled], friction[:filled], a0[:filled], status,
            steps, events, (knots, out_index, held, zero))


def _step_grid(knots: np.ndarray, h: float) -> np.ndarray:
    """Sub-steps per knot interval: the fewest of equal length <= h."""
    return np.maximum(1, np.ceil(np.diff(knots) / h - 1e-9)).astype(np.int64)


def _rk4_prescribed_chunked(drive, y0, knots, out_index, h, model):
    """RK4 on the knot intervals, each cut into equal steps <= h, keeping the output states.

    Integrated in chunks of about ``_CHUNK_STEPS`` steps (the drive's rate and acceleration
    are tabulated per chunk), so the scratch memory does not grow with the run.
    Returns (Y at the outputs reached, status 0 ok / 1 non-finite, steps).
    """
    n_sub = _step_grid(knots, h)
    Y = np.zeros((len(out_index), len(y0)))
    k, yt = np.zeros((4, len(y0) + model[0].shape[0])), np.zeros(len(y0))    # scratch
    Y[0] = y0
    filled, y, steps, k0 = 1, y0.copy(), 0, 0
    n_int = len(knots) - 1
    while k0 < n_int:
        # knot intervals k0 .. k1-1 in this chunk (at least one)
        total = np.cumsum(n_sub[k0:min(n_int, k0 + _CHUNK_STEPS)])
        k1 = k0 + max(1, int(np.searchsorted(total, _CHUNK_STEPS, side="right")))
        m = n_sub[k0:k1]
        idx = np.repeat(np.arange(k0, k1), m)
        ends = np.cumsum(m)
        j = np.arange(1, ends[-1] + 1) - np.repeat(ends - m, m)
        frac = j / np.repeat(m, m)
        times = knots[idx] + frac * (knots[idx + 1] - knots[idx])
        times[ends - 1] = knots[k0 + 1:k1 + 1]      # end exactly on every knot
        times = np.concatenate([[knots[k0]], times])
        stage = np.column_stack([times[:-1], 0.5 * (times[:-1] + times[1:]),
                                 times[1:]]).ravel()
        Yc = np.zeros((len(times), len(y0)))
        rows_filled, status = _integrate_prescribed(
            y, times, np.asarray(drive.rate(stage), float),
            np.asarray(drive.acceleration(stage), float), *model, Yc, k, yt)
        Yc = Yc[:rows_filled]
        steps += len(Yc) - 1
        # outputs at knots k0+1 .. k1: the row of knot k is its step count in the chunk
        row_of_knot = np.concatenate([[0], ends])
        want = out_index[filled:]
        want = want[want <= k1]
        rows = row_of_knot[want - k0]
        rows = rows[rows < len(Yc)]
        Y[filled:filled + len(rows)] = Yc[rows]
        filled += len(rows)
        if status != 0:
            return Y[:filled], 1, steps
        k0 = k1          # y holds the chunk's last state
    return Y[:filled], 0, steps


@_divergence_quiet
def _prescribed_result(system, settings, drive: PrescribedMotion, t_end, grid, h):
    knots, out_index = grid[:2]
    Mc, K, C, Minv, _, b, _ = system.kernel_arrays
    p = system.params
    I0 = p.hub_inertia + system.link_inertia     # an ideal drive: the rotor is bypassed
    model = (Mc, K, C, Minv, b, I0)
    n = Mc.shape[0]
    y0 = np.zeros(2 * n + 2)
    if settings.integrator == "rk4":
        Y, status, steps = _rk4_prescribed_chunked(drive, y0, knots, out_index, h, model)
        stats = {"integrator": "rk4", "step": h, "steps": int(steps)}
        detail = ""
    else:
        from scipy.integrate import solve_ivp   # the adaptive path only (0.3 s to import)

        scratch = np.zeros(3 * n + 2)

        def rhs(tt, yy):
            _prescribed_rate(yy, float(drive.rate(tt)), float(drive.acceleration(tt)), *model,
                             scratch)
            return scratch[:2 * n + 2].copy()
        out_t = knots[out_index]
        sol = solve_ivp(rhs, (0.0, t_end), y0, method=settings.method, t_eval=out_t,
                        rtol=settings.rtol, atol=settings.atol,
                        first_step=None)
        Y = sol.y.T
        finite = np.all(np.isfinite(Y), axis=1)
        status = 0 if sol.status == 0 and finite.all() else 1
        Y = Y[:np.argmin(finite)] if not finite.all() else Y   # the valid part only
        stats = {"integrator": settings.method, "rhs_evaluations": int(sol.nfev)}
        detail = "" if sol.status == 0 else sol.message
    t = knots[out_index][:len(Y)]
    theta, rate, accel = (np.asarray(f(t), float) for f in
                          (drive.angle, drive.rate, drive.acceleration))
    hub_torque = np.zeros(len(t))
    _prescribed_torques(np.ascontiguousarray(Y), rate, accel, *model, hub_torque,
                        np.zeros(3 * n + 2))
    q = np.column_stack([theta, Y[:, :n]])
    qd = np.column_stack([rate, Y[:, n:2 * n]])
    message = _status_message(status, settings, stats, detail)
    link, outputs = _link_histories(system, settings, Y, 0, n, rate, theta, I0, accel=accel)
    return _assemble(system, drive, t, q, qd, Y[:, 2 * n], Y[:, 2 * n + 1], hub_torque,
                     np.zeros(len(t)), 0, status == 0, message, stats, {}, link, outputs)


def _status_message(status: int, settings: AMMSettings, stats: dict, detail: str) -> str:
    if status == 0:
        return f"ok ({', '.join(f'{k}={v:.4g}' if isinstance(v, float) else f'{k}={v}' for k, v in stats.items())})"
    if status == 2:
        return (f"more than max_events = {settings.max_events} stick/slip switches: friction "
                f"chatters; raise AMMSettings.max_events or check friction_torque")
    # the advice is added by simulate, which knows the whole run
    return (f"integration failed (non-finite state{': ' + detail if detail else ''}): the "
            f"state diverged after the last sample returned")


def _output_map(system: AMMSystem, n_stations: int, width: int, d: int, dv: int
                ) -> np.ndarray:
    """W (width, n + 8 + n_x): one product Y @ W of the stored states (δ in columns d:d+n,
    δ̇ in dv:dv+n) gives every linear quantity the link's outputs need (remembered per
    layout): a = M̃δ (n), a·g, l·g, a·M⁻¹v_L, l·M⁻¹v_L (l = −Kδ − βKδ̇ the elastic and
    damping force, g = M⁻¹b, v_L = vᵢ(L)), the tip's v, v̇, slope ψ, the root strain
    (thickness/2) δ·vᵢ''(0) and the deflection at the stations."""
    key = (n_stations, width, d, dv)
    memo = system._station_memo
    if key not in memo:
        Mc, K, C, Minv, g, _, _ = system.kernel_arrays
        n = Mc.shape[0]
        _, shapes = system.station_shapes(n_stations)
        tip_accel = Minv @ system.tip_value
        W = np.zeros((width, n + 8 + shapes.shape[1]))
        rows, rates = slice(d, d + n), slice(dv, dv + n)
        W[rows, :n] = Mc
        W[rows, n] = Mc @ g
        W[rows, n + 1] = -K @ g
        W[rates, n + 1] = -C @ g
        W[rows, n + 2] = Mc @ tip_accel
        W[rows, n + 3] = -K @ tip_accel
        W[rates, n + 3] = -C @ tip_accel
        W[rows, n + 4] = system.tip_value
        W[rates, n + 5] = system.tip_value
        W[rows, n + 6] = system.tip_slope
        W[rows, n + 7] = 0.5 * system.params.thickness * system.root_curvature
        W[rows, n + 8:] = shapes
        memo[key] = W
    return memo[key]


@njit(cache=True)
def _row_histories(R, delta, delta_d, rate, theta, hub_terms, stuck, free_hub, accel, n, I0,
                   inertia, g_tip, L, mass, stiffness, coupling, kinetic, strain, tip_acc,
                   tip_position):
    """Row by row, from R = Y @ W (:func:`_output_map`) and the link coordinates: θ̈ into
    ``accel`` if ``free_hub`` (else ``accel`` is the prescribed θ̈), the kinetic energy of
    the hub side and link, the strain energy, the tip's normal acceleration and position.

    Torque drive: θ̈ = (−2θ̇ δ̇·M̃δ − θ̇² (M̃δ)·g − l·g + hub_terms) / (I₀ − bᵀg + δ·M̃δ), the
    block elimination of ``_accel`` (hub_terms: the joint spring's or the drive's torque on
    the hub; 0 where ``stuck``). One compiled pass replaces ~40 array operations (a third of
    the paper case's run time).
    """
    for t in range(R.shape[0]):
        dmd = 0.0
        dvd = 0.0
        for i in range(n):
            dmd += delta[t, i] * R[t, i]
            dvd += delta_d[t, i] * R[t, i]
        td = rate[t]
        rate2 = td * td
        if free_hub:
            if stuck[t]:
                accel[t] = 0.0
            else:
                accel[t] = (-2.0 * td * dvd - (rate2 * R[t, n] + R[t, n + 1]) + hub_terms[t]) \
                    / (I0 + dmd)
        tdd = accel[t]
        v, vd, psi = R[t, n + 4], R[t, n + 5], R[t, n + 6]
        vdd = rate2 * R[t, n + 2] + R[t, n + 3] - tdd * g_tip
        # flm_exu.control.tip_normal_acceleration's formula, row by row
        tip_acc[t] = ((vdd + tdd * L - rate2 * v) * math.cos(psi)
                      + (tdd * v + 2.0 * td * vd + rate2 * L) * math.sin(psi))
        cross = 0.0
        vmv = 0.0
        dkd = 0.0
        for i in range(n):
            cross += delta_d[t, i] * coupling[i]
            mi = 0.0
            ki = 0.0
            for j in range(n):
                mi += mass[i, j] * delta_d[t, j]
                ki += stiffness[i, j] * delta[t, j]
            vmv += delta_d[t, i] * mi
            dkd += delta[t, i] * ki
        kinetic[t] = 0.5 * (inertia + dmd) * rate2 + td * cross + 0.5 * vmv
        strain[t] = 0.5 * dkd
        c, s = math.cos(theta[t]), math.sin(theta[t])
        tip_position[t, 0] = L * c - v * s
        tip_position[t, 1] = L * s + v * c


def _link_histories(system: AMMSystem, settings: AMMSettings, Y: np.ndarray, d: int, dv: int,
                    rate: np.ndarray, theta: np.ndarray, inertia: float, accel=None,
                    hub_terms=None, stuck=None) -> tuple[dict, dict]:
    """The link's histories at the stored states Y (δ in columns d:d+n, δ̇ in dv:dv+n):
    (energies and tip: ``kinetic`` of hub side and link, ``strain``, ``tip``,
    ``tip_position``; the shape and sensors: ``stations``,
    ``deflection`` = δ · vᵢ(stations), ``root_strain`` = (thickness/2) Σ δᵢ vᵢ''(0), + in
    tension on the trailing − surface (v'' > 0 stretches y = −h/2), ``tip_acceleration``
    along the deformed normal at the tip (:func:`flm_exu.control.tip_normal_acceleration`)).

    ``accel``: θ̈ of a prescribed motion; None for a torque drive, whose θ̈ follows from the
    equations with ``hub_terms`` (the torque on the hub besides the link's) and ``stuck``.
    """
    Mc, _, _, _, g, _, c = system.kernel_arrays
    n = Mc.shape[0]
    rows = len(Y)
    R = Y @ _output_map(system, settings.n_stations, Y.shape[1], d, dv)
    free_hub = accel is None
    accel = np.zeros(rows) if free_hub else np.ascontiguousarray(accel, dtype=float)
    if hub_terms is None:
        hub_terms = np.zeros(rows)
    if stuck is None:
        stuck = np.zeros(rows, dtype=bool)
    kinetic, strain, tip_acc = np.zeros(rows), np.zeros(rows), np.zeros(rows)
    tip_position = np.zeros((rows, 2))
    _row_histories(R, Y[:, d:d + n], Y[:, dv:dv + n], np.ascontiguousarray(rate, dtype=float),
                   np.ascontiguousarray(theta, dtype=float), np.ascontiguousarray(hub_terms),
                   np.ascontiguousarray(stuck), free_hub, accel, n, float(c[0] - c[7]),
                   float(inertia), float(g @ system.tip_value), system.params.length,
                   system.mass, system.stiffness, system.coupling, kinetic, strain, tip_acc,
                   tip_position)
    stations, _ = system.station_shapes(settings.n_stations)
    link = {"kinetic": kinetic, "strain": strain, "tip": R[:, n + 4],
            "tip_position": tip_position}
    outputs = {"stations": stations, "deflection": R[:, n + 8:], "root_strain": R[:, n + 7],
               "tip_acceleration": tip_acc}
    return link, outputs


def _torque_link_histories(system, settings, Y, u, friction, stuck) -> tuple[dict, dict]:
    """:func:`_link_histories` of a torque drive: θ̈ from ``_accel``'s equations at the
    stored states, the input ``u`` and the ``friction`` torque as the run had them, θ̈ = 0
    where a rigid-joint rotor is ``stuck``."""
    c = system.kernel_arrays[6]
    Ks, G, cb = c[2], c[3], c[4]
    n = system.mass.shape[0]
    h = 1 if system.has_rotor else 0
    nq = h + 1 + n
    if h == 1:
        hub_terms, stuck = Ks * (Y[:, 0] - Y[:, 1]), None
    else:
        hub_terms = G * (u - cb * G * Y[:, nq] + friction)
    return _link_histories(system, settings, Y, h + 1, nq + h + 1, Y[:, nq + h], Y[:, h],
                           system.hub_side_inertia, hub_terms=hub_terms, stuck=stuck)


def _assemble(system, drive, t, q, qd, dissipated, input_work, hub_torque, joint, h_idx,
              success, message, stats, extra, link, outputs):
    """SimulationResult from coordinates (h_idx: index of θ in q), the link's histories and
    its shape and sensors (:func:`_link_histories`)."""
    p = system.params
    n = system.mass.shape[0]
    theta, theta_d = q[:, h_idx], qd[:, h_idx]
    kinetic = link["kinetic"]
    if system.has_rotor and h_idx == 1:
        kinetic = kinetic + 0.5 * system.rotor_inertia * qd[:, 0] ** 2
        rotor = p.gear_ratio * q[:, 0]
    else:
        rotor = p.gear_ratio * theta
    energy = EnergyRecord(kinetic=kinetic, strain=link["strain"], joint=joint,
                          dissipated=dissipated, input_work=input_work)
    extra = dict(extra, modal_coordinates=q[:, h_idx + 1:].reshape(len(t), n))
    return SimulationResult(model="amm", t=t, hub_angle=theta, hub_rate=theta_d,
                            rotor_angle=rotor, tip_deflection=link["tip"],
                            tip_position=link["tip_position"], hub_torque=hub_torque,
                            energy=energy, success=success, message=message, params=p,
                            settings=system.settings, drive=drive.to_dict(), stats=stats,
                            extra=extra, **outputs)


def _clamped_omega_lower_bound(p: LinkParams) -> float:
    """Dunkerley's lower bound on the first clamped-free angular frequency with the payload
    [rad/s]: 1/ω₁² ≤ 1/ω_b² + 1/ω_m² + 1/ω_J².

    The largest Rayleigh quotient of a sum of mass operators is at most the sum of each one's:
    ω_b = 1.8751² √(EI/(ρA L⁴)) for the bare link, ω_m² = 3EI/(m_p L³) for the tip mass on a
    massless link, ω_J² = EI/(J_p L) for the tip inertia alone.
    """
    EI, L = p.bending_stiffness, p.length
    inverse = p.mass_per_length * L**4 / (1.8751040687 ** 4 * EI)
    inverse += p.payload_mass * L**3 / (3.0 * EI) + p.payload_inertia * L / EI
    return 1.0 / math.sqrt(inverse)


#: the stiffening companion is skipped when the first-order estimate is below this fraction
#: of ``max_stiffening_error`` (the estimate was 0.8 … 5.5 x the companion's error measured)
_STIFFENING_SKIP = 0.2


def _first_order_stiffening(system: AMMSystem, t: np.ndarray, rate: np.ndarray) -> float:
    """κ (ω₁ ∫θ̇² dt + max θ̇²): the phase drift of the first mode over the run and the static
    change of its stiffness, from the stiffening's relative stiffness change κ θ̇² [-]."""
    kappa, omega = system.stiffening_sensitivity
    rate2 = rate * rate
    if len(t) < 2:
        return 0.0
    integral = float(np.dot(0.5 * (rate2[1:] + rate2[:-1]), np.diff(t)))
    return kappa * (omega * integral + float(np.max(rate2)))


def _companion_tip(system: AMMSystem, settings: AMMSettings, drive: Drive, t_end: float,
                   grid: tuple, h: float | None, companion: AMMSystem | None = None
                   ) -> np.ndarray:
    """Tip deflection [m] at the run's samples of a companion of a run on the run's grid: by
    default the stiffened one (the same basis, modes and step, ``geometric_stiffening=True``;
    its system is cached like the run's own); a given ``companion`` (more modes) takes the
    smaller of the run's step and its stability limit."""
    if companion is None:
        companion = system.stiffened_companion
        if h is not None and settings.dt is None and drive.prescribed:
            # the spin stiffens the companion's modes: its spectrum at the peak rate is its own
            h = min(h, _step_memo(companion, companion.settings, drive, t_end, grid[0])[0])
    elif h is not None:
        # stable for the companion's spectrum (its higher modes' phase need not be exact:
        # they only carry the part of the tip the run lacks)
        lam_max = float(np.max(np.abs(_spectrum(companion, drive, grid[0]))))
        h = min(h, settings.step_safety / lam_max) if lam_max > 0 else h
    csettings = companion.settings
    if (h is not None and not drive.prescribed
            and system.params.friction_torque == 0.0):
        # the default path: the kernel alone, no energies or result assembled
        knots, out_index, u_a, slope = grid
        nq, n = companion.n_coordinates, companion.mass.shape[0]
        m = 2 * nq + 2
        Y = np.zeros((len(out_index), m))
        filled, _, _ = _integrate_smooth(
            np.zeros(m), knots, out_index, u_a, slope, h, *companion.kernel_arrays, Y,
            np.zeros(len(out_index)), np.zeros((4, m)), np.zeros(m), np.zeros(nq),
            np.zeros(n))
        return Y[:filled, nq - n:nq] @ companion.tip_value
    if drive.feedback:
        drive = _Replay()              # the held torques are in the grid: run them open loop
    run = _prescribed_result if drive.prescribed else _torque_drive_result
    return np.asarray(run(companion, csettings, drive, t_end, grid, h).tip_deflection)


class _Replay(TorqueDrive):
    """Stand-in drive of a companion run whose torque table is given in the grid."""

    piecewise_linear = True

    def torque(self, t):
        raise TypeError("a replayed torque is given by its grid")

    def breakpoints(self, t_end):
        return np.zeros(0)

    def to_dict(self):
        return {"type": "Replay"}


@_divergence_quiet
def _stiffening_estimate(system: AMMSystem, settings: AMMSettings, drive: Drive,
                         t_end: float, grid: tuple, h: float | None, hub_rate: np.ndarray):
    """The stiffening check of a run without geometric stiffening, for ``finalize``: a
    callable (t, tip, threshold) -> :class:`flm_exu.checks.stiffening.StiffeningEstimate`."""
    from ...checks import stiffening

    def estimate(t, tip, threshold):
        start = time.perf_counter()
        rate = np.asarray(hub_rate[:len(t)], dtype=float)
        coarse = stiffening.coarse_output(t)
        # (a few samples of the rate underestimate its integral and peak: no skip then)
        first_order = math.inf if coarse else _first_order_stiffening(system, t, rate)
        if first_order <= _STIFFENING_SKIP * threshold:
            return stiffening.StiffeningEstimate(
                math.nan, None, time.perf_counter() - start,
                f"skipped: first-order estimate {first_order:.3g} <= {_STIFFENING_SKIP:g} x "
                f"max_stiffening_error")
        if (settings.n_modes > stiffening.COMPANION_MODES or coarse) and not drive.feedback:
            # two cheap 4-mode runs instead of one with all the run's modes (and its step);
            # on their own fine grid when the run's is too coarse to give a tip's peak
            return stiffening.estimate(system.params, drive, t_end, t, threshold=threshold)
        try:
            stiff = _companion_tip(system, settings, drive, t_end, grid, h)[:len(t)]
        except Exception as exc:    # noqa: BLE001  (an estimate must never break the run)
            return stiffening.StiffeningEstimate(
                math.nan, None, time.perf_counter() - start,
                f"the stiffened companion cannot run ({type(exc).__name__}: {exc})", 0.0)
        note, valid_until = "", None
        n_ok = finite_length(stiff)
        if len(stiff) < len(t) or n_ok < len(stiff):
            # compare the part before the companion diverged; nothing vouches beyond it
            note = "the stiffened companion diverged"
            valid_until = float(t[n_ok - 1]) if n_ok else 0.0
            t, tip, stiff = t[:n_ok], tip[:n_ok], stiff[:n_ok]
        peak = float(np.max(np.abs(stiff), initial=0.0))
        wall = time.perf_counter() - start
        if peak == 0.0 and note:
            return stiffening.StiffeningEstimate(math.nan, None, wall, note, valid_until)
        return compare_tips(t, tip, stiff, peak, threshold, wall_time=wall, note=note,
                            valid_until=valid_until)

    return estimate


def _truncation_modes(n: int) -> int:
    """Modes of the truncation check's companion: twice the run's up to 4, then 4 more (the
    tip's truncation error falls as about n⁻⁷ beyond 4 modes: 8e-4 → 6e-6 from 4 to 8 on
    the paper case, so 4 more modes cut it well over 4-fold; 2n modes would need an RK4 step
    for a mode (2n/n)² = 4x faster, 16 modes 25x the 8-mode run's cost), at most 40."""
    return min(n + min(n, 4), _MAX_MODES)


def _truncation_estimate(system: AMMSystem, settings: AMMSettings, drive: Drive,
                         t_end: float, grid: tuple, replay: tuple | None, h: float | None):
    """The mode-truncation check of a run, for ``finalize``: a callable (t, tip, threshold)
    -> :class:`flm_exu.checks.validity.CompanionEstimate` (see ``AMMSettings.max_truncation_error``).
    """
    from ...checks.stiffening import COARSEST_OUTPUT, coarse_output

    more = _truncation_modes(settings.n_modes)
    companion = replace(settings, n_modes=more, dt=None, max_truncation_error=None,
                        max_stiffening_error=None, max_deflection=None,
                        output_step=min(settings.output_step, COARSEST_OUTPUT))

    def estimate(t, tip, threshold):
        start = time.perf_counter()
        if more == settings.n_modes:
            return CompanionEstimate(math.nan, None, 0.0,
                                     f"skipped: {more} modes, the most the model takes")
        label = f"the {more}-mode companion"
        try:
            if coarse_output(t) and replay is None:
                # on its own 1 ms grid: a few samples would miss the tip's peak
                run = simulate(system.params, drive, t_end, companion)
                times, values = np.asarray(run.t, dtype=float), np.asarray(run.tip_deflection)
                failed = "" if run.success else run.message[:160]
            else:
                # the run's own grid (or, under feedback, its held torques open loop)
                richer = build_system(system.params, companion, system.shapes)
                grid_used = replay if replay is not None else grid
                values = _companion_tip(system, settings, _Replay() if replay is not None
                                        else drive, t_end, grid_used, h, richer)[:len(t)]
                times, failed = np.asarray(t, dtype=float)[:len(values)], ""
        except Exception as exc:    # noqa: BLE001  (an estimate must never break the run)
            return CompanionEstimate(math.nan, None, time.perf_counter() - start,
                                     f"{label} cannot run ({type(exc).__name__}: {exc})", 0.0)
        n_ok = finite_length(values)
        if not failed and (n_ok < len(values) or times[n_ok - 1 if n_ok else 0] < t[-1] - 1e-12
                           or n_ok == 0):
            failed = "diverged"
        note = f"{label} failed ({failed})" if failed else ""
        times, values = times[:n_ok], values[:n_ok]
        wall = time.perf_counter() - start
        if n_ok == 0:
            return CompanionEstimate(math.nan, None, wall, note, 0.0)
        inside = t <= times[-1] + 1e-12
        peak = float(np.max(np.abs(values[times <= t[-1] + 1e-12]), initial=0.0))
        valid_until = (float(t[inside][-1]) if inside.any() else 0.0) if note else None
        # e_n <= d + e_2n <= d + e_n/4 for an error that falls >= 4-fold per doubling
        return compare_tips(t[inside], np.asarray(tip)[inside],
                            np.interp(t[inside], times, values), peak, threshold,
                            factor=4.0 / 3.0, wall_time=wall, note=note,
                            valid_until=valid_until)

    return estimate


def _validity_limits(system: AMMSystem, settings: AMMSettings, drive: Drive,
                     result: SimulationResult, stiffening_estimate=None) -> ValidityLimits:
    """The AMM's range, with advice that fits this run."""
    # the hub rate reached (for a prescribed motion, the motion's own rate)
    rate = float(np.max(np.abs(result.hub_rate), initial=0.0))
    spin = ""
    # the spin changes the first clamped frequency by about (rate/omega_c)^2: advise the
    # stiffening where that is 10 % or more. Dunkerley's lower bound decides most runs
    # without solving the clamped beam (a few ms for every new parameter set)
    if (not settings.geometric_stiffening and rate > 0.3 * _clamped_omega_lower_bound(
            system.params) and rate > 0.3 * system.first_clamped_omega):
        omega_c = system.first_clamped_omega
        spin = (f"set AMMSettings.geometric_stiffening=True (the hub turns at up to "
                f"{rate:.3g} rad/s against a first clamped frequency of {omega_c:.3g} rad/s: "
                f"without the centrifugal stiffening the spin softens the link, and beyond "
                f"that frequency the linear model diverges), or ")
    if settings.integrator == "adaptive":
        step = "tighter AMMSettings.rtol/atol or another method"
    elif settings.dt is not None:
        step = "a smaller AMMSettings.dt (or dt=None) or step_safety"
    else:
        step = "a smaller AMMSettings.step_safety"
    return ValidityLimits(
        max_deflection=settings.max_deflection,
        max_energy_residual=settings.max_energy_residual,
        owner="AMMSettings",
        range_advice=f"{spin}use the 'ancf' model for large deflection",
        residual_advice=("use a smaller AMMSettings.dt (or dt=None: the automatic step is "
                         "refined until the residual is below a tenth of the bound), or "
                         "integrator='adaptive'"),
        divergence_advice=(f"try {step}, "
                           + ("AMMSettings.geometric_stiffening=True, "
                              if not settings.geometric_stiffening else "")
                           + "or the 'ancf' model"),
        max_stiffening_error=(None if settings.geometric_stiffening
                              else settings.max_stiffening_error),
        stiffening_estimate=stiffening_estimate,
        stiffening_advice=("set AMMSettings.geometric_stiffening=True (the same run with the "
                           "stiffening term; or the 'ancf' model), or "
                           "AMMSettings.max_stiffening_error=None to accept the linear result"))


def _step_error(result: SimulationResult, settings: AMMSettings) -> float | None:
    """The run's relative energy residual if the step, not the model's range, is to blame.

    None if the deflection left the range before anything else went wrong (a finer step will
    not bring it back); inf if the state diverged within the range.
    """
    residual = np.asarray(result.energy.residual)
    work = np.asarray(result.energy.input_work)
    tip = np.abs(np.asarray(result.tip_deflection))
    bound = (math.inf if settings.max_deflection is None
             else settings.max_deflection * result.params.length)
    if result.success and len(residual) == len(result.t):
        # the usual case, in three reductions: a finished run, every value finite
        peak_residual = float(np.max(np.abs(residual), initial=0.0))
        scale = float(np.max(np.abs(work), initial=0.0))
        peak_tip = float(np.max(tip, initial=0.0))
        if math.isfinite(peak_residual + scale + peak_tip):
            if not peak_tip <= bound:
                return None
            return 0.0 if scale == 0.0 else peak_residual / scale
    ok = np.isfinite(residual) & np.isfinite(work) & np.isfinite(tip)
    n = len(ok) if ok.all() else int(np.argmin(ok))
    tip = tip[:n]
    if np.any(~(tip <= bound)):
        return None
    if n < len(result.t) or not result.success:
        return math.inf if result.message.startswith("integration failed") else None
    scale = float(np.max(np.abs(work[:n]), initial=0.0))
    if scale == 0.0:
        return 0.0
    return float(np.max(np.abs(residual[:n]), initial=0.0)) / scale


def simulate(params: LinkParams, drive: Drive, t_end: float,
             settings: AMMSettings | None = None) -> SimulationResult:
    """Simulate the AMM model from rest (use :func:`flm_exu.simulate` as the entry point).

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
    settings = settings or AMMSettings()
    start, one_off = time.perf_counter(), _oneoff.mark()
    prescribed = bool(drive.prescribed)
    shapes = resolve_shapes(settings, prescribed)
    system = build_system(params, settings, shapes)
    if not prescribed:
        _require_free_hub(system)
    if drive.feedback:
        if settings.integrator != "rk4":
            raise ValueError("the amm model runs a Feedback drive with AMMSettings.integrator="
                             "'rk4' only (steps end at every sample instant)")
        if settings.dt is not None:
            drive.steps_per_sample(settings.dt, "the amm model (AMMSettings.dt)")
    grid = _time_grid(t_end, settings, drive)
    run = _prescribed_result if prescribed else _torque_drive_result
    h = None
    if settings.integrator == "rk4":
        h, rule = _step_memo(system, settings, drive, t_end, grid[0])
        _check_step_count(_rk4_steps(grid[0], h), h, rule, t_end)
        result = run(system, settings, drive, t_end, grid, h)
        refinements = 0
        error = _step_error(result, settings)
        # the a-priori rule sees the spectrum at rest only: if the residual still shows a
        # step error, halve the automatic step (RK4: ~16 x less error per halving)
        # (not under feedback: a rerun would call the controller again for the same samples)
        while (settings.dt is None and not drive.feedback and refinements < _MAX_REFINEMENTS
               and error is not None
               and error > _REFINE_TARGET * settings.max_energy_residual
               and _rk4_steps(grid[0], 0.5 * h) <= _MAX_STEPS):
            h, refinements = 0.5 * h, refinements + 1
            del result           # the finer run replaces it: never hold two runs' arrays
            finer = run(system, settings, drive, t_end, grid, h)
            finer_error = _step_error(finer, settings)
            result, improved = finer, (finer_error is not None and finer_error < 0.5 * error)
            error = finer_error
            if not improved:
                break
        result.stats = dict(result.stats, step_rule=rule, refinements=refinements)
    else:
        result = run(system, settings, drive, t_end, grid, None)
    result.stats = dict(result.stats, shapes=shapes)
    if result.success:
        result.message = _status_message(0, settings, result.stats, "")
    check = None
    replay = result.__dict__.pop("_replay_grid", None)
    if not settings.geometric_stiffening and settings.max_stiffening_error is not None:
        # under feedback the companion replays the torques the controller held (open loop)
        check = _stiffening_estimate(system, settings, drive, t_end,
                                     grid if replay is None else replay,
                                     result.stats.get("step", h), result.hub_rate)
    limits = _validity_limits(system, settings, drive, result, check)
    if settings.max_truncation_error is not None:
        limits = replace(limits, companions=(CompanionCheck(
            "truncation", settings.max_truncation_error,
            _truncation_estimate(system, settings, drive, t_end, grid, replay,
                                 result.stats.get("step", h)),
            f"from the mode truncation (estimate: its change against "
            f"{_truncation_modes(settings.n_modes)} modes)",
            "AMMSettings.max_truncation_error",
            f"{settings.n_modes} modes do not resolve this run; raise AMMSettings.n_modes "
            f"(e.g. to {_truncation_modes(settings.n_modes)}), or set "
            f"max_truncation_error=None to accept the truncation"),))
    if not result.success and result.message.startswith("integration failed"):
        result.message += "; " + limits.divergence_advice
    result = finalize(result, limits)
    result.wall_time = time.perf_counter() - start      # the checks included
    return _oneoff.split(result, one_off)   # numba's compilation, first imports apart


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
    beam's own modes. Used by :func:`flm_exu.figures.mode_shapes`.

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
    if isinstance(settings, dict):
        settings = AMMSettings(**settings)
    n = integer("mode_shapes", "n", n, low=1, high=_MAX_MODES)
    if settings is None:
        settings = AMMSettings(n_modes=n)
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
    settings = settings or AMMSettings()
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
    if settings.integrator == "adaptive":
        per_sample += state + 1      # solve_ivp's own copy of the outputs (sol.y, sol.t)
    chunk = 0
    if drive.prescribed and settings.integrator == "rk4":
        chunk = _CHUNK_STEPS * (state + 16)   # one chunk's states, step times, rates, stages
    return int(8 * (samples * per_sample + chunk))
