"""The AMM's constant matrices for one parameter set and mode basis (:class:`AMMSystem`),
built and cached by :func:`build_system`, and the basis a run uses (:func:`resolve_shapes`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property, lru_cache

import numpy as np
from scipy.linalg import eigh, eigvals

from ..beam_modes import BeamProblem, kelvin_voigt_coefficient, modal_integrals, solve_modes
from ...params import LinkParams
from ...checks.companion import companion_settings
from .settings import AMMSettings

__all__ = ["AMMSystem", "build_system", "resolve_shapes"]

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
        Link and payload inertia about the pivot, ρAL³/3 + m_p (L + e)² + J_p [kg m²].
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
        return float(solve_modes(BeamProblem.from_params(p, "clamped"), 1).omega[0])

    @cached_property
    def stiffened_companion(self) -> "AMMSystem":
        """This system with ``geometric_stiffening=True`` (and the range and stiffening checks
        off): the companion of the stiffening check, built once per system."""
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
    def truncation_statics(self) -> tuple[float, float, float, float, float]:
        """The retained modes' static sums of the truncation bound
        (:func:`_retained_statics`), computed once per system."""
        return _retained_statics(self)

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
        problem = BeamProblem.from_params(p, "clamped")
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
    """The payload fields, if the payload's inertia m_p (L + e)² + J_p dominates the system's
    (I_h + G² I_r + ρAL³/3), for the messages: else ''."""
    m_l2 = p.payload_mass * p.payload_radius**2
    rest = p.hub_inertia + p.reflected_rotor_inertia + p.link_inertia
    if not m_l2 + p.payload_inertia > rest:
        return ""
    names = [f"LinkParams.{k} = {getattr(p, k):g} {u}" for k, u, v in
             (("payload_mass", "kg", m_l2), ("payload_inertia", "kg m^2", p.payload_inertia))
             if v > 0.0]
    return " and ".join(names) + f" (m_p (L + e)^2 + J_p = {m_l2 + p.payload_inertia:.3g} kg m^2)"




def initial_vector(system: AMMSystem, initial) -> tuple[np.ndarray, np.ndarray]:
    """The state vector y(0) of ``system`` for an :class:`~flm_exu.initial.InitialState`
    (None: at rest), and the friction state (stick, slip sign, check) the run starts in.

    Hub (and rotor: the joint spring relaxed) at θ(0), θ̇(0). The link's shape a·w(x), w the
    first clamped mode scaled to w(L) = 1 (:func:`flm_exu.initial.first_clamped_mode`), is
    put in the modal coordinates that represent it best in the kinetic-energy norm,
    M δ = ∫ρA v w dx + m_p y Y_w + J_p v'(L) w'(L) (y, Y_w: the payload centre's lateral
    shape of the basis and of w), times a; likewise the rates with ȧ. With the clamped basis
    this is the basis' own first mode, exactly.
    """
    from ..beam_modes import _gauss
    from ...initial import first_clamped_mode

    nq = system.n_coordinates
    y = np.zeros(2 * nq + 2)
    if initial is None:
        return y, np.array([0.0, 0.0, 1.0])
    p = system.params
    h = 1 if system.has_rotor else 0
    y[:h + 1] = initial.hub_angle
    y[nq:nq + h + 1] = initial.hub_rate
    if not initial.link_at_rest:
        shape, e = first_clamped_mode(p), p.payload_offset
        x, wq = _gauss(p.length, 400)
        v = system.modes.frame_shape(x)
        w = shape(x)
        w_tip, s_tip = 1.0, shape.tip_slope
        force = (p.mass_per_length * (v * wq) @ w
                 + p.payload_mass * (system.tip_value + e * system.tip_slope) * (w_tip + e * s_tip)
                 + p.payload_inertia * system.tip_slope * s_tip)
        per_tip = np.linalg.solve(system.mass, force)
        y[h + 1:nq] = initial.tip_deflection * per_tip
        y[nq + h + 1:2 * nq] = initial.tip_rate * per_tip
    rate = initial.hub_rate
    # a rotor that turns slips from the start (against its motion); at rest it may stick
    friction = (np.array([0.0, 0.0, 1.0]) if rate == 0.0
                else np.array([0.0, 1.0 if rate > 0 else -1.0, 0.0]))
    return y, friction


def _retained_statics(system: AMMSystem) -> tuple[float, float, float, float, float]:
    """(Σ a_k/Ω_k², Σ v_k(L)²/Ω_k², Σ c_k²/Ω_k², Ω₁, Ω_n) [SI] over the run's own flexible modes
    (its linearised free-hub system's eigenmodes, M-normalised: with the hub basis these are
    the first n modes of the beam on the hub, exactly)."""
    M, _, K = system.linear_matrices()
    omega2, V = eigh(K, M)
    flexible = slice(1, None)                 # the rigid mode first (Ω = 0)
    c = V[0, flexible]
    tip = system.tip_value @ V[1:, flexible]
    w2 = omega2[flexible]
    return (float(np.sum(tip * c / w2)), float(np.sum(tip * tip / w2)),
            float(np.sum(c * c / w2)), float(math.sqrt(max(w2[0], 0.0))),
            float(math.sqrt(max(w2[-1], 0.0))))
