"""The validation study, coarse (CI) version, into a temporary folder.

Every row of VALIDATION.md holds a reference, each model's error and a bound derived from the
discretisation (the bounds and their reasons are in studies/validation.py and the report);
here every reported error must lie within its bound, the references it quotes must be what
they are quoted as (the frequency equation's roots, a textbook's eigenvalues), the
observed convergence orders must match the expected ones, and the linear floating-frame
models must be flagged, in both spin-up beams, no later than the prescribed rate passes the
beam's first clamped frequency (past it they soften without bound).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from flm_exu import LinkParams
from flm_exu.models.beam_modes import BeamProblem, solve_modes
from flm_exu.study import ResultCache, load_study, run_cases

SECTIONS = ("## 1. Natural frequencies", "## 2. Independent FE check",
            "## 3. Rigid-body rest angle", "## 4. Exudyn's large-deflection cantilever",
            "## 5. Kane, Ryan & Banerjee", "## 6. Simo & Vu-Quoc",
            "## 7. Convergence orders", "## 8. Linear plants", "## 9. Energy balance")
FIGURES = ("validation_frequencies", "validation_fe", "validation_rest_angle",
           "validation_kane", "validation_simo", "validation_convergence",
           "validation_plants", "validation_energy")
MODELS = {"amm", "cms", "ancf"}


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("validation_study")
    study = load_study("validation")
    run = run_cases(study.cases(coarse=True), jobs=1, cache=ResultCache(tmp / "cache"),
                    progress=False)
    # the only failures allowed are the linear models' spin-ups (checked below)
    for case, message in run.failures:
        assert case.group.startswith(("kane_models_", "simo_models_")), (case.label(), message)
    study.report(run, tmp, coarse=True)
    return tmp


@pytest.fixture(scope="module")
def table(report_dir):
    return pd.read_csv(report_dir / "validation.csv")


def test_report_has_its_sections_and_figures(report_dir):
    text = (report_dir / "VALIDATION.md").read_text()
    for heading in SECTIONS:
        assert heading in text, heading
    assert "outside their validity range" in text
    for name in FIGURES:
        for ext in ("png", "pdf", "csv"):
            path = report_dir / f"{name}.{ext}"
            assert path.is_file() and path.stat().st_size > 0, path


def test_every_error_within_its_bound(table):
    assert set(table["section"]) == {"quoted", "frequencies", "frequencies FE", "rest angle",
                                     "cantilever", "kane", "simo", "convergence", "plants",
                                     "energy"}
    # every model in the frequency, FE, rest-angle, plant and energy sections
    for section in ("frequencies", "frequencies FE", "rest angle", "plants", "energy"):
        assert MODELS <= set(table[table["section"] == section]["model"]), section
    assert np.all(np.isfinite(table["error"])) and np.all(table["bound"] > 0)
    outside = table[np.abs(table["error"]) > table["bound"]]
    assert outside.empty, outside[["model", "quantity", "error", "bound"]].to_string()
    assert (table["within"] == (np.abs(table["error"]) <= table["bound"])).all()
    # the report cites what ships with the package or is published, nothing else
    assert not table["source"].str.contains("DESIGN.md|shared/").any()
    quoted = table[table["section"] == "quoted"]
    assert quoted["source"].str.contains("Blevins").sum() == 6
    assert quoted["source"].str.contains("docs/design.md").sum() == 7


def test_quoted_frequencies_are_the_rounded_roots():
    """The reference frequencies the study (and docs/design.md, and the tests) quote are the
    frequency equation's roots to 1 mHz, computed here by flm_exu.models.beam_modes: Table I's hub
    13.39091, 35.31585, 65.20904, 116.5642 Hz; clamped-free 3.28687, 20.59845, 57.67626 Hz
    (20.598, not 20.599 as once quoted)."""
    c = load_study("validation").definition["validation"]
    p = LinkParams.from_preset("paper_table1")
    for root, quoted in (("hub", c["table1_hub_hz"]), ("clamped", c["clamped_free_hz"])):
        roots = solve_modes(BeamProblem.from_params(p, root=root), len(quoted)).frequency_hz
        assert list(quoted) == [round(float(f), 3) for f in roots], root
    assert c["clamped_free_hz"][1] == 20.598


def test_fe_confirms_the_frequency_equation(table):
    # the independent FE and the frequency equation agree to the FE's h^4 error, every case
    fe = table[(table["section"] == "frequencies FE") & (table["model"] == "frequency equation")]
    assert len(fe) == 6 * 4          # Table I, clamped, pinned, two payloads, joint spring
    assert (np.abs(fe["error"]) <= fe["bound"]).all()
    # a tight check: 1e-6 except the clamped limit (the equation's clamp against the FE's
    # finite J_h = 1e4 kg m², a 4e-6 difference)
    assert (fe[~fe["quantity"].str.contains("clamped")]["bound"] < 1e-6).all()


def test_convergence_orders_observed_as_expected(table):
    conv = table[table["section"] == "convergence"]
    expected = {("mesh", "ancf"): 4.0, ("modes", "amm"): 7.0, ("time-step", "amm"): 4.0,
                ("time-step", "ancf"): 2.0, ("time-step", "cms"): 2.0}
    for (kind, model), order in expected.items():
        rows = conv[conv["quantity"].str.startswith(kind) & (conv["model"] == model)]
        assert len(rows) >= 1, (kind, model)
        assert (rows["reference"] == order).all()
        assert (np.abs(rows["value"] - order) <= 0.3).all(), rows[["quantity", "value"]]


def test_plants_poles_and_endpoint_zero(table):
    plants = table[table["section"] == "plants"]
    zeros = plants[plants["quantity"].str.contains("RHP zero")]
    assert MODELS <= set(zeros["model"])
    # undamped reference of the paper link, Table I (tests/test_control.py: 65.70693 rad/s)
    ref = zeros[~zeros["quantity"].str.contains("payload")]["reference"]
    assert np.allclose(ref, 65.70693, rtol=1e-6)
    assert (np.abs(zeros["error"]) <= zeros["bound"]).all()


def test_ancf_plant_is_the_hermite_beam_at_rest(report_dir):
    # linearised at rest the ANCF cable's bending is the Hermite-cubic Euler-Bernoulli element:
    # the zero of its plant's own second-order pencil equals the same-mesh independent FE's to
    # round-off (measured <= 1.5e-9 from 2 to 32 elements), which a wrong mass or stiffness
    # term, clamp or output row would break at the 1e-3 level (the 2-element mesh is 6.5e-3
    # from the converged zero)
    z = pd.read_csv(report_dir / "validation_ancf_zero.csv")
    assert len(z) >= 3
    assert (np.abs(z["pencil / same-mesh FE − 1"]) < 1e-7).all()


@pytest.mark.parametrize("beam, omegas", [("kane", {4.0, 6.0, 10.0}), ("simo", {4.0, 10.0})])
def test_linear_models_flagged_before_the_clamped_frequency(report_dir, beam, omegas):
    v = pd.read_csv(report_dir / "validation_spin_up_validity.csv")
    v = v[v["beam"] == beam]
    linear = v[v["model"].str.endswith("linear")]
    assert set(linear["Ω [rad/s]"]) == omegas
    assert not linear["success"].any()
    assert (linear["invalid from [s]"] <= linear["rate passes it at [s]"]).all()
    # the stiffened AMM stays valid in all of them
    stiff = v[v["model"] == "amm stiffened"]
    assert set(stiff["Ω [rad/s]"]) == omegas and stiff["success"].all()
