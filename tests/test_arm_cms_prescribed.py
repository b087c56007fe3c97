"""Prescribed joint motions on the ``cms`` arm (flm_exu.models.cms.arm): physics.

References: the rigid chain's inverse dynamics τ = M(q) q̈ + c(q, q̇) + g(q)
(flm_exu.arm.rigid_dynamics) for very stiff links with every joint prescribed; the energy
balance, which must count the work ∫ τ dq of the prescribed joints' constraints; the
``ancf`` arm under the same motions where both models are linear (small motions: physics
says the linear floating-frame bodies and the nonlinear beams must agree there); the
single link's ``cms`` run, whose prescribed hub is an ideal drive as the ``ancf``'s (the
rotor bypassed). The checks (the stiffening pair, the step companion) run on prescribed
arms as on driven ones.

A prescribed joint is an ideal drive: its rotor and bearing are left out, so the rigid
reference has those joints' rotor inertia 0. The cms arm holds no offset payload on a
moving or weighed frame: the arms here have none (tests/test_arm_prescribed.py's with
payload_offset = 0).
"""

import numpy as np
import pytest

from flm_exu import BangBang, CallableMotion, LinkParams, SpinUp, simulate
from flm_exu.arm import ArmParams

from arm_helpers import rigid_joint_torques, stiff, stiff_arm

LINK = LinkParams.from_preset("paper_table1")
#: a coarse mesh, 4 modes a link, ν = 0 (the solid a beam) as tests/test_arm_cms.py's
COARSE = dict(mesh_size=0.0375, n_modes=4, poisson_ratio=0.0)

HOLD = CallableMotion(angle_fn=lambda t: 0.0, rate_fn=lambda t: 0.0,
                      acceleration_fn=lambda t: 0.0, label="hold")


@pytest.mark.parametrize("gravity, start", [(None, 0.0), (9.81, 0.3)])
def test_prescribed_stiff_arm_takes_the_rigid_inverse_dynamics(gravity, start):
    arm = stiff_arm(gravity, offset=0.0)
    drives = (SpinUp(omega=2.0, t_ramp=0.4), SpinUp(omega=-3.0, t_ramp=0.5))
    r = simulate("cms", arm, drives, 0.55,
                 settings=dict(mesh_size=0.06, n_modes=2, max_phase_error=None))
    assert r.success, r.message
    # the settings' rho_inf = 1 is taken as 0.8 under a prescribed joint (at 1 joint 2's
    # torque oscillated at 64 times its peak, the angles exact: measured)
    assert r.stats["spectral_radius"] == 0.8
    # the rigid chain's torques for the motions (its rotors bypassed by the ideal drives)
    q, qd, tau = rigid_joint_torques(arm, drives, r.t)
    # the joints follow their motions: the angles to round-off (the index-3 constraint),
    # the rates to the integrator's (measured 1.7e-6 rad/s of a 3 rad/s peak)
    np.testing.assert_allclose(r.joint_angle, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.joint_rate, qd, rtol=0, atol=1e-5)
    peak = np.abs(tau).max(axis=0)
    window = r.t >= start
    error = np.abs(r.applied_torque - tau)[window].max(axis=0)
    # measured: horizontal 3.4e-4 and 5.8e-4 of the peaks (the links' residual ringing, as
    # the ancf arm's 3.4e-4 and 6.0e-4); vertical from 0.3 s 7.6e-5 and 1.4e-4
    assert np.all(error < 1e-3 * peak), (error, peak)
    if gravity is not None:
        # the static part matters: the gravity torques are most of joint 1's
        assert np.abs(tau[window, 0]).min() > 0.3 * peak[0]
    assert r.relative_energy_residual < 1e-3


def _flexible_arm():
    """tests/test_arm_prescribed.py's energy arm without the offset: flexible links under
    gravity, bearing damping at joint 2, Kelvin-Voigt damping in both links."""
    s1 = LINK.replace(length=0.5, payload_mass=0.1, payload_inertia=2e-5)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, rotor_inertia=1e-6, gear_ratio=5.0,
                      hub_inertia=1e-4, bearing_damping=2e-4)
    return ArmParams(segments=(s1, s2), gravity=9.81, joint_angles=(-0.3, 0.4))


