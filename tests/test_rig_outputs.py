"""The rigs' deflection angle, θ = (2/3)(L/t) ε(0), an output of every model.

Reference: the Euler-Bernoulli cantilever (e.g. Gere & Timoshenko, Mechanics of Materials,
cantilever tables): a tip force F gives v(L) = F L³/(3EI) and a root strain
ε(0) = (t/2) F L/(EI), so (2/3)(L/t) ε(0) = v(L)/L exactly; a load q = q₀ x/L along the link
gives v(L) = 11 q₀ L⁴/(120 EI) and a root moment q₀ L²/3. About rest at low frequency the
hub's angular acceleration α loads the link with its payload's F = m_p α L and its own
q₀ = μ α L, so θ / (v(L)/L) → (m_p + m_s/3) / (m_p + 11 m_s/40), m_s = μ L.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from flm_exu import Feedback, LinkParams, ValidityWarning, linearize, simulate


@pytest.fixture(scope="module")
def strip():
    """A Quanser-like strip: 0.202 m of 76.2 × 1.27 mm steel with a 1.578 kg tip body."""
    return LinkParams.from_preset("paper_table1").replace(
        length=0.202, width=0.0762, thickness=0.00127, second_moment=None, area=None,
        youngs_modulus=2.068427e11, density=7850.0, hub_inertia=0.06354, payload_mass=1.578)


def _static_ratio(p):
    m_s = p.mass_per_length * p.length
    return (p.payload_mass + m_s / 3) / (p.payload_mass + 11 * m_s / 40)


# at 1 rad/s, far below the first mode (5.6 Hz): the ANCF's 8 cubic elements give the
# static ratio to 1e-4 (measured 1.2e-5); the
# AMM's root strain converges slowly with its modes (4 hub modes: 4e-4 low, measured); the
# CMS solid reads 4.7 % high (measured): its strain is the clamp moment's, M(0) t/(2EI), but
# this strip is wide (76 mm on 202 mm), partly a plate, stiffer than the beam (up to
# 1/(1 − ν²) = 1.12 for ν = 0.33), so its v(L) is smaller
@pytest.mark.parametrize("model, tolerance", [("ancf", 1e-4), ("amm", 1e-3), ("cms", 0.06)])
def test_deflection_angle_is_the_tip_angle_under_a_tip_load(strip, model, tolerance):
    G = linearize(model, strip, outputs=("deflection_angle", "tip_deflection", "root_strain"))
    response = G(1j * 1.0)[:, 0]
    # (the ANCF derives it on nodal coordinates before its constraints are eliminated:
    # round-off of that projection, measured 2e-12)
    assert (response[0] / response[2]).real == pytest.approx(
        2 * strip.length / (3 * strip.thickness), rel=1e-10)
    ratio = (response[0] / (response[1] / strip.length)).real
    assert ratio == pytest.approx(_static_ratio(strip), rel=tolerance)


@pytest.mark.parametrize("model", ["amm", "cms", "ancf"])
def test_a_feedback_reads_the_deflection_angle(strip, model):
    seen = []

    def law(t, y):
        seen.append((t, y["deflection_angle"]))
        return 0.5 if t < 0.05 else -0.1 * y["hub_rate"]

    drive = Feedback(law, outputs=("deflection_angle", "hub_rate"), sample_time=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        r = simulate(model, strip, drive, 0.1, {"max_stiffening_error": None}
                     if model != "ancf" else None)
    times, values = np.array(seen).T
    expected = np.interp(times, r.t, 2 * strip.length / (3 * strip.thickness) * r.root_strain)
    peak = np.max(np.abs(expected))
    assert peak > 1e-4            # the torque pulse bends the strip
    np.testing.assert_allclose(values[times <= r.t[-1]], expected[times <= r.t[-1]],
                               atol=1e-6 * peak)
