"""Physics of the ANCF cable model: frequencies, large deflection, energy balance, convergence,
agreement with the AMM, rigid limit, and clear errors.

Every reference value carries its source; tolerances follow from the discretisation (mesh:
Hermite-cubic elements, eigenvalue error O(h^4); time: the integrator's measured step error).
"""

import numpy as np
import pytest

from flm_exu import (BangBang, LinkParams, SimulationError, SpinUp, TabulatedTorque,
                     ValidityWarning, natural_frequencies, simulate)
from flm_exu.models.ancf import (ANCFSettings, build_model, exudyn_link_energies, run_model,
                          static_tip_displacement)
from flm_exu.models.beam_modes import BeamProblem, solve_modes

# docs/design.md "Reference values": Table I hub (I_h = 5.8598e-4 kg m^2, I = 5.253e-11 m^4), rigid
# joint, free pivot, no payload, roots of the frequency equation
# (I_h b^3/rhoA)(1 + cos bL cosh bL) + (sin bL cosh bL - cos bL sinh bL) = 0 [Hz].
HUB_FREQUENCIES_HZ = np.array([13.391, 35.316, 65.209])
# docs/design.md: rigid body of Table I (I_total = 0.04062 kg m^2) under the +-0.3 N m bang-bang:
# final angle 0.3 (0.3 s)^2 / I_total, peak rate 0.3 * 0.3 s / I_total.
RIGID_FINAL_ANGLE = 0.664622
RIGID_PEAK_RATE = 2.21541
# Exudyn Examples/ANCFcantileverTest.py (docs/design.md): L = 2 m, E = 2.07e11 Pa,
# rho = 7800 kg/m^3, b = h = 0.1 m, tip force 3EI/L^2 downwards; converged tip displacement,
# agreeing with the extensible elastica.
CANTILEVER_TIP = np.array([-0.508537304, -1.207239855])
# Hermite-cubic beam elements: eigenvalue error O(h^(2(p+1-m))) = O(h^4) for p = 3, m = 2
# (Strang & Fix, An Analysis of the Finite Element Method, ch. 6); the same for displacements.
EXPECTED_RATE = 4.0
#: the energy-balance tests hold the balance, not the accuracy: on the undamped paper link
#: the default step is 8.4 % off the tip of a run at dt/8 and dt = 1e-3 26 %, which the step
#: check reports (tests/test_companion_checks.py): those tests switch it off
BALANCE_ONLY = {"max_step_error": None}


@pytest.fixture(scope="module")
def amm_paper(table1):
    return simulate("amm", table1, BangBang(), 1.0, {"n_modes": 4})


@pytest.fixture(scope="module")
def ancf_paper(table1):
    """The paper case with the default settings (8 elements, dt 5e-4 s, GA rho 0.8)."""
    return simulate("ancf", table1, BangBang(), 1.0, {"output_step": 1e-3}).check()


# ------------------------------------------------------------------------------ frequencies
def test_frequencies_match_frequency_equation_at_default_mesh(table1):
    f = natural_frequencies("ancf", table1, 3)
    # 0.5 % is the brief's bound
    np.testing.assert_allclose(f, HUB_FREQUENCIES_HZ, rtol=5e-3)
    # against the exact roots: conforming elements lie above them, and at the default 8
    # elements the h^4 error is 16 times that of 16 elements (+2e-6, +8e-6, +4e-5 measured
    # there): measured +2.2e-5, +1.2e-4, +5.8e-4
    exact = solve_modes(BeamProblem.from_params(table1, "hub"), 3).frequency_hz
    assert np.all(f > exact)
    assert np.all(f / exact - 1 < 16 * np.array([2e-6, 8e-6, 4e-5]) * 1.25)


def test_frequencies_converge_from_above_at_rate_four(table1):
    exact = solve_modes(BeamProblem.from_params(table1, "hub"), 3).frequency_hz
    history = np.array([natural_frequencies("ancf", table1, 3, ANCFSettings(n_elements=n))
                        for n in (4, 8, 16)])
    error = history - exact
    # conforming Hermite elements with consistent mass: upper bounds, decreasing with n
    assert np.all(error > 0)
    assert np.all(np.diff(error, axis=0) < 0)
    # Richardson estimate of the observed order from n, 2n, 4n (no reference needed);
    # measured 3.89, 3.76, 3.62 (f3 still pre-asymptotic at n = 4)
    rate = np.log2((history[0] - history[1]) / (history[1] - history[2]))
    assert np.all(np.abs(rate - EXPECTED_RATE) < 0.5), rate


@pytest.mark.slow
def test_frequencies_fine_mesh_rate(table1):
    history = np.array([natural_frequencies("ancf", table1, 4, ANCFSettings(n_elements=n))
                        for n in (8, 16, 32)])
    rate = np.log2((history[0] - history[1]) / (history[1] - history[2]))
    # measured 3.97, 3.94, 3.92, 3.88
    assert np.all(np.abs(rate - EXPECTED_RATE) < 0.2), rate


