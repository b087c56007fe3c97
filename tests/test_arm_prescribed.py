"""Prescribed joint motions on the ``ancf`` arm (flm_exu.models.ancf.arm): physics (the
``cms`` arm's: tests/test_arm_cms_prescribed.py).

References: the rigid chain's inverse dynamics τ = M(q) q̈ + c(q, q̇) + g(q)
(flm_exu.arm.rigid_dynamics) for very stiff links with every joint prescribed; the energy
balance, which must count the work ∫ τ dq of the prescribed joints' constraints; the single
link's own ``ancf`` run (a one-segment arm is that system, item for item, ρ∞ 0.8 included);
the single link carrying the held second link as one rigid payload body (joint 2 held by a
prescribed q₂ = const and link 2 very stiff: the chain beyond joint 2 is that body).

A prescribed joint is an ideal drive (as the single link's prescribed hub): its rotor and
bearing are left out, so the rigid reference has those joints' rotor inertia 0.
"""


import numpy as np
import pytest

from flm_exu import BangBang, CallableMotion, LinkParams, SpinUp, simulate
from flm_exu.arm import ArmParams

from arm_helpers import rigid_joint_torques, stiff, stiff_arm

LINK = LinkParams.from_preset("paper_table1")

HOLD = CallableMotion(angle_fn=lambda t: 0.0, rate_fn=lambda t: 0.0,
                      acceleration_fn=lambda t: 0.0, label="hold")


@pytest.mark.parametrize("gravity, start", [(None, 0.0), (9.81, 0.3)])
def test_prescribed_stiff_arm_takes_the_rigid_inverse_dynamics(gravity, start):
    arm = stiff_arm(gravity)
    drives = (SpinUp(omega=2.0, t_ramp=0.4), SpinUp(omega=-3.0, t_ramp=0.5))
    r = simulate("ancf", arm, drives, 0.55,
                 settings=dict(dt=2.5e-4, n_elements=4, max_step_fraction=None))
    assert r.success, r.message
    # the rigid chain's torques for the motions (its rotors bypassed by the ideal drives)
    q, qd, tau = rigid_joint_torques(arm, drives, r.t)
    # the joints follow their motions: the angles to round-off (the index-3 constraint),
    # the rates to the integrator's (measured 4.2e-7 rad/s of a 3 rad/s peak)
    np.testing.assert_allclose(r.joint_angle, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.joint_rate, qd, rtol=0, atol=1e-6)
    peak = np.abs(tau).max(axis=0)
    window = r.t >= start
    error = np.abs(r.applied_torque - tau)[window].max(axis=0)
    # measured: horizontal 3.4e-4 and 6.0e-4 of the peaks (the links' residual ringing at
    # ~140 Hz); vertical from 0.3 s 7e-5 and 1.5e-4
    assert np.all(error < 1e-3 * peak), (error, peak)
    if gravity is not None:
        # the static part matters: the gravity torques are most of joint 1's
        assert np.abs(tau[window, 0]).min() > 0.3 * peak[0]
    assert r.relative_energy_residual < 1e-3


def test_energy_balance_counts_the_prescribed_joints_work():
    # flexible links under gravity, joint 1 prescribed (a spin-up), joint 2 a motor torque,
    # bearing damping at joint 2 and Kelvin-Voigt damping in both links
    s1 = LINK.replace(length=0.5, payload_mass=0.1, payload_inertia=2e-5, payload_offset=0.01)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, rotor_inertia=1e-6, gear_ratio=5.0,
                      hub_inertia=1e-4, bearing_damping=2e-4)
    arm = ArmParams(segments=(s1, s2), gravity=9.81, joint_angles=(-0.3, 0.4))
    drives = (SpinUp(omega=2.0, t_ramp=0.25), BangBang(0.03, 0.1, 0.2, 0.3))
    # the energy balance is the point here, not the mesh (4 elements: no mesh check)
    r = simulate("ancf", arm, drives, 0.4,
                 settings=dict(n_elements=4, max_mesh_error=None, output_step=None))
    assert r.success, r.message
    e = r.energy
    # the prescribed joint's work Σ ½(τ_k + τ_k+1) Δq is in the input work with joint 2's
    tau, q = r.applied_torque[:, 0], r.joint_angle[:, 0]
    w1 = np.concatenate([[0.0], np.cumsum(0.5 * (tau[1:] + tau[:-1]) * np.diff(q))])
    u2, q2 = 5.0 * r.applied_torque[:, 1], r.joint_angle[:, 1]
    w2 = np.concatenate([[0.0], np.cumsum(0.5 * (u2[1:] + u2[:-1]) * np.diff(q2))])
    np.testing.assert_allclose(e.input_work, w1 + w2, rtol=1e-12, atol=1e-14)
    assert abs(w1[-1]) > 0.1
    change = np.abs(e.gravity - e.gravity[0]).max()
    scale = np.abs(e.input_work).max() + change
    assert np.abs(e.residual).max() < 1e-3 * scale
    assert r.relative_energy_residual < 1e-3
    assert e.strain.max() > 1e-3 and e.dissipated[-1] > 0
    # the joint's constraint work is most of the input: without it the balance is off
    assert abs(e.input_work[-1] - w1[-1]) < 0.5 * abs(w1[-1])


