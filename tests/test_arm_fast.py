"""The AMM arm's fast path (flm_exu.models.amm.arm_fast) against its general kernels.

The fast path assembles the same M(z), velocity-product and gravity terms as
flm_exu.models.amm.arm_kernels in each link's own frame, so the reference is the general
kernel itself: the same RK4 loop on the same grid must give the same states to round-off
(relative 1e-15 per operation, grown over the run's 10³-10⁴ steps by the links' oscillation:
bound 1e-10 of each coordinate's peak), the same energies, potential, end effector and mass
matrix (1e-12), for every term it collapses (gravity, the foreshortening's m² basis
functions of the geometric stiffening, three links). The physics of those equations (the
rigid chain, the energy balance, the ANCF arm, the FE frequencies) is held in
tests/test_arm_amm.py, test_arm_fe.py and test_arm_control.py, which now run the fast path.
"""

import numpy as np
import pytest

from flm_exu import BangBang, simulate
from flm_exu.arm import ArmParams
from flm_exu.models.amm import arm as amm_arm
from flm_exu.models.amm import arm_fast
from flm_exu.models.amm.arm_kernels import _arm_rk4, _arm_rows
from flm_exu.models.amm.settings import AMMSettings
from test_arm_amm import LINK, drives, two_links


def three_links():
    s3 = LINK.replace(length=0.3, payload_mass=0.02, hub_inertia=5e-5, rotor_inertia=1e-6,
                      gear_ratio=5.0, bearing_damping=1e-3)
    arm = two_links(gravity=9.81)
    return ArmParams(segments=arm.segments + (s3,), gravity=9.81, joint_angles=(0.3, -0.5, 0.8))


def _run(kernel, plan):
    """The RK4 kernel on the plan's grid and step, as amm.arm._integrate calls it."""
    system = plan.system
    knots, index, u_a, slope = plan.grid[:4]
    N, n = system.N, system.n
    y = np.zeros(2 * N + 2)
    y[:N] = system.start()
    Y = np.zeros((len(index), 2 * N + 2))
    U = np.zeros((len(index), n))
    FR = np.zeros((len(index), n))
    out = kernel(y, knots, index, u_a, slope, plan.step, *system.kernel_args(),
                 system.rotations, system.stiffness, system.damping, *system.joint_args(),
                 *amm_arm._motion_tables(knots, plan.step, (None,) * n, n),
                 amm_arm._rest_friction(n), system.settings.max_events, Y, U, FR)
    return Y, U, out


def _rows(kernel, system, Y):
    rows = len(Y)
    kinetic, potential, end = np.zeros(rows), np.zeros(rows), np.zeros((rows, 2))
    M = np.zeros((system.N, system.N))
    kernel(np.ascontiguousarray(Y), *system.kernel_args(), system.rotations, kinetic,
           potential, end, M)
    return kinetic, potential, end, M


@pytest.mark.parametrize("arm, settings, t_end", [
    (two_links(), AMMSettings(n_modes=3), 0.3),
    (two_links(gravity=9.81), AMMSettings(n_modes=2), 0.3),
    (two_links(gravity=9.81), AMMSettings(n_modes=3, geometric_stiffening=True), 0.3),
    (three_links(), AMMSettings(n_modes=2, geometric_stiffening=True), 0.2)])
def test_the_fast_path_is_the_general_kernel_to_round_off(arm, settings, t_end):
    d = drives(2.0) if arm.n_joints == 2 else drives(2.0) + (BangBang(0.002, 0.0, 0.05, 0.1),)
    plan = amm_arm.build_arm_plan(arm, d, t_end, settings)
    Y0, U0, out0 = _run(_arm_rk4, plan)
    Y1, U1, out1 = _run(arm_fast.fast_rk4, plan)
    assert out0 == out1 and out0[1] == 0
    scale = np.max(np.abs(Y0), axis=0)
    assert np.all(scale[:plan.system.N] > 0)          # every coordinate moves
    assert np.max(np.abs(Y1 - Y0) / np.where(scale > 0, scale, 1.0)) < 1e-10
    np.testing.assert_array_equal(U0, U1)
    # the energies, potential, end effector and the last row's mass matrix
    for a, b in zip(_rows(_arm_rows, plan.system, Y0), _rows(arm_fast.fast_rows, plan.system,
                                                             Y0)):
        assert np.max(np.abs(a - b)) <= 1e-12 * max(np.max(np.abs(a)), 1e-300)


