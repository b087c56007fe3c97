"""The ``cms`` model of a serial arm (flm_exu.models.cms.arm): physics, not snapshots.

References: the single link's own ``cms`` run (a one-segment arm without gravity runs its
code path; the arm's own chain with one segment is the single link's system); the rigid
chain's equations of motion (flm_exu.arm.rigid_simulate: Lagrange's equations of rods, hubs,
tip bodies and rotors, DOP853 to 1e-10) for very stiff links; the energy balance (work of the
joint drives = change of kinetic, strain and gravity's potential energy + dissipation); the
``ancf`` arm (nonlinear cable elements) in time and the ``amm`` arm's eigenfrequencies
(8 modes per link, within 4e-5 of the ANCF arm's, tests/test_arm_amm.py).

Tolerances come from the discretisation: the trapezoidal rule's O(dt²) error, the modified
Newton's relative tolerance (1e-5, the single link's default), and the solid's own physics
against a beam: its Poisson clamp (ν = 0.33 stiffens the root: +0.02 … +0.3 % on the arm's
first four frequencies) and its mesh (L/16 bricks here, for speed: +0.05 % on f1), whose
frequency offsets grow into a phase error of 2π f t δf/f of the tip peak over a run. The
comparisons with the beams are therefore made with ν = 0 (the solid then is the beam).

Every test uses a coarse mesh (a few hundred nodes, the basis in about 0.3 s) and a mode
cache in a temporary folder of this session.
"""

import math
from dataclasses import dataclass

import numpy as np
import pytest

from flm_exu import BangBang, Feedback, LinkParams, SpinUp, simulate
from flm_exu.arm import ArmParams, rigid_simulate
from flm_exu.arm_results import ArmResult
from flm_exu.drives import TorqueDrive
from flm_exu.results import OutputNotVouched

pytest.importorskip("exudyn")

LINK = LinkParams.from_preset("paper_table1")


@pytest.fixture(scope="module", autouse=True)
def session_cache(tmp_path_factory):
    import os

    old = os.environ.get("FLM_EXU_CACHE")
    os.environ["FLM_EXU_CACHE"] = str(tmp_path_factory.mktemp("cms_arm_cache"))
    yield
    if old is None:
        del os.environ["FLM_EXU_CACHE"]
    else:
        os.environ["FLM_EXU_CACHE"] = old


def stiff(link: LinkParams, factor: float = 1e4) -> LinkParams:
    return link.replace(youngs_modulus=link.youngs_modulus * factor)


def two_links(gravity=None, factor=None, angles=(0.3, -0.5)):
    """The ANCF arm's test arm (tests/test_arm_ancf.py) without the housing's offset (the cms
    arm refuses an offset payload on a moving or weighed frame): link 1 carries the second
    motor's housing (0.2 kg, 1e-4 kg m²), joint 2 a geared rotor (G = 10) on it."""
    s1 = LINK.replace(length=0.6, payload_mass=0.2, payload_inertia=1e-4)
    s2 = LINK.replace(length=0.5, payload_mass=0.05, rotor_inertia=2e-6, gear_ratio=10.0,
                      hub_inertia=1e-4)
    if factor is not None:
        s1, s2 = stiff(s1, factor), stiff(s2, factor)
    return ArmParams(segments=(s1, s2), gravity=gravity, joint_angles=angles)


def drives(scale=1.0):
    return (BangBang(0.3 * scale, 0.0, 0.15, 0.3), BangBang(-0.02 * scale, 0.05, 0.15, 0.25))


#: a coarse mesh: 16 bricks along the 0.6 m link (the default is 90)
COARSE = dict(mesh_size=0.0375, n_modes=4)


