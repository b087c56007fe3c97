"""The CMS model's link shape, sensors, mode shapes and linear plant.

Reference values and where they come from:

- the AMM's hub modes (8, ``shapes="hub"``) with its own modal coordinates, v(x, t) =
  Σ δᵢ(t) vᵢ(x) in the hub frame (as tests/test_figures.py builds it) and the root strain
  (t/2) Σ δᵢ vᵢ''(0) (flm_exu.models.amm.plant's definition);
- the rigid-body inertial load of a slow torque (tests/test_control.py's quasi-static limit);
- the endpoint zero σ = 65.70693 rad/s of the 40-element Hermite beam (tests/test_control.py);
- ``natural_frequencies("cms")`` and ``params.rigid_inertia``.
"""

import math

import numpy as np
import pytest

from flm_exu import BangBang, LinkParams, simulate

from flm_exu.models import cms
from flm_exu.models.cms import stations as cms_stations
from flm_exu.models.beam_modes import BeamProblem, solve_modes
from flm_exu.control import linear_response, linearize

P = LinkParams.from_preset("paper_table1")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("cms_features"))


@pytest.fixture(scope="module")
def paper_runs(cache):
    """The paper case: CMS (8 modes, default dt) and the AMM with 8 hub modes."""
    r = simulate("cms", P, BangBang(), 1.0, {"n_modes": 8, "cache_dir": cache}).check()
    a = simulate("amm", P, BangBang(), 1.0, {"n_modes": 8, "shapes": "hub",
                                              "max_stiffening_error": None}).check()
    modes = solve_modes(BeamProblem.from_params(P, root="hub"), 8)
    return r, a, modes


# ------------------------------------------------------------------ shape and sensors
def test_deflection_shapes_agree_with_the_amm(paper_runs):
    """At every station the CMS deflection is the AMM's to the two models' known tip gap
    (measured 0.61 % of the tip peak at the tip, growing from 0 at the clamp; 0.6 % is the
    models' tip agreement at the default dt, tests/test_agreement.py allows 5 % against ANCF)."""
    r, a, modes = paper_runs
    assert r.stations.shape == (21,) and r.deflection.shape == (len(r.t), 21)
    np.testing.assert_allclose(r.t, a.t, atol=1e-12)
    va = a.extra["modal_coordinates"] @ modes.frame_shape(r.stations)
    peak = np.max(np.abs(a.tip_deflection))
    gap = np.max(np.abs(r.deflection - va), axis=0) / peak
    assert np.all(r.deflection[:, 0] == 0.0) and gap[0] < 1e-12 and np.max(gap) < 0.015
    assert np.all(np.diff(gap[1:]) > -1e-3)       # grows towards the tip (no local noise)
    np.testing.assert_allclose(r.deflection[:, -1], r.tip_deflection,
                               atol=1e-12 * np.max(np.abs(r.tip_deflection)))


def test_root_strain_agrees_with_the_amm(paper_runs):
    """Root strain against the AMM's (8 hub modes): measured 1.1 % of its peak (2.7e-4)."""
    r, a, modes = paper_runs
    curvature = modes.frame_shape(0.0, 2)[:, 0]
    sa = a.extra["modal_coordinates"] @ (0.5 * P.thickness * curvature)
    peak = np.max(np.abs(sa))
    assert 2e-4 < peak < 4e-4
    assert np.max(np.abs(r.root_strain - sa)) < 0.025 * peak
    # a positive torque makes the link lag: the trailing (-y) surface is in compression
    first = (r.t > 0.2) & (r.t < 0.25)
    assert np.mean(r.root_strain[first]) < 0


def test_tip_acceleration_agrees_with_the_amm(paper_runs):
    """Against the AMM's accelerometer (8 hub modes; its theta'' and delta'' from its
    equations): measured 3.5 % of the peak (122 m/s^2) at the torque steps, where the CMS's
    differences of the rates spread the jump over two steps, 1.6 % away from them (at dt =
    1e-4 s 2.7 %: the Poisson-stiffened modes' phase drift, as for the tip, CMSSettings)."""
    r, a, _ = paper_runs
    peak = np.max(np.abs(a.tip_acceleration))
    assert 100 < peak < 150
    away = np.min(np.abs(r.t[:, None] - np.array([0.2, 0.5, 0.8])[None]), axis=1) > 0.0105
    err = np.abs(r.tip_acceleration - a.tip_acceleration)
    assert np.max(err) < 0.06 * peak and np.max(err[away]) < 0.03 * peak