def test_the_fast_path_is_taken_where_it_covers_the_arm():
    system = amm_arm.build_arm_system(two_links(), AMMSettings(n_modes=2))
    assert arm_fast.covers(system)
    assert amm_arm._kernels(system) == (arm_fast.fast_rk4, arm_fast.fast_rows)
    # Coulomb friction (not built for the arm's kernels yet; the general kernel's future
    # job): the fast path does not claim it
    arm = two_links()
    rough = ArmParams(segments=(arm.segments[0], arm.segments[1].replace(
        friction_torque=0.01)), joint_angles=arm.joint_angles)
    other = amm_arm.build_arm_system(rough, AMMSettings(n_modes=2))
    assert not arm_fast.covers(other)
    assert amm_arm._kernels(other) == (_arm_rk4, _arm_rows)


def test_a_companion_runs_only_the_part_checked_and_equals_the_whole_run_there():
    arm = two_links()
    settings = AMMSettings(n_modes=2)
    plan = amm_arm.build_arm_plan(arm, drives(), 0.3, settings)
    amm_arm.run_arm(plan)
    tips = amm_arm._companion_tips(plan, AMMSettings(n_modes=3))
    whole, part = tips(), tips(120)
    for w, p in zip(whole, part):
        assert len(p) == 120 and len(w) == len(plan.grid[1])
        np.testing.assert_array_equal(p, w[:120])      # the same steps: bit for bit


def test_a_run_refused_early_by_its_range_runs_its_companions_only_that_far(monkeypatch):
    """The adversarial tester's Quanser arm ran its truncation companion over the whole run
    after the run had left the deflection range (320 s); the companions now stop there."""
    seen = []
    integrate = amm_arm._integrate

    def spy(system, grid, h, *more):
        seen.append((system.m, float(grid[0][-1])))
        return integrate(system, grid, h, *more)

    off = dict(n_modes=2, max_stiffening_error=None, max_truncation_error=None,
               max_form_error=None)
    bare = simulate("amm", two_links(), drives(12.0), 0.4, settings=off)
    assert not bare.success and bare.stats["failed_check"] == "max_deflection"
    t_cut = float(bare.t[-1])               # the last sample within the range
    assert t_cut < 0.2
    monkeypatch.setattr(amm_arm, "_integrate", spy)
    r = simulate("amm", two_links(), drives(12.0), 0.4, settings=dict(n_modes=2))
    assert not r.success and float(r.t[-1]) <= t_cut
    companions = [end for _, end in seen[1:]]
    assert len(companions) >= 1 and max(companions) <= t_cut
    assert seen[0] == (2, pytest.approx(0.4))                 # the run itself: all of it


def test_a_truncation_companion_beyond_the_step_limit_is_refused_before_any_solve():
    """The Quanser arm's stiff steel strips with ζ₁ = 0.11 (quanser_2dsfl_arm): the 8-mode
    companion of a 4-mode run has the Kelvin–Voigt eigenvalue −β ω₈² ≈ −3.8e6 1/s (β = 2ζ₁/ω₁
    of each link alone), RK4 stable at 0.5/|λ| = 1.3e-7 s: 15 s need 1.1e8 steps (hours), over
    the limit the run itself is held to (stepping._MAX_STEPS); refused with the way out."""
    from flm_exu.models.amm.stepping import _MAX_STEPS

    arm = ArmParams.from_preset("quanser_2dsfl_arm")
    d = (BangBang(0.02, 0.0, 0.1, 0.2), BangBang(0.005, 0.0, 0.1, 0.2))
    settings = AMMSettings(n_modes=4, geometric_stiffening=True)
    with pytest.raises(ValueError, match="max_truncation_error.*8 modes per link.*1e\\+08"):
        amm_arm.build_arm_plan(arm, d, 15.0, settings)
    # the same run without the check, or short enough, is planned (its own 6e-6 s step)
    plan = amm_arm.build_arm_plan(arm, d, 15.0, AMMSettings(
        n_modes=4, geometric_stiffening=True, max_truncation_error=None))
    assert 15.0 / plan.step < _MAX_STEPS and plan.step > 1e-6
    amm_arm.build_arm_plan(arm, d, 1.0, settings)