# ------------------------------------------------------------------ (a) one segment
def test_one_segment_arm_is_the_single_link_bit_for_bit():
    # a rigid payload body (offset), a geared rotor on the rigid joint, bearing damping: the
    # single link's own run and checks (its stiffening pair, step and momentum checks)
    link = LINK.replace(payload_mass=0.05, payload_offset=0.01, payload_inertia=1e-6,
                        rotor_inertia=1e-6, gear_ratio=3.0, bearing_damping=1e-3)
    drive = BangBang(0.1, 0.02, 0.1, 0.18)
    settings = dict(mesh_size=0.9 / 16, n_modes=4)
    single = simulate("cms", link, drive, 0.25, settings=settings)
    arm = simulate("cms", ArmParams(segments=(link,)), (drive,), 0.25, settings=settings)
    assert single.success and arm.success, (single.message, arm.message)
    assert isinstance(arm, ArmResult) and arm.model == "cms"
    same = [(single.t, arm.t), (single.hub_angle, arm.joint_angle[:, 0]),
            (single.hub_rate, arm.joint_rate[:, 0]),
            (single.extra["applied_torque"], arm.applied_torque[:, 0]),
            (single.tip_deflection, arm.tip_deflection[0]),
            (single.deflection, arm.deflection[0]), (single.stations, arm.stations[0]),
            (single.root_strain, arm.root_strain[0]), (single.tip_position, arm.end_effector)]
    same += [(getattr(single.energy, f), getattr(arm.energy, f))
             for f in ("kinetic", "strain", "joint", "dissipated", "input_work")]
    for a, b in same:
        np.testing.assert_array_equal(a, b)
    assert np.all(arm.energy.gravity == 0.0)
    assert arm.relative_energy_residual == single.relative_energy_residual
    # the single link's cms never vouches for the root strain: neither does its arm
    assert not arm.coverage["root_strain"].vouched
    assert arm.coverage["root_strain"].note == single.coverage["root_strain"].note


def test_the_arms_chain_with_one_segment_is_the_single_links_system(monkeypatch):
    # the chain's own path (forced for one segment): the same items, solver and bookkeeping;
    # measured equal bit for bit but the tip (read in the frame, not turned back: 2e-16 of
    # its peak)
    from flm_exu.models.cms import arm as cms_arm

    link = LINK.replace(payload_mass=0.05, payload_inertia=1e-6, rotor_inertia=1e-6,
                        gear_ratio=3.0, bearing_damping=1e-3)
    drive = BangBang(0.1, 0.02, 0.1, 0.18)
    settings = dict(mesh_size=0.9 / 16, n_modes=4, max_step_error=None,
                    max_stiffening_error=None)
    single = simulate("cms", link, drive, 0.25, settings=settings)
    monkeypatch.setattr(cms_arm, "routes_single", lambda arm: False)
    arm = simulate("cms", ArmParams(segments=(link,)), (drive,), 0.25, settings=settings)
    assert single.success and arm.success, (single.message, arm.message)
    assert "single_link" not in arm.stats
    pairs = [(single.hub_angle, arm.joint_angle[:, 0]), (single.hub_rate, arm.joint_rate[:, 0]),
             (single.tip_deflection, arm.tip_deflection[0]),
             (single.deflection, arm.deflection[0]), (single.root_strain, arm.root_strain[0]),
             (single.tip_position, arm.end_effector)]
    pairs += [(getattr(single.energy, f), getattr(arm.energy, f))
              for f in ("kinetic", "strain", "dissipated", "input_work")]
    for a, b in pairs:
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-13 * np.abs(a).max())


# ------------------------------------------------------------------ (b) rigid limit
@pytest.mark.parametrize("gravity", [None, 9.81])
def test_two_stiff_links_follow_the_rigid_chain(gravity):
    # E x 1e4 (the links' deflection ~1e-6 m): measured at dt = 5e-4 s, horizontal 3.9e-6
    # and 1.4e-5 rad of a 0.11 and 0.35 rad travel (3.5e-5, 3.9e-5 of it); falling under
    # gravity 6.2e-6 and 1.3e-5 rad of 1.2 and 1.05 rad. What is left is modified Newton's
    # relative tolerance (1e-5): with 1e-10 and full Newton 2.7e-6 and 4.2e-6 rad
    # horizontal, the ANCF arm's (2.7e-6, 3.1e-6: the step's O(dt^2) error)
    arm = two_links(gravity=gravity, factor=1e4)
    r = simulate("cms", arm, drives(), 0.4,
                 settings=dict(mesh_size=0.06, n_modes=2, max_phase_error=None))
    assert r.success, r.message
    gear = np.array([s.gear_ratio for s in arm.segments])
    _, q, _ = rigid_simulate(arm, lambda t: gear * np.array([d.torque(t) for d in drives()]),
                             0.4, times=r.t)
    travel = np.abs(q - q[0]).max(axis=0)
    assert np.all(travel > 0.1)
    assert np.all(np.abs(r.joint_angle - q).max(axis=0) < 2e-4 * travel)
    # the joint torques are the drives', motor side (joint 2's rotor geared 10:1)
    assert r.applied_torque[:, 0].max() == pytest.approx(0.3)
    assert r.applied_torque[:, 1].min() == pytest.approx(-0.02)
    assert r.relative_energy_residual < 1e-4                   # measured 3.4e-5, 6.3e-6
    # stiff links: the companion checks have nothing to decide (tips below 1e-3 of travel)
    assert r.stats["stiffening_errors"] == [None, None]
    # the end effector starts where the straight links put it
    phi = np.cumsum(arm.joint_angles)
    start = sum(s.length * np.array([math.cos(a), math.sin(a)])
                for s, a in zip(arm.segments, phi))
    np.testing.assert_allclose(r.end_effector[0], start, atol=1e-12)


