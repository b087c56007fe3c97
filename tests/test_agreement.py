"""Agreement between the three models where physics says they must agree.

The paper case (Table I link, the paper's bang-bang, rigid joint, zeta_1 = 0.01) at each
model's default settings. ANCF is the reference: fully nonlinear, converged in elements (the
element count changes its tip history by 4e-5 of the peak from 16 to 32 elements) and in time
(dt = 2.5e-4 s: 0.1 % of the tip peak against a 4x finer step, damped case).
"""

import numpy as np
import pytest

from flm_exu import BangBang, LinkParams, simulate


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    p = LinkParams.from_preset("paper_table1")
    cache = str(tmp_path_factory.mktemp("cms_agreement"))
    return {
        "ancf": simulate("ancf", p, BangBang(), 1.0).check(),
        "cms": simulate("cms", p, BangBang(), 1.0, {"cache_dir": cache}).check(),
        "amm": simulate("amm", p, BangBang(), 1.0, {"n_modes": 4}).check(),
    }


def _relative_gaps(result, reference):
    np.testing.assert_allclose(result.t, reference.t, atol=1e-12)
    hub = np.max(np.abs(result.hub_angle - reference.hub_angle)) / np.max(np.abs(reference.hub_angle))
    tip = np.max(np.abs(result.tip_deflection - reference.tip_deflection)) / np.max(
        np.abs(reference.tip_deflection))
    return hub, tip


@pytest.mark.parametrize("model", ["cms", "amm"])
def test_linear_models_agree_with_the_nonlinear_reference(runs, model):
    """Hub angle within 1 % of its peak, tip deflection within 5 % of its peak.

    What remains is physics, not discretisation: the linear models lack the centrifugal
    stiffening of the modes (about 1 % in frequency at the peak rate of 2.2 rad/s), and the 3D
    solid of `cms` is 0.1-0.3 % stiffer in modes 2-4 than the Euler-Bernoulli line.
    """
    hub, tip = _relative_gaps(runs[model], runs["ancf"])
    assert hub < 0.01
    assert tip < 0.05


def test_amm_with_stiffening_is_closer_to_ancf(runs):
    """Switching on the AMM's geometric stiffening removes most of its tip gap to ANCF: the
    gap is the centrifugal stiffening the ANCF element has by nature."""
    stiff = simulate("amm", LinkParams.from_preset("paper_table1"), BangBang(), 1.0,
                     {"n_modes": 4, "geometric_stiffening": True}).check()
    assert _relative_gaps(stiff, runs["ancf"])[1] < 0.5 * _relative_gaps(runs["amm"], runs["ancf"])[1]


def test_energies_agree(runs):
    """Peak kinetic energy is fixed by the impulse of the torque: the three models agree on it
    to within their hub-angle agreement."""
    peaks = {m: np.max(r.energy.kinetic) for m, r in runs.items()}
    for m in ("cms", "amm"):
        assert peaks[m] == pytest.approx(peaks["ancf"], rel=0.01)
