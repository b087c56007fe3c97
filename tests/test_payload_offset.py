"""A payload whose centre of mass lies beyond the link's tip (``payload_offset``), in every model.

The rig's locked stage 2 is such a body: 1.58 kg whose centre sits outboard of the strip's end.
References written here, independent of the models' code:

- a Hermite-cubic Euler–Bernoulli finite-element model (consistent mass) with the body as the
  exact rigid-body mass matrix [[m, m e], [m e, J_p + m e²]] on the tip node's deflection and
  slope: frequencies with a free hub and with the hub clamped;
- statics: a slowly turning link carries the inertial load of the rigid rotation, so its root
  bending moment is EI v''(0) = −(ρAL³/3 + m_p (L + e)² + J_p) θ̈ with θ̈ = G u / J_rigid.
"""

import math

import numpy as np
import pytest
import scipy.linalg as sl

from flm_exu import BangBang, LinkParams, natural_frequencies, simulate
from flm_exu.control import linearize
from flm_exu.models.beam_modes import BeamProblem, solve_modes

# a rig-like link (the Quanser strip's steel section, a heavy offset tip body; values of the
# preset quanser_2dsfl_stage1 rounded) and a narrow one for the 3D solid (a wide strip is a
# plate there, which the beam references are not)
RIG = LinkParams(length=0.202, width=0.0762, thickness=0.00127, youngs_modulus=2.068e11,
                 density=7850.0, hub_inertia=0.0635, payload_mass=1.578,
                 payload_inertia=0.0557, payload_offset=0.079)
NARROW = LinkParams(length=0.5, width=0.01, thickness=0.004, youngs_modulus=7.0e10,
                    density=2700.0, hub_inertia=0.02, payload_mass=0.1,
                    payload_inertia=2e-4, payload_offset=0.04)


