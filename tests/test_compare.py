"""compare(): several models on one input, measured against a reference."""

import importlib

import numpy as np
import pytest

from flm_exu import BangBang, Comparison, LinkParams, compare
from flm_exu.compare import TABLE_COLUMNS

# the module (``flm_exu.compare`` as an attribute is the function, which shadows it)
compare_module = importlib.import_module("flm_exu.compare")

P = LinkParams.from_preset("paper_table1")


@pytest.fixture(scope="module")
def amm_vs_ancf():
    return compare(["amm", "ancf"], P, BangBang(), 1.0, settings={"amm": {"n_modes": 4}})


def test_table_columns_and_reference_row(amm_vs_ancf):
    table = amm_vs_ancf.table()
    assert tuple(table.columns) == TABLE_COLUMNS
    assert list(table.index) == ["amm", "ancf"] and table.index.name == "run"
    assert table.loc["ancf", "hub_angle_error"] == 0.0 and table.loc["ancf", "tip_error"] == 0.0
    assert table["success"].all() and (table["message"] == "").all()
    assert (table["wall_time"] > 0).all()
    assert table.dtypes["hub_angle_error"] == float and table.dtypes["success"] == bool


def test_errors_are_the_gaps_to_the_reference(amm_vs_ancf):
    """Same output times: the table's errors are the plain relative gaps, and within the
    agreement test_agreement.py holds the AMM to (hub 1 %, tip 5 % of the ANCF's peaks)."""
    amm, ancf = amm_vs_ancf.results["amm"], amm_vs_ancf.results["ancf"]
    row = amm_vs_ancf.table().loc["amm"]
    hub = np.max(np.abs(amm.hub_angle - ancf.hub_angle)) / np.max(np.abs(ancf.hub_angle))
    tip = np.max(np.abs(amm.tip_deflection - ancf.tip_deflection)) / np.max(
        np.abs(ancf.tip_deflection))
    assert row["hub_angle_error"] == pytest.approx(hub, rel=1e-12)
    assert row["tip_error"] == pytest.approx(tip, rel=1e-12)
    assert 0 < row["hub_angle_error"] < 0.01 and 0 < row["tip_error"] < 0.05
    assert row["energy_residual"] == pytest.approx(amm.relative_energy_residual)
    assert row["energy_residual"] < 0.01


def test_one_model_with_two_settings_interpolated_onto_the_reference():
    """The same AMM run (same RK4 step 1 ms) sampled every 2 ms against every 1 ms: at the
    shared samples the two are identical, in between the gap is linear interpolation's,
    at most h^2/8 max|f''| (h = 2 ms), estimated from the reference's second differences."""
    fine = {"n_modes": 2, "dt": 1e-3, "output_step": 1e-3}
    c = compare({"coarse": "amm", "fine": "amm"}, P, BangBang(), 0.6,
                settings={"coarse": dict(fine, output_step=2e-3), "fine": fine},
                reference="fine")
    ref, coarse = c.results["fine"], c.results["coarse"]
    assert len(coarse.t) == 301 and len(ref.t) == 601
    row = c.table().loc["coarse"]
    for name, column in (("hub_angle", "hub_angle_error"), ("tip_deflection", "tip_error")):
        f = getattr(ref, name)
        bound = (2e-3) ** 2 / 8 * np.max(np.abs(np.diff(f, 2))) / 1e-3**2 / np.max(np.abs(f))
        assert 0 < row[column] <= 1.05 * bound
    assert row["tip_error"] < 0.05    # 35 Hz sampled at 500 Hz: a few % between samples


