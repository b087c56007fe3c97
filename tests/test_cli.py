"""The flm-study command line: each command and each bad-input case."""

import signal
import subprocess
import sys

import pytest

from flm_exu.cli import main


def run_cli(*args):
    """Run the console entry point in a subprocess (as a user would)."""
    return subprocess.run([sys.executable, "-m", "flm_exu.cli", *args], capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize("command", [[], ["list"], ["run"], ["simulate"]])
def test_help(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([*command, "--help"])
    assert info.value.code == 0
    assert "usage: flm-study" in capsys.readouterr().out


def test_list(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "paper" in out and "amm" in out and "paper_table1" in out


def test_simulate_with_plot_and_save(tmp_path, capsys):
    plot = tmp_path / "out.png"
    code = main(["simulate", "--model", "amm", "--preset", "paper_table1", "--payload-mass",
                 "0.05", "--plot", str(plot), "--save", str(tmp_path / "run.npz"),
                 "--setting", "n_modes=3", "--setting", "geometric_stiffening=true"])
    # (stiffening on: the linear AMM's tip with this payload is flagged by its stiffening check)
    assert code == 0
    out = capsys.readouterr().out
    assert "final hub angle" in out and plot.stat().st_size > 1000
    assert (tmp_path / "run.npz").is_file()


def test_simulate_unsets_an_optional_parameter_with_none(tmp_path, capsys):
    # paper_table1 gives A and I (Table I); 'none' replaces them by the rectangle's
    # w t and w t³/12 (0.019 m x 3.2 mm: I = 5.188e-11 m⁴, not Table I's 5.253e-11)
    from flm_exu.results import SimulationResult
    code = main(["simulate", "--model", "amm", "--t-end", "0.3", "--second-moment", "none",
                 "--area", "NONE", "--save", str(tmp_path / "run.npz")])
    assert code == 0, capsys.readouterr().err
    params = SimulationResult.load(tmp_path / "run.npz").params
    assert params.second_moment == pytest.approx(0.019 * 0.0032**3 / 12, rel=1e-12)
    assert params.area == pytest.approx(0.019 * 0.0032, rel=1e-12)
    code, _, err = call(capsys, "simulate", "--model", "amm", "--second-moment", "nothing")
    assert_one_line(code, err, words=["--second-moment", "'none'"])


@pytest.mark.slow   # (11 s cold; tests/test_newcomer.py's rerun test runs the same command)
def test_run_study_amm_only(tmp_path):
    out = run_cli("run", "paper", "--coarse", "--models", "amm", "--quiet", "--jobs", "1",
                  "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "cache"))
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "rep" / "REPORT.md").is_file()
    again = run_cli("run", "paper", "--coarse", "--models", "amm", "--quiet", "--jobs", "1",
                    "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "cache"))
    assert "0 computed" in again.stdout


@pytest.mark.parametrize("args, words", [
    (["run", "nostudy"], "unknown study"),
    (["run", "paper", "--models", "fem"], "unknown model"),
    (["run", "paper", "--jobs", "0"], "--jobs"),
    (["simulate", "--model", "fem"], "unknown model"),
    (["simulate", "--model", "amm", "--preset", "table9"], "unknown preset"),
    (["simulate", "--model", "amm", "--length", "-1"], "length"),
    (["simulate", "--model", "amm", "--setting", "n_modes=0"], "n_modes"),
    (["simulate", "--model", "amm", "--setting", "modes"], "NAME=VALUE"),
])
def test_bad_input_gives_one_line_and_exit_2(args, words):
    out = run_cli(*args)
    assert out.returncode == 2
    assert words in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    out = run_cli("run", "paper", "--models", "amm", "--out", str(blocker / "reports"))
    assert out.returncode == 2 and "not writable" in out.stderr
    assert "Traceback" not in out.stderr


# --------------------------------------------------------------------------------------------
# Never a traceback for user input
# --------------------------------------------------------------------------------------------
import os  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import flm_exu.models.registry as registry  # noqa: E402
import flm_exu.study as study  # noqa: E402
from flm_exu.results import EnergyRecord, SimulationResult  # noqa: E402

from cli_helpers import _keep_cache_environment, call  # noqa: E402,F401


def assert_one_line(code, err, status=2, words=()):
    assert code == status, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    for word in words:
        assert word in err, err


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if any simulation or study case starts (input is checked before)."""
    def refuse(*args, **kwargs):
        raise AssertionError("a simulation started before the input was checked")
    monkeypatch.setattr(registry, "simulate", refuse)
    monkeypatch.setattr(study, "run_cases", refuse)


def read_only_folder(tmp_path):
    """A folder nobody can create files in: chmod 0555, or for root (whom file modes do not
    stop) a path under /sys, which the kernel refuses to extend."""
    if os.geteuid() != 0:
        folder = tmp_path / "ro"
        folder.mkdir()
        folder.chmod(0o555)
        return folder
    if not Path("/sys").is_dir():
        pytest.skip("running as root without /sys: no read-only folder to test with")
    return Path("/sys/flm_exu_read_only_test")


@pytest.mark.parametrize("args, words", [
    (["--length", "1e300"], []),                       # OverflowError before (LinkParams)
    (["--setting", "output_step=inf"], ["output_step"]),   # IndexError before
    (["--setting", "output_step=nan"], ["output_step"]),
    (["--setting", "nosuch=1"], ["nosuch"]),
    (["--setting", "n_modes=abc"], ["n_modes"]),
    (["--setting", "=3"], ["NAME=VALUE"]),
    (["--t-end", "abc"], ["--t-end"]),                 # argparse: one line, not usage + error
    (["--t-end", "-1"], ["t_end"]),
    (["--t-end", "nan"], ["t_end"]),
    (["--preset", "table9"], ["unknown preset"]),
])
def test_bad_simulate_input_one_line_before_any_run(args, words, capsys):
    code, _, err = call(capsys, "simulate", "--model", "amm", *args)
    assert_one_line(code, err, words=words)


def test_unknown_model_one_line(capsys, no_simulation):
    code, _, err = call(capsys, "simulate", "--model", "fem")
    assert_one_line(code, err, words=["unknown model"])


def _empty_failed_result(model="ancf"):
    empty = np.zeros(0)
    return SimulationResult(model, empty, empty, empty, empty, empty, np.zeros((0, 2)), empty,
                            EnergyRecord(empty, empty, empty, empty, empty), success=False,
                            message="Newton did not converge at t = 0.2 s")


def test_failed_result_with_zero_samples_is_printed(capsys, monkeypatch, tmp_path):
    """A solver failure that left no valid sample: FAILED and its message, exit 1 (a failed
    run is not a usage error); before, printing the summary raised IndexError."""
    monkeypatch.setattr(registry, "simulate", lambda *a, **k: _empty_failed_result())
    code, out, err = call(capsys, "simulate", "--model", "ancf", "--amplitude", "1e4",
                          "--plot", str(tmp_path / "f.png"))
    assert code == 1 and "Traceback" not in err
    assert "ancf: FAILED, Newton did not converge" in out and "no valid samples" in out


def test_ancf_huge_amplitude_never_a_traceback(capsys):
    """The real run of the issue (``--model ancf --amplitude 1e4``): whatever the model
    decides, a summary and exit 0 or 1, never an exception."""
    code, out, err = call(capsys, "simulate", "--model", "ancf", "--amplitude", "1e4",
                          "--t-end", "0.3")
    assert code in (0, 1) and "Traceback" not in err
    assert out.startswith("ancf: ") and ("FAILED" in out) == (code == 1)


def test_internal_error_is_one_line_with_debug_hint(capsys, monkeypatch):
    def bug(*args, **kwargs):
        raise IndexError("index 4 is out of bounds")
    monkeypatch.setattr(registry, "simulate", bug)
    monkeypatch.delenv("FLM_EXU_DEBUG", raising=False)
    code, _, err = call(capsys, "simulate", "--model", "amm")
    assert_one_line(code, err, status=3, words=["internal error", "IndexError",
                                                  "FLM_EXU_DEBUG=1"])
    monkeypatch.setenv("FLM_EXU_DEBUG", "1")
    with pytest.raises(IndexError):
        main(["simulate", "--model", "amm"])


# ---------------------------------------------------------------- output paths, up front
@pytest.mark.parametrize("where", ["read-only", "file in the way"])
@pytest.mark.parametrize("option", ["--save", "--plot"])
def test_unwritable_save_or_plot_refused_before_the_run(option, where, tmp_path, capsys,
                                                       no_simulation):
    if where == "read-only":
        folder = read_only_folder(tmp_path)
    else:
        (tmp_path / "file").write_text("")
        folder = tmp_path / "file"
    name = "run.npz" if option == "--save" else "run.png"
    code, _, err = call(capsys, "simulate", "--model", "amm", option, str(folder / name))
    assert_one_line(code, err, words=[option, "not writable"])


def test_save_to_a_folder_name_refused(tmp_path, capsys, no_simulation):
    code, _, err = call(capsys, "simulate", "--model", "amm", "--save", str(tmp_path))
    assert_one_line(code, err, words=["--save", "folder"])


# ---------------------------------------------------------------- memory estimate
class _FakeModule:
    """Stands in for a model: a fixed memory estimate, and a simulate that must not run when
    the estimate is refused."""

    AMMSettings = __import__("flm_exu.models.amm", fromlist=["AMMSettings"]).AMMSettings
    Settings = AMMSettings
    systems = (__import__("flm_exu").LinkParams,)
    memory_advice = "shorten t_end or coarsen the output step"

    def __init__(self, estimate):
        self.estimate = estimate
        self.ran = False

    def memory_estimate(self, params, drive, t_end, settings):
        assert isinstance(settings, self.AMMSettings)      # settings already made
        return self.estimate

    class Ran:
        """What the fake simulate returns: a successful result, as far as simulate looks."""
        success = True

    def simulate(self, params, drive, t_end, settings):
        self.ran = True
        return self.Ran()


@pytest.fixture
def fake_amm(monkeypatch):
    def install(estimate):
        fake = _FakeModule(estimate)
        monkeypatch.setattr(registry.ModelEntry, "load", lambda self: fake)
        return fake
    return install


@pytest.mark.parametrize("text, expected", [
    ("1024", 1024), ("2G", 2 * 2**30), ("512M", 512 * 2**20), ("1.5GiB", int(1.5 * 2**30)),
    ("64 kB", 64 * 2**10), ("1e9", 10**9)])
def test_memory_limit_from_environment(text, expected, monkeypatch):
    monkeypatch.setenv("FLM_EXU_MAX_MEMORY", text)
    assert registry.memory_limit() == expected


@pytest.mark.parametrize("text", ["lots", "-1G", "0", "2X"])
def test_bad_memory_limit_names_the_variable(text, monkeypatch):
    monkeypatch.setenv("FLM_EXU_MAX_MEMORY", text)
    with pytest.raises(ValueError, match="FLM_EXU_MAX_MEMORY"):
        registry.memory_limit()


def test_default_memory_limit_is_half_the_available(monkeypatch):
    monkeypatch.delenv("FLM_EXU_MAX_MEMORY", raising=False)
    with open("/proc/meminfo") as fh:
        available = next(int(line.split()[1]) * 1024 for line in fh
                         if line.startswith("MemAvailable:"))
    # the kernel's figure moves between the two reads: within 5 % of the machine's
    assert registry.memory_limit() == pytest.approx(available / 2, rel=0.05)


def test_run_over_the_memory_limit_refused_before_it_starts(fake_amm, monkeypatch):
    from flm_exu import BangBang, LinkParams

    fake = fake_amm(3 * 2**30)
    monkeypatch.setenv("FLM_EXU_MAX_MEMORY", "2G")
    p = LinkParams.from_preset("paper_table1")
    with pytest.raises(ValueError, match=r"t_end = 1e\+06 s .*3 GiB.*limit of 2 GiB"):
        registry.simulate("amm", p, BangBang(), 1e6)
    assert not fake.ran
    monkeypatch.setenv("FLM_EXU_MAX_MEMORY", "4G")
    assert isinstance(registry.simulate("amm", p, BangBang(), 1e6), _FakeModule.Ran)
    assert fake.ran


def test_cli_t_end_over_the_memory_limit_is_one_line(fake_amm, monkeypatch, capsys):
    fake = fake_amm(10**15)                              # ~1 PB: over any machine's half
    monkeypatch.delenv("FLM_EXU_MAX_MEMORY", raising=False)
    code, _, err = call(capsys, "simulate", "--model", "amm", "--t-end", "1e6")
    assert_one_line(code, err, words=["t_end", "limit", "FLM_EXU_MAX_MEMORY"])
    assert not fake.ran


@pytest.mark.parametrize("model", ["amm", "cms", "ancf"])
def test_real_models_refuse_t_end_1e6(model, capsys):
    """With the models' own estimates (7-15 GiB of arrays for t_end = 1e6 s)."""
    start = time.perf_counter()
    code, _, err = call(capsys, "simulate", "--model", model, "--t-end", "1e6")
    assert_one_line(code, err, words=["t_end"])
    assert time.perf_counter() - start < 30


# ---------------------------------------------------------------- study runner
@pytest.fixture
def fake_run(monkeypatch):
    """run_cases and the report replaced: record what the CLI passed and saw."""
    seen = {}

    def run_cases(cases, **kwargs):
        from flm_exu.models import cms

        seen.update(kwargs, env=os.environ.get("FLM_EXU_CACHE"),
                    cms_cache=cms.default_cache_dir())
        return study.RunReport(cases=[], results={})
    monkeypatch.setattr(study, "run_cases", run_cases)
    monkeypatch.setattr(study.Study, "report", lambda self, run, out, coarse=False: [])
    monkeypatch.setenv("FLM_EXU_CACHE", "/nonexistent-restored-after-the-test")
    return seen


def test_jobs_capped_at_the_cores_with_a_note(fake_run, tmp_path, capsys):
    cores = len(os.sched_getaffinity(0))
    code, _, err = call(capsys, "run", "paper", "--models", "amm", "--jobs", "1000", "--quiet",
                        "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert code == 0
    assert f"note: --jobs 1000 capped at {cores} (cores)" in err
    assert fake_run["jobs"] == cores


def test_cache_option_moves_the_cms_basis_cache(fake_run, tmp_path, capsys):
    code, _, _ = call(capsys, "run", "paper", "--models", "amm", "--quiet",
                      "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert code == 0
    assert fake_run["env"] == str(tmp_path / "c")
    assert fake_run["cms_cache"] == tmp_path / "c"
    assert fake_run["cache"].folder == tmp_path / "c" / "results"


@pytest.mark.parametrize("where", ["read-only", "file in the way", "file"])
def test_unusable_cache_refused_before_any_case(where, tmp_path, capsys, no_simulation):
    if where == "read-only":
        cache = read_only_folder(tmp_path) / "cache"
    else:
        (tmp_path / "file").write_text("")
        cache = tmp_path / "file" / "cache" if where == "file in the way" else tmp_path / "file"
    code, _, err = call(capsys, "run", "paper", "--models", "amm", "--quiet",
                        "--out", str(tmp_path / "rep"), "--cache", str(cache))
    assert_one_line(code, err, words=["--cache", "not writable"])


def test_scheduler_error_is_one_line(monkeypatch, tmp_path, capsys):
    def unreachable(cases, **kwargs):
        raise OSError("Timed out trying to connect to tcp://127.0.0.1:1 after 30 s")
    monkeypatch.setattr(study, "run_cases", unreachable)
    code, _, err = call(capsys, "run", "paper", "--models", "amm", "--quiet",
                        "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "rep"),
                        "--cache", str(tmp_path / "c"))
    assert_one_line(code, err, words=["tcp://127.0.0.1:1", "Timed out"])


def test_study_error_is_one_line(monkeypatch, tmp_path, capsys):
    def refused(cases, **kwargs):
        raise study.StudyError("the cache folder '/x' is not writable")
    monkeypatch.setattr(study, "run_cases", refused)
    code, _, err = call(capsys, "run", "paper", "--models", "amm", "--quiet",
                        "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert_one_line(code, err, words=["not writable"])


# The two real-scheduler runs of the command line wait out the runner's fixed timeouts
# (connect 5 s, worker 10 s: 10-16 s of wall time each, the CLI has no option to shorten
# them), so they run under ``-m slow``. The default run keeps both halves of what they
# check: the runner's StudyError naming the address or the missing worker, on a real
# scheduler with short timeouts (test_study.py::test_dask_scheduler_unreachable_is_a_clear_error,
# ::test_dask_scheduler_without_workers_is_a_clear_error), and the command line's one line
# and exit 2 for it (test_scheduler_error_is_one_line, test_study_error_is_one_line).
@pytest.mark.slow
def test_unreachable_scheduler_real(tmp_path):
    start = time.perf_counter()
    out = run_cli("run", "paper", "--coarse", "--models", "amm", "--quiet",
                  "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "rep"),
                  "--cache", str(tmp_path / "c"))
    assert_one_line(out.returncode, out.stderr, words=["tcp://127.0.0.1:1"])
    assert time.perf_counter() - start < 20     # was a 30 s wait, then a traceback


@pytest.mark.slow
def test_scheduler_without_workers_real(tmp_path):
    """Before: hung silently. Now one line, exit 2, once the runner's worker wait is over."""
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1",
                      dashboard_address=None) as cluster:
        start = time.perf_counter()
        out = run_cli("run", "paper", "--coarse", "--models", "amm", "--quiet",
                      "--scheduler", cluster.scheduler_address, "--out", str(tmp_path / "rep"),
                      "--cache", str(tmp_path / "c"))
        elapsed = time.perf_counter() - start
    assert_one_line(out.returncode, out.stderr, words=["worker"])
    assert elapsed < 40


# ---------------------------------------------------------------- stdout closed early
def test_list_into_head_no_broken_pipe(tmp_path):
    """``flm-study list | head -1``: before, a BrokenPipeError traceback."""
    err = tmp_path / "err"
    shell = (f"{sys.executable} -m flm_exu.cli list 2>{err} | head -1; "
             f"echo \"status ${{PIPESTATUS[0]}}\"")
    out = subprocess.run(["bash", "-c", shell], capture_output=True, text=True, timeout=120)
    assert out.stdout.splitlines()[0] == "studies:"
    assert err.read_text() == ""
    assert out.stdout.splitlines()[-1] in ("status 0", "status 141")


def test_list_into_closed_pipe_no_broken_pipe():
    """The reader is gone before the first write (deterministic, unlike ``head``)."""
    proc = subprocess.Popen([sys.executable, "-m", "flm_exu.cli", "list"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) in (0, 141)
    assert err == ""


def test_warnings_are_one_line(monkeypatch, capsys):
    import warnings

    def warn(*args, **kwargs):
        warnings.warn("could not write the CMS mode cache\n  (kept in memory)", UserWarning)
        return _empty_failed_result("cms")
    monkeypatch.setattr(registry, "simulate", warn)
    code, _, err = call(capsys, "simulate", "--model", "cms")
    assert code == 1
    assert err == "flm-study: warning: could not write the CMS mode cache (kept in memory)\n"


# ---------------------------------------------------------------- any input: never a traceback
from contextlib import redirect_stderr, redirect_stdout  # noqa: E402
from io import StringIO  # noqa: E402

from hypothesis import HealthCheck, given, settings as hsettings, strategies as st  # noqa: E402

#: values a user might type by mistake (numbers out of any range, non-numbers, specials)
NASTY = ["0", "-1", "-0", "nan", "inf", "-inf", "1e300", "1e-300", "1e30", "1e-30", "abc", "",
         "0x10", "1_000", "2.5", "1e-3"]
PARAM_OPTIONS = ["--length", "--width", "--thickness", "--youngs-modulus", "--density",
                 "--area", "--second-moment", "--hub-inertia", "--rotor-inertia",
                 "--joint-stiffness", "--gear-ratio", "--payload-mass", "--payload-inertia",
                 "--friction-torque", "--bearing-damping", "--damping-ratio", "--amplitude"]
SETTINGS = ["n_modes=0", "n_modes=abc", "n_modes=2.0", "shapes=no", "integrator=none",
            "geometric_stiffening=no", "geometric_stiffening=1", "output_step=-1",
            "step_safety=3", "nosuch=1", "dt=none", "=1", "n_modes"]


@hsettings(max_examples=40, deadline=None, derandomize=True, database=None,
           suppress_health_check=[HealthCheck.too_slow])
@given(options=st.lists(st.tuples(st.sampled_from(PARAM_OPTIONS), st.sampled_from(NASTY)),
                        max_size=3),
       setting=st.none() | st.sampled_from(SETTINGS))
def test_any_bad_input_is_one_line_never_a_traceback(options, setting):
    """Random mistakes on the command line: a summary (exit 0/1) or one line (exit 2)."""
    args = ["simulate", "--model", "amm", "--t-end", "0.05"]   # before the torque starts
    for name, value in options:
        args += [name, value]
    if setting:
        args += ["--setting", setting]
    out, err = StringIO(), StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            code = main(args)
        except SystemExit as exc:
            code = exc.code
    err = err.getvalue()
    assert code in (0, 1, 2), (args, err)
    assert "Traceback" not in err and "internal error" not in err, (args, err)
    if code == 2:
        assert len(err.strip().splitlines()) == 1, (args, err)
    else:
        assert out.getvalue().startswith("amm: "), (args, out.getvalue())


@pytest.mark.parametrize("command, words", [
    (["run", "paper", "--models", "amm", "--quiet"], "finished cases are cached"),
    (["simulate", "--model", "amm"], "interrupted"),
])
def test_interrupt_is_one_line_exit_130(command, words, monkeypatch, tmp_path, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(study, "run_cases", interrupted)
    monkeypatch.setattr(registry, "simulate", interrupted)
    if command[0] == "run":
        command = command + ["--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c")]
    code, _, err = call(capsys, *command)
    assert_one_line(code, err, status=130, words=[words])


# ---------------------------------------------------------------- registry: shared arguments
@pytest.mark.parametrize("t_end", [np.float32(0.05), np.int64(1), 0.05])
def test_simulate_takes_numpy_t_end(t_end, table1):
    """Numpy scalars were refused ("out of range") by simulate."""
    from flm_exu import BangBang, simulate

    r = simulate("amm", table1, BangBang(), t_end)
    assert r.success and r.t[-1] == pytest.approx(float(t_end))


@pytest.mark.parametrize("t_end, error", [
    (-1.0, ValueError), (0.0, ValueError), (float("nan"), ValueError), (float("inf"), ValueError),
    (1e100, ValueError), ("1", TypeError), (True, TypeError), (None, TypeError)])
def test_simulate_bad_t_end_names_field_and_range(t_end, error, table1):
    from flm_exu import BangBang, simulate

    with pytest.raises(error, match="t_end"):
        simulate("amm", table1, BangBang(), t_end)


def test_natural_frequencies_count(table1):
    from flm_exu import natural_frequencies

    assert len(natural_frequencies("amm", table1, np.int64(2))) == 2
    with pytest.raises(ValueError, match="natural_frequencies.n"):
        natural_frequencies("amm", table1, 0)
    with pytest.raises(TypeError, match="natural_frequencies.n"):
        natural_frequencies("amm", table1, 2.0)


# --------------------------------------------------------------------------------------------
# An independent tester's defects: file names, report models, figure formats, read-only caches,
# empty values, input errors against bugs, signals
# --------------------------------------------------------------------------------------------
def test_save_keeps_the_dotted_name(tmp_path, capsys):
    """``--save sv/case_m0.05`` wrote sv/case_m0.npz (everything after the dot replaced)."""
    target = tmp_path / "sv" / "case_m0.05"
    code, out, err = call(capsys, "simulate", "--model", "amm", "--t-end", "0.05",
                          "--save", str(target))
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "sv").iterdir()) == ["case_m0.05.npz"]
    assert f"result written to {target}.npz" in out
    assert SimulationResult.load(target).t[-1] == pytest.approx(0.05)


def test_save_onto_a_folder_of_the_npz_name_refused(tmp_path, capsys, no_simulation):
    (tmp_path / "run.npz").mkdir()
    code, _, err = call(capsys, "simulate", "--model", "amm", "--save", str(tmp_path / "run"))
    assert_one_line(code, err, words=["--save", "folder"])


@pytest.mark.parametrize("name", ["x.txt", "x.npz", "sv/case_m0.05", "x.pgf"])
def test_plot_format_checked_before_the_run(name, tmp_path, capsys, no_simulation):
    """Before: the run, then matplotlib's "Format 'txt' is not supported" (no --plot)."""
    code, _, err = call(capsys, "simulate", "--model", "amm", "--plot", str(tmp_path / name))
    assert_one_line(code, err, words=["--plot", "not supported", ".png", ".pdf", ".svg"])


def test_plot_without_suffix_prints_the_file_written(tmp_path, capsys):
    code, out, err = call(capsys, "simulate", "--model", "amm", "--t-end", "0.05",
                          "--plot", str(tmp_path / "x"))
    assert code == 0, err
    assert f"figure written to {tmp_path / 'x.png'}" in out
    assert [p.name for p in tmp_path.iterdir()] == ["x.png"]


def test_plot_svg_is_accepted(tmp_path, capsys):
    code, out, err = call(capsys, "simulate", "--model", "amm", "--t-end", "0.05",
                          "--plot", str(tmp_path / "x.svg"))
    assert code == 0, err
    assert (tmp_path / "x.svg").read_text().lstrip().startswith("<?xml")


@pytest.mark.parametrize("name, models, missing", [
    ("control", "amm", "ancf"), ("control", "cms", "ancf"), ("control", "amm,cms", "ancf"),
    ("validation", "cms", "amm, ancf"), ("validation", "amm", "ancf"),
    ("validation", "ancf", "amm"), ("validation", "amm,cms", "ancf"),
    ("validation", "cms,ancf", "amm")])
def test_models_the_report_needs_checked_before_any_case(name, models, missing, tmp_path,
                                                         capsys, no_simulation):
    """Before: every case ran, then the report ended in a KeyError (exit 3)."""
    code, _, err = call(capsys, "run", name, "--coarse", "--models", models, "--quiet",
                        "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert_one_line(code, err, words=["--models", f"lack {missing}:", "report needs"])
    assert not (tmp_path / "rep").exists() and not (tmp_path / "c").exists()


@pytest.mark.parametrize("name, models", [("control", "ancf"), ("control", "cms,ancf"),
                                          ("validation", "ancf,amm"), ("paper", "cms")])
def test_subsets_with_the_report_models_pass(name, models, fake_run, tmp_path, capsys):
    code, _, err = call(capsys, "run", name, "--coarse", "--models", models, "--quiet",
                        "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert code == 0, err


@pytest.fixture
def cases_seen(monkeypatch):
    """run_cases replaced: the cases the CLI passed (an empty report comes back)."""
    seen = []

    def run_cases(cases, **kwargs):
        seen.append(list(cases))
        return study.RunReport(cases=[], results={})
    monkeypatch.setattr(study, "run_cases", run_cases)
    monkeypatch.setattr(study.Study, "report", lambda self, run, out, coarse=False: [])
    return seen


def _read_only_cache(monkeypatch, cache_dir):
    """The CLI's writability probe fails for ``cache_dir`` and below, as on a read-only
    mount (file modes do not stop root, so the probe itself is replaced)."""
    import flm_exu.cli as cli

    real = cli._writable

    def probe(folder, what="output folder", prefix=""):
        folder = Path(folder)
        if folder == cache_dir or cache_dir in folder.parents:
            raise cli.UsageError(f"{prefix}{what} {str(folder)!r} is not writable "
                                 "(Read-only file system)")
        return real(folder, what, prefix)
    monkeypatch.setattr(cli, "_writable", probe)


def test_read_only_cache_with_every_result_is_accepted(tmp_path, capsys, cases_seen,
                                                       monkeypatch):
    """Before: refused (exit 2) although nothing had to be computed."""
    cache_dir = tmp_path / "c"
    cases = study.load_study("paper").cases(coarse=True, models=["amm"])
    cache = study.ResultCache(cache_dir / "results")
    cache.folder.mkdir(parents=True)
    for case in cases:
        cache.path(case.key()).write_bytes(b"")       # the CLI looks only for the files
    _read_only_cache(monkeypatch, cache_dir)
    args = ["run", "paper", "--coarse", "--models", "amm", "--quiet",
            "--out", str(tmp_path / "rep"), "--cache", str(cache_dir)]
    code, _, err = call(capsys, *args)
    assert code == 0, err
    assert len(cases_seen) == 1 and len(cases_seen[0]) == len(cases)
    # --fresh computes everything, and one missing result is work: refused before running
    for extra, remove in ((["--fresh"], False), ([], True)):
        if remove:
            cache.path(cases[0].key()).unlink()
        code, _, err = call(capsys, *args, *extra)
        assert_one_line(code, err, words=["--cache", "not writable"])
        assert len(cases_seen) == 1


@pytest.mark.parametrize("args, option", [
    (["run", "paper", "--out", ""], "--out"),
    (["run", "paper", "--cache", ""], "--cache"),
    (["run", "paper", "--models", ""], "--models"),
    (["run", "paper", "--scheduler", ""], "--scheduler"),
    (["run", "paper", "--out", "  "], "--out"),
    (["simulate", "--model", "amm", "--plot", ""], "--plot"),
    (["simulate", "--model", "amm", "--save", ""], "--save"),
    (["simulate", "--model", ""], "--model"),
    (["simulate", "--model", "amm", "--preset", ""], "--preset"),
])
def test_empty_values_refused(args, option, tmp_path, capsys, monkeypatch, no_simulation):
    """Before: --out "" wrote into the current folder, --cache "" used the default, --plot ""
    and --save "" were ignored, --models "" meant all models."""
    monkeypatch.chdir(tmp_path)
    code, _, err = call(capsys, *args)
    assert_one_line(code, err, words=[option, "empty"])
    assert not list(tmp_path.iterdir())               # nothing written here


@pytest.mark.parametrize("models", [",", " , ", ",,"])
def test_models_without_a_name_refused(models, tmp_path, capsys, no_simulation):
    code, _, err = call(capsys, "run", "paper", "--models", models,
                        "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert_one_line(code, err, words=["--models", "no model named", "amm, cms, ancf"])


def test_repeated_models_run_once(tmp_path, capsys, cases_seen):
    """``--models amm,amm`` duplicated every case."""
    code, _, err = call(capsys, "run", "paper", "--coarse", "--models", "amm, amm,", "--quiet",
                        "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert code == 0, err
    # the same cases as --models amm (groups of the paper study share some cases: that the
    # runner computes once)
    once = study.load_study("paper").cases(coarse=True, models=["amm"])
    assert cases_seen[0] == once


@pytest.mark.parametrize("error", [ValueError("a bug"), TypeError("a bug"),
                                   KeyError("n_modes"), OverflowError("a bug")])
def test_a_bug_in_the_report_is_an_internal_error(error, tmp_path, capsys, monkeypatch,
                                                  cases_seen):
    """Before: a ValueError or TypeError raised in the report came out as bad input
    (exit 2); only the input checks, before the work, give exit 2."""
    def report(self, run, out, coarse=False):
        raise error
    monkeypatch.setattr(study.Study, "report", report)
    monkeypatch.delenv("FLM_EXU_DEBUG", raising=False)
    code, _, err = call(capsys, "run", "paper", "--models", "amm", "--quiet",
                        "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert_one_line(code, err, status=3, words=["internal error", type(error).__name__,
                                                  "FLM_EXU_DEBUG=1"])
    monkeypatch.setenv("FLM_EXU_DEBUG", "1")
    with pytest.raises(type(error)):
        main(["run", "paper", "--models", "amm", "--quiet", "--out", str(tmp_path / "rep"),
              "--cache", str(tmp_path / "c")])


def test_an_os_error_in_the_report_is_exit_3_without_blaming_a_bug(tmp_path, capsys,
                                                                   monkeypatch, cases_seen):
    def report(self, run, out, coarse=False):
        raise OSError(28, "No space left on device", str(out / "fig4.png"))
    monkeypatch.setattr(study.Study, "report", report)
    monkeypatch.delenv("FLM_EXU_DEBUG", raising=False)
    code, _, err = call(capsys, "run", "paper", "--models", "amm", "--quiet",
                        "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert_one_line(code, err, status=3, words=["No space left", "fig4.png", "FLM_EXU_DEBUG"])
    assert "internal error" not in err


def test_a_bug_after_the_simulation_is_an_internal_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(registry, "simulate", lambda *a, **k: _empty_failed_result("amm"))
    monkeypatch.setattr(SimulationResult, "save",
                        lambda self, path: (_ for _ in ()).throw(ValueError("a bug")))
    monkeypatch.delenv("FLM_EXU_DEBUG", raising=False)
    code, _, err = call(capsys, "simulate", "--model", "amm", "--save", str(tmp_path / "r"))
    assert_one_line(code, err, status=3, words=["internal error", "ValueError"])


@pytest.mark.parametrize("where", ["run_cases", "report"])
@pytest.mark.parametrize("signum, status, words", [
    (signal.SIGTERM, 143, "stopped by SIGTERM; finished cases are cached"),
    (signal.SIGINT, 130, "interrupted; finished cases are cached")])
def test_stopped_by_a_signal_exit_128_plus_signum(where, signum, status, words, tmp_path,
                                                  capsys, monkeypatch, cases_seen):
    """SIGTERM gave 130 in the run phase (as Ctrl-C) and in the report killed the process
    outright; now 128 + signum and one line in both."""
    def stop(*args, **kwargs):
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise study.StudyInterrupted(signum)
    if where == "run_cases":
        monkeypatch.setattr(study, "run_cases", stop)
    else:
        monkeypatch.setattr(study.Study, "report", lambda *a, **k: stop())
    code, _, err = call(capsys, "run", "paper", "--models", "amm", "--quiet",
                        "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert_one_line(code, err, status=status, words=[words])


def test_sigterm_during_the_report_raises_study_interrupted(tmp_path, capsys, monkeypatch,
                                                            cases_seen):
    """A real SIGTERM while the report runs: the CLI's handler turns it into
    StudyInterrupted (before, the default action killed the process mid-report)."""
    def report(self, run, out, coarse=False):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)                     # the handler raises at once
        raise AssertionError("SIGTERM was not raised")
    monkeypatch.setattr(study.Study, "report", report)
    previous = signal.getsignal(signal.SIGTERM)
    code, _, err = call(capsys, "run", "paper", "--models", "amm", "--quiet",
                        "--out", str(tmp_path / "rep"), "--cache", str(tmp_path / "c"))
    assert_one_line(code, err, status=143, words=["stopped by SIGTERM"])
    assert signal.getsignal(signal.SIGTERM) == previous      # restored afterwards


def test_run_help_says_what_jobs_does(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "number of cores" not in text
    assert "1 runs every case in this process" in text and "idle cores" in text
