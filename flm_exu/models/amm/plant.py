"""The AMM's equations linearised about rest: its plant for :func:`flm_exu.linearize`."""

from __future__ import annotations

import numpy as np

from ..plant import SecondOrderPlant
from ...params import LinkParams
from ..beam_modes import BeamProblem, solve_modes
from .settings import AMMSettings
from .system import _require_free_hub, build_system, resolve_shapes

__all__ = ["linear_plant"]


def _amm_modes(params: LinkParams, settings, shapes: str):
    """The BeamModes the AMM's basis is made of (as in :func:`build_system`)."""
    p = params
    if shapes == "hub":
        problem = BeamProblem.from_params(p, root="hub")
    else:
        problem = BeamProblem.from_params(p, "clamped")
    return solve_modes(problem, settings.n_modes)


def linear_plant(params: LinkParams, settings: AMMSettings) -> SecondOrderPlant:
    """The AMM's equations linearised about rest (see :mod:`flm_exu.models.amm`).

    q = [φ, θ, δ₁ … δₙ] with a joint spring (φ = α/G, the rotor angle at the gearbox output),
    q = [θ, δ₁ … δₙ] with a rigid joint; M, C, K from
    :meth:`flm_exu.models.amm.AMMSystem.linear_matrices` (hub-side inertia, rotor G²I_r, modal mass
    and coupling, Kelvin–Voigt βK, bearing damping G²c_b, joint spring); the motor torque u
    enters the rotor's equation as the generalised force G u (G²I_r φ̈ = G(u − c_b α̇) − …).
    Coulomb friction is left out (it is not differentiable at rest); so is the centrifugal
    term, quadratic in θ̇. ``settings`` are AMMSettings (n_modes, shapes; "auto" is the hub
    basis of a torque drive).
    """
    shapes = resolve_shapes(settings, False)
    system = build_system(params, settings, shapes)
    _require_free_hub(system)
    M, C, K = system.linear_matrices()
    n = system.mass.shape[0]
    h = 1 if system.has_rotor else 0
    size = n + h + 1
    b = np.zeros(size)
    b[0] = params.gear_ratio
    zero = np.zeros(size)
    hub = np.zeros(size)
    hub[h] = 1.0
    tip = np.zeros(size)
    tip[h + 1:] = system.tip_value
    # surface strain at the clamp: ε = (t/2) v''(0), v'' = Σ vᵢ''(0) δᵢ (the frame shapes
    # differ from the absolute ones by x wᵢ'(0), which has no curvature)
    curvature = _amm_modes(params, settings, shapes).shape(0.0, 2)[:, 0]
    strain = np.zeros(size)
    strain[h + 1:] = 0.5 * params.thickness * curvature
    outputs = {
        "hub_angle": (hub, zero, zero),
        "hub_rate": (zero, hub, zero),
        "tip_deflection": (tip, zero, zero),
        # about rest the accelerometer reads L θ̈ + v̈(L)
        "tip_acceleration": (zero, zero, params.length * hub + tip),
        "root_strain": (strain, zero, zero),
    }
    names = (["phi"] if h else []) + ["theta"] + [f"delta_{i + 1}" for i in range(n)]
    return SecondOrderPlant(mass=M, damping=C, stiffness=K, input=b, outputs=outputs,
                            coordinates=tuple(names), model="amm",
                            notes=f"amm, {n} {shapes} modes, about rest, friction left out",
                            params=params)