def test_a_failed_run_shows_as_failed(amm_vs_ancf):
    """A run outside its validity range: success False, its message, where it stops being
    valid, and its errors over that valid part only; in the notebook view a line says so."""
    c = compare({"amm": "amm", "narrow": "amm"}, P, BangBang(), 1.0,
                settings={"narrow": {"max_deflection": 0.01}}, reference="amm")
    table = c.table()
    assert not table.loc["narrow", "success"]
    assert "max_deflection" in table.loc["narrow", "message"]
    valid = c.results["narrow"].t[-1]
    assert table.loc["narrow", "valid_until"] == valid < 1.0
    assert table.loc["amm", "valid_until"] == 1.0
    # the same model and numerics (the limit only checks): identical up to where it stops
    assert table.loc["narrow", "hub_angle_error"] == pytest.approx(0.0, abs=1e-12)
    assert table.loc["narrow", "tip_error"] == pytest.approx(0.0, abs=1e-12)
    assert not np.isnan(table.loc["narrow", "energy_residual"])   # of its valid part
    html = c._repr_html_()
    assert "<table" in html and "narrow failed:" in html and "max_deflection" in html


def test_a_run_that_raises_is_a_failed_row(monkeypatch):
    real = compare_module.simulate

    def flaky(name, *args, **kwargs):
        if name == "ancf":
            raise RuntimeError("mesh generation failed")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(compare_module, "simulate", flaky)
    c = compare(["amm", "ancf"], P, BangBang(), 0.2, reference="amm")
    table = c.table()
    assert "ancf" not in c.results and c.failures["ancf"].startswith("RuntimeError: mesh")
    assert not table.loc["ancf", "success"] and np.isnan(table.loc["ancf", "wall_time"])
    assert table.loc["ancf", "message"] == "RuntimeError: mesh generation failed"
    # the reference itself raising: every error is NaN, nothing raises
    c = compare(["amm", "ancf"], P, BangBang(), 0.2)
    table = c.table()
    assert table[["hub_angle_error", "tip_error"]].isna().all().all()
    assert table.loc["amm", "success"]
    c.plot()


def test_a_given_reference_result(amm_vs_ancf):
    c = compare(["amm"], P, BangBang(), 1.0, settings={"amm": {"n_modes": 4}},
                reference=amm_vs_ancf.results["ancf"])
    table = c.table()
    assert list(table.index) == ["amm", "reference"] and table.loc["reference", "model"] == "ancf"
    assert table.loc["amm", "tip_error"] == pytest.approx(
        amm_vs_ancf.table().loc["amm", "tip_error"])


@pytest.mark.parametrize("args, kwargs, error, words", [
    (["fem"], {}, ValueError, "unknown model"),
    (["amm"], {}, ValueError, "reference 'ancf' is not one of the runs"),
    (["amm", "amm"], {"reference": "amm"}, ValueError, "twice"),
    (["amm"], {"reference": "amm", "settings": {"cms": {}}}, ValueError, "not among the runs"),
    (["amm"], {"reference": "amm", "settings": {"amm": {"modes": 3}}}, TypeError, "no field"),
    (["amm"], {"reference": 3}, TypeError, "reference must be"),
    ([], {}, ValueError, "no models"),
])
def test_bad_arguments_raise_before_anything_runs(monkeypatch, args, kwargs, error, words):
    ran = []
    monkeypatch.setattr(compare_module, "simulate", lambda *a, **k: ran.append(a))
    with pytest.raises(error, match=words):
        compare(args, P, BangBang(), 0.1, **kwargs)
    assert ran == []


def test_plot_writes_the_overlaid_histories(amm_vs_ancf, tmp_path):
    import matplotlib.pyplot as plt

    fig = amm_vs_ancf.plot(tmp_path / "cmp.png")
    assert (tmp_path / "cmp.png").read_bytes()[:4] == b"\x89PNG"
    axes = fig.axes
    assert len(axes) == 3 and "[rad]" in axes[0].get_ylabel()
    assert "[mm]" in axes[1].get_ylabel() and "[mJ]" in axes[2].get_ylabel()
    labels = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert labels == ["amm", "ancf [reference]"]
    np.testing.assert_allclose(axes[1].get_lines()[0].get_ydata(),
                               1e3 * amm_vs_ancf.results["amm"].tip_deflection)
    assert plt.get_fignums() == []


def test_repr(amm_vs_ancf):
    assert isinstance(amm_vs_ancf, Comparison)
    assert repr(amm_vs_ancf) == "Comparison(2 runs, 2 succeeded, reference='ancf')"
