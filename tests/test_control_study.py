"""The control study, coarse (CI) version, into a temporary folder.

Physics held: the ZVD-shaped bang-bang leaves far less residual vibration than the plain
one on the nonlinear ANCF model (measured 0.4 % at the coarse settings; the ZVD shaper cuts
the residual of a linear mode at its design frequency to zero, the nonlinear terms and the
coarse mesh leave a little: bound 0.2, as tests/test_exudyn_control.py's 3 % at the default
mesh), the endpoint channel of every model has a real right-half-plane zero (Cannon &
Schmitz 1984) and the hub-angle channel none, and the PD comes to its set-point.

The two-degree-of-freedom LQG (bang-bang feedforward, an LQG on the hub
encoder and the root strain gauge, designed on the AMM plant) damps the first flexible mode
on all three linear plants (closed-loop ζ₁ 0.18 design, 0.19 CMS and ANCF, against the open
loop's 0.01), keeps textbook margins at the plant input on all three (measured GM 11.6 dB,
PM 49°, max|S| 1.37 at worst), and cuts the residual vibration on the nonlinear ANCF run
(0.16 of the bang-bang's at ±0.5 N m, 0.23 of the step LQG's).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from flm_exu.study import ResultCache, load_study, run_cases

FIGURES = ("bode_hub_angle", "bode_endpoint", "pole_zero", "inputs_on_ancf",
           "shaper_robustness", "lqg_loop")
PLANTS = ["amm (design)", "cms", "ancf"]


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("control_study")
    study = load_study("control")
    run = run_cases(study.cases(coarse=True), jobs=1, cache=ResultCache(tmp / "cache"),
                    progress=False)
    assert not run.failures, run.failures
    study.report(run, tmp, coarse=True)
    return tmp


def test_report_has_its_tables_and_figures(report_dir):
    text = (report_dir / "CONTROL.md").read_text()
    for heading in ("## Linear plants", "## Bang-bang, shaped inputs, PD and LQG",
                    "## The 2-DOF LQG's loop: damping and margins on the three plants",
                    "## Shaper robustness to the payload"):
        assert heading in text
    assert "| model | payload [kg] |" in text and "| input |" in text
    assert "designed again now they agree" in text      # the TOML's impulses are current
    assert "not study cases" in text                    # the Feedback runs are said to be
    assert "LQR" not in text                            # it runs LQGs (README says so too)
    # no claim of what the runner took from its cache ("(study runner, cached)" with none
    # cached): the counts are in the untracked timings file, which the report names
    assert "(study runner, cached)" not in text and "timings_control.csv" in text
    runs = pd.read_csv(report_dir / "inputs_on_ancf.csv", nrows=1).columns
    for key in ("bang-bang", "ZV", "ZVD", "PD", "step-LQG", "2-DOF-LQG_0.5Nm", "2-DOF-LQG_0.3Nm"):
        assert f"tip_deflection_{key}" in runs, key        # each run its own columns
    for name in FIGURES:
        for ext in ("png", "pdf", "csv"):
            path = report_dir / f"{name}.{ext}"
            assert path.is_file() and path.stat().st_size > 0, path


def test_zvd_cuts_residual_vibration(report_dir):
    table = pd.read_csv(report_dir / "comparison.csv").set_index("input")
    ratio = table["residual / bang-bang [-]"]
    assert ratio["ZVD-shaped"] < 0.2
    assert ratio["ZV-shaped"] < 0.5
    # the shaped inputs keep the rigid final angle (same net impulse): docs/design.md 0.664622 rad
    assert table.loc["ZVD-shaped", "final hub angle [rad]"] == pytest.approx(0.664622, rel=2e-3)


def test_endpoint_rhp_zero_in_every_model(report_dir):
    plants = pd.read_csv(report_dir / "plants.csv")
    assert set(plants["model"]) == {"amm", "cms", "ancf"}
    rhp = plants["RHP zero, endpoint [rad/s]"]
    # a real RHP zero between the first flexible mode and ~2x it (AMM 74, FE 66 rad/s)
    assert np.all(np.isfinite(rhp)) and np.all(rhp > 0)
    assert np.all(rhp < 2 * 2 * np.pi * plants["f2 [Hz]"])
    assert np.all(plants["max Re zero, hub angle [1/s]"] < 0)     # collocated: minimum phase
    assert np.all(plants["poles at 0"] == 2)                      # free hub


def test_pd_settles_at_its_setpoint(report_dir):
    table = pd.read_csv(report_dir / "comparison.csv")
    pd_row = table[table["input"].str.startswith("PD")].iloc[0]
    # measured 1.5e-5 rad over the last 0.5 s of 3 s (closed-loop poles well damped)
    assert abs(pd_row["final hub angle [rad]"] - 0.664622) < 1e-3
    assert pd_row["max |θ − r|, last 0.5 s [rad]"] < 1e-3


def _two_dof_rows(report_dir):
    table = pd.read_csv(report_dir / "comparison.csv")
    rows = table[table["input"].str.startswith("2-DOF LQG")].set_index("input")
    assert len(rows) == 2
    return table.set_index("input"), rows


def test_two_dof_lqg_damps_first_mode_on_every_plant(report_dir):
    m = pd.read_csv(report_dir / "margins.csv").set_index("plant")
    nominal = m.loc[PLANTS]
    assert nominal["closed loop stable"].all()
    assert np.all(nominal["open-loop ζ1 [-]"] < 0.02)           # Table I: ζ = 0.01
    # the design puts ζ₁ at 0.18 (AMM); the FE plants, the truth's linearisation, agree
    zeta = nominal["closed-loop ζ1 [-]"]
    assert zeta["amm (design)"] > 0.15
    assert np.all(zeta[["cms", "ancf"]] >= 0.8 * zeta["amm (design)"])
    # and the mode it damps is the first flexible one (13.39 Hz, 17-18 Hz closed loop)
    f1 = nominal["f1 [Hz]"]
    assert np.all(np.abs(nominal["ζ1 at [Hz]"] - 1.3 * f1) < 0.4 * f1)


def test_two_dof_lqg_margins_on_every_plant(report_dir):
    m = pd.read_csv(report_dir / "margins.csv").set_index("plant").loc[PLANTS]
    # textbook minimums at the plant input, model mismatch included (CMS, ANCF)
    assert np.all(m["gain margin [dB]"] >= 6.0)
    assert np.all(m["phase margin [deg]"] >= 30.0)
    assert np.all(m["max|S| [-]"] <= 2.0)


def test_two_dof_lqg_cuts_residual_on_ancf(report_dir):
    table, rows = _two_dof_rows(report_dir)
    ratio = table["residual / bang-bang [-]"]
    step_lqg = next(n for n in table.index if n.startswith("step LQG"))
    wide, paper = rows.index                      # ±0.5 N m, then the paper's ±0.3 N m
    assert "±0.5 N m" in wide and "±0.3 N m" in paper
    # measured 0.16 of the bang-bang's and 0.23 of the step LQG's at the default settings
    assert ratio[wide] < 0.3
    assert ratio[wide] < 0.5 * ratio[step_lqg]
    assert ratio[paper] < 0.8                     # measured 0.55 within the paper's torque
    assert rows.loc[wide, "peak |torque| [N m]"] <= 0.5 + 1e-12
    assert rows.loc[paper, "peak |torque| [N m]"] <= 0.3 + 1e-12
    # the same manoeuvre: the rigid final angle, reached and held
    for name in rows.index:
        assert abs(rows.loc[name, "final hub angle [rad]"] - 0.664622) < 1e-3
        assert rows.loc[name, "max |θ − r|, last 0.5 s [rad]"] < 1e-4
    # tip peak below the bang-bang's own (39 mm; the step LQG's is 105 mm)
    assert rows.loc[wide, "peak |tip deflection| [mm]"] < table.loc["bang-bang",
                                                                    "peak |tip deflection| [mm]"]


def test_two_dof_lqg_without_feedforward_is_the_lqg():
    """The loop whose margins the report gives is the loop that runs: with no feedforward and
    no limit, TwoDofLQG's torque is lqg_controller's (so L = −C G_d at the plant input)."""
    import importlib.util
    from pathlib import Path

    from flm_exu import BangBang, LinkParams

    spec = importlib.util.spec_from_file_location(
        "control_study_script", Path(__file__).parents[1] / "studies" / "control.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    study = load_study("control")
    c = study.definition["control"]
    p = LinkParams.from_preset("paper_table1")
    G, law = script._lqg_design(p, c, {"geometric_stiffening": True})
    ctl = script.TwoDofLQG(G, law, tuple(c["lqg_measured"]), BangBang(amplitude=0.0), p)
    rng = np.random.default_rng(0)
    law.reset()
    for k in range(200):
        y = {"hub_angle": rng.normal(0, 1e-2), "root_strain": rng.normal(0, 1e-4)}
        assert ctl(k * 1e-3, y) == pytest.approx(law(k * 1e-3, y), rel=1e-9, abs=1e-12)