def hermite_fe(p: LinkParams, n_el: int, clamped: bool) -> np.ndarray:
    """Undamped frequencies [Hz] of the link as Hermite-cubic beam elements, absolute
    coordinates (w, w') per node, hub free (its inertia on the root slope) or clamped."""
    h, EI, rA = p.length / n_el, p.bending_stiffness, p.mass_per_length
    k = EI / h**3 * np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                              [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]])
    m = rA * h / 420 * np.array([[156, 22 * h, 54, -13 * h],
                                 [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                                 [54, 13 * h, 156, -22 * h],
                                 [-13 * h, -3 * h * h, -22 * h, 4 * h * h]])
    n = 2 * (n_el + 1)
    K, M = np.zeros((n, n)), np.zeros((n, n))
    for i in range(n_el):
        K[2 * i:2 * i + 4, 2 * i:2 * i + 4] += k
        M[2 * i:2 * i + 4, 2 * i:2 * i + 4] += m
    mp, e = p.payload_mass, p.payload_offset
    M[-2:, -2:] += [[mp, mp * e], [mp * e, p.payload_inertia + mp * e * e]]
    if clamped:
        keep = np.arange(2, n)
    else:
        M[1, 1] += p.hub_inertia + p.reflected_rotor_inertia
        keep = np.arange(1, n)
    ev = sl.eigh(K[np.ix_(keep, keep)], M[np.ix_(keep, keep)], eigvals_only=True)
    f = np.sqrt(np.abs(ev)) / (2 * math.pi)
    return f if clamped else f[1:]       # the free hub's rigid rotation is the first


def converged_fe(p, clamped, n=3):
    """The FE frequencies at 60 elements and their distance to 30. The Hermite element
    converges as h⁴, so the 60-element error is ~1/15 of that distance; finer meshes gain
    nothing: the eigensolver's round-off, ~eps λ_max/λ, grows as h⁻⁴ and passes the
    discretisation error near 60 elements (measured: 120 and 240 elements move the first
    mode by 1e-8 and 2e-6)."""
    fine, coarse = hermite_fe(p, 60, clamped)[:n], hermite_fe(p, 30, clamped)[:n]
    return fine, np.abs(coarse - fine) / fine


def test_params_take_the_offset_and_refuse_bad_ones():
    assert RIG.payload_radius == pytest.approx(0.281)
    # rigid-body inertia about the pivot: the parallel-axis theorem at L + e
    assert RIG.rigid_inertia == pytest.approx(
        0.0635 + RIG.link_inertia + 1.578 * 0.281**2 + 0.0557, rel=1e-14)
    with pytest.raises(ValueError, match=r"payload_offset = -0\.01 is out of range"):
        RIG.replace(payload_offset=-0.01)
    with pytest.raises(ValueError, match=r"payload_offset .* needs a payload"):
        RIG.replace(payload_mass=0.0)
    with pytest.raises(ValueError, match="payload_offset"):
        RIG.replace(payload_offset=3.0)      # beyond 10 L
    assert LinkParams.from_dict(RIG.to_dict()) == RIG


def test_the_reference_fe_converges():
    """The reference itself: 30 → 60 elements moves the first three frequencies by < 1e-6
    (measured 4e-7 on the third), so the 60-element values are good to ~3e-8."""
    for clamped in (False, True):
        _, spread = converged_fe(RIG, clamped)
        assert np.all(spread < 1e-6)


@pytest.mark.parametrize("clamped", [False, True])
def test_exact_modes_match_the_fe(clamped):
    """The boundary-value problem's exact modes (tip conditions with S = m e, J_t = J_p + m e²;
    they are also cross-checked internally against beam_modes' own FE, which has no offset
    term written the same way): first three frequencies to the FE's 1e-8."""
    fe, _ = converged_fe(RIG, clamped)
    modes = solve_modes(BeamProblem.from_params(RIG, "clamped" if clamped else "hub"), 3)
    np.testing.assert_allclose(modes.frequency_hz, fe, rtol=1e-7)


def test_amm_frequencies_match_the_fe():
    """Hub modes with the body in their boundary conditions span the exact eigenmodes: the
    linearised AMM reproduces the FE's free-hub frequencies to the FE's accuracy."""
    fe, _ = converged_fe(RIG, clamped=False)
    np.testing.assert_allclose(natural_frequencies("amm", RIG, 3), fe, rtol=1e-7)
    # the clamped-mode basis is a Ritz basis: from above, converging with the mode count
    ritz = natural_frequencies("amm", RIG, 3, {"shapes": "clamped", "n_modes": 10})
    assert np.all(ritz >= fe * (1 - 1e-7))     # the FE is itself ~3e-8 above the exact
    np.testing.assert_allclose(ritz[:2], fe[:2], rtol=1e-3)


def test_ancf_frequencies_match_the_fe_at_its_own_mesh():
    """The ANCF cable linearised about the straight link is the Hermite-cubic beam (its axial
    dofs decouple): at the same 8 elements its bending frequencies equal the FE's to round-off
    and to the cable's axial coupling (measured 1e-6); against the converged FE, the 8-element
    mesh is 5e-4 off on the third mode."""
    got = natural_frequencies("ancf", RIG, 3, {"n_elements": 8})
    np.testing.assert_allclose(got, hermite_fe(RIG, 8, clamped=False)[:3], rtol=1e-5)


def test_cms_frequencies_match_the_fe(tmp_path):
    """The 3D solid of a narrow link with the offset body: its first two in-plane modes
    against the FE. Measured +0.087 % and +0.070 % with the offset, +0.094 % and +0.056 %
    without it: the solid's own mesh and Poisson-clamp error, which the offset leaves alone
    (the coupling m e with the wrong sign moves them by 14 % and 11 %). Bound: 3e-3."""
    fe, _ = converged_fe(NARROW, clamped=False)
    got = natural_frequencies("cms", NARROW, 2, {"n_modes": 6, "cache_dir": str(tmp_path)})
    np.testing.assert_allclose(got, fe[:2], rtol=3e-3)


@pytest.mark.parametrize("model", ["amm", "ancf", "cms"])
def test_root_strain_carries_the_offset_body_statically(model, tmp_path):
    """Low-frequency root-strain gain of the linear plant: the static inertial load
    ε = −(t/2) (ρAL³/3 + m_p (L + e)² + J_p) G/(J_rigid EI) per unit torque — the offset enters
    through the body's parallel-axis inertia in the moment and in J_rigid.

    Read at ω = 0.3 rad/s, 1/146 of the first mode: the dynamic part is (ω/ω₁)² = 5e-5 there.
    Lower, the ANCF's strain row shows its rigid-rotation round-off (3e-11 strain per radian,
    which the hub angle's 1/ω² gain multiplies: 3.4 times the static value at 1e-3 rad/s)."""
    p = NARROW
    load = p.link_inertia + p.payload_mass * p.payload_radius**2 + p.payload_inertia
    expected = -0.5 * p.thickness * load * p.gear_ratio / (p.rigid_inertia * p.bending_stiffness)
    settings = {"amm": {"n_modes": 10}, "ancf": {"n_elements": 8},
                "cms": {"n_modes": 6, "cache_dir": str(tmp_path)}}[model]
    G = linearize(model, p, ("root_strain",), settings)
    # CMS: the root strain is read near the clamped face of a 3D solid (measured 2e-4 on the
    # paper's link); beams: exact statics, up to the modal truncation of the series (10 AMM
    # modes: 2e-5) and the dynamic part
    assert G(0.3j).real == pytest.approx(expected, rel=3e-3 if model == "cms" else 2e-4)


def test_amm_and_ancf_agree_on_a_nonlinear_run_with_the_offset_body():
    """A fast bang-bang on the rig-like link (2.3 rad/s): both models pass their checks
    (energy balance included) and their tip deflections agree. Against a 32-element ANCF the
    8-element one is 6e-5 of the peak off; the AMM (linear in the deformation, centrifugal
    stiffening on) 0.31 % with the offset and 0.23 % without: the bound is 3 x that."""
    drive = BangBang(amplitude=2.0, t_on=0.0, t_switch=0.3, t_off=0.6)
    a = simulate("amm", RIG, drive, 1.0, {"geometric_stiffening": True}).check()
    b = simulate("ancf", RIG, drive, 1.0, {"n_elements": 8}).check()
    peak = np.max(np.abs(b.tip_deflection))
    tip_a = np.interp(b.t, a.t, a.tip_deflection)
    assert np.max(np.abs(tip_a - b.tip_deflection)) < 0.01 * peak


def test_cms_heavy_body_on_a_wide_face_has_no_spurious_mode(tmp_path):
    """The rig's 1.6 kg body on a 76 mm x 1.27 mm face: a rigid body on the face's mean
    motion. The 3D solid (ν = 0.33) is stiffer than the beam where the wide strip acts as a
    plate, never softer: its first four in-plane frequencies lie within +0.1 % ... +10 % of
    the beam's (measured +1.0, +2.6, +4.8, +7.2 %). With the mass lumped on the face's nodes
    instead, the face's own deformation carried it: the third mode came out 17 % low, the
    fourth 61 %."""
    beam = natural_frequencies("amm", RIG, 4)
    solid = natural_frequencies("cms", RIG, 4, {"n_modes": 8, "cache_dir": str(tmp_path)})
    ratio = solid / beam
    assert np.all(ratio > 1.001) and np.all(ratio < 1.10), ratio