@pytest.mark.parametrize("preset", ["paper_table1", "paper_table1_full"])
def test_frequencies_with_payload_match_the_bvp(preset):
    # the beam's boundary-value problem with payload (and rotor + joint spring for _full)
    p = LinkParams.from_preset(preset).replace(payload_mass=0.05, payload_inertia=1e-5)
    f_bvp = solve_modes(BeamProblem.from_params(p, "hub"), 4).frequency_hz
    # 16 elements, so that the payload terms are checked well below the mesh error of the
    # default 8 (2e-5 ... 2.2e-3); discretisation error at 16 (no payload): 2e-6 ... 1.5e-4
    f = natural_frequencies("ancf", p, 4, ANCFSettings(n_elements=16))
    np.testing.assert_allclose(f, f_bvp, rtol=3e-4)
    assert np.all(f >= f_bvp * (1 - 1e-7))


# ---------------------------------------------------------------------- large deflection
def test_large_deflection_cantilever_through_our_link_setup():
    L, E, rho, b, h = 2.0, 2.07e11, 7800.0, 0.1, 0.1
    A, I = b * h, b * h**3 / 12
    tip = static_tip_displacement(L, 64, bending_stiffness=E * I, axial_stiffness=E * A,
                                  mass_per_length=rho * A, force=(0.0, -3 * E * I / L**2))
    # measured error at 64 elements: 1.0e-9, 1.6e-9 m (32 elements: 2.6e-8, 2.9e-8 m)
    np.testing.assert_allclose(tip, CANTILEVER_TIP, atol=5e-9)


# -------------------------------------------------------------------------- energy balance
def _balance(result):
    scale = np.max(np.abs(result.energy.input_work))
    return np.max(np.abs(result.energy_residual)) / scale


@pytest.mark.parametrize("reduced", [True, False])
def test_energy_post_processing_equals_exudyn_element_outputs(full, reduced):
    # the energies are computed in numpy from nodal sensors (no Python in the time loop);
    # they must be those of Exudyn's own Cable2D element at the final state, with its own
    # quadrature (useReducedOrderIntegration: 4 axial / 2 bending points, else 5 / 3)
    s = ANCFSettings(dt=1e-3, reduced_integration=reduced)
    model = build_model(full, s, BangBang())
    r = run_model(model, full, s, BangBang(), 0.6).check()
    ke_cables, pe_cables = exudyn_link_energies(model)
    rotor = 0.5 * full.rotor_inertia * r.extra["rotor_rate"][-1] ** 2
    hub = 0.5 * full.hub_inertia * r.hub_rate[-1] ** 2
    np.testing.assert_allclose(r.energy.strain[-1], pe_cables, rtol=1e-10)
    np.testing.assert_allclose(r.energy.kinetic[-1] - hub - rotor, ke_cables, rtol=1e-10)


def test_energy_balance_undamped_paper_case(table1):
    p = table1.replace(damping_ratio=0.0)
    # Trapezoidal rule: with the work sums taken as the trapezoid on the step grid (as the
    # integrator itself does), the discrete balance is exact for every linear force; what is
    # left is the mean-of-end-forces error of the nonlinear ANCF elastic forces, O(dt^2), and
    # the Newton tolerance. Measured 7.1e-6 at dt = 1e-3 (4.5e-7 at 2.5e-4): far below 1e-3.
    r = simulate("ancf", p, BangBang(), 1.0, {"integrator": "trapezoidal", "dt": 1e-3,
                                              **BALANCE_ONLY}).check()
    assert _balance(r) < 1e-4
    assert np.all(r.energy.dissipated == 0)
    # Default generalized-alpha (rho 0.8): its numerical dissipation of the high modes is seen
    # by no sensor and appears in the residual; measured 1.1e-4 at the default dt = 5e-4
    # (1.6e-5 at 2.5e-4, 4.8e-4 at 1e-3: about dt^2), so 1e-3 holds with a margin of 9.
    r = simulate("ancf", p, BangBang(), 1.0, BALANCE_ONLY).check()
    assert _balance(r) < 1e-3


def test_trapezoidal_residual_is_second_order_in_dt(table1):
    # the residual is the integrator's own error: it must shrink as dt^2. The Newton
    # tolerance is held at 1e-6 N so that its own share of the residual (about 3e-6 with the
    # default, drive-scaled 3e-4 N) does not hide the integrator's
    p = table1.replace(damping_ratio=0.0)
    res = [_balance(simulate("ancf", p, BangBang(), 1.0,
                             {"integrator": "trapezoidal", "dt": dt, **BALANCE_ONLY,
                              "absolute_tolerance": 1e-6}).check())
           for dt in (1e-3, 5e-4)]
    assert 3.0 < res[0] / res[1] < 5.5, res        # measured 7.1e-6 / 1.8e-6


