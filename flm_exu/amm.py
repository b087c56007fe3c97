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

With the modal integrals of :mod:`flm_exu.beam_modes` (mass M, centrifugal mass M̃, coupling b,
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
``shapes="hub"`` (default): vᵢ = wᵢ − x wᵢ'(0) with wᵢ the eigenmodes of the beam clamped to the
hub (hub, rotor and joint spring, payload in the boundary conditions). Together with θ (and φ)
they span the first n+1 exact eigenmodes of the linear system, so the linearised AMM reproduces
the frequency equation's first n frequencies exactly. ``shapes="clamped"``: the clamped-free
modes with the payload; a Ritz basis whose frequencies converge from above as n grows.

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
``"rk4"``: fixed-step classical Runge–Kutta as in the paper, compiled with numba. Steps end
exactly on every output time and every breakpoint of the drive, and are at most
``step_safety / max|λ|`` with λ the eigenvalues of the linearised damped system (RK4 is stable
up to |hλ| ≈ 2.8), unless ``dt`` is given. ``"adaptive"``: ``scipy.integrate.solve_ivp``
(DOP853 by default) with the switching instants as terminal events. The dissipated energy and
the input work are integrated as extra states by the same integrator, so the energy balance
measures the integrator's error alone.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp
from scipy.linalg import eigh, eigvals

from .beam_modes import BeamProblem, kelvin_voigt_coefficient, modal_integrals, solve_modes
from .drives import BangBang, Drive, PrescribedMotion, TabulatedTorque, TorqueDrive
from .params import LinkParams
from .results import EnergyRecord, SimulationResult

__all__ = ["AMMSettings", "AMMSystem", "simulate", "natural_frequencies"]

_SHAPES = ("hub", "clamped")
_INTEGRATORS = ("rk4", "adaptive")
_MAX_MODES = 40


@dataclass(frozen=True)
class AMMSettings:
    """Numerical options of the assumed-modes model.

    Parameters
    ----------
    n_modes : int
        Number of flexible modes n, 1 ≤ n ≤ 40 (the paper: 2).
    shapes : {"hub", "clamped"}
        Mode shapes: eigenmodes of the beam on the hub, or clamped-free modes with payload.
    geometric_stiffening : bool
        Include the centrifugal stiffening of the modes (see the module docstring).
    integrator : {"rk4", "adaptive"}
        Fixed-step RK4 (compiled) or scipy's adaptive ``solve_ivp``.
    dt : float or None
        RK4 step [s]; None chooses ``step_safety / max|λ|`` (and never more than the output
        step). Must be within RK4's stability limit for the highest retained mode.
    step_safety : float
        |h λ_max| of the automatic RK4 step, 0 < value ≤ 2 (stability ends near 2.8).
    output_step : float
        Sampling interval of the result [s], > 0.
    method : str
        ``solve_ivp`` method for the adaptive integrator.
    rtol, atol : float
        Tolerances of the adaptive integrator (atol on states in rad, rad/s, J).
    max_events : int
        Most stick/slip switches allowed in one run before it is reported as failed.
    """

    n_modes: int = 2
    shapes: str = "hub"
    geometric_stiffening: bool = False
    integrator: str = "rk4"
    dt: float | None = None
    step_safety: float = 0.5
    output_step: float = 1e-3
    method: str = "DOP853"
    rtol: float = 1e-9
    atol: float = 1e-12
    max_events: int = 100_000

    def __post_init__(self) -> None:
        if isinstance(self.n_modes, bool) or not isinstance(self.n_modes, (int, np.integer)) \
                or not 1 <= self.n_modes <= _MAX_MODES:
            raise ValueError(f"AMMSettings.n_modes = {self.n_modes!r} is out of range: valid "
                             f"range is integers 1..{_MAX_MODES}")
        if self.shapes not in _SHAPES:
            raise ValueError(f"AMMSettings.shapes = {self.shapes!r}; valid: {', '.join(_SHAPES)}")
        if self.integrator not in _INTEGRATORS:
            raise ValueError(f"AMMSettings.integrator = {self.integrator!r}; valid: "
                             f"{', '.join(_INTEGRATORS)}")
        for key, hi in (("dt", math.inf), ("output_step", math.inf), ("step_safety", 2.0),
                        ("rtol", 1e-2), ("atol", 1.0)):
            value = getattr(self, key)
            if value is None and key == "dt":
                continue
            if not isinstance(value, (int, float)) or not 0 < value <= hi:
                raise ValueError(f"AMMSettings.{key} = {value!r} is out of range: valid range "
                                 f"is (0, {hi:g}]")
        if self.max_events < 1:
            raise ValueError(f"AMMSettings.max_events = {self.max_events!r} must be >= 1")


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
    hub_side_inertia : float
        I₀ = I_h + link + payload inertia about the pivot (+ G² I_r for a rigid joint) [kg m²].
    link_inertia : float
        Link and payload inertia about the pivot, ρAL³/3 + m_p L² + J_p [kg m²].
    rotor_inertia : float
        G² I_r [kg m²], the rotor's inertia at the gearbox output.
    tip_value : ndarray
        vᵢ(L), to get the tip deflection [m per unit δ].
    """

    params: LinkParams
    settings: AMMSettings
    mass: np.ndarray
    mass_centrifugal: np.ndarray
    coupling: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    hub_side_inertia: float
    link_inertia: float
    rotor_inertia: float
    tip_value: np.ndarray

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
    def kernel_arrays(self) -> tuple[tuple, np.ndarray]:
        """(mats, consts) of the compiled kernels.

        mats = (M, M̃, b, K, βK, M⁻¹, g = M⁻¹b); consts = (I₀, G²I_r, K_s, G, c_b, T_s,
        has_rotor, bᵀg).
        """
        inverse = np.linalg.inv(self.mass)
        inverse = 0.5 * (inverse + inverse.T)
        g = inverse @ self.coupling
        p = self.params
        consts = np.array([self.hub_side_inertia, self.rotor_inertia, p.joint_stiffness or 0.0,
                           p.gear_ratio, p.bearing_damping, p.friction_torque,
                           1.0 if self.has_rotor else 0.0, self.coupling @ g])
        return (self.mass, self.mass_centrifugal, self.coupling, self.stiffness, self.damping,
                inverse, g), consts

    @cached_property
    def max_eigenvalue_modulus(self) -> float:
        """max |λ| of the linearised damped system [1/s]: what limits an explicit step."""
        M, C, K = self.linear_matrices()
        size = M.shape[0]
        A = np.zeros((2 * size, 2 * size))
        A[:size, size:] = np.eye(size)
        A[size:, :size] = -np.linalg.solve(M, K)
        A[size:, size:] = -np.linalg.solve(M, C)
        return float(np.max(np.abs(eigvals(A))))


@lru_cache(maxsize=64)
def build_system(params: LinkParams, settings: AMMSettings) -> AMMSystem:
    """Mode shapes and modal integrals for ``params`` (cached: both are frozen)."""
    p = params
    if settings.shapes == "hub":
        problem = BeamProblem.from_params(p, root="hub")
    else:
        problem = BeamProblem(length=p.length, bending_stiffness=p.bending_stiffness,
                              mass_per_length=p.mass_per_length, root="clamped",
                              tip_mass=p.payload_mass, tip_inertia=p.payload_inertia)
    integrals = modal_integrals(solve_modes(problem, settings.n_modes))
    centrifugal = integrals.mass_centrifugal
    if settings.geometric_stiffening:
        centrifugal = centrifugal - integrals.geometric_stiffness
    beta = kelvin_voigt_coefficient(p)
    inertia = p.hub_inertia + integrals.link_inertia
    if p.rigid_joint:
        inertia += p.reflected_rotor_inertia
    # the hub angle's own inertia once the modes are accounted for: zero for a massless hub,
    # where θ would be a constraint rather than a degree of freedom
    schur = inertia - integrals.coupling @ np.linalg.solve(integrals.mass, integrals.coupling)
    if not schur > 1e-9 * inertia:
        raise ValueError(f"LinkParams.hub_inertia = {p.hub_inertia:g} kg m^2 leaves the hub "
                         f"without inertia of its own in the amm model; use hub_inertia "
                         f"(+ G^2 rotor_inertia for a rigid joint) > 0")
    return AMMSystem(params=p, settings=settings, mass=integrals.mass,
                     mass_centrifugal=centrifugal, coupling=integrals.coupling,
                     stiffness=integrals.stiffness, damping=beta * integrals.stiffness,
                     hub_side_inertia=inertia, link_inertia=integrals.link_inertia,
                     rotor_inertia=p.reflected_rotor_inertia,
                     tip_value=integrals.tip_value)


# ------------------------------------------------------------------------------------------
# Compiled kernels. Layout of the state y = [q (nq), q̇ (nq), E_dissipated, W_input].
# Rotor coordinate index 0 (the hub itself for a rigid joint); hub index h; modes from h+1.
# ``consts`` = (I0, Jr, Ks, G, c_b, T_s, has_rotor)
# ------------------------------------------------------------------------------------------
def _workspace(nq: int, n: int):
    """Scratch arrays of the kernels, allocated once per run (the kernels allocate nothing)."""
    dyn = (np.zeros(nq), np.zeros(n))
    rk = tuple(np.zeros(2 * nq + 2) for _ in range(6))
    return dyn, rk


@njit(cache=True, inline="always")
def _dynamics(y, u, stick, slip_sign, mats, consts, ws):
    """Accelerations (into ws[0]); returns friction torque (motor side), input and dissipated power.

    ``stick``: the rotor is held by stiction (its rate is zero and stays zero); otherwise the
    rotor slips with kinetic friction −T_s·slip_sign. The mass matrix [[m(δ), bᵀ], [b, M]]
    is solved by block elimination with the constant M⁻¹ and g = M⁻¹b precomputed: only the
    scalar m(δ) − bᵀg changes with the state (a rotor row, if any, is uncoupled in the mass).
    """
    Md, Mc, b, K, C, Minv, g = mats
    qdd, fd = ws
    I0, Jr, Ks, G, cb, Ts = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    bg = consts[7]
    n = Md.shape[0]
    h = 1 if consts[6] > 0.5 else 0
    d0 = h + 1
    nq = d0 + n
    th_d = y[nq + h]
    dmd = 0.0
    dmv = 0.0
    p_struct = 0.0
    gf = 0.0
    for i in range(n):
        a = 0.0
        c = 0.0
        ks = 0.0
        cs = 0.0
        for j in range(n):
            a += Mc[i, j] * y[d0 + j]
            c += Mc[i, j] * y[nq + d0 + j]
            ks += K[i, j] * y[d0 + j]
            cs += C[i, j] * y[nq + d0 + j]
        dmd += y[d0 + i] * a
        dmv += y[d0 + i] * c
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


@njit(cache=True, inline="always")
def _derivative(y, u, stick, slip_sign, mats, consts, ws, dy):
    """dy/dt of y = [q, q̇, E_diss, W_in] (into dy)."""
    nq = (y.shape[0] - 2) // 2
    _, p_in, p_diss = _dynamics(y, u, stick, slip_sign, mats, consts, ws)
    qdd = ws[0]
    for i in range(nq):
        dy[i] = y[nq + i]
        dy[nq + i] = qdd[i]
    dy[2 * nq] = p_diss
    dy[2 * nq + 1] = p_in


@njit(cache=True)
def _rk4(y, t, h, u_a, slope, t_a, stick, slip_sign, mats, consts, ws, rk, out):
    """One classical RK4 step of size h from (t, y) into out; u(t) = u_a + slope (t − t_a)."""
    k1, k2, k3, k4, yt, _ = rk
    m = y.shape[0]
    u0 = u_a + slope * (t - t_a)
    um = u0 + 0.5 * h * slope
    _derivative(y, u0, stick, slip_sign, mats, consts, ws, k1)
    for i in range(m):
        yt[i] = y[i] + 0.5 * h * k1[i]
    _derivative(yt, um, stick, slip_sign, mats, consts, ws, k2)
    for i in range(m):
        yt[i] = y[i] + 0.5 * h * k2[i]
    _derivative(yt, um, stick, slip_sign, mats, consts, ws, k3)
    for i in range(m):
        yt[i] = y[i] + h * k3[i]
    _derivative(yt, u0 + h * slope, stick, slip_sign, mats, consts, ws, k4)
    for i in range(m):
        out[i] = y[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True)
def _holding_torque(y, u, mats, consts, ws):
    """Friction torque that would keep the rotor at rest in state y [N m, motor side]."""
    friction, _, _ = _dynamics(y, u, True, 0.0, mats, consts, ws)
    return friction


@njit(cache=True)
def _switch_fn(y, u, stick, slip_sign, mats, consts, ws):
    """Switching function: > 0 while the current friction state holds, crosses 0 at a switch.

    Slip: slip_sign · α̇ (the rotor rate reaching zero). Stick: T_s − |holding torque|.
    """
    if stick:
        return consts[5] - abs(_holding_torque(y, u, mats, consts, ws))
    return slip_sign * y[(y.shape[0] - 2) // 2]


@njit(cache=True)
def _friction_at_step_start(y, u, stick, slip_sign, check_stick, mats, consts, ws):
    """Friction state for the step starting at state y: (stick, slip_sign).

    Sticking is decided only where the rotor came to rest (``check_stick``); a rotor that
    sticks, or is at rest, slips once the holding torque exceeds T_s (also when the input
    jumps), against that torque. The rotor rate of a rotor that sticks is set to zero in y.
    """
    fr = _holding_torque(y, u, mats, consts, ws)
    if abs(fr) <= consts[5]:
        if check_stick:
            y[(y.shape[0] - 2) // 2] = 0.0
            return True, slip_sign
        return stick, slip_sign
    return False, (-1.0 if fr > 0.0 else 1.0)


@njit(cache=True)
def _friction_after_switch(y, u, stick, slip_sign, mats, consts, ws):
    """Friction state after a located switch at state y: (stick, slip_sign, check_stick).

    A sticking rotor whose holding torque reached T_s slips against it; a slipping rotor whose
    rate reached zero is set exactly at rest, to stick or reverse as the next step decides.
    """
    if stick:
        fr = _holding_torque(y, u, mats, consts, ws)
        return False, (-1.0 if fr > 0.0 else 1.0), False
    y[(y.shape[0] - 2) // 2] = 0.0
    return False, slip_sign, True


@njit(cache=True)
def _locate(y, t, h, u_a, slope, t_a, stick, slip_sign, mats, consts, ws, rk):
    """Step size τ in (0, h] at which the switching function of an RK4 step from y vanishes.

    Illinois-modified regula falsi on τ ↦ g(RK4(y, τ)), g(0) ≥ 0 > g(h), to |Δτ| < 1e-13 s.
    The state at τ is left in rk[5].
    """
    y_try = rk[5]
    lo, hi = 0.0, h
    g_lo = _switch_fn(y, u_a + slope * (t - t_a), stick, slip_sign, mats, consts, ws)
    _rk4(y, t, h, u_a, slope, t_a, stick, slip_sign, mats, consts, ws, rk, y_try)
    g_hi = _switch_fn(y_try, u_a + slope * (t + h - t_a), stick, slip_sign, mats, consts, ws)
    side = 0
    for _ in range(200):
        if hi - lo < 1e-13:
            break
        tau = (lo * g_hi - hi * g_lo) / (g_hi - g_lo) if g_lo != g_hi else 0.5 * (lo + hi)
        if not lo < tau < hi:
            tau = 0.5 * (lo + hi)
        _rk4(y, t, tau, u_a, slope, t_a, stick, slip_sign, mats, consts, ws, rk, y_try)
        g = _switch_fn(y_try, u_a + slope * (t + tau - t_a), stick, slip_sign, mats, consts, ws)
        if g > 0.0:
            lo, g_lo = tau, g
            if side == 1:
                g_hi *= 0.5
            side = 1
        elif g < 0.0:
            hi, g_hi = tau, g
            if side == -1:
                g_lo *= 0.5
            side = -1
        else:
            return tau
    _rk4(y, t, hi, u_a, slope, t_a, stick, slip_sign, mats, consts, ws, rk, y_try)
    return hi


@njit(cache=True)
def _integrate_rk4(y0, knots, out_index, u_a, slope, h_max, mats, consts, ws, rk,
                   max_events):
    """Fixed-step RK4 with located stick/slip switches over the intervals between ``knots``.

    Returns (Y at the output knots, stick flags there, status, steps, events):
    status 0 ok, 1 non-finite state, 2 too many friction switches.
    """
    nq = (y0.shape[0] - 2) // 2
    m = y0.shape[0]
    n_out = out_index.shape[0]
    Y = np.zeros((n_out, m))
    stuck = np.zeros(n_out, dtype=np.bool_)
    Ts = consts[5]
    y = y0.copy()
    y_new = np.zeros(m)
    stick = False
    slip_sign = 0.0
    check_stick = Ts > 0.0          # from rest: decide whether the rotor starts stuck
    steps = 0
    events = 0
    Y[0] = y
    k_out = 1
    for k in range(knots.shape[0] - 1):
        t, t_end, t_a = knots[k], knots[k + 1], knots[k]
        n_sub = max(1, int(math.ceil((t_end - t) / h_max - 1e-9)))
        h_nom = (t_end - t) / n_sub
        while t_end - t > 1e-14:
            h = min(h_nom, t_end - t)
            u_now = u_a[k] + slope[k] * (t - t_a)
            if Ts > 0.0 and (stick or check_stick):
                stick, slip_sign = _friction_at_step_start(y, u_now, stick, slip_sign,
                                                           check_stick, mats, consts, ws)
                check_stick = False
                if t == knots[0]:
                    stuck[0] = stick
            _rk4(y, t, h, u_a[k], slope[k], t_a, stick, slip_sign, mats, consts, ws, rk, y_new)
            steps += 1
            if Ts > 0.0 and _switch_fn(y_new, u_now + h * slope[k], stick, slip_sign, mats,
                                       consts, ws) < 0.0:
                tau = _locate(y, t, h, u_a[k], slope[k], t_a, stick, slip_sign, mats, consts,
                              ws, rk)
                y[:] = rk[5]
                t += tau
                events += 1
                stick, slip_sign, check_stick = _friction_after_switch(
                    y, u_a[k] + slope[k] * (t - t_a), stick, slip_sign, mats, consts, ws)
                if events > max_events:
                    return Y[:k_out], stuck[:k_out], 2, steps, events
            else:
                y[:] = y_new
                t += h
        finite = True
        for i in range(m):
            finite = finite and math.isfinite(y[i])
        if not finite:
            return Y[:k_out], stuck[:k_out], 1, steps, events
        if k_out < n_out and out_index[k_out] == k + 1:
            Y[k_out] = y
            stuck[k_out] = stick
            k_out += 1
    return Y, stuck, 0, steps, events


@njit(cache=True)
def _output_dynamics(Y, stuck, u, mats, consts, ws):
    """Accelerations and friction torque at the stored states (for the hub torque)."""
    nq = (Y.shape[1] - 2) // 2
    qdd = np.zeros((Y.shape[0], nq))
    friction = np.zeros(Y.shape[0])
    for i in range(Y.shape[0]):
        rate = Y[i, nq]
        sign = 1.0 if rate > 0.0 else (-1.0 if rate < 0.0 else 0.0)
        friction[i], _, _ = _dynamics(Y[i], u[i], stuck[i], sign, mats, consts, ws)
        qdd[i] = ws[0]
    return qdd, friction


@njit(cache=True)
def _prescribed_derivative(y, rate, accel, Md, Mc, b, K, C, I0):
    """δ dynamics under a prescribed hub motion; y = [δ, δ̇, E_diss, W_in]."""
    n = Md.shape[0]
    d, dd = y[:n], y[n:2 * n]
    Mcd = Mc @ d
    dd_dot = np.linalg.solve(Md, -b * accel + rate * rate * Mcd - K @ d - C @ dd)
    torque = (I0 + d @ Mcd) * accel + 2.0 * rate * (d @ (Mc @ dd)) + b @ dd_dot
    out = np.empty_like(y)
    out[:n] = dd
    out[n:2 * n] = dd_dot
    out[2 * n] = dd @ (C @ dd)
    out[2 * n + 1] = torque * rate
    return out, torque


@njit(cache=True)
def _integrate_rk4_prescribed(y0, times, rates, accels, Md, Mc, b, K, C, I0):
    """RK4 on the step grid ``times``; rates/accels at t, t+h/2, t+h of each step (3 per step)."""
    Y = np.zeros((times.shape[0], y0.shape[0]))
    Y[0] = y0
    y = y0.copy()
    for i in range(times.shape[0] - 1):
        h = times[i + 1] - times[i]
        k1, _ = _prescribed_derivative(y, rates[3 * i], accels[3 * i], Md, Mc, b, K, C, I0)
        k2, _ = _prescribed_derivative(y + 0.5 * h * k1, rates[3 * i + 1], accels[3 * i + 1],
                                       Md, Mc, b, K, C, I0)
        k3, _ = _prescribed_derivative(y + 0.5 * h * k2, rates[3 * i + 1], accels[3 * i + 1],
                                       Md, Mc, b, K, C, I0)
        k4, _ = _prescribed_derivative(y + h * k3, rates[3 * i + 2], accels[3 * i + 2],
                                       Md, Mc, b, K, C, I0)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        Y[i + 1] = y
        if not np.all(np.isfinite(y)):
            return Y[:i + 1], 1      # the valid part only, never a non-finite row
    return Y, 0


# ------------------------------------------------------------------------------------------
# Python side: time grids, drive segments, the adaptive integrator, results
# ------------------------------------------------------------------------------------------
def _output_times(t_end: float, step: float) -> np.ndarray:
    n = int(math.floor(t_end / step + 1e-9))
    times = np.arange(n + 1) * step
    return times if times[-1] >= t_end - 1e-12 else np.append(times, t_end)


def _knots(t_end: float, settings: AMMSettings, drive: Drive) -> tuple[np.ndarray, np.ndarray]:
    """Union of output times and drive breakpoints, and the knot index of each output."""
    outputs = _output_times(t_end, settings.output_step)
    knots = np.union1d(outputs, drive.breakpoints(t_end))
    # merge knots closer than round-off so that no step is vanishingly small
    keep = np.concatenate([[True], np.diff(knots) > 1e-12 * max(1.0, t_end)])
    knots = knots[keep]
    index = np.searchsorted(knots, outputs - 1e-12 * max(1.0, t_end))
    return knots, index


def _torque_segments(drive: TorqueDrive, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u(t) = u_a + slope (t − knot) on each interval between knots (exact for these drives)."""
    if not isinstance(drive, (BangBang, TabulatedTorque)):
        raise ValueError(f"the amm model takes piecewise-linear torques (BangBang, "
                         f"TabulatedTorque); tabulate {type(drive).__name__} with "
                         f"TabulatedTorque(times, torques)")
    span = np.diff(knots)
    # values a quarter and three quarters into each interval: both off the breakpoints
    u1 = np.asarray(drive.torque(knots[:-1] + 0.25 * span), dtype=float)
    u3 = np.asarray(drive.torque(knots[:-1] + 0.75 * span), dtype=float)
    slope = (u3 - u1) / (0.5 * span)
    return u1 - 0.25 * span * slope, slope


def _step_size(system: AMMSystem, settings: AMMSettings) -> float:
    lam = system.max_eigenvalue_modulus
    if settings.dt is None:
        return min(settings.output_step, settings.step_safety / lam)
    if settings.dt * lam > 2.5:
        raise ValueError(
            f"AMMSettings.dt = {settings.dt:g} s is beyond RK4's stability limit for the "
            f"highest retained mode (|lambda| = {lam:.4g} 1/s, about {lam / 2 / np.pi:.4g} Hz): "
            f"use dt <= {2.5 / lam:.3g} s, fewer modes, or dt=None for the automatic step")
    return settings.dt


def _integrate_adaptive(system: AMMSystem, settings: AMMSettings, y0, knots, out_index,
                        u_a, slope, breaks):
    """solve_ivp between the drive's breakpoints, restarted at every stick/slip switch."""
    mats, consts = system.kernel_arrays
    nq, Ts = system.n_coordinates, consts[5]
    ws, _ = _workspace(nq, system.mass.shape[0])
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
                                                           slip_sign, check_stick, mats,
                                                           consts, ws)
                check_stick = False
                if t == 0.0:
                    stuck[0] = stick

            def rhs(tt, yy, stick=stick, slip_sign=slip_sign):
                dy = np.empty_like(yy)
                _derivative(yy, ua + sl * (tt - ta), stick, slip_sign, mats, consts, ws, dy)
                return dy

            def event(tt, yy, stick=stick, slip_sign=slip_sign):
                return _switch_fn(yy, ua + sl * (tt - ta), stick, slip_sign, mats, consts, ws)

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
                    y, ua + sl * (t - ta), stick, slip_sign, mats, consts, ws)
                if events > settings.max_events:
                    return Y[:filled], stuck[:filled], 2, nfev, events, ""
            else:
                t, y = t_seg_end, states[-1].copy()
            if not np.all(np.isfinite(y)):
                return Y[:filled], stuck[:filled], 1, nfev, events, ""
        start = end
    return Y[:filled], stuck[:filled], 0, nfev, events, ""