def test_strain_curvature_relation(cache):
    """root_strain = (thickness/2) v''(0): the moment-based curvature of the model against
    the curvature of its own neutral-axis deflection, fitted away from the clamp by the
    Euler-Bernoulli solution of each mode. With nu = 0 (no Poisson clamp) they agree to
    3e-5 / 8e-5 / 2e-4 / 4e-4 for modes 1-4 (measured: the fit's error grows with the mode's
    wavenumber); with nu = 0.33 the fit extrapolates the far field and reads
    0.7 % less for mode 1 (the clamp face stiffens the root), the moment is the statics."""
    for nu, tol in ((0.0, 1e-3), (0.33, 1.2e-2)):
        s = cms.CMSSettings(n_modes=6, poisson_ratio=nu, cache_dir=cache)
        basis = cms.mode_basis(P, s)
        moment = cms.station_operator(basis, P, s).curvature
        fit = cms_stations._root_curvature_fit(basis, P, clamped=(nu == 0.0))
        np.testing.assert_allclose(fit[:4], moment[:4], rtol=tol)
    # and the result's strain is exactly that curvature on its modal coordinates
    r = simulate("cms", P, BangBang(), 0.3, {"cache_dir": cache}).check()
    op = cms.station_operator(cms.mode_basis(P, r.settings), P, r.settings)
    np.testing.assert_allclose(r.root_strain,
                               0.5 * P.thickness * r.extra["modal_coordinates"] @ op.curvature,
                               rtol=1e-12, atol=1e-18)


def test_quasi_static_root_strain_is_the_inertial_load(cache):
    """Slow torque: the link is a cantilever under its own inertial load rho A x theta_dd and
    the payload's: EI v''(0) = -(rho A L^3/3 + m_p L^2 + J_p) theta_dd, theta_dd = G u / J
    (tests/test_control.py). The plant's low-frequency strain gain: measured -1.4e-5 with 12
    modes (the Poisson clamp does not enter: the root moment is statics)."""
    p = P.replace(payload_mass=0.05)
    link = p.link_inertia + p.payload_mass * p.length**2 + p.payload_inertia
    expected = -0.5 * p.thickness * link * p.gear_ratio / (p.rigid_inertia * p.bending_stiffness)
    G = linearize("cms", p, ("root_strain",), {"n_modes": 12, "cache_dir": cache})
    assert G(1e-3j).real == pytest.approx(expected, rel=2e-4)


def test_slow_ramp_root_strain_is_the_inertial_load(cache):
    """The nonlinear run under a slow (1 - cos, 1 s) torque ramp to 0.01 N m: the root strain
    follows the rigid-body inertial load of the torque at each instant, eps = -(t/2)(rho A
    L^3/3 + m_p L^2 + J_p) G u(t) / (J EI); measured 6.3e-4 of the peak (4.3e-6) after
    t = 0.3 s (the ramp's small dynamic part; centrifugal terms at 0.12 rad/s are 1e-5)."""
    from flm_exu.drives import TabulatedTorque

    p = P.replace(payload_mass=0.05)
    link = p.link_inertia + p.payload_mass * p.length**2 + p.payload_inertia
    per_torque = -0.5 * p.thickness * link * p.gear_ratio / (p.rigid_inertia
                                                             * p.bending_stiffness)
    tt = np.linspace(0.0, 1.0, 51)
    d = TabulatedTorque(times=tuple(tt), torques=tuple(0.005 * (1 - np.cos(np.pi * tt))))
    r = simulate("cms", p, d, 1.5, {"n_modes": 8, "cache_dir": cache}).check()
    expected = per_torque * d.torque(r.t)
    late = r.t > 0.3
    assert np.max(np.abs(r.root_strain - expected)[late]) < 2e-3 * np.max(np.abs(expected))


def test_n_stations_setting():
    assert cms.CMSSettings().n_stations == 21
    with pytest.raises(ValueError, match="CMSSettings.n_stations"):
        cms.CMSSettings(n_stations=1)
    with pytest.raises(TypeError, match="CMSSettings.n_stations"):
        cms.CMSSettings(n_stations=True)
    with pytest.raises(TypeError, match="CMSSettings.n_stations"):
        cms.CMSSettings(n_stations=21.5)