def test_energy_balance_with_all_losses(full):
    # friction 0.02 N m, bearing 1e-3 N m s/rad, zeta 0.01, rotor + joint spring.
    # Trapezoidal, dt = 1e-3: measured 2.6e-6. The friction work uses the friction torque from
    # the rotor's equation (flm_exu.models.exudyn_adapter.drive_histories): the friction connector's
    # Force output, read after its stick/slip update, gave 3e-3 here. Structural damping: the
    # trapezoidal discrete dissipation of the Kelvin-Voigt terms at the element's Gauss points.
    r = simulate("ancf", full, BangBang(), 1.0, {"integrator": "trapezoidal", "dt": 1e-3}).check()
    assert _balance(r) < 1e-4
    parts = {k: r.extra[f"dissipated_{k}"][-1] for k in ("friction", "bearing", "structural")}
    assert all(v > 0 for v in parts.values()), parts
    # the friction work is at most T_f times the rotor's path length
    path = np.sum(np.abs(np.diff(r.rotor_angle)))
    assert parts["friction"] <= full.friction_torque * path * (1 + 1e-6)
    # default GA rho 0.8 at dt = 5e-4: measured 7.0e-5 (numerical dissipation, as above)
    r = simulate("ancf", full, BangBang(), 1.0).check()
    assert _balance(r) < 1e-3


def test_energy_balance_prescribed_spin_up(full):
    r = simulate("ancf", full, SpinUp(omega=4.0, t_ramp=1.0), 1.5,
                 {"integrator": "trapezoidal", "dt": 1e-3}).check()
    # the hub follows the motion (index-2 trapezoidal: measured error 6.7e-7 rad)
    np.testing.assert_allclose(r.hub_angle, SpinUp().angle(r.t), atol=1e-5)
    # drive torque = -lambda; the work of the constraint torque balances (measured 6.0e-6)
    assert _balance(r) < 1e-4
    # ideal drive: rigid estimate (I_h + rhoAL^3/3) * peak acceleration 8 rad/s^2 = 0.325 N m
    assert 0.30 < r.hub_torque.max() < 0.36


# -------------------------------------------------------------------------- mesh convergence
def _tip_rate(params, ns, dt, t_end, **settings):
    runs = [simulate("ancf", params, BangBang(), t_end,
                     dict(settings, n_elements=n, dt=dt)).check() for n in ns]
    d1 = np.max(np.abs(runs[0].tip_deflection - runs[1].tip_deflection))
    d2 = np.max(np.abs(runs[1].tip_deflection - runs[2].tip_deflection))
    return np.log2(d1 / d2)


def test_tip_history_mesh_convergence_coarse(table1):
    # same dt for all meshes: the step error is common and cancels in the differences;
    # measured 4.27 (n = 4, 8, 16, dt 2.5e-4, 1 s)
    rate = _tip_rate(table1, (4, 8, 16), 5e-4, 0.6)
    assert abs(rate - EXPECTED_RATE) < 0.6, rate


@pytest.mark.slow
def test_tip_history_mesh_convergence_fine(table1):
    # the 16/32-element difference is 1.4e-6 m: the default Newton tolerance (1e-3 of the
    # force scale) moves the tip by ~5e-7 m, which bent the rate to 3.59; at 1e-5 N the
    # Newton error is far below it (1e-6 N with full Newton: the same 4.113)
    rate = _tip_rate(table1, (8, 16, 32), 2.5e-4, 1.0, absolute_tolerance=1e-5)
    assert abs(rate - EXPECTED_RATE) < 0.4, rate             # measured 4.11


# --------------------------------------------------------------------------- AMM agreement
def test_agrees_with_amm_on_the_paper_case(ancf_paper, amm_paper):
    a, r = amm_paper, ancf_paper
    np.testing.assert_allclose(r.t, a.t, atol=1e-12)
    hub_err = np.max(np.abs(r.hub_angle - a.hub_angle)) / np.max(np.abs(a.hub_angle))
    tip_err = np.max(np.abs(r.tip_deflection - a.tip_deflection)) / np.max(np.abs(a.tip_deflection))
    # measured 2.6e-3 and 3.3e-2. The tip difference is physics, not numerics: the ANCF
    # element has centrifugal (geometric) stiffening, the AMM by default not (see next test);
    # 16 elements change the ANCF tip by 6e-4 of the peak, dt = 1e-4 by 4e-3.
    assert hub_err < 0.01
    assert tip_err < 0.05


def test_amm_difference_is_geometric_stiffening(table1, ancf_paper):
    a = simulate("amm", table1, BangBang(), 1.0, {"n_modes": 4, "geometric_stiffening": True})
    tip_err = (np.max(np.abs(ancf_paper.tip_deflection - a.tip_deflection))
               / np.max(np.abs(a.tip_deflection)))
    hub_err = np.max(np.abs(ancf_paper.hub_angle - a.hub_angle)) / np.max(np.abs(a.hub_angle))
    # measured 1.1e-2 and 7.5e-4 (against 3.3e-2 and 2.6e-3 without stiffening); of the
    # 1.1e-2, 4e-3 is the ANCF's time-step error at the default dt (8.0e-3 at dt = 2.5e-4)
    assert tip_err < 0.015
    assert hub_err < 0.002