# ------------------------------------------------------------------ (c) energy balance
def _energy_arm():
    """The ANCF arm's energy case (tests/test_arm_ancf.py) without the offset: flexible links
    (0.5 and 0.4 m) starting straight in a vertical plane, bearing damping at both joints
    (relative at joint 2), Kelvin-Voigt damping in both links."""
    s1 = LINK.replace(length=0.5, payload_mass=0.1, payload_inertia=2e-5, bearing_damping=1e-3)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, rotor_inertia=1e-6, gear_ratio=5.0,
                      hub_inertia=1e-4, bearing_damping=2e-4)
    arm = ArmParams(segments=(s1, s2), gravity=9.81, joint_angles=(-0.3, 0.4))
    return arm, (BangBang(0.6, 0.05, 0.2, 0.35), BangBang(0.03, 0.1, 0.2, 0.3))


def test_two_link_energy_balance_with_gravity():
    # they sag and ring under gravity while both joints are driven (link 1's tip to 10 % of
    # its length). The stiffening pair fails this run (link 2 off by 0.76 of its peak, link
    # 1 by 0.93): switched off here, the balance is what is tested
    arm, d = _energy_arm()
    r = simulate("cms", arm, d, 0.5, settings=dict(mesh_size=0.04, n_modes=4,
                                                   max_stiffening_error=None))
    assert r.success, r.message
    e = r.energy
    change = np.abs(e.gravity - e.gravity[0]).max()
    assert change > 0.5 and np.abs(e.input_work).max() > 0.1       # both matter
    assert e.dissipated[-1] > 0.01 and e.strain.max() > 0.05
    # measured 1.9e-3 of (peak work + peak potential change) at dt = 5e-4 s: the
    # trapezoidal rule's error on this strongly nonlinear swing, 1.2e-3 (with the Newton
    # tolerance at 1e-10 and full Newton; 1.1e-4 at 2.5e-4 s), and modified Newton's
    # relative tolerance 1e-5 (6.7e-4 at 2.5e-4 s)
    scale = np.abs(e.input_work).max() + change
    assert np.abs(e.residual).max() < 3e-3 * scale
    # the step companion ran on both links (measured 0.010 and 0.040 of their tip peaks)
    assert all(v is not None and v < 0.1 for v in r.stats["step_errors"])
    # the link's own frame: the tip deflects, the clamp does not
    for x, defl, tip in zip(r.stations, r.deflection, r.tip_deflection):
        assert x[0] == 0.0 and np.all(np.abs(defl[:, 0]) < 1e-12)
        np.testing.assert_array_equal(defl[:, -1], tip)
        assert np.abs(tip).max() > 1e-3
    # what the checks vouch for, and what not: the root strain (never, as the single link's)
    assert {"joint_angle", "tip_deflection", "end_effector"} <= set(r.vouched)
    r.check("joint_angle", "tip_deflection")
    with pytest.raises(OutputNotVouched, match="root_strain"):
        r.check("root_strain")


def test_gravity_is_conservative_on_a_swinging_flexible_arm():
    # released at rest, no drive, no damping: gravity's potential turns into kinetic and
    # strain energy and back; the gravity point force (first moments exact) keeps the
    # balance at the step's error (measured 5.3e-7 of the potential's 0.74 J swing; Exudyn's own
    # mass-proportional load on the body, without the rotation's derivative of A S q:
    # 6.8e-4 at any step)
    s1 = LINK.replace(length=0.5, payload_mass=0.1, damping_ratio=0.0)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, damping_ratio=0.0, hub_inertia=1e-5)
    arm = ArmParams(segments=(s1, s2), gravity=9.81, joint_angles=(-0.3, 0.4))
    r = simulate("cms", arm, (BangBang(0.0), BangBang(0.0)), 0.3,
                 settings=dict(mesh_size=0.04, n_modes=4, max_stiffening_error=None,
                               max_step_error=None, dt=2.5e-4))
    assert r.success, r.message
    e = r.energy
    swing = np.abs(e.gravity - e.gravity[0]).max()
    assert swing > 0.2 and np.all(e.input_work == 0.0)
    assert np.abs(e.residual).max() < 1e-5 * swing


