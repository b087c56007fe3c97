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