def _torque_drive_result(system, settings, drive, t_end):
    knots, out_index = _knots(t_end, settings, drive)
    u_a, slope = _torque_segments(drive, knots)
    mats, consts = system.kernel_arrays
    nq = system.n_coordinates
    ws, rk = _workspace(nq, system.mass.shape[0])
    y0 = np.zeros(2 * nq + 2)
    if settings.integrator == "rk4":
        h = _step_size(system, settings)
        Y, stuck, status, steps, events = _integrate_rk4(
            y0, knots, out_index, u_a, slope, h, mats, consts, ws, rk, settings.max_events)
        stats = {"integrator": "rk4", "step": h, "steps": int(steps), "events": int(events)}
        detail = ""
    else:
        Y, stuck, status, nfev, events, detail = _integrate_adaptive(
            system, settings, y0, knots, out_index, u_a, slope, drive.breakpoints(t_end))
        stats = {"integrator": settings.method, "rhs_evaluations": int(nfev),
                 "events": int(events)}
    t = knots[out_index][:len(Y)]
    # the input on the interval that ends at each output: the state there was reached under
    # it (at a jump of the input the new value only acts from the next step on)
    seg = np.clip(np.searchsorted(knots, t, side="left") - 1, 0, len(u_a) - 1)
    u = u_a[seg] + slope[seg] * (t - knots[seg])
    qdd, friction = _output_dynamics(Y, stuck, u, mats, consts, ws)
    p = system.params
    h_idx = 1 if system.has_rotor else 0
    if system.has_rotor:
        hub_torque = p.joint_stiffness * (Y[:, 0] - Y[:, 1])
        joint = 0.5 * p.joint_stiffness * (Y[:, 0] - Y[:, 1]) ** 2
    else:
        hub_torque = (p.gear_ratio * (u + friction - p.bearing_damping * p.gear_ratio
                                      * Y[:, nq]) - system.rotor_inertia * qdd[:, 0])
        joint = np.zeros(len(t))
    message = _status_message(status, settings, stats, detail)
    return _assemble(system, drive, t, Y[:, :nq], Y[:, nq:2 * nq], Y[:, 2 * nq],
                     Y[:, 2 * nq + 1], hub_torque, joint, h_idx, status == 0, message, stats,
                     extra={"friction_torque": friction, "stuck": stuck.astype(float)})