def test_time_step_matters_for_the_undamped_tip(table1):
    # Without structural damping the torque steps ring the 35/65/116 Hz modes and the
    # trapezoidal-type period error (w dt)^2/12 accumulates: at dt = 1e-3 the tip history is
    # 26 % (of its peak) off the converged one, at 5e-4 (the default, chosen for the damped
    # paper case) 7.4 %, at 2.5e-4 only 0.6 % (measured, 8 elements; the CMS model found the
    # same), as ANCFSettings.dt says. Here: 1e-3 vs 2.5e-4, measured 26 %.
    p = table1.replace(damping_ratio=0.0)
    coarse = simulate("ancf", p, BangBang(), 1.0, {"dt": 1e-3, **BALANCE_ONLY}).check()
    fine = simulate("ancf", p, BangBang(), 1.0, {"dt": 2.5e-4}).check()
    peak = np.max(np.abs(fine.tip_deflection))
    assert np.max(np.abs(coarse.tip_deflection - fine.tip_deflection)) / peak > 0.1
    # and the step check says so: the coarse run fails it (the fine one passed it above)
    with pytest.warns(ValidityWarning):
        checked = simulate("ancf", p, BangBang(), 1.0, {"dt": 1e-3})
    assert not checked.success and checked.stats["failed_check"] == "step"


def rel(x, y):
    """Largest difference relative to the peak of the second history."""
    return np.max(np.abs(x - y)) / np.max(np.abs(y))


def test_smooth_torque_gear_and_payload_body_match_amm(table1):
    # a smooth torque leaves no step error at switches, so the two models must agree closely:
    # gearbox G = 2 with a rotor on a rigid joint, payload with rotary inertia (a rigid body
    # clamped to the tip), AMM with centrifugal stiffening as the ANCF element has it
    p = table1.replace(payload_mass=0.05, payload_inertia=1e-5, gear_ratio=2.0,
                       rotor_inertia=2e-5)
    drive = TabulatedTorque(times=(0.0, 0.1, 0.3, 0.5, 0.6), torques=(0.0, 0.2, 0.2, -0.2, 0.0))
    a = simulate("amm", p, drive, 0.8, {"n_modes": 6, "geometric_stiffening": True})
    r = simulate("ancf", p, drive, 0.8, {"output_step": 1e-3}).check()

    # measured: hub 3.8e-5, rotor (= G theta) 3.8e-5, tip 1.0e-3, hub torque 1.1e-4, work 6e-6
    assert rel(r.hub_angle, a.hub_angle) < 5e-4
    assert rel(r.rotor_angle, a.rotor_angle) < 5e-4
    assert rel(r.tip_deflection, a.tip_deflection) < 1e-2
    assert rel(r.hub_torque, a.hub_torque) < 1e-3
    assert abs(r.energy.input_work[-1] / a.energy.input_work[-1] - 1) < 1e-4
    assert r.relative_energy_residual < 1e-4        # measured 8.8e-8


@pytest.mark.parametrize("rigid", [False, True])
def test_gear_ratio_and_losses_match_amm(full, rigid):
    # G = 3 with rotor, friction and bearing, on the joint spring or rigid (friction on the
    # tied massless node); the conventions alpha = G phi, G u, G T_f, G^2 c_b must be the AMM's
    p = full.replace(gear_ratio=3.0, rotor_inertia=1e-5, friction_torque=0.005,
                     bearing_damping=1e-4, joint_stiffness=None if rigid else 100.0)
    drive = BangBang(amplitude=0.1)
    a = simulate("amm", p, drive, 1.0, {"n_modes": 6, "geometric_stiffening": True})
    # dt = 2.5e-4: the rotor on the stiff joint spring rings at the stick/slip switches, and
    # at the default 5e-4 generalized-alpha's second-order step error alone is 2e-3 of the
    # rotor angle (measured 1.95e-3 hub, 2.6e-3 rotor; 4.1 x less at half the step)
    r = simulate("ancf", p, drive, 1.0, {"output_step": 1e-3, "dt": 2.5e-4}).check()

    # measured (exact-stiction Coulomb friction, rho_inf 1): hub 4.8e-4 / 4.9e-4, rotor
    # 9.1e-4 / 4.9e-4, tip 5.8e-3 / 6.2e-3 (spring / rigid): the AMM's own floor (6 modes)
    assert rel(r.hub_angle, a.hub_angle) < 2e-3
    assert rel(r.rotor_angle, a.rotor_angle) < 2e-3
    assert rel(r.tip_deflection, a.tip_deflection) < 2e-2
    # input work and dissipation at the end: measured within 0.55 %
    for name in ("input_work", "dissipated"):
        assert abs(getattr(r.energy, name)[-1] / getattr(a.energy, name)[-1] - 1) < 0.02
    assert r.relative_energy_residual < 1e-3        # measured 1.9e-7 (GA rho 1)


# ------------------------------------------------------------------------------ rigid limit
def test_rigid_limit(table1):
    p = table1.replace(youngs_modulus=table1.youngs_modulus * 1e6, damping_ratio=0.0)
    # dt = 1e-3 does not resolve the stiff link's 13 kHz mode, on purpose: switch the check off;
    # "auto" picks full Newton and an absolute tolerance above the round-off floor (0.14 N at
    # 8 elements; 1e-3 of the drive's force scale would be 3e-4 N)
    s = ANCFSettings(dt=1e-3, max_step_fraction=None)
    assert not s.modified_newton(p)
    r = simulate("ancf", p, BangBang(), 1.0, s).check()
    assert abs(r.hub_angle[-1] - RIGID_FINAL_ANGLE) < 1e-4      # measured 0.664616
    # the torque sample at the 0.5 s switch is the mean of both sides: the rate there misses
    # half a step's impulse, 0.3 N m * dt / (2 I_total) = 3.69e-3 rad/s (measured deficit
    # 3.80e-3: the remaining 1.1e-4 is the stiff link's own vibration, 1e-4 of the rate)
    i_total = table1.rigid_inertia
    deficit = RIGID_PEAK_RATE - r.hub_rate.max()
    assert abs(deficit - 0.3 * 1e-3 / (2 * i_total)) < 2e-4


