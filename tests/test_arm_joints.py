"""Joint springs and Coulomb friction at an arm's joints 2 … n (``ancf`` and ``cms`` arms;
flm_exu.models.exudyn_adapter.add_joint_drive): physics, not snapshots. (The ``amm`` arm's:
tests/test_arm_amm_joints.py, against these cases.)

References: two inertias on a spring, ω² = K_s (1/J_r + 1/J_l) with J_r = G² I_r (the rotor
at the gearbox output, its housing held) and J_l the stiff link's inertia about its joint
(hub, rod ρA L³/3, tip mass m L²); Coulomb's law with stiction at the rotor bearing (a joint
torque G u below G T_f holds the joint, above it the rigid link accelerates at
G (u − T_f)/(J_l + G² I_r)); the energy balance (input work = kinetic + strain + gravity +
joint springs' potential + dissipation). The one-segment arm against the single link, bit
for bit (joint 1 is the single link's drive train, unchanged):
tests/test_arm_ancf.py::test_one_segment_arm_is_the_single_link_bit_for_bit.
"""

import math

import numpy as np
import pytest

from flm_exu import BangBang, LinkParams, TabulatedTorque, simulate
from flm_exu.arm import ArmParams

from arm_helpers import G, I_R, held_base_arm, link_inertia, ring_frequency

LINK = LinkParams.from_preset("paper_table1")


def test_joint_2_spring_oscillates_at_two_inertias_on_a_spring():
    # a 2 ms torque pulse at joint 2, then free: the link drifts at the common rate and the
    # rotor and link swing against each other on the spring. Closed form 160.69 rad/s;
    # measured -8.2e-5 (the stiff link's own flexibility and the step's (ω dt)²/12 = 8e-6)
    K = 5.0
    arm = held_base_arm(joint_stiffness=K)
    pulse = TabulatedTorque(times=(0.0, 0.002, 0.004), torques=(0.0, 0.02, 0.0))
    r = simulate("ancf", arm, (BangBang(0.0), pulse), 0.2,
                 settings=dict(n_elements=2, dt=1e-4, max_mesh_error=None,
                               max_phase_error=None, max_step_fraction=None))
    assert r.success, r.message
    exact = math.sqrt(K * (1.0 / (G ** 2 * I_R) + 1.0 / link_inertia(arm.segments[1])))
    t = r.t[r.t > 0.01]
    rate = r.joint_rate[r.t > 0.01, 1]
    # least squares of a + b t + A sin ωt + B cos ωt: ω scanned, then refined
    w = ring_frequency(t, rate, exact)
    assert abs(w / exact - 1.0) < 5e-4, (w, exact)
    assert np.abs(r.joint_angle[:, 0] - arm.joint_angles[0]).max() < 1e-6      # held
    # the spring's potential is in the record and the balance closes
    assert r.energy.joint.max() > 0.5 * r.energy.input_work[-1]
    assert r.relative_energy_residual < 1e-4


@pytest.mark.parametrize("ratio", [0.8, 1.5])
def test_joint_2_friction_holds_below_stiction_and_slips_above(ratio):
    # a constant torque u = ratio T_f at joint 2 from t = 0 on a rigid joint with friction
    Tf = 0.01
    arm = held_base_arm(friction_torque=Tf)
    u = ratio * Tf
    r = simulate("ancf", arm, (BangBang(0.0), BangBang(u, 0.0, 1.0, 1.0)), 0.1,
                 settings=dict(n_elements=2, dt=5e-4, max_mesh_error=None,
                               max_step_fraction=None))
    assert r.success, r.message
    q = r.joint_angle[:, 1] - arm.joint_angles[1]
    friction = r.extra["friction_torque"][:, 1]
    if ratio < 1:
        # stuck: not a bit of motion; the friction holds the whole torque (motor side)
        assert np.all(q == 0.0) and np.abs(r.joint_rate[:, 1]).max() < 1e-15
        # (to the Newton tolerance: measured 8e-8 relative)
        np.testing.assert_allclose(friction[1:], -u, rtol=1e-6)
        assert r.energy.dissipated[-1] == 0.0
    else:
        # slipping: the Coulomb torque, and the rigid link's acceleration G (u - T_f) / J
        # (measured 3.1e-5 relative: joint 1's and the stiff links' own small motions)
        np.testing.assert_allclose(friction[2:], -Tf, rtol=1e-12)
        a = G * (u - Tf) / (link_inertia(arm.segments[1]) + G ** 2 * I_R)
        # (fitted q = c0 + c1 t + a/2 t², past the breakaway step: link 1's stiff ringing
        # under the reaction averages out)
        late = r.t > 0.005
        fit = np.polyfit(r.t[late], q[late], 2)
        assert 2 * fit[0] == pytest.approx(a, rel=1e-4)
        # its dissipation: G T_f times the joint's turn (measured 7e-6 more: the breakaway
        # step's trapezoid starts from the holding torque)
        assert r.energy.dissipated[-1] == pytest.approx(G * Tf * q[-1], rel=1e-4)
        assert r.relative_energy_residual < 1e-6


