"""What a newcomer trips on in the first hour: expected failures of a study, report progress,
one-off setup time apart from a run's wall time, a summary that adds up, help that says what
each study writes, the simulate command's drives, and tracked report files without run times
or dates."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import flm_exu.study as study_mod
from flm_exu import BangBang, LinkParams, SpinUp, simulate
from flm_exu.params import package_data_dir
from flm_exu.results import (EnergyRecord, ResultFileError, SimulationResult,
                             load_result_and_metadata)
from flm_exu.study import Case, ResultCache, RunReport, Study, load_study, run_cases

from cli_helpers import _keep_cache_environment, call  # noqa: E402,F401


P = LinkParams.from_preset("paper_table1")
# a 2-mode AMM whose 10 ms step is refused (dt too coarse): a failure by the solver's input,
# as an exception; a run beyond max_deflection (1e-4 of L): a failure by that check
DEFLECTION = {"n_modes": 2, "max_deflection": 1e-4, "max_stiffening_error": None,
              "max_truncation_error": None}
FINE = {"n_modes": 2, "max_stiffening_error": None, "max_truncation_error": None}


def _fake_run(failing: dict, passing: dict, expect_failing="max_deflection",
              expect_passing=""):
    cases = [Case("amm", P, BangBang(), 0.3, failing, group="g", tags={"i": 1},
                  expected_failure=expect_failing),
             Case("amm", P, BangBang(), 0.3, passing, group="g", tags={"i": 2},
                  expected_failure=expect_passing)]
    return cases


# ------------------------------------------------------------------------ expected failures
def test_finalize_names_the_check_that_failed():
    r = simulate("amm", P, BangBang(), 0.3, DEFLECTION)
    assert not r.success and r.stats["failed_check"] == "max_deflection"
    ok = simulate("amm", P, BangBang(), 0.3, FINE)
    assert ok.success and "failed_check" not in ok.stats


def test_expected_failure_that_occurs_is_success_and_cached(tmp_path):
    cache = ResultCache(tmp_path)
    cases = _fake_run(DEFLECTION, FINE)
    run = run_cases(cases, jobs=1, cache=cache, progress=False)
    assert len(run.failures) == 1 and run.ok
    assert [(c.label(), check) for c, check, _ in run.expected_failures] == \
        [("g:amm[i=1]", "max_deflection")]
    assert not run.unexpected_failures and not run.missing_failures
    text = run.summary()
    lines = text.splitlines()
    assert "1 failed as expected" in lines[0]
    assert lines[1].startswith("  expected: g:amm[i=1]: its max_deflection check failed "
                               "from t = ")
    assert len(lines) == 2 and len(lines[1]) < 120, text
    # an expected failure is cached like a success: the second run computes nothing
    again = run_cases(cases, jobs=1, cache=cache, progress=False)
    assert len(again.cached) == 2 and not again.computed and again.ok
    assert len(again.expected_failures) == 1


def test_unexpected_failure_fails_the_study_with_one_short_line(tmp_path):
    cases = _fake_run(DEFLECTION, FINE, expect_failing="")
    run = run_cases(cases, jobs=1, cache=ResultCache(tmp_path), progress=False)
    assert not run.ok and len(run.unexpected_failures) == 1
    lines = run.summary(failure_log=tmp_path / "f.log").splitlines()
    assert lines[1].startswith("  FAILED g:amm[i=1]: tip deflection")
    assert len(lines[1]) <= 260 and "; " not in lines[1]      # the first clause only
    assert lines[2] == f"  full messages: {tmp_path / 'f.log'}"
    assert cases[0].label() in run.failure_text()
    assert run.failures[0][1] in run.failure_text()           # the whole message
    # not cached: an unexpected failure is retried next time
    again = run_cases(cases, jobs=1, cache=ResultCache(tmp_path), progress=False)
    assert len(again.computed) == 1


def test_failure_by_another_check_than_expected_is_unexpected(tmp_path):
    cases = _fake_run(DEFLECTION, FINE, expect_failing="stiffening")
    run = run_cases(cases, jobs=1, cache=ResultCache(tmp_path), progress=False)
    assert not run.ok and not run.expected_failures
    line = run.summary().splitlines()[1]
    assert "(expected to fail its stiffening check; its max_deflection check failed)" in line


def test_expected_failure_that_does_not_occur_fails_the_study(tmp_path):
    cases = _fake_run(DEFLECTION, FINE, expect_passing="stiffening")
    run = run_cases(cases, jobs=1, cache=ResultCache(tmp_path), progress=False)
    assert not run.ok and [c.label() for c, _ in run.missing_failures] == ["g:amm[i=2]"]
    assert "NOT FAILED g:amm[i=2]: expected to fail its stiffening check" in run.summary()


def test_expected_failure_must_name_a_check():
    with pytest.raises(ValueError, match="not a check"):
        Case("amm", P, BangBang(), 0.3, expected_failure="stifening")


def _study(tmp_path, entries, groups=None):
    definition = {"groups": groups or [
        {"name": "spin_4", "models": ["amm"], "t_end": 0.3,
         "vary_settings": {"amm": {"geometric_stiffening": [True, False]}}},
        {"name": "other", "models": ["amm"], "t_end": 0.3}],
        "expected_failures": entries}
    return Study(name="x", definition=definition, script_path=tmp_path / "x.py")


def test_study_declares_expected_failures_by_group_model_and_tags(tmp_path):
    s = _study(tmp_path, [{"groups": ["spin_*"], "models": ["amm"],
                           "tags": {"geometric_stiffening": False}, "check": "stiffening",
                           "why": "linear"}])
    got = {c.label(): c.expected_failure for c in s.cases()}
    assert got == {"spin_4:amm[geometric_stiffening=True]": "",
                   "spin_4:amm[geometric_stiffening=False]": "stiffening",
                   "other:amm": ""}
    # not part of the key: the expectation does not change the result
    plain = _study(tmp_path, []).cases()
    assert [c.key() for c in plain] == [c.key() for c in s.cases()]


@pytest.mark.parametrize("entry, words", [
    ({"groups": ["a"], "check": "nonsense"}, "check 'nonsense'"),
    ({"groups": [], "check": "stiffening"}, "groups"),
    ({"groups": ["a"], "models": ["fem"], "check": "stiffening"}, "models"),
    ({"groups": ["a"], "check": "stiffening", "when": 1}, "unknown field"),
])
def test_bad_expected_failures_refused_naming_the_field(tmp_path, entry, words):
    with pytest.raises(study_mod.StudyError, match="expected_failures") as info:
        _study(tmp_path, [entry]).cases()
    assert words in str(info.value)


def test_validation_study_declares_its_spin_up_failures():
    s = load_study("validation")
    expected = sorted(c.label() for c in s.cases() if c.expected_failure)
    assert len(expected) == 10
    assert all(("models_" in e) and (":cms" in e or "geometric_stiffening=False" in e)
               for e in expected)
    assert {c.expected_failure for c in s.cases() if c.expected_failure} == {"stiffening"}


def _cli_with_run(monkeypatch, capsys, tmp_path, run):
    monkeypatch.setattr(study_mod, "run_cases", lambda cases, **kw: run)
    monkeypatch.setattr(study_mod.Study, "report", lambda self, run, out, coarse=False: [])
    return call(capsys, "run", "paper", "--models", "amm", "--quiet",
                "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))


def _report_of(cases, results, failures):
    run = RunReport(cases=cases, results=results)
    run.failures = failures
    run.computed = list(results)
    return run


def _failed(check, message="tip deflection 1 m at t = 0.25 s exceeds ...; advice"):
    z = np.zeros(3)
    return SimulationResult("amm", np.array([0, 0.1, 0.2]), z, z, z, z, np.zeros((3, 2)), z,
                            EnergyRecord(z, z, z, z, z), success=False, message=message,
                            stats={"failed_check": check})


@pytest.mark.parametrize("expect, check, status", [("max_deflection", "max_deflection", 0),
                                                   ("", "max_deflection", 1),
                                                   ("stiffening", "max_deflection", 1)])
def test_cli_exit_status_follows_the_expectations(expect, check, status, monkeypatch, capsys,
                                                  tmp_path):
    case = Case("amm", P, BangBang(), 0.3, group="g", expected_failure=expect)
    r = _failed(check)
    run = _report_of([case], {case.key(): r}, [(case, r.message)])
    code, out, err = _cli_with_run(monkeypatch, capsys, tmp_path, run)
    assert code == status, out + err
    log = tmp_path / "rep" / "failures_paper.log"
    assert log.read_text().startswith("expected" if status == 0 else "FAILED")
    if status:
        assert f"full messages: {log}" in out
    else:
        assert "  expected: g:amm: its max_deflection check failed from t = 0.25 s" in out


def test_cli_exit_1_when_an_expected_failure_passes(monkeypatch, capsys, tmp_path):
    case = Case("amm", P, BangBang(), 0.3, group="g", expected_failure="stiffening")
    ok = _failed("x")
    ok.success, ok.stats = True, {}
    run = _report_of([case], {case.key(): ok}, [])
    code, out, _ = _cli_with_run(monkeypatch, capsys, tmp_path, run)
    assert code == 1 and "NOT FAILED g:amm" in out


# ------------------------------------------------------------------------------ summary
def test_summary_adds_up_with_shared_cases(tmp_path):
    p = P
    a = Case("amm", p, BangBang(), 0.3, FINE, group="fig_a")
    b = Case("amm", p, BangBang(), 0.3, FINE, group="fig_b")       # the same run
    c = Case("amm", p.replace(payload_mass=0.05), BangBang(), 0.3, FINE, group="fig_b")
    run = run_cases([a, b, c], jobs=1, cache=ResultCache(tmp_path), progress=False)
    head = run.summary().splitlines()[0]
    assert head.startswith("3 cases (1 shared by several figures or tables), 2 distinct: "
                           "2 computed, 0 from cache, 0 failed")


# ------------------------------------------------------------------------- setup time
def test_setup_time_is_kept_apart_and_round_trips(tmp_path):
    r = simulate("amm", P, BangBang(), 0.3, FINE)
    assert r.setup_time >= 0 and r.wall_time > 0
    path = r.save(tmp_path / "r.npz")
    back = SimulationResult.load(path)
    assert back.setup_time == r.setup_time and back.wall_time == r.wall_time


def test_a_file_without_setup_time_loads_with_nan(tmp_path):
    r = simulate("amm", P, BangBang(), 0.3, FINE)
    path = r.save(tmp_path / "r.npz")
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays["metadata"]))
    del meta["setup_time"]
    np.savez(tmp_path / "old.npz", **{**arrays, "metadata": np.array(json.dumps(meta))})
    old = SimulationResult.load(tmp_path / "old.npz")
    assert np.isnan(old.setup_time) and old.wall_time == r.wall_time
    meta["setup_time"] = "fast"
    np.savez(tmp_path / "bad.npz", **{**arrays, "metadata": np.array(json.dumps(meta))})
    with pytest.raises(ResultFileError, match="setup_time"):
        load_result_and_metadata(tmp_path / "bad.npz")


def test_numba_compilation_is_setup_not_wall_time(tmp_path):
    """In a fresh process with an empty numba cache the AMM's first run pays the kernels'
    compilation (seconds); it must be in setup_time, and wall_time close to the second
    run's (the lazy imports of that first call stay in it: well under a second)."""
    code = (
        "from flm_exu import simulate, LinkParams, BangBang\n"
        "p = LinkParams.from_preset('paper_table1')\n"
        "s = {'n_modes': 2, 'max_stiffening_error': None, 'max_truncation_error': None}\n"
        "a = simulate('amm', p, BangBang(), 0.3, s)\n"
        "b = simulate('amm', p, BangBang(), 0.3, s)\n"
        "print(a.wall_time, a.setup_time, b.wall_time, b.setup_time)\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=600)
    assert out.returncode == 0, out.stderr
    wall_a, setup_a, wall_b, setup_b = map(float, out.stdout.split())
    assert setup_a > 0.5 and setup_b == 0.0
    assert setup_a > 2 * wall_a, (wall_a, setup_a)


def test_a_cms_basis_built_for_the_run_is_setup_time(tmp_path):
    settings = {"mesh_size": 0.02, "n_modes": 2, "cache_dir": str(tmp_path),
                "max_stiffening_error": None}
    start = time.perf_counter()
    built = simulate("cms", P, BangBang(), 0.3, settings)
    elapsed = time.perf_counter() - start
    assert built.success and built.stats["basis_source"] == "built"
    # the build, and the AMM companion's numba if this process had not loaded it yet
    assert built.setup_time >= built.stats["basis_time"] > 0
    cached = simulate("cms", P, BangBang(), 0.3, settings)
    assert cached.stats["basis_source"] == "cache" and cached.setup_time == 0.0
    # the build is not in the run's own time: both fit in the call's elapsed time (were the
    # build counted in wall_time too, their sum would exceed it by the build's time)
    assert built.wall_time + built.stats["basis_time"] <= elapsed + 1e-3


def test_timings_file_has_both_columns(tmp_path):
    cases = _fake_run(DEFLECTION, FINE)
    run = run_cases(cases, jobs=1, cache=ResultCache(tmp_path / "c"), progress=False)
    study_mod.record_timing("report: x", "report", 0.5)
    path = study_mod.write_timings(run, tmp_path, "paper")
    import pandas as pd

    frame = pd.read_csv(path)
    assert path.name == "timings_paper.csv"
    assert list(frame.columns) == ["case", "model", "source", "wall time [s]",
                                   "setup time [s]", "real-time factor [-]"]
    assert list(frame["case"]) == ["g:amm[i=1]", "g:amm[i=2]", "report: x"]
    # once written, the recorded rows are gone
    assert len(pd.read_csv(study_mod.write_timings(run, tmp_path, "paper"))) == 2


# ------------------------------------------------------------------------- progress
def test_report_steps_on_stderr_unless_quiet(capsys):
    with study_mod.report_progress("paper"):
        study_mod.report_step("drawing 1/2 fig3_torque")
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("report paper [") and err[0].endswith("]: drawing 1/2 fig3_torque")
    assert err[1].endswith("]: done")
    with study_mod.report_progress("paper", enabled=False):
        study_mod.report_step("x")
    assert capsys.readouterr().err == ""
    study_mod.report_step("outside")
    assert capsys.readouterr().err == ""


def test_paper_report_draws_with_progress_from_both_processes(tmp_path, capfd):
    """The forked drawing process prints its own figures' lines (stderr is inherited)."""
    paper = load_study("paper").script()
    from flm_exu.figures import new_figure

    jobs = []
    for k in range(4):
        fig, ax = new_figure(figsize=(2, 1))
        ax.plot([0, 1], [0, k])
        jobs.append((fig, tmp_path, f"f{k}", "x\n", f"stamp{k}"))
    with study_mod.report_progress("paper"):
        paper._draw_all(jobs)
    err = capfd.readouterr().err
    for k in range(4):
        assert f"drawing f{k} (figure {k + 1} of 4)" in err
        assert (tmp_path / f"f{k}.png").is_file()
    if sys.platform.startswith("linux") and study_mod.usable_cores() > 1:
        assert "(second process)" in err


# ------------------------------------------------------------------------------- help
def test_run_help_says_what_each_study_writes(capsys):
    code, out, _ = call(capsys, "run", "--help")
    text = " ".join(out.split())
    assert code == 0
    for name, report in (("paper", "REPORT.md"), ("control", "CONTROL.md"),
                         ("validation", "VALIDATION.md")):
        assert f"{name}: {report}" in text
    assert "timings_STUDY.csv" in text


def test_simulate_help_shows_the_defaults(capsys):
    code, out, _ = call(capsys, "simulate", "--help")
    text = " ".join(out.split())
    assert code == 0
    for words in ("--t-end T_END end time [s] (default: 1.0)", "(default: paper_table1)",
                  "BangBang.amplitude [N m] (default: 0.3)", "BangBang.t_switch [s] "
                  "(default: 0.5)", "SpinUp.omega [rad/s] (default: 4)",
                  "(default: bang-bang)", "--torque-file"):
        assert words in text, words


# --------------------------------------------------------------------------- simulate
def test_simulate_spin_up_and_bang_bang_parameters(capsys):
    code, out, _ = call(capsys, "simulate", "--model", "amm", "--drive", "spin-up",
                        "--omega", "2", "--t-ramp", "0.5", "--t-end", "0.6")
    assert code == 0, out
    assert "final hub angle 0.7" in out            # Ω (t − T/2) = 2 (0.6 − 0.25) = 0.7 rad
    code, out, _ = call(capsys, "simulate", "--model", "amm", "--amplitude", "0.1",
                        "--t-on", "0.0", "--t-switch", "0.1", "--t-off", "0.2", "--t-end",
                        "0.3", "--setting", "n_modes=2")
    assert code == 0, out


def test_simulate_torque_table(tmp_path, capsys):
    table = tmp_path / "u.csv"
    table.write_text("# a ramp\ntime [s],torque [N m]\n0,0\n0.1,0.2\n0.2,0\n")
    code, out, _ = call(capsys, "simulate", "--model", "amm", "--drive", "table",
                        "--torque-file", str(table), "--t-end", "0.3")
    assert code == 0, out
    # the impulse 0.02 N m s over the rigid inertia: the rate after 0.2 s, held to 0.3 s
    final = float(out.split("final hub angle ")[1].split()[0])
    rigid = (0.5 * 0.2 * 0.2) / P.rigid_inertia * (0.3 - 0.1)   # from the centroid, 0.1 s
    assert final == pytest.approx(rigid, rel=0.1)


@pytest.mark.parametrize("args, words", [
    (["--omega", "2"], "--omega applies to --drive spin-up"),
    (["--drive", "spin-up", "--amplitude", "1"], "--amplitude applies to --drive bang-bang"),
    (["--drive", "table"], "needs --torque-file"),
    (["--drive", "table", "--torque-file", "/nonexistent/u.csv"], "cannot be read"),
    (["--t-on", "0.9"], "t_on"),
    (["--drive", "spin-up", "--t-ramp", "-1"], "t_ramp"),
    (["--drive", "jump"], "--drive"),
    (["--cache", __file__], "is a file, not a folder"),
])
def test_bad_drive_input_refused_before_the_run(args, words, capsys, monkeypatch):
    import flm_exu.models.registry as registry

    monkeypatch.setattr(registry, "simulate", lambda *a, **k: pytest.fail("it ran"))
    code, _, err = call(capsys, "simulate", "--model", "amm", *args)
    assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("content, words", [
    ("0,0\n0.1,abc\n", "line 2"), ("0,0\n", "at least two"), ("0,0\n0,1\n", "increasing"),
    ("0,0,1\n1,1,1\n", "line 1"),
])
def test_bad_torque_table_names_the_line(content, words, tmp_path, capsys, monkeypatch):
    import flm_exu.models.registry as registry

    monkeypatch.setattr(registry, "simulate", lambda *a, **k: pytest.fail("it ran"))
    table = tmp_path / "u.csv"
    table.write_text(content)
    code, _, err = call(capsys, "simulate", "--model", "amm", "--drive", "table",
                        "--torque-file", str(table))
    assert code == 2 and "--torque-file" in err and words in err, err


def test_simulate_cache_option_moves_the_cms_basis_cache(tmp_path, capsys, monkeypatch):
    import flm_exu.models.registry as registry

    seen = {}

    def fake(*args, **kwargs):
        from flm_exu.models import cms

        seen["cms"] = cms.default_cache_dir()
        raise KeyboardInterrupt
    monkeypatch.setattr(registry, "simulate", fake)
    call(capsys, "simulate", "--model", "cms", "--cache", str(tmp_path / "c"))
    assert seen["cms"] == tmp_path / "c"


# --------------------------------------------------------------- tracked report files
@pytest.mark.parametrize("name", ["paper", "validation", "control", "rig"])
def test_report_scripts_write_no_dates_or_run_times(name):
    """The tracked report files must be byte-identical when re-run with the same results:
    no date, no wall time, no computed/cached counts in what the scripts write."""
    source = (package_data_dir("studies") / f"{name}.py").read_text()
    for words in ("datetime", "date.today", "run.wall_time", "r.wall_time", "run.cached",
                  "run.computed", '"wall time [s]"', '"wall_time"', "linearize [s]"):
        assert words not in source, words


def test_a_rerun_is_byte_identical_and_redraws_what_changed(tmp_path):
    """Run the coarse AMM-only paper study twice into one folder: the second run comes from
    the cache and leaves every file but the timings untouched. A figure whose data had not changed
    was never drawn again, so a change of the drawing code left the committed figure as an old
    version drew it (fig3_torque from a fresh clone
    differed from the committed one). The skip now needs the drawing's stamp to match too."""
    env = dict(os.environ, FLM_EXU_CACHE=str(tmp_path / "cache"), FLM_EXU_REPORT_FORK="0")
    rep = tmp_path / "rep"
    args = [sys.executable, "-m", "flm_exu.cli", "run", "paper", "--coarse", "--models",
            "amm", "--jobs", "1", "--out", str(rep)]
    first = subprocess.run(args, capture_output=True, text=True, env=env, timeout=900)
    assert first.returncode == 0, first.stderr
    stamps = json.loads((rep / ".figures_paper.json").read_text())
    assert "fig3_torque" in stamps
    before = (rep / "fig3_torque.png").read_bytes()
    files = {p.name: p.read_bytes() for p in rep.iterdir() if p.is_file()}
    second = subprocess.run(args, capture_output=True, text=True, env=env, timeout=900)
    assert second.returncode == 0 and "0 computed" in second.stdout, second.stdout
    assert "no figure to draw" in second.stderr
    # a re-run from the cache leaves every tracked file byte-identical (only the run times,
    # which are not tracked, change)
    again = {p.name: p.read_bytes() for p in rep.iterdir() if p.is_file()}
    assert set(again) == set(files)
    assert sorted(n for n in files if files[n] != again[n]) == ["timings_paper.csv"]
    # as if a figures module had changed since fig3 was drawn: its stamp no longer matches
    (rep / ".figures_paper.json").write_text(json.dumps({**stamps, "fig3_torque": "old"}))
    third = subprocess.run(args, capture_output=True, text=True, env=env, timeout=900)
    assert "1 figures to draw" in third.stderr and "drawing fig3_torque" in third.stderr
    assert (rep / "fig3_torque.png").read_bytes() == before       # same code: same bytes
    assert json.loads((rep / ".figures_paper.json").read_text()) == stamps