def test_tip_acceleration_is_the_second_derivative_of_the_endpoint(cache):
    """The accelerometer against the output histories' own second differences, L theta_dd +
    v_dd, away from the torque steps (there the difference of the rates spreads the jump):
    measured 1.0 % of the peak, the double difference's own O(dt^2) error on the 35-116 Hz
    content at dt = 5e-4 s (the centrifugal and slope terms are 1e-4)."""
    r = simulate("cms", P, BangBang(), 1.0, {"cache_dir": cache, "output_step": None}).check()
    dt = r.settings.dt
    endpoint = P.length * r.hub_angle + r.tip_deflection
    second = np.gradient(np.gradient(endpoint, dt), dt)
    away = np.min(np.abs(r.t[:, None] - np.array([0.2, 0.5, 0.8])[None]), axis=1) > 0.02
    away[:5] = away[-5:] = False                     # one-sided differences at the ends
    peak = np.max(np.abs(r.tip_acceleration))
    assert np.max(np.abs(r.tip_acceleration - second)[away]) < 0.02 * peak


def test_mode_shapes_match_the_amm(cache):
    """Hub-frame shapes of the first three modes within 0.3 % of the beam's (measured 0.02 /
    0.13 / 0.16 % of the peak), frequencies = natural_frequencies."""
    from flm_exu.shapes import mode_shapes

    s = {"cache_dir": cache, "n_modes": 8}
    f, x, v = mode_shapes("cms", P, 3, s, frame="hub")
    fa, _, va = mode_shapes("amm", P, 3, frame="hub")
    np.testing.assert_allclose(f, cms.natural_frequencies(P, 3, cms.CMSSettings(**s)),
                               rtol=1e-12)
    assert np.max(np.abs(v - va)) < 3e-3
    assert np.all(np.abs(v[:, 0]) == 0.0)
    freqs, hub, shapes = cms.mode_shapes(P, 2, s, [0.0, 0.45, 0.9])
    assert shapes.shape == (2, 3) and hub.shape == (2,)


def test_plot_mode_shapes_of_the_cms(cache, tmp_path):
    """In the inertial frame the free hub turns against the tip: mode i has i nodes along the
    link (as the AMM's, tests/test_figures.py); the figure is written."""
    from flm_exu.shapes import mode_shapes, plot_mode_shapes

    _, _, w = mode_shapes("cms", P, 3, {"cache_dir": cache})
    assert np.all(np.abs(w[:, 0]) < 1e-12)
    assert [int(np.sum(np.diff(np.sign(shape[1:])) != 0)) for shape in w] == [1, 2, 3]
    fig = plot_mode_shapes("cms", P, n=3, settings={"cache_dir": cache},
                           path=tmp_path / "modes.png")
    assert (tmp_path / "modes.png").read_bytes()[:4] == b"\x89PNG"
    assert len(fig.axes[0].get_legend().get_texts()) == 3


# ------------------------------------------------------------------ linear plant
ALL = ("hub_angle", "hub_rate", "tip_deflection", "endpoint", "tip_acceleration",
       "root_strain")


@pytest.fixture(scope="module")
def plant(cache):
    s = {"n_modes": 8, "cache_dir": cache}
    return linearize("cms", P, ALL, s), cms.CMSSettings(**s)


def test_plant_poles_are_the_natural_frequencies(plant):
    """|s|/2pi of the flexible poles = natural_frequencies (stiffness-proportional damping
    keeps the modes classical: |s| = omega_n exactly; measured 3e-8); free hub: a double
    pole at 0; the hub channel is minimum phase."""
    import control as ct

    G, s = plant
    w = np.sort(np.abs(G.poles()))
    assert np.all(w[:2] < 1e-6)
    f = cms.natural_frequencies(P, 4, s)
    np.testing.assert_allclose(w[2:10:2] / (2 * np.pi), f, rtol=1e-6)
    assert np.max(ct.zeros(G[0, 0]).real) < 0