# ------------------------------------------------------------------------------ long heavy link
# found by the property tests: a 9 m aluminium link of 0.1 m square section (244 kg, EA = 7.1e8 N)
# failed in Newton's first step with no input at all. Newton's residual there stalls at its
# round-off plateau, 2.4e-6 to 3.6e-6 N (measured, full Newton without tolerance), above the
# old floor 10 EA eps n / L = 1.4e-6 N; the floor now follows the plateau (EA eps sqrt(sum
# i^2) = 2.1e-6 N at 8 elements, residual_roundoff_floor), times ten: 2.3e-5 N.
LONG_HEAVY = LinkParams(length=9.0, width=0.1, thickness=0.1, youngs_modulus=71e9,
                        density=2710.0)


def test_long_heavy_link_stays_at_rest_without_input():
    from flm_exu.models.ancf import residual_roundoff_floor
    r = simulate("ancf", LONG_HEAVY, BangBang(amplitude=0.0), 1.0).check()
    # nothing drives the link: it stays where it is (measured exactly 0.0 for both)
    assert np.max(np.abs(r.hub_angle)) <= 1e-12
    assert np.max(np.abs(r.tip_deflection)) <= 1e-12 * LONG_HEAVY.length
    assert r.stats["newton_iterations"] <= 2 * r.stats["steps"]        # measured 1 per step
    # the tolerance stays ten times above the measured plateau's top (3.6e-6 N)
    assert ANCFSettings().newton_tolerance(LONG_HEAVY, BangBang(amplitude=0.0), 1.0) == \
        pytest.approx(10 * residual_roundoff_floor(LONG_HEAVY, 8), rel=1e-12)
    assert 10 * residual_roundoff_floor(LONG_HEAVY, 8) > 5 * 3.6e-6


def test_long_heavy_link_under_a_small_torque():
    """1e-3 N m (force scale 1.1e-4 N, so the floor sets the tolerance; the old rule's 1.4e-6 N
    failed in the first step). The tip moves 1.1e-7 m = 1.2e-8 L: linear to ~(1e-8)^2, so
    twice the torque must give twice the response; a Newton error (an accepted residual that
    does not scale with the torque) would break that. Measured 1.6e-12 of the peak."""
    # (linearity, not accuracy: the massless hub's response at the default step and mesh is
    # 12 % and 23 % off by the step and mesh checks' estimates)
    linearity = dict(BALANCE_ONLY, max_mesh_error=None)
    small = simulate("ancf", LONG_HEAVY, BangBang(amplitude=1e-3), 1.0, linearity).check()
    double = simulate("ancf", LONG_HEAVY, BangBang(amplitude=2e-3), 1.0, linearity).check()
    assert np.max(np.abs(small.tip_deflection)) > 1e-8                  # it really moved
    assert rel(double.hub_angle, 2 * small.hub_angle) < 1e-8
    assert rel(double.tip_deflection, 2 * small.tip_deflection) < 1e-8
    assert small.relative_energy_residual < 1e-5                         # measured 2.4e-8


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("field, value", [("n_elements", 0), ("n_elements", 2.5), ("dt", -1e-3),
                                          ("dt", float("nan")), ("spectral_radius", 1.5),
                                          ("relative_tolerance", 0.0), ("integrator", "rk4"),
                                          ("newton", "quasi"), ("max_step_fraction", 2.0)])
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ANCFSettings(**{field: value})


def test_output_step_samples_whole_steps(table1):
    r = simulate("ancf", table1, BangBang(), 0.01, {"dt": 2.5e-4, "output_step": 1e-3}).check()
    np.testing.assert_allclose(np.diff(r.t), 1e-3, rtol=1e-9)
    r = simulate("ancf", table1, BangBang(), 0.01, {"dt": 2.5e-4, "output_step": 1e-4}).check()
    np.testing.assert_allclose(np.diff(r.t), 2.5e-4, rtol=1e-9)   # never finer than dt


@pytest.mark.parametrize("dt, t_end, match, drive", [
    (0.5, 1.0, "first flexible", BangBang()),   # (a torque's breakpoints may be off the grid)
    # a prescribed motion's kink must be on the grid: 3e-4 divides t_end, not the 0.2 s ramp
    (3e-4, 0.9, "breakpoint", SpinUp(omega=1.0, t_ramp=0.2)),
    (4e-3, 1.0, "first flexible", BangBang()),  # on the grid, but 1/(20 * 13.39 Hz) = 3.7e-3 s
])
def test_absurd_time_step_is_rejected_before_solving(table1, dt, t_end, match, drive):
    """Steps the model cannot use. A torque drive's breakpoints off the step grid are
    accepted (integrated exactly, see test_off_grid_breakpoints_*), and so is any t_end: a
    run off the step grid ends with one shorter step (tests/test_exudyn_t_end.py)."""
    with pytest.raises(ValueError, match=match):
        simulate("ancf", table1, drive, t_end, {"dt": dt})