def _prescribed_result(system, settings, drive: PrescribedMotion, t_end):
    knots, out_index = _knots(t_end, settings, drive)
    Md, Mc, b, K, C = (system.mass, system.mass_centrifugal, system.coupling, system.stiffness,
                       system.damping)
    p = system.params
    I0 = p.hub_inertia + system.link_inertia     # an ideal drive: the rotor is bypassed
    n = Md.shape[0]
    y0 = np.zeros(2 * n + 2)
    if settings.integrator == "rk4":
        h = _step_size(system, settings)
        grid = [knots[:1]]
        for a, c in zip(knots[:-1], knots[1:]):
            m = max(1, int(math.ceil((c - a) / h - 1e-9)))
            grid.append(np.linspace(a, c, m + 1)[1:])
        times = np.concatenate(grid)
        stage = np.column_stack([times[:-1], 0.5 * (times[:-1] + times[1:]), times[1:]]).ravel()
        Yall, status = _integrate_rk4_prescribed(
            y0, times, np.asarray(drive.rate(stage), float),
            np.asarray(drive.acceleration(stage), float), Md, Mc, b, K, C, I0)
        pick = np.searchsorted(times, knots[out_index] - 1e-12 * max(1.0, t_end))
        pick = pick[pick < len(Yall)]
        Y = Yall[pick]
        stats = {"integrator": "rk4", "step": h, "steps": len(Yall) - 1}
        detail = ""
    else:
        def rhs(tt, yy):
            return _prescribed_derivative(yy, drive.rate(tt), drive.acceleration(tt),
                                          Md, Mc, b, K, C, I0)[0]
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
    hub_torque = np.array([_prescribed_derivative(Y[i], rate[i], accel[i], Md, Mc, b, K, C,
                                                  I0)[1] for i in range(len(t))])
    q = np.column_stack([theta, Y[:, :n]])
    qd = np.column_stack([rate, Y[:, n:2 * n]])
    message = _status_message(status, settings, stats, detail)
    return _assemble(system, drive, t, q, qd, Y[:, 2 * n], Y[:, 2 * n + 1], hub_torque,
                     np.zeros(len(t)), 0, status == 0, message, stats, extra={},
                     prescribed_inertia=I0)