FLEXIBLE_DRIVES = (SpinUp(omega=2.0, t_ramp=0.25), BangBang(0.03, 0.1, 0.2, 0.3))


def test_energy_balance_counts_the_prescribed_joints_work():
    # joint 1 prescribed (a spin-up), joint 2 a motor torque. The stiffening pair refuses
    # this run (link 2 0.16 of its peak: the next test): switched off, the balance is tested
    arm = _flexible_arm()
    r = simulate("cms", arm, FLEXIBLE_DRIVES, 0.4,
                 settings=dict(mesh_size=0.04, n_modes=4, max_stiffening_error=None,
                               output_step=None))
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
    # measured 1.4e-5 of (peak work + peak potential change) at dt = 5e-4 s
    assert np.abs(e.residual).max() < 1e-3 * scale
    assert e.strain.max() > 1e-3 and e.dissipated[-1] > 0
    # the joint's constraint work is most of the input: without it the balance is off
    assert abs(e.input_work[-1] - w1[-1]) < 0.5 * abs(w1[-1])
    # the step companion ran on both links (measured 7.8e-5 and 0.046 of their tip peaks)
    assert all(v is not None and v < 0.1 for v in r.stats["step_errors"])


def test_the_checks_hold_a_prescribed_arm_to_its_range():
    # the same run with the stiffening pair: the amm arm has no prescribed joint, so it
    # replays the torque joint 1's constraint took on an ideal drive; link 2's tip is off
    # by 0.16 of its peak with and without geometric stiffening (measured; the ancf arm
    # puts the cms's link-2 tip 9 % off): refused from where it leaves the bound, naming
    # the link and what to change
    arm = _flexible_arm()
    r = simulate("cms", arm, FLEXIBLE_DRIVES, 0.4, settings=dict(mesh_size=0.04, n_modes=4))
    assert not r.success
    assert "link 2" in r.message and "stiffening" in r.message and "ancf" in r.message
    assert 0.15 < r.valid_until < 0.4
    assert r.t[-1] <= r.valid_until
    errors = r.stats["stiffening_errors"]
    assert errors[1] > 0.1 > errors[0] > 0.0


def test_the_cms_arm_agrees_with_the_ancf_arm_under_the_same_small_motions():
    # both joints prescribed, horizontal, small enough for both models to be linear (a
    # tenth of the motions below, joint travel 0.035 and 0.056 rad): the constraint torques
    # and the tips must agree to the discretisations. Measured at these settings (cms L/16
    # mesh, 4 modes, ancf 8 elements, both dt = 5e-4 s) torques 0.44 % / 0.96 % and tips
    # 0.31 % / 1.1 % of their peaks; 8 modes at 2.5e-4 s against 16 elements at 1e-4 s:
    # 0.21 % / 0.19 % and 0.16 % / 0.25 %. (Ten times larger, 1 and 1.5 rad/s, the gap
    # grows to 1.9 % / 4.4 % and 0.95 % / 4.3 % at every mesh and mode count: the linear
    # bodies' model form, which the stiffening pair, 0.6 %, does not see.)
    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4)
    s2 = LINK.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4)
    arm = ArmParams(segments=(s1, s2), joint_angles=(0.3, -0.5))
    drives = (SpinUp(omega=0.1, t_ramp=0.3), SpinUp(omega=-0.15, t_ramp=0.25))
    c = simulate("cms", arm, drives, 0.5, settings=COARSE)
    a = simulate("ancf", arm, drives, 0.5)
    assert c.success and a.success, (c.message, a.message)
    # the checks ran and vouch (stiffening pair 8e-4 / 3e-4, step 2e-5 / 1.9e-4: measured)
    assert all(v is not None and v < 0.01 for v in c.stats["stiffening_errors"])
    assert all(v is not None and v < 0.01 for v in c.stats["step_errors"])
    for k in range(2):
        np.testing.assert_allclose(c.joint_angle[:, k],
                                   np.interp(c.t, a.t, a.joint_angle[:, k]), atol=1e-12)
        torque = np.interp(c.t, a.t, a.applied_torque[:, k])
        tip = np.interp(c.t, a.t, a.tip_deflection[k])
        assert np.abs(c.applied_torque[:, k] - torque).max() < 1.5e-2 * np.abs(torque).max()
        assert np.abs(c.tip_deflection[k] - tip).max() < 2e-2 * np.abs(tip).max()
        assert np.abs(tip).max() > 1e-4