def test_impossible_solver_setting_fails_clearly(table1):
    r = simulate("ancf", table1, BangBang(), 0.1,
                 {"absolute_tolerance": 1e-14, "relative_tolerance": 1e-14})
    assert not r.success
    assert "Newton did not converge" in r.message and "ANCFSettings" in r.message
    # the valid part before the failure: here only the initial state,
    # Newton fails in the first step (this asserted 0 samples before the one failure rule)
    assert r.t.size == 1 and r.t[0] == 0.0 and r.hub_angle[0] == 0.0
    with pytest.raises(SimulationError):
        r.check()


def test_default_newton_tolerance_follows_the_drive_and_costs_no_accuracy(table1, full):
    from flm_exu.models import exudyn_adapter as X
    # 3e-3 of the force scale: peak torque / L (paper: 0.3 N m over 0.9 m, 1e-3 N) ...
    s = ANCFSettings()
    assert s.newton_tolerance(table1, BangBang(), 1.0) == pytest.approx(
        3e-3 * 0.3 / table1.length, rel=1e-12)
    # ... but with Coulomb friction the fixed 1e-6 N: the stick/slip switches are sensitive
    # to the Newton error (paper_table1_full: 2.2e-5 N moved the tip by 2.5 % of its peak)
    assert s.newton_tolerance(full, BangBang(), 1.0) == 1e-6
    # a prescribed motion: the rigid system's peak J |theta''|
    spin = SpinUp(omega=4.0, t_ramp=1.0)
    inertia = table1.rigid_inertia - table1.reflected_rotor_inertia
    peak = np.max(np.abs(spin.acceleration(np.arange(2001) * s.dt)))
    assert X.torque_scale(table1, spin, 1.0, s.dt) == pytest.approx(inertia * peak)
    # a weak drive is never asked for more than the fixed 1e-6 N used before
    assert s.newton_tolerance(table1, BangBang(amplitude=1e-4), 1.0) == 1e-6
    # the round-off floor of a stiff link wins over the drive's scale
    stiff = table1.replace(youngs_modulus=table1.youngs_modulus * 1e6)
    n = s.n_elements     # EA eps sqrt(sum i^2) over the nodes (residual_roundoff_floor)
    floor = 10 * stiff.axial_stiffness * np.finfo(float).eps * np.sqrt(n * (n + 1) * (2 * n + 1) / 6)
    assert s.newton_tolerance(stiff, BangBang(), 1.0) == pytest.approx(floor, rel=1e-12)
    assert floor > 50 * s.newton_tolerance(table1, BangBang(), 1.0)
    # against Exudyn-style 1e-6 N on the paper case: the same histories to 1e-4 of their
    # peaks (measured 1.3e-5 hub angle, 7.6e-5 tip; the default dt's own error is 3.3e-3 of
    # the tip's peak) with fewer Newton iterations (measured 3.16 against 4.88 per step)
    loose = simulate("ancf", table1, BangBang(), 1.0).check()
    tight = simulate("ancf", table1, BangBang(), 1.0, {"absolute_tolerance": 1e-6}).check()
    assert rel(loose.hub_angle, tight.hub_angle) < 1e-4
    assert rel(loose.tip_deflection, tight.tip_deflection) < 1e-4
    assert loose.stats["newton_iterations"] < 0.8 * tight.stats["newton_iterations"]


def test_unknown_setting_is_rejected(table1):
    with pytest.raises(TypeError, match="n_elements"):
        simulate("ancf", table1, BangBang(), 1.0, {"elements": 8})


class _ScalarOnlyDrive(BangBang):
    """A torque drive whose ``torque`` refuses arrays (exercises the point-wise fallback)."""

    def torque(self, t):
        if np.ndim(t):
            raise TypeError("scalar times only")
        return super().torque(t)


@pytest.mark.parametrize("drive", [
    BangBang(), TabulatedTorque(times=(0.0, 0.1, 0.2, 0.3), torques=(0.0, 0.2, -0.1, 0.05)),
    _ScalarOnlyDrive()])
def test_tabulated_torque_samples_equal_the_grid_samples(drive):
    # the pre-step function looks the torque up in a vectorised table: it must hold exactly
    # (bitwise) the samples G u_k = G sampled_torque(drive, k dt, dt), jumps included
    from flm_exu.models.exudyn_adapter import sampled_torque
    from flm_exu.models.exudyn_adapter.sampling import _TorqueSamples
    dt, gain = 2.5e-4, 3.0
    samples = _TorqueSamples(drive, dt, gain)
    for k in (5000, 0, 799, 800, 801, 2000, 3199, 3200, 9000):     # also beyond one block
        assert samples.value(k) == gain * sampled_torque(drive, k * dt, dt)


