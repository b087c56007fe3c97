"""The maker's lumped model of the Quanser rig's stage 1: two inertias joined by a spring.

The published numbers (the data's README, from the maker's configuration files) and the
model the maker designed the shipped LQG on: the hub side J11 (reflected rotor and motor
fixture) turned by the joint torque k_t·i against the joint's viscous damping B, and the
locked stage 2 as an inertia J_L joined to it by the strip's lumped stiffness
Ks = E w t³/(4 L) = 3EI/L, with θ12 the spring's twist (the tip's angle from the hub line):

    J11 θ̈11 = k_t i − B θ̇11 + Ks θ12
    J_L (θ̈11 + θ̈12) = −Ks θ12

Read back from the LQG's own discrete plant (``lqg.Ad``, ``lqg.Bd`` in the controller file,
``tests/test_rig_maker.py``): its continuous matrix has Ks/J11 = 628.9 s⁻², B/J11 = 62.96 s⁻¹,
k_t/J11 = 140.5 A⁻¹ s⁻² and Ks/J_L = 234.4 s⁻², i.e. J11 = 0.06354 kg m², B = 4.0 N m s/rad,
k_t = 8.925 N m/A and J_L = 0.17043 kg m² (the maker's 0.18028 − 1.578 · 0.079²): the
published values. Its flexible mode: 2.69 Hz undamped (2.54 Hz damped) with the hub free.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["PUBLISHED", "lumped_model", "lumped_frequency", "closed_loop_modes"]

#: the maker's published stage-1 numbers (the data's README; SI)
PUBLISHED = {
    "youngs_modulus": 2.068427e11,     # [Pa] 30e6 psi
    "width": 3.0 * 0.0254,              # [m] 3.0 in
    "thickness": 0.050 * 0.0254,        # [m] 0.050 in
    "length": 0.202,                    # [m] tip load to base strain gauge
    "lumped_stiffness": 39.96,          # [N m/rad] Ks = E w t³ / (4 L)
    "gear_ratio": 100.0,
    "rotor_inertia": 6.28e-6,           # [kg m²] at the motor shaft
    "fixture_inertia": 7.3616e-4,       # [kg m²] motor fixture, CAD
    "hub_inertia": 0.06354,             # [kg m²] J11 = 100² rotor + fixture
    "tip_mass": 1.578,                  # [kg] stage-2 assembly
    "tip_inertia_cad": 0.18028,         # [kg m²] "from CAD, about Z1"
    "tip_inertia": 0.17043,             # [kg m²] the maker's 0.18028 − 1.578 · 0.079²
    "joint_damping": 4.0,               # [N m s/rad] at the drive output
    "torque_per_ampere": 8.925,         # [N m/A] 0.75 Kt ratio
    "current_limit_lqg": 0.6,           # [A] the LQG block's clip
    "current_limit_firmware": 0.94,     # [A]
    "gauge_conversion": 106.04,         # [rad/strain] (2/3)(L/t)
}


def lumped_model(values: dict | None = None):
    """The maker's lumped model as a continuous python-control StateSpace.

    States [θ11, θ12, θ̇11, θ̇12]; input ``current`` i [A]; outputs ``hub_angle`` θ11 and
    ``deflection_angle`` θ12 [rad]. ``values`` overrides :data:`PUBLISHED`'s
    ``hub_inertia``, ``tip_inertia``, ``lumped_stiffness``, ``joint_damping`` and
    ``torque_per_ampere``.
    """
    import control as ct

    v = {**PUBLISHED, **(values or {})}
    J11, JL, Ks = v["hub_inertia"], v["tip_inertia"], v["lumped_stiffness"]
    B, kt = v["joint_damping"], v["torque_per_ampere"]
    hub = np.array([0.0, Ks / J11, -B / J11, 0.0])           # θ̈11 per state
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2] = hub
    A[3] = -hub - np.array([0.0, Ks / JL, 0.0, 0.0])           # θ̈12 = −θ̈11 − Ks θ12 / J_L
    b = np.array([0.0, 0.0, kt / J11, -kt / J11])
    return ct.ss(A, b[:, None], np.eye(2, 4), np.zeros((2, 1)), inputs=["current"],
                 outputs=["hub_angle", "deflection_angle"],
                 states=["theta11", "theta12", "theta11_dot", "theta12_dot"],
                 name="maker_lumped")


def lumped_frequency(values: dict | None = None) -> float:
    """The lumped model's flexible mode, undamped natural frequency |s|/2π [Hz]."""
    poles = np.linalg.eigvals(lumped_model(values).A)
    return float(np.max(np.abs(poles[np.abs(poles.imag) > 0])) / (2 * math.pi))


def closed_loop_modes(controller, values: dict | None = None, inputs=(0, 1)):
    """The oscillating modes of the lumped model closed by a rig ``controller`` block
    (:class:`~flm_exu.rig.DiscreteController`; ``inputs``: the block's columns fed θ11 and
    θ12), the plant held over the block's sample time (zero-order hold).

    Returns
    -------
    list of (frequency [Hz], damping ratio [-])
        One per complex pair below the Nyquist frequency, ascending.
    """
    import control as ct

    T = controller.sample_time
    plant = ct.c2d(lumped_model(values), T, "zoh")
    Ap, Bp, Cp = plant.A, plant.B, plant.C
    Bc, Dc = controller.B[:, list(inputs)], controller.D[:, list(inputs)]
    A = np.block([[Ap + Bp @ Dc @ Cp, Bp @ controller.C], [Bc @ Cp, controller.A]])
    s = np.log(np.linalg.eigvals(A).astype(complex)) / T
    pairs = sorted({(round(abs(x.imag) / (2 * math.pi), 12), round(-x.real / abs(x), 12))
                    for x in s if x.imag > 0 and abs(x.imag) < math.pi / T * (1 - 1e-9)})
    return [(float(f), float(z)) for f, z in pairs]