def test_a_prescribed_hub_bypasses_the_rotor_in_the_single_link_too():
    # a stiff link under a prescribed spin-up with a large geared rotor: the hub torque is
    # the rigid link's J θ̈ without G² I_r (an ideal drive), the single link's cms as the
    # ancf. (Before, the cms put G² I_r θ̈ in it, here half the torque's peak.)
    link = stiff(LINK, damping_ratio=0.5).replace(length=0.6, payload_mass=0.2,
                                                  payload_inertia=1e-4, rotor_inertia=5e-3,
                                                  gear_ratio=3.0)
    drive = SpinUp(omega=2.0, t_ramp=0.4)
    r = simulate("cms", link, drive, 0.5, settings=dict(mesh_size=0.06, n_modes=2,
                                                         max_phase_error=None))
    assert r.success, r.message
    J = link.rigid_inertia - link.reflected_rotor_inertia
    tau = J * drive.acceleration(r.t)
    # measured 7.9e-5 of the peak
    assert np.abs(r.hub_torque - tau).max() < 1e-3 * np.abs(tau).max()
    assert link.reflected_rotor_inertia > 0.5 * J             # the rotor would show
    assert r.relative_energy_residual < 1e-3


@pytest.mark.parametrize("drives, words", [
    ((CallableMotion(angle_fn=lambda t: 0.1 + t, rate_fn=lambda t: 1.0,
                     acceleration_fn=lambda t: 0.0), BangBang()),
     ["drives[0]", "angle(0) = rate(0) = 0", "joint_angles"]),
    ((BangBang(), SpinUp(omega=1.0, t_ramp=0.0123)), ["breakpoint", "CMSSettings.dt"]),
])
def test_bad_prescribed_joints_refused_before_any_solve(drives, words, monkeypatch):
    from flm_exu.models.cms import arm as cms_arm
    from flm_exu.models.exudyn_adapter import solver

    def refuse(*args, **kwargs):
        raise AssertionError("a mesh or a solver ran")

    monkeypatch.setattr(solver, "run_dynamic", refuse)
    monkeypatch.setattr(cms_arm, "mode_basis", refuse)
    arm = ArmParams(segments=(LINK.replace(length=0.5), LINK.replace(length=0.4)))
    with pytest.raises(ValueError) as info:
        simulate("cms", arm, drives, 0.1, settings=COARSE)
    for word in words:
        assert word in str(info.value)