def test_pre_step_sets_the_sampled_load_only_when_it_changes(table1):
    # after a run the load holds the last step's sample; the run's load history (SensorLoad)
    # is the grid samples, with the mean at each jump of the bang-bang
    from flm_exu.models.exudyn_adapter import sampled_torque, sensor_data
    s = ANCFSettings(dt=1e-3, output_step=None)
    drive = BangBang(t_on=0.002, t_switch=0.005, t_off=0.008)
    model = build_model(table1, s, drive)
    calls = []
    mbs = model.mbs
    original = mbs.SetLoadParameter

    class Spy:
        def __getattr__(self, name):
            return getattr(mbs, name)

        def SetLoadParameter(self, *args):
            calls.append(args)
            return original(*args)

    pre_step = model.drive.pre_step
    mbs.SetPreStepUserFunction(lambda m, t: pre_step(Spy(), t))
    r = run_model(model, table1, s, drive, 0.01).check()
    load = sensor_data(mbs, model.drive.sensors["load"], 0, 11)
    expected = [sampled_torque(drive, k * 1e-3, 1e-3) for k in range(11)]
    np.testing.assert_array_equal(load, expected)
    assert expected[2] == 0.15 and expected[5] == 0.0 and expected[8] == -0.15
    # one change per distinct consecutive value: 0.15, 0.3, 0, -0.3, -0.15, 0
    assert len(calls) == 6
    assert r.success


def test_tip_position_is_the_last_node_position(table1):
    # the tip sensor was dropped: the result's tip position comes from the last node's
    # coordinates (reference + displacement), which must be Exudyn's node Position output
    s = ANCFSettings(dt=1e-3, output_step=None)
    model = build_model(table1, s, BangBang())
    r = run_model(model, table1, s, BangBang(), 0.3).check()
    from flm_exu.models.exudyn_adapter import OV
    tip = model.mbs.GetNodeOutput(model.link.nodes[-1], OV.Position)
    np.testing.assert_array_equal(r.tip_position[-1], tip[:2])


# ------------------------------------------------------------------- inputs off the paper case
def _finite(result):
    arrays = [result.t, result.hub_angle, result.hub_rate, result.rotor_angle,
              result.tip_deflection, result.tip_position, result.hub_torque,
              result.energy_residual, *(getattr(result.energy, n) for n in result.energy.FIELDS)]
    return all(np.all(np.isfinite(a)) for a in arrays)


def test_violent_drive_fails_with_its_valid_part_and_no_banner(table1, capfd):
    """A 1e4 N m bang-bang (3e4 times the paper's) made Newton
    fail at t = 0.2015 s and returned 0 samples (the CLI then read hub_angle[-1]: IndexError),
    with Exudyn's "DYNAMIC SOLVER FAILED" banner on stdout. Now: success False, the finite
    part before the failure, a message with advice, nothing on stdout (measured 0.04 s; no
    time is asserted here: a test's wall time depends on the machine's load)."""
    r = simulate("ancf", table1, BangBang(amplitude=1e4), 1.0)
    assert not r.success
    assert 100 < len(r.t) < 1001 and len(r.t) == len(r.hub_angle) == len(r.energy.kinetic)
    assert _finite(r) and r.t[-1] < 0.21
    assert "ANCFSettings" in r.message and ("reduce ANCFSettings.dt" in r.message)
    assert "Newton did not converge" in r.message      # the solver's own report is kept
    out = capfd.readouterr().out
    assert "SOLVER FAILED" not in out and out.strip() == ""
    with pytest.raises(SimulationError):
        r.check()


def test_energy_residual_bound(table1):
    """A residual above max_energy_residual (1 % of the peak input work)
    marks the run failed, keeping the part before it. The default paper case leaves 3.3e-5
    (generalized-alpha's numerical dissipation, the Newton tolerance, the O(dt^2) error of the
    nonlinear elastic forces): 1/300 of the bound. rho_inf = 0 at dt = 1e-3 s on the undamped
    link dissipates the modes the torque steps ring numerically: measured residual above 1 %
    from the 0.5 s switch on; the trapezoidal rule at the same step balances (7e-6)."""
    r = simulate("ancf", table1, BangBang(), 1.0).check()
    assert r.relative_energy_residual < 1e-2 / 100 and r.stats["validity"] == "ok"
    undamped = table1.replace(damping_ratio=0.0)
    r = simulate("ancf", undamped, BangBang(), 1.0, {"dt": 1e-3, "spectral_radius": 0.0,
                                                     **BALANCE_ONLY})
    assert not r.success and "ANCFSettings.max_energy_residual" in r.message
    assert "reduce ANCFSettings.dt" in r.message and "trapezoidal" in r.message
    assert 0.45 < r.t[-1] < 1.0 and _finite(r)
    assert np.max(np.abs(r.energy_residual)) <= 1e-2 * np.max(np.abs(r.energy.input_work))
    ok = simulate("ancf", undamped, BangBang(), 1.0, {"dt": 1e-3, "integrator": "trapezoidal",
                                                      **BALANCE_ONLY})
    assert ok.check().relative_energy_residual < 1e-4
    # the bound is a setting (None: not checked)
    loose = simulate("ancf", undamped, BangBang(), 1.0,
                     {"dt": 1e-3, "spectral_radius": 0.0, "max_energy_residual": None,
                      **BALANCE_ONLY})
    assert loose.success and len(loose.t) == 1001