def _status_message(status: int, settings: AMMSettings, stats: dict, detail: str) -> str:
    if status == 0:
        return f"ok ({', '.join(f'{k}={v:.4g}' if isinstance(v, float) else f'{k}={v}' for k, v in stats.items())})"
    if status == 2:
        return (f"more than max_events = {settings.max_events} stick/slip switches: friction "
                f"chatters; raise AMMSettings.max_events or check friction_torque")
    fix = ("reduce AMMSettings.dt (or leave it None) or step_safety" if settings.integrator ==
           "rk4" else "tighten AMMSettings.rtol/atol or choose another method")
    return f"integration failed (non-finite state{': ' + detail if detail else ''}); {fix}"


def _assemble(system, drive, t, q, qd, dissipated, input_work, hub_torque, joint, h_idx,
              success, message, stats, extra, prescribed_inertia=None):
    """SimulationResult from coordinates (h_idx: index of θ in q)."""
    p = system.params
    n = system.mass.shape[0]
    delta, delta_d = q[:, h_idx + 1:], qd[:, h_idx + 1:]
    theta, theta_d = q[:, h_idx], qd[:, h_idx]
    Mc = system.mass_centrifugal
    inertia = (system.hub_side_inertia if prescribed_inertia is None else prescribed_inertia)
    kinetic = 0.5 * (inertia + np.einsum("ti,ij,tj->t", delta, Mc, delta)) * theta_d**2 \
        + theta_d * (delta_d @ system.coupling) \
        + 0.5 * np.einsum("ti,ij,tj->t", delta_d, system.mass, delta_d)
    if system.has_rotor and prescribed_inertia is None:
        kinetic += 0.5 * system.rotor_inertia * qd[:, 0] ** 2
        rotor = p.gear_ratio * q[:, 0]
    else:
        rotor = p.gear_ratio * theta
    strain = 0.5 * np.einsum("ti,ij,tj->t", delta, system.stiffness, delta)
    tip = delta @ system.tip_value
    c, s = np.cos(theta), np.sin(theta)
    tip_position = np.column_stack([p.length * c - tip * s, p.length * s + tip * c])
    energy = EnergyRecord(kinetic=kinetic, strain=strain, joint=joint, dissipated=dissipated,
                          input_work=input_work)
    extra = dict(extra, modal_coordinates=delta.reshape(len(t), n))
    return SimulationResult(model="amm", t=t, hub_angle=theta, hub_rate=theta_d,
                            rotor_angle=rotor, tip_deflection=tip, tip_position=tip_position,
                            hub_torque=hub_torque, energy=energy, success=success,
                            message=message, params=p, settings=system.settings,
                            drive=drive.to_dict(), stats=stats, extra=extra)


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
        ``extra`` holds the modal coordinates, and for torque drives the friction torque at
        the rotor [N m] and a stick flag.
    """
    settings = settings or AMMSettings()
    start = time.perf_counter()
    system = build_system(params, settings)
    if drive.prescribed:
        result = _prescribed_result(system, settings, drive, t_end)
    else:
        result = _torque_drive_result(system, settings, drive, t_end)
    result.wall_time = time.perf_counter() - start
    return result


def natural_frequencies(params: LinkParams, n: int = 4,
                        settings: AMMSettings | None = None) -> np.ndarray:
    """First ``n`` flexible natural frequencies [Hz] of the AMM linearised about rest.

    Without settings the model gets ``n`` modes, enough for ``n`` frequencies.
    """
    if settings is None:
        settings = AMMSettings(n_modes=n)
    system = build_system(params, settings)
    M, _, K = system.linear_matrices()
    omega2 = eigh(K, M, eigvals_only=True)[1:]     # [0] is the free hub's rigid-body mode
    if len(omega2) < n:
        raise ValueError(f"the amm model with AMMSettings.n_modes = {settings.n_modes} has "
                         f"{len(omega2)} flexible frequencies; ask for n <= {len(omega2)} or "
                         f"raise n_modes")
    return np.sqrt(np.clip(omega2[:n], 0.0, None)) / (2 * np.pi)