def test_the_housing_turns_with_the_tip_face_and_pivots_on_its_centre():
    # the housing's clamp (cms.arm.face_rotation, one linear constraint) against what
    # Exudyn's MarkerSuperElementRigid on the face's nodes and area weights reads (the
    # former clamp), mode by mode at a small amplitude (they differ at O(θ²)); joint i+1's
    # pivot (pivot_weights: the face's centre node) against the face's weighted centre at
    # ν = 0, where the solid does not warp the section (exact to round-off)
    from exudyn.itemInterface import MarkerSuperElementPosition, MarkerSuperElementRigid

    from flm_exu.models import exudyn_adapter as ex
    from flm_exu.models.cms import CMSSettings
    from flm_exu.models.cms.arm import face_rotation, pivot_weights
    from flm_exu.models.cms.basis import mode_basis

    link = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4)
    basis = mode_basis(link, CMSSettings(**COARSE))
    rho = face_rotation(basis)
    nodes, weights = pivot_weights(basis)
    assert len(nodes) == 1 and weights[0] == 1.0           # 27-node bricks: the centre node
    m = len(rho)
    for k in range(m):
        _, mbs, _ = ex.new_system()
        items = basis.interface.AddObjectFFRFreducedOrder(
            mbs, positionRef=[0.0, 0.0, 0.0], initialVelocity=[0.0, 0.0, 0.0],
            initialAngularVelocity=[0.0, 0.0, 0.0], gravity=[0.0, 0.0, 0.0])
        body, modal = items["oFFRFreducedOrder"], items["nGenericODE2"]
        amplitude = 1e-4 / max(abs(rho[k]), 1.0)
        q = np.zeros(m)
        q[k] = amplitude
        mbs.SetNodeParameter(modal, "initialCoordinates", [float(v) for v in q])
        face = mbs.AddMarker(MarkerSuperElementRigid(
            bodyNumber=body, offset=[0.0, 0.0, 0.0],
            meshNodeNumbers=[int(i) for i in basis.tip_nodes],
            weightingFactors=[float(w) for w in basis.tip_weights]))
        centre = mbs.AddMarker(MarkerSuperElementPosition(
            bodyNumber=body, meshNodeNumbers=[int(i) for i in basis.tip_nodes],
            weightingFactors=[float(w) for w in basis.tip_weights]))
        pivot = mbs.AddMarker(MarkerSuperElementPosition(
            bodyNumber=body, meshNodeNumbers=[int(i) for i in nodes],
            weightingFactors=[float(w) for w in weights]))
        mbs.Assemble()
        turned = float(mbs.GetMarkerOutput(face, ex.OV.Rotation)[2])
        # measured 7.1e-11 of the rotation (1e-4 rad) for every mode
        assert turned == pytest.approx(rho[k] * amplitude, rel=1e-8, abs=1e-15)
        a = np.asarray(mbs.GetMarkerOutput(centre, ex.OV.Position))[:2]
        b = np.asarray(mbs.GetMarkerOutput(pivot, ex.OV.Position))[:2]
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-14 * link.length)  # measured 1e-16 m
    # the in-plane bending modes do turn the face
    assert np.max(np.abs(rho)) > 1.0


def test_the_housing_holds_the_tip_faces_rotation_all_along_a_run():
    # the clamp's offset convention (the housing's reference angle against the frame's in
    # the constraint's coordinates): in a run from joint angles (0.3, -0.5) under torques,
    # housing 1's rotation is frame 1's φ₁ + ρ · q₁ at every step, to the constraint's
    # round-off (measured 1.3e-16 rad, the face turning by up to 4e-3 rad)
    from flm_exu.models import exudyn_adapter as ex
    from flm_exu.models.cms import CMSSettings
    from flm_exu.models.cms.arm import build_arm, face_rotation

    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4)
    s2 = LINK.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4)
    arm = ArmParams(segments=(s1, s2), joint_angles=(0.3, -0.5))
    settings = CMSSettings(**COARSE)
    drives = (BangBang(0.03, 0.0, 0.05, 0.1), BangBang(-0.002, 0.02, 0.05, 0.08))
    model = build_arm(arm, settings, drives)
    sim, solver = ex.solver_settings(settings.dt, 0.1, spectral_radius=1.0,
                                     relative_tolerance=1e-10, absolute_tolerance=1e-10,
                                     sparse=False)
    status = ex.run_dynamic(model.mbs, sim, solver, drive_parts=model.chain, dt=settings.dt)
    assert status.ok, status.message
    rows = 201
    link, joint = model.links[0], model.joints[0]
    housing = ex.sensor_data(model.mbs, joint.sensors["parent"], 0, rows) + link.housing_angle
    frame = ex.sensor_data(model.mbs, model.first.sensors["hub"], 5, rows) + link.angle
    q = ex.sensor_data(model.mbs, link.sensors["q"], None, rows)
    face = frame + q @ face_rotation(link.basis)
    assert np.abs(q @ face_rotation(link.basis)).max() > 1e-3     # the face does turn
    np.testing.assert_allclose(housing, face, rtol=0, atol=1e-12)
    assert housing[0] == pytest.approx(0.3, abs=1e-15)