# ------------------------------------------------------------------ (d) against the ANCF
def test_two_link_bang_bang_agrees_with_the_ancf_arm():
    # a tenth of the rigid-limit case's torques (tip peaks 1.8e-3 and 1.2e-3 m), horizontal.
    # With nu = 0 (the solid a beam) on the coarse mesh at dt = 5e-4 s against the ANCF arm
    # at its defaults (8 elements, dt = 5e-4 s): measured joints 0.65 %, 0.27 % of their
    # travel, tips 2.9 %, 1.9 % of their peaks, mostly the ANCF step's phase error (the same
    # cms run against the ANCF arm at 16 elements and dt = 1e-4 s: 0.30 %, 0.12 %, 1.3 %,
    # 0.77 %; the amm arm against the ANCF defaults: 2.1 %, 1.5 % of the tips, test_arm_amm).
    # At nu = 0, the default mesh and dt = 1e-4 s against the ANCF arm at 16
    # elements and 1e-4 s: 0.17 %, 0.061 %, 0.72 %, 0.34 % (the amm arm's of 8 modes there:
    # 0.18 %, 0.062 %, 0.77 %, 0.36 %: what is left is the ANCF's own). With nu = 0.33 the
    # solid's Poisson clamp (+0.02 … +0.3 % on f1 … f4) adds a phase drift: 2.3 %, 1.3 % of
    # the tips there (5.3 %, 4.2 % on the coarse mesh, +0.07 % on f1)
    arm = two_links()
    r = simulate("cms", arm, drives(0.1), 0.4, settings=dict(COARSE, n_modes=6,
                                                            poisson_ratio=0.0))
    ref = simulate("ancf", arm, drives(0.1), 0.4)
    assert r.success and ref.success, (r.message, ref.message)
    np.testing.assert_allclose(r.t, ref.t, rtol=0, atol=1e-12)
    travel = np.abs(ref.joint_angle - ref.joint_angle[0]).max(axis=0)
    assert np.all(np.abs(r.joint_angle - ref.joint_angle).max(axis=0) < 0.01 * travel)
    for mine, theirs in zip(r.tip_deflection, ref.tip_deflection):
        assert np.abs(mine - theirs).max() < 0.04 * np.abs(theirs).max()
    np.testing.assert_allclose(r.end_effector, ref.end_effector, rtol=0, atol=2e-5)


def test_fast_motion_under_gravity_fails_the_stiffening_check_naming_the_link():
    # the full torques under gravity: the arm swings through 1.2 and 1.0 rad; the ANCF arm
    # (8 elements) finds the cms arm's link 1 tip 0.99 of its peak off, link 2's 0.22: the
    # missing centrifugal stiffening (the unstiffened amm arm: 1.10 and 0.24; stiffened 0.054
    # and 0.025). The AMM pair says 1.13 for link 1 and fails the run from where it parts
    r = simulate("cms", two_links(gravity=9.81), drives(), 0.4, settings=dict(COARSE))
    assert not r.success and r.stats["failed_check"] == "stiffening"
    assert r.message.startswith("link 1:") and "max_stiffening_error" in r.message
    assert r.stats["stiffening_worst_link"] == 1
    assert 0.5 < r.stats["stiffening_error"] < 2.0
    assert 0.0 < r.t[-1] < 0.4 and len(r.tip_deflection[1]) == len(r.t)


def test_flexible_frequencies_match_the_amm_arm():
    # linearised about the start, joints free: nu = 0 on the coarse mesh, 6 modes per link,
    # measured against the amm arm of 8 modes per link (itself within 4e-5 of the ANCF arm's
    # eigenvalues): +4.6e-4, +1.0e-3, +1.9e-3, +5.0e-3 (the mesh: on the default mesh
    # -1e-6 … +5e-5)
    from flm_exu import natural_frequencies

    arm = two_links()
    f = natural_frequencies("cms", arm, 4, dict(COARSE, n_modes=6, poisson_ratio=0.0))
    ref = natural_frequencies("amm", arm, 4, dict(n_modes=8))
    np.testing.assert_allclose(f, ref, rtol=8e-3)
    assert np.all(f > ref)                      # the coarse mesh is stiff


# ------------------------------------------------------------------ (e) coverage
@dataclass(frozen=True)
class _SineTorque(TorqueDrive):
    """u = a sin(ω t) [N m]: a torque that is not piecewise linear (the amm arm refuses it)."""

    amplitude: float = 0.01
    omega: float = 30.0

    def torque(self, t):
        return self.amplitude * np.sin(self.omega * np.asarray(t, dtype=float))

    def breakpoints(self, t_end):
        return np.zeros(0)


