"""What the arm tests with prescribed joints share: the stiff two-link arm and the torques
the rigid chain needs to follow the joints' motions (the inverse dynamics
τ = M(q) q̈ + c(q, q̇) + g(q) of :func:`flm_exu.arm.rigid_dynamics`)."""

import numpy as np

from flm_exu import LinkParams
from flm_exu.arm import ArmParams, rigid_dynamics

LINK = LinkParams.from_preset("paper_table1")


def stiff(link: LinkParams, factor: float = 1e4, **change) -> LinkParams:
    """``link`` with E × ``factor`` (and the other fields in ``change``)."""
    return link.replace(youngs_modulus=link.youngs_modulus * factor, **change)


def stiff_arm(gravity, offset: float = 0.02) -> ArmParams:
    """E × 1e4 and a heavily damped structure (ζ₁ = 0.5): the links start undeformed, so
    under gravity they sag from t = 0 and the joint torques rise from 0 to g(q) through a
    transient of the links' own (decayed below 1e-4 of the peaks by t = 0.3 s, measured).
    ``offset``: the housing's offset on link 1 [m] (the cms arm takes none on a moving
    frame: 0)."""
    s1 = stiff(LINK, damping_ratio=0.5).replace(length=0.6, payload_mass=0.2,
                                                payload_inertia=1e-4, payload_offset=offset)
    s2 = stiff(LINK, damping_ratio=0.5).replace(length=0.5, payload_mass=0.05,
                                                rotor_inertia=2e-6, gear_ratio=10.0,
                                                hub_inertia=1e-4)
    return ArmParams(segments=(s1, s2), gravity=gravity, joint_angles=(0.3, -0.5))


def rigid_joint_torques(arm: ArmParams, drives, t) -> tuple:
    """(q, q̇, τ) at the times ``t`` [s] of the joints prescribed by ``drives`` (one motion
    per joint, from ``arm.joint_angles``): angles [rad], rates [rad/s] and the torques [N m]
    the rigid chain needs to follow them, its rotors left out (an ideal drive bypasses
    them)."""
    q = np.array(arm.joint_angles) + np.column_stack([d.angle(t) for d in drives])
    qd = np.column_stack([d.rate(t) for d in drives])
    qdd = np.column_stack([d.acceleration(t) for d in drives])
    rigid = arm.replace(segments=tuple(s.replace(rotor_inertia=0.0) for s in arm.segments))
    tau = np.empty_like(q)
    for k in range(len(t)):
        M, c, g = rigid_dynamics(rigid, q[k], qd[k])
        tau[k] = M @ qdd[k] + c + g
    return q, qd, tau


#: joint 2's rotor of :func:`held_base_arm`: inertia [kg m²] and gear ratio
I_R, G = 2e-6, 10.0


def held_base_arm(**joint2) -> ArmParams:
    """Joint 1 held by a hub of 1e3 kg m² (it turns by ~2e-7 rad under joint 2's pulses);
    link 2 stiff (E × 1e4), 0.3 m with a 0.05 kg tip mass, joint 2 a rotor (:data:`I_R`,
    :data:`G`) on link 1's housing; undamped. ``joint2``: more of segment 2's fields."""
    s1 = stiff(LINK.replace(length=0.4, payload_mass=0.2, payload_inertia=1e-4,
                            hub_inertia=1e3, damping_ratio=0.0))
    s2 = stiff(LINK.replace(length=0.3, payload_mass=0.05, rotor_inertia=I_R, gear_ratio=G,
                            hub_inertia=1e-4, damping_ratio=0.0, **joint2))
    return ArmParams(segments=(s1, s2), joint_angles=(0.0, 0.4))


def link_inertia(s: LinkParams) -> float:
    """A rigid link's inertia about its joint [kg m²]: hub, beam, point payload."""
    return s.hub_inertia + s.mass_per_length * s.length ** 3 / 3 + s.payload_mass * s.length ** 2


def ring_frequency(t, y, guess: float) -> float:
    """The angular frequency [rad/s] of y(t) as a + b t + A sin ωt + B cos ωt, least squares:
    ω scanned over 0.8…1.2 ``guess``, then refined twice (to ~1e-7 of it)."""
    def residual(w):
        basis = np.column_stack([np.ones_like(t), t, np.sin(w * t), np.cos(w * t)])
        coef = np.linalg.lstsq(basis, y, rcond=None)[0]
        return float(np.sum((basis @ coef - y) ** 2))

    grid = np.linspace(0.8 * guess, 1.2 * guess, 401)
    w = grid[int(np.argmin([residual(v) for v in grid]))]
    for span in (1e-3, 1e-5):
        fine = np.linspace(w * (1 - span), w * (1 + span), 201)
        w = fine[int(np.argmin([residual(v) for v in fine]))]
    return float(w)