def test_plant_low_frequency_hub_gain(plant):
    """theta/u -> G/(J s^2), J = rigid_inertia, to the mesh's mass (measured 3e-6)."""
    G, _ = plant
    w = 1e-3
    assert abs(G(1j * w)[0, 0] * (1j * w) ** 2 * P.rigid_inertia / P.gear_ratio - 1) < 1e-4


def test_plant_endpoint_zero(plant, cache):
    """The endpoint channel's real RHP zero (Cannon & Schmitz) near the Hermite beam's
    65.70693 rad/s (tests/test_control.py): measured 66.22 rad/s (+0.78 %, of which the solid
    is independent of nu: 66.221 with nu = 0) and a mirror image in the LHP."""
    import control as ct

    G, _ = plant
    z = ct.zeros(G[3, 0])
    real_rhp = np.sort(z[(z.real > 0) & (np.abs(z.imag) < 1e-9 * np.abs(z))].real)
    assert math.isclose(real_rhp[0], 65.70693, rel_tol=0.012)
    assert np.min(np.abs(z + real_rhp[0])) < 0.02 * real_rhp[0]
    za = ct.zeros(linearize("amm", P, ("endpoint",), {"n_modes": 8}))
    amm = np.sort(za[(za.real > 0) & (np.abs(za.imag) < 1e-9 * np.abs(za))].real)[0]
    assert math.isclose(real_rhp[0], amm, rel_tol=0.012)


def test_plant_with_joint_spring_payload_and_bearing(cache):
    """paper_table1_full (joint spring, rotor, bearing, friction left out) with a payload:
    undamped, the poles' frequencies are natural_frequencies; the bearing adds
    G^2 c_b on the rotor (one pole near -G^2 c_b / J instead of the second zero)."""
    p = LinkParams.from_preset("paper_table1_full").replace(payload_mass=0.05)
    s = cms.CMSSettings(n_modes=6, cache_dir=cache)
    undamped = p.replace(bearing_damping=0.0, damping_ratio=0.0)   # the joint spring has
    # no damping: with it the link's beta K alone makes the modes non-classical
    plant_ = cms.linear_plant(p, s)
    assert plant_.coordinates[:2] == ("phi", "theta")
    assert plant_.damping[0, 0] == pytest.approx(p.gear_ratio**2 * p.bearing_damping,
                                                 rel=1e-9)
    G0 = linearize("cms", undamped, ("hub_angle",), s)
    w = np.sort(np.abs(G0.poles()))
    np.testing.assert_allclose(w[2:10:2] / (2 * np.pi), cms.natural_frequencies(p, 4, s),
                               rtol=1e-6)
    G = linearize("cms", p, ("hub_angle",), s)
    real = np.sort(G.poles()[np.abs(G.poles().imag) < 1e-9].real)
    assert np.any(np.isclose(real, -p.gear_ratio**2 * p.bearing_damping / p.rigid_inertia,
                             rtol=0.05))


def test_linear_response_matches_the_nonlinear_run(plant, cache):
    """+-0.003 N m bang-bang (centrifugal terms ~1e-4 of the response): the plant's exact
    response against the nonlinear CMS run at dt = 1e-4 s. Measured (of each peak): hub angle
    1.1e-5, tip 1.6e-4, root strain 5.0e-4 everywhere; hub rate 4.5e-4 and tip acceleration
    1.0e-3 away from the torque steps (at a step the grid sampling of the torque puts O(dt)
    into the rates). Errors scale as dt^2 (tip acceleration 2.5e-2 / 6.2e-3 / 1.0e-3 at
    dt = 5e-4 / 2.5e-4 / 1e-4 s)."""
    G, s = plant
    d = BangBang(amplitude=0.003)
    t, y, _ = linear_response(G, d, 1.5)
    r = simulate("cms", P, d, 1.5, {"n_modes": 8, "dt": 1e-4, "cache_dir": cache}).check()
    np.testing.assert_allclose(r.t, t, atol=1e-9)
    away = np.min(np.abs(t[:, None] - np.array([0.2, 0.5, 0.8])[None]), axis=1) > 0.0105
    got = {"hub_angle": r.hub_angle, "hub_rate": r.hub_rate, "tip_deflection": r.tip_deflection,
           "endpoint": P.length * r.hub_angle + r.tip_deflection,
           "tip_acceleration": r.tip_acceleration, "root_strain": r.root_strain}
    limits = {"hub_angle": (5e-5, None), "tip_deflection": (6e-4, None),
              "endpoint": (2e-5, None), "root_strain": (2e-3, None),
              "hub_rate": (2e-3, away), "tip_acceleration": (4e-3, away)}
    for name, (tol, where) in limits.items():
        err = np.abs(got[name] - y[name])
        if where is not None:
            err = err[where]
        assert np.max(err) < tol * np.max(np.abs(y[name])), name