def test_tips_not_vouched_where_the_stiffening_pair_cannot_run():
    # a torque that is not piecewise linear at joint 2: the cms arm runs it, the amm arm
    # does not (it asks for a table): the tips are declared not vouched for, with the reason
    s1 = LINK.replace(length=0.5, payload_mass=0.1)
    s2 = LINK.replace(length=0.4, payload_mass=0.02, hub_inertia=1e-4)
    arm = ArmParams(segments=(s1, s2), joint_angles=(0.0, 0.3))
    r = simulate("cms", arm, (BangBang(0.05, 0.0, 0.05, 0.1), _SineTorque()), 0.15,
                 settings=dict(mesh_size=0.04, n_modes=4, dt=2.5e-4))
    assert r.success, r.message
    for name in ("tip_deflection", "deflection", "end_effector"):
        entry = r.coverage[name]
        assert not entry.vouched and "amm" in entry.note and "piecewise-linear" in entry.note
    assert r.coverage["joint_angle"].vouched
    with pytest.raises(OutputNotVouched, match="tip_deflection"):
        r.check("tip_deflection")


# ------------------------------------------------------------------ (f) refusals
@pytest.fixture
def no_solver(monkeypatch):
    """Fail the test if anything is meshed or solved."""
    from flm_exu.models.cms import arm as cms_arm
    from flm_exu.models import exudyn_adapter

    def refuse(*args, **kwargs):
        raise AssertionError("a solver or a mesh was reached")

    monkeypatch.setattr(cms_arm, "build_arm", refuse)
    monkeypatch.setattr(cms_arm, "mode_basis", refuse)
    monkeypatch.setattr(exudyn_adapter, "run_dynamic", refuse)


@pytest.mark.parametrize("change, words", [
    (lambda a: a.replace(segments=(a.segments[0], a.segments[1].replace(payload_offset=0.01))),
     ["segments[1].payload_offset", "payload_offset=0"]),
    (lambda a: a.replace(gravity=9.81, segments=(a.segments[0].replace(payload_offset=0.02),
                                                  a.segments[1])),
     ["segments[0].payload_offset", "gravity"]),
    (lambda a: a.replace(segments=(a.segments[0], a.segments[1].replace(length=0.1))),
     ["segments[1]", "mesh_size", "valid range"]),
])
def test_bad_arms_refused_before_any_solver(no_solver, change, words):
    with pytest.raises(ValueError) as info:
        simulate("cms", change(two_links()), drives(), 0.1, settings=COARSE)
    for word in words:
        assert word in str(info.value)


@pytest.mark.parametrize("d, error, words", [
    ((BangBang(), Feedback(controller=lambda t, y: 0.0, outputs=("hub_angle",),
                           sample_time=1e-3)), ValueError, ["drives[1]", "Feedback"]),
    # a prescribed joint's breakpoints on the step grid (tests/test_arm_cms_prescribed.py)
    ((BangBang(), SpinUp(omega=1.0, t_ramp=0.0123)), ValueError, ["breakpoint"]),
    ((BangBang(),), ValueError, ["1 drive(s)", "2 joints"]),
    ((BangBang(), "torque"), TypeError, ["drives[1]", "Drive"]),
])
def test_bad_drives_refused_before_any_solver(no_solver, d, error, words):
    with pytest.raises(error) as info:
        simulate("cms", two_links(), d, 0.1, settings=COARSE)
    for word in words:
        assert word in str(info.value)


def test_bad_settings_and_hooks_refused(no_solver):
    with pytest.raises(ValueError, match="output_step.*exceeds"):
        simulate("cms", two_links(), drives(), 1e-4, settings=dict(COARSE, output_step=1e-3,
                                                                   dt=1e-5))
    with pytest.raises(ValueError, match="initial"):
        from flm_exu.initial import InitialState

        simulate("cms", two_links(), drives(), 0.1, initial=InitialState(hub_rate=1.0))
    from flm_exu import linearize

    # the plant (tests/test_arm_plants_gravity.py) of soft links under gravity lacks their
    # stress stiffening: refused before any mesh
    with pytest.raises(ValueError, match="max_stiffening_error"):
        linearize("cms", two_links(gravity=9.81))


@pytest.mark.slow
def test_energy_residual_is_the_steps():
    # halving the step divides the residual by about 8 (measured 1.3e-3 -> 1.7e-4): the
    # integrator's error, not the model's bookkeeping
    arm, d = _energy_arm()
    settings = dict(mesh_size=0.04, n_modes=4, max_stiffening_error=None, max_step_error=None)
    coarse = simulate("cms", arm, d, 0.5, settings=settings)
    fine = simulate("cms", arm, d, 0.5, settings=dict(settings, dt=2.5e-4))
    assert coarse.success and fine.success
    assert coarse.relative_energy_residual / fine.relative_energy_residual > 4.0
