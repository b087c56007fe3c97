"""The flm-study command line: each command and each bad-input case."""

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
                 "--setting", "n_modes=3"])
    assert code == 0
    out = capsys.readouterr().out
    assert "final hub angle" in out and plot.stat().st_size > 1000
    assert (tmp_path / "run.npz").is_file()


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
