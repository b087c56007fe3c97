"""Issue 12, item 4: the control study, coarse (CI) version, into a temporary folder.

Physics held: the ZVD-shaped bang-bang leaves far less residual vibration than the plain
one on the nonlinear ANCF model (measured 0.4 % at the coarse settings; the ZVD shaper cuts
the residual of a linear mode at its design frequency to zero, the nonlinear terms and the
coarse mesh leave a little: bound 0.2, as tests/test_exudyn_control.py's 3 % at the default
mesh), the endpoint channel of every model has a real right-half-plane zero (Cannon &
Schmitz 1984) and the hub-angle channel none, and the PD comes to its set-point.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from flm_exu.study import ResultCache, load_study, run_cases

FIGURES = ("bode_hub_angle", "bode_endpoint", "pole_zero", "inputs_on_ancf",
           "shaper_robustness")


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
    for heading in ("## Linear plants", "## Bang-bang, shaped inputs, PD and LQR",
                    "## Shaper robustness to the payload"):
        assert heading in text
    assert "| model | payload [kg] |" in text and "| input |" in text
    assert "designed again now they agree" in text      # the TOML's impulses are current
    assert "not study cases" in text                    # the Feedback runs are said to be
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
