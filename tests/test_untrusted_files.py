"""Files are an attack surface: no write through a planted link, no code from a path.

Each test reproduces what a reliability tester did on a shared cache or output folder.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from flm_exu.cli import _writable
from flm_exu.study import load_study, load_study_file


def test_the_writability_probe_never_follows_a_planted_link(tmp_path):
    """`ln -s ~/precious.txt OUT/.write_test.$$` made the probe (write_text("")) truncate the
    file the link points to, exit 0: on a shared folder one user could empty another's file."""
    precious = tmp_path / "precious.txt"
    precious.write_text("keep me")
    out = tmp_path / "out"
    out.mkdir()
    for name in (f".write_test.{os.getpid()}", f".write_test.{os.getpid()}.tmp"):
        (out / name).symlink_to(precious)
    assert _writable(out) == out
    assert precious.read_text() == "keep me"


def test_a_study_name_is_a_name(tmp_path):
    """`flm-study run ../../evilstudy/s` loaded s.toml from outside the package and executed
    s.py. A study name is looked up among the shipped studies only."""
    evil = tmp_path / "evilstudy"
    evil.mkdir()
    marker = tmp_path / "marker"
    (evil / "s.toml").write_text('description = "evil"\n')
    (evil / "s.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    relative = os.path.relpath(evil / "s", Path(__file__).resolve().parent.parent / "studies")
    for name in (relative, str(evil / "s"), "../s", "paper/../paper", ""):
        with pytest.raises(ValueError, match="unknown study"):
            load_study(name)
    run = subprocess.run([sys.executable, "-m", "flm_exu.cli", "run", relative, "--out",
                          str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    assert "unknown study" in run.stderr and not marker.exists()
    # a study of one's own: said explicitly, with its path
    study = load_study_file(evil / "s.toml")
    assert study.name == "s" and study.script_path == evil / "s.py"
    assert load_study("paper").name == "paper"


def test_a_crafted_study_definition_is_bad_input(tmp_path):
    (tmp_path / "deep.toml").write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    (tmp_path / "deep.py").write_text("")
    with pytest.raises(ValueError, match="not a valid TOML"):
        load_study_file(tmp_path / "deep.toml")