def test_station_operator_follows_the_basis_it_is_given(cache):
    """A basis with the same key but other mode vectors (a new eigensolve may flip signs)
    gets its own operator, never the one remembered for another reduced body."""
    import copy
    import dataclasses

    s = cms.CMSSettings(cache_dir=cache)
    basis = cms.mode_basis(P, s)
    first = cms.station_operator(basis, P, s)
    flipped = copy.copy(basis.interface)
    flipped.modeBasis = -np.asarray(basis.interface.modeBasis)
    flipped.mXRefTildePsi = -np.asarray(basis.interface.mXRefTildePsi)
    other = cms.station_operator(dataclasses.replace(basis, interface=flipped), P, s)
    np.testing.assert_array_equal(other.deflection, -first.deflection)
    np.testing.assert_array_equal(other.curvature, -first.curvature)
    np.testing.assert_array_equal(other.tip, -first.tip)
    again = cms.station_operator(basis, P, s)                  # derived again, not flipped
    np.testing.assert_array_equal(again.deflection, first.deflection)
    assert cms.station_operator(basis, P, s) is again          # and reused for its own body


# ------------------------------------------------------------------ Feedback outputs
def test_feedback_reads_the_links_outputs(cache):
    """A Feedback on the CMS link's own outputs: what the controller is given at each sample
    instant is the result's history there (tip deflection, root strain, endpoint to
    round-off; the tip acceleration from the solver's accelerations against the result's
    differenced rates: measured 0.19 % of the peak), and the energy balance holds."""
    seen = []
    names = ("tip_deflection", "root_strain", "tip_acceleration", "endpoint")

    def controller(t, y):
        if len(seen) < 1000:                 # the CMS run's samples (t = 0 ... 0.999 s)
            seen.append([t] + [y[n] for n in names])
        return 0.05 * np.sin(20 * t) - 2.0 * y["tip_deflection"]

    from flm_exu.drives import Feedback

    d = Feedback(controller, outputs=names, sample_time=1e-3)
    r = simulate("cms", P, d, 1.0, {"cache_dir": cache}).check()
    s = np.array(seen)
    np.testing.assert_allclose(s[:, 0], r.t[:1000], atol=1e-12)
    histories = (r.tip_deflection, r.root_strain, r.tip_acceleration,
                 P.length * r.hub_angle + r.tip_deflection)
    for k, (name, h) in enumerate(zip(names, histories), start=1):
        tol = 1e-2 if name == "tip_acceleration" else 1e-12
        assert np.max(np.abs(s[:, k] - h[:1000])) < tol * np.max(np.abs(h)), name
    assert abs(r.relative_energy_residual) < 1e-5


def test_closed_loop_matches_the_plant(cache):
    """A PD on the hub angle (sampled 1 ms) run on the nonlinear CMS against the CMS plant's
    exact sampled-data response (flm_exu.control.linear_response): measured hub angle 5.6e-6,
    tip 0.17 % of their peaks at dt = 5e-4 s (2.2e-7 / 0.007 % at 1e-4 s: 25 x less for 5 x
    the steps, generalized-alpha's second order; with the old dt/2 computation delay it was
    1.2e-4 / 1.1 %, first order). Bounds: 10 x / 3 x the measured step error."""
    from flm_exu.drives import Feedback

    s = {"n_modes": 6, "cache_dir": cache}
    G = linearize("cms", P, ("hub_angle", "hub_rate", "tip_deflection"), s)
    d = Feedback(lambda t, y: 0.02 * (0.05 - y["hub_angle"]) - 0.01 * y["hub_rate"],
                 outputs=("hub_angle", "hub_rate"), sample_time=1e-3)
    t, y, _ = linear_response(G, d, 2.0)
    r = simulate("cms", P, d, 2.0, s).check()
    for name, h, tol in (("hub_angle", r.hub_angle, 5e-5), ("tip_deflection", r.tip_deflection,
                                                             5e-3)):
        assert np.max(np.abs(h - y[name])) < tol * np.max(np.abs(y[name])), name