@pytest.mark.parametrize("field, value, error", [
    ("output_step", float("inf"), ValueError), ("n_elements", np.float64(8.0), TypeError),
    ("dt", "5e-4", TypeError), ("max_energy_residual", 0.0, ValueError),
    ("max_energy_residual", 2.0, ValueError), ("newton", True, ValueError),
    ("stick_deflection", float("nan"), ValueError), ("absolute_tolerance", -1.0, ValueError)])
def test_settings_are_checked_field_by_field(field, value, error):
    """Every field goes through flm_exu._checks; the message names it."""
    with pytest.raises(error, match=f"ANCFSettings.{field}"):
        ANCFSettings(**{field: value})


def test_numpy_scalars_are_accepted_as_settings(table1):
    s = ANCFSettings(n_elements=np.int64(4), dt=np.float64(1e-3), spectral_radius=np.float32(1.0))
    assert type(s.n_elements) is int and type(s.dt) is float and s.spectral_radius == 1.0
    assert simulate("ancf", table1, BangBang(), 0.3, s).check().stats["n_elements"] == 4


@pytest.mark.parametrize("params_name, drive", [("table1", BangBang()), ("full", BangBang()),
                                                ("table1", SpinUp(omega=2.0, t_ramp=1.0))])
def test_memory_estimate(params_name, drive, request):
    """The registry refuses runs that cannot fit by this estimate, made
    without building anything. Measured peak RSS growth of 40 s runs at the defaults
    (ru_maxrss): 457 / 464 / 449 MB against estimates of 595 / 600 / 593 MB (1.3 x)."""
    from flm_exu.models.ancf import memory_estimate
    p = request.getfixturevalue(params_name)
    one = memory_estimate(p, drive, 1.0, None)
    assert memory_estimate(p, drive, 2.0, {}) == pytest.approx(2 * one, rel=0.01)
    assert 10e6 < one < 20e6                        # 40 s: 450-465 MB measured
    assert memory_estimate(p, drive, 1e6, None) > 1e13     # t_end = 1e6 s: refuse
    assert memory_estimate(p, drive, 1.0, {"n_elements": 16}) > 1.8 * one


def test_prescribed_motion_defaults_to_damped_generalized_alpha():
    """Regression of the defaults: with rho_inf = 1 a prescribed hub motion (an
    index-3 constraint whose multiplier is the drive torque) lost its energy balance on Kane,
    Ryan & Banerjee's spin-up beam (8 m, SpinUp(6, 15), 8 elements, dt 1e-2 s) at t = 10.5 s
    (residual 177 x the input work). The default is now 0.8 for prescribed motions, 1 for a
    torque drive (with Coulomb friction too: its exact-stiction switch does no work, and rho
    1 was as accurate as 0.8 against a converged run, tests/test_ancf_features.py)."""
    import math
    A, I = 7.2968e-5, 8.2189e-9                  # Kane et al. (1987), J. Guidance 10(2)
    t = math.sqrt(12 * I / A)
    kane = LinkParams(length=8.0, width=A / t, thickness=t, area=A, second_moment=I,
                      youngs_modulus=6.8952e10, density=2766.67)
    s = ANCFSettings(dt=1e-2, output_step=1e-2)
    assert s.resolved_spectral_radius(kane, SpinUp(omega=6.0, t_ramp=15.0)) == 0.8
    assert s.resolved_spectral_radius(kane, BangBang()) == 1.0
    assert s.resolved_spectral_radius(kane.replace(friction_torque=0.01), BangBang()) == 1.0
    r = simulate("ancf", kane, SpinUp(omega=6.0, t_ramp=15.0), 12.0, s)
    assert r.success, r.message
    assert r.relative_energy_residual < 3e-3      # measured 1.4e-3 (rho_inf 0.8 dissipation)


def test_link_shape_is_the_cables_interpolation(table1):
    """Deflection at the stations is the cable's Hermite interpolation, in the hub
    frame: where a station is a node (L/2 with 21 stations on 8 elements) it is that node's
    transverse position; between nodes the cubic of the element; the clamp 0 and the tip the
    tip deflection (tests/test_figures.py holds the contract)."""
    from flm_exu.models.ancf import link_history
    s = ANCFSettings(output_step=None)
    model = build_model(table1, s, BangBang())
    r = run_model(model, table1, s, BangBang(), 0.4)
    q, _ = link_history(model, len(r.t))
    th = r.hub_angle
    mid = -np.sin(th) * q[:, 4, 0] + np.cos(th) * q[:, 4, 1]
    np.testing.assert_allclose(r.deflection[:, 10], mid, rtol=0,
                               atol=1e-12 * np.max(np.abs(mid)))
    assert np.all(r.deflection[:, 0] == 0.0)
    np.testing.assert_array_equal(r.deflection[:, -1], r.tip_deflection)
    # a quasi-static bending shape under the positive torque: monotone from clamp to tip
    k = np.argmin(np.abs(r.t - 0.3))
    assert np.all(np.diff(r.deflection[k]) < 0)