@pytest.mark.parametrize("change", [
    dict(payload_mass=0.05, payload_offset=0.01, payload_inertia=1e-6, rotor_inertia=1e-6,
         gear_ratio=3.0, bearing_damping=1e-3),
    # a joint spring and friction: the ideal drive bypasses them (both models alike)
    dict(payload_mass=0.05, joint_stiffness=30.0, rotor_inertia=1e-5, friction_torque=0.02)])
def test_one_segment_prescribed_arm_is_the_single_link_bit_for_bit(change):
    link = LINK.replace(**change)
    drive = SpinUp(omega=3.0, t_ramp=0.2)
    single = simulate("ancf", link, drive, 0.3)
    arm = simulate("ancf", ArmParams(segments=(link,)), (drive,), 0.3)
    assert single.success and arm.success, (single.message, arm.message)
    same = [(single.t, arm.t), (single.hub_angle, arm.joint_angle[:, 0]),
            (single.hub_rate, arm.joint_rate[:, 0]),
            (single.hub_torque, arm.applied_torque[:, 0]),
            (single.tip_deflection, arm.tip_deflection[0]),
            (single.deflection, arm.deflection[0]), (single.root_strain, arm.root_strain[0]),
            (single.tip_position, arm.end_effector)]
    same += [(getattr(single.energy, f), getattr(arm.energy, f))
             for f in ("kinetic", "strain", "joint", "dissipated", "input_work")]
    for a, b in same:
        np.testing.assert_array_equal(a, b)
    assert arm.relative_energy_residual == single.relative_energy_residual
    assert arm.stats["mesh_error"] == single.stats["mesh_error"] > 0


def _carried_body(s1: LinkParams, s2: LinkParams) -> LinkParams:
    """Link 1 carrying tip body 1, hub 2, link 2 and payload 2 as one rigid body (joint 2
    held straight): its mass, centre beyond link 1's tip along the tangent, inertia."""
    parts = [(s1.payload_mass, s1.payload_offset, s1.payload_inertia),
             (0.0, 0.0, s2.hub_inertia),
             (s2.link_mass, 0.5 * s2.length, s2.link_mass * s2.length**2 / 12.0),
             (s2.payload_mass, s2.length + s2.payload_offset, s2.payload_inertia)]
    m = sum(p[0] for p in parts)
    c = sum(p[0] * p[1] for p in parts) / m
    J = sum(p[2] + p[0] * (p[1] - c) ** 2 for p in parts)
    return s1.replace(payload_mass=m, payload_offset=c, payload_inertia=J)


def test_spun_up_arm_with_joint_2_held_is_the_single_link_carrying_link_2():
    # link 1 undamped: its Kelvin-Voigt coefficient follows from its own first frequency,
    # which the heavier single-link payload lowers (with the preset's damping the two runs
    # differ by 2.6e-3 of the tip peak for that reason alone, measured)
    s1 = LINK.replace(length=0.6, payload_mass=0.1, payload_inertia=2e-5, payload_offset=0.02,
                      damping_ratio=0.0)
    s2 = stiff(LINK).replace(length=0.3, payload_mass=0.05, hub_inertia=1e-5,
                             rotor_inertia=1e-6, gear_ratio=5.0)
    drive = SpinUp(omega=2.0, t_ramp=0.3)
    settings = dict(n_elements=4, max_step_fraction=None)
    r = simulate("ancf", ArmParams(segments=(s1, s2)), (drive, HOLD), 0.5, settings=settings)
    one = simulate("ancf", _carried_body(s1, s2), drive, 0.5, settings=settings)
    assert r.success and one.success, (r.message, one.message)
    np.testing.assert_allclose(r.joint_angle[:, 1], 0.0, rtol=0, atol=1e-15)
    peak = np.abs(one.tip_deflection).max()
    assert peak > 1e-3
    tip = np.abs(r.tip_deflection[0] - one.tip_deflection).max()
    torque = np.abs(r.applied_torque[:, 0] - one.hub_torque).max()
    # measured 2.2e-5 of the tip peak (1.5e-4 at dt/2) and 6.2e-4 of the torque peak: link
    # 2's own stiff ringing, which the constraint torque at joint 1 carries
    assert tip < 5e-4 * peak
    assert torque < 2e-3 * np.abs(one.hub_torque).max()


@pytest.mark.parametrize("drives, words", [
    ((CallableMotion(angle_fn=lambda t: 0.1 + t, rate_fn=lambda t: 1.0,
                     acceleration_fn=lambda t: 0.0), BangBang()),
     ["drives[0]", "angle(0) = rate(0) = 0", "joint_angles"]),
    ((BangBang(), SpinUp(omega=1.0, t_ramp=0.0123)), ["breakpoint"]),
])
def test_bad_prescribed_joints_refused_before_any_solve(drives, words, monkeypatch):
    from flm_exu.models.exudyn_adapter import solver

    def no_solve(*args, **kwargs):
        raise AssertionError("a solver ran")

    monkeypatch.setattr(solver, "run_dynamic", no_solve)
    arm = ArmParams(segments=(LINK.replace(length=0.5), LINK.replace(length=0.4)))
    with pytest.raises(ValueError) as info:
        simulate("ancf", arm, drives, 0.1)
    for word in words:
        assert word in str(info.value)