# ------------------------------------------------------------------ Coulomb friction
# The CMS model shares the drive train (flm_exu.models.exudyn_adapter): Coulomb friction with exact
# stiction. The references are the ANCF tests' (tests/test_ancf_features.py): Coulomb
# friction only dissipates, a stuck rotor holds the applied torque, and the AMM's hybrid
# stick/slip solution.

def test_friction_never_generates_energy(cache):
    """The paper link with a light rotor (1e-6 kg m^2) on a soft joint spring (15 N m/rad),
    T_f = 1e-2 N m and a 2.5e-2 N m bang-bang (drive train of a random run that generated
    energy in the ANCF model, tests/test_ancf_features.py). The energy balance closed with
    Exudyn's bristle friction too (rho_inf = 1, residual 3e-10), but the dissipation fell by
    up to 0.69 of the peak input work in a step (friction generating energy); now every step's
    dissipation (friction, bearing, structural damping) is >= 0 and the balance closes
    (measured 2.8e-9)."""
    p = P.replace(hub_inertia=0.04511, rotor_inertia=1.007e-6, joint_stiffness=14.99,
                  friction_torque=0.01, bearing_damping=1.238e-4)
    drive = BangBang(amplitude=0.02485, t_on=0.101, t_switch=0.115, t_off=0.223)
    # (the balance, not the accuracy: the light rotor on its soft spring is not resolved by
    # the default step, 0.39 of the tip's peak by the step check's estimate)
    r = simulate("cms", p, drive, 0.3, {"cache_dir": cache, "max_step_error": None}).check()
    scale = np.max(np.abs(r.energy.input_work))
    assert np.min(np.diff(r.energy.dissipated)) >= -1e-12 * scale
    assert r.relative_energy_residual <= 1e-6
    assert np.max(np.abs(r.extra["friction_torque"])) <= p.friction_torque * (1 + 1e-9)


def test_stuck_rotor_stays_exactly_at_rest(cache):
    """Friction 1e-2 N m above a 3e-3 N m bang-bang, joint spring, G = 2: nothing moves, the
    friction torque is the holding torque -u (0 = G u - G T_hold at rest), no work is done
    (the bristle model let the rotor creep)."""
    p = P.replace(friction_torque=1e-2, gear_ratio=2.0, joint_stiffness=100.0,
                  rotor_inertia=1e-5)
    r = simulate("cms", p, BangBang(amplitude=3e-3), 1.0, {"cache_dir": cache}).check()
    assert np.max(np.abs(r.rotor_angle)) == 0.0
    assert np.max(np.abs(r.hub_angle)) <= 1e-14
    np.testing.assert_allclose(r.extra["friction_torque"], -r.extra["applied_torque"],
                               rtol=1e-9, atol=1e-12 * 3e-3)
    assert np.max(np.abs(r.energy.input_work)) == 0.0


def test_stick_slip_agrees_with_the_amm(cache):
    """Friction 2e-3 N m under the 3e-3 N m bang-bang (paper link, rigid joint): hub within
    1 % of its peak from the AMM's hybrid stick/slip solution (measured 0.42 %; the bristle
    model 4.9 %, with a dissipation that fell in places), every step's dissipation >= 0,
    balance closed (measured 4e-9), input work within 1 % of the AMM's (measured 0.2 %)."""
    p = P.replace(friction_torque=2e-3)
    drive = BangBang(amplitude=3e-3)
    a = simulate("amm", p, drive, 1.0, {"n_modes": 6, "geometric_stiffening": True}).check()
    r = simulate("cms", p, drive, 1.0, {"cache_dir": cache}).check()
    assert np.max(np.abs(r.hub_angle - a.hub_angle)) <= 0.01 * np.max(np.abs(a.hub_angle))
    scale = np.max(np.abs(r.energy.input_work))
    assert np.min(np.diff(r.energy.dissipated)) >= -1e-12 * scale
    assert r.relative_energy_residual <= 1e-4
    assert abs(r.energy.input_work[-1] / a.energy.input_work[-1] - 1) < 0.01