@pytest.mark.parametrize("joint1_friction, spring", [(0.03, 2.0), (0.0, None)])
def test_energy_balance_with_joint_2_spring_and_friction(joint1_friction, spring):
    # flexible links under gravity, both joints driven; joint 2 with stiction (sticking and
    # slipping in turn), a spring (or rigid) and bearing damping; with friction at joint 1
    # too (both switches in the one PostNewton function). Measured 3.8e-6 and 3.5e-6
    s1 = LINK.replace(length=0.5, payload_mass=0.1, payload_inertia=1e-5, payload_offset=0.02,
                      friction_torque=joint1_friction, bearing_damping=1e-3)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, rotor_inertia=2e-6, gear_ratio=5.0,
                      hub_inertia=1e-4, joint_stiffness=spring, friction_torque=0.004,
                      bearing_damping=1e-4)
    arm = ArmParams(segments=(s1, s2), gravity=9.81, joint_angles=(-0.3, 0.4))
    drives = (BangBang(0.6, 0.05, 0.2, 0.35), BangBang(0.03, 0.1, 0.2, 0.3))
    r = simulate("ancf", arm, drives, 0.5, settings=dict(n_elements=4))
    assert r.success, r.message
    assert r.relative_energy_residual < 1e-4
    friction = r.extra["friction_torque"][:, 1]
    slipping = np.isclose(np.abs(friction), 0.004, rtol=1e-9, atol=0.0)
    assert slipping.mean() > 0.5 and (~slipping).sum() > 20       # both phases occur
    assert np.abs(friction).max() <= 0.004 * (1 + 1e-9)
    if spring is not None:
        assert r.energy.joint.max() > 0.01
    else:
        assert np.all(r.energy.joint == 0.0)


def test_cms_arm_energy_balance_with_joint_2_spring_and_friction(tmp_path, monkeypatch):
    # the cms arm's joints are the same shared drive (add_joint_drive): its energy case
    # (tests/test_arm_cms.py) with a spring and stiction at joint 2; measured 5.5e-4 of
    # (peak work + peak potential change), the trapezoidal rule's error on the swing as
    # without them (1.3e-3)
    monkeypatch.setenv("FLM_EXU_CACHE", str(tmp_path))
    s1 = LINK.replace(length=0.5, payload_mass=0.1, payload_inertia=2e-5, bearing_damping=1e-3)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, rotor_inertia=2e-6, gear_ratio=5.0,
                      hub_inertia=1e-4, bearing_damping=2e-4, joint_stiffness=2.0,
                      friction_torque=0.004)
    arm = ArmParams(segments=(s1, s2), gravity=9.81, joint_angles=(-0.3, 0.4))
    d = (BangBang(0.6, 0.05, 0.2, 0.35), BangBang(0.03, 0.1, 0.2, 0.3))
    r = simulate("cms", arm, d, 0.5, settings=dict(mesh_size=0.04, n_modes=4,
                                                   max_stiffening_error=None))
    assert r.success, r.message
    e = r.energy
    change = np.abs(e.gravity - e.gravity[0]).max()
    assert np.abs(e.residual).max() < 3e-3 * (np.abs(e.input_work).max() + change)
    assert e.joint.max() > 0.01
    friction = r.extra["friction_torque"][:, 1]
    assert np.abs(friction).max() == pytest.approx(0.004, rel=1e-9)

