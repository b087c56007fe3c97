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


def test_a_killed_writer_leaves_nothing_a_later_run_keeps(tmp_path):
    """kill -9 during a cache write left *.tmp files (0 and 8191 bytes) that no run removed.
    A writer's temporary file names its process: the next writer to the folder removes those
    of dead processes; files it did not name (someone's thesis.tex.tmp) are never touched."""
    import time

    from flm_exu._files import atomic_file, remove_stale_temporaries

    child = subprocess.run(
        [sys.executable, "-c", "import os, sys\nfrom flm_exu._files import atomic_file\n"
         f"cm = atomic_file({str(tmp_path / 'r.npz')!r})\nfh = cm.__enter__()\n"
         "fh.write(b'x' * 8191); fh.flush()\nos._exit(9)   # killed mid-write"],
        capture_output=True, text=True, timeout=60)
    assert child.returncode == 9, child.stderr
    left = list(tmp_path.glob("*.tmp"))
    assert len(left) == 1 and left[0].stat().st_size == 8191
    theirs = tmp_path / "thesis.tex.tmp"          # not ours, however old
    theirs.write_bytes(b"chapter 1")
    os.utime(theirs, (time.time() - 10 * 3600,) * 2)
    with atomic_file(tmp_path / "live.npz") as fh:   # the next writer cleans up
        fh.write(b"y")
        assert not left[0].exists() and theirs.exists()
        live = [p for p in tmp_path.glob("live.npz.*.tmp")]
        assert len(live) == 1                        # a live writer's file is never removed
        assert remove_stale_temporaries(tmp_path, now=time.time() + 7200) == 0
    assert (tmp_path / "live.npz").read_bytes() == b"y"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["live.npz", "thesis.tex.tmp"]


def test_a_failed_write_leaves_the_old_file_whole(tmp_path):
    from flm_exu._files import atomic_file

    target = tmp_path / "f.csv"
    target.write_text("old,whole\n")
    with pytest.raises(OSError, match="No space"):
        with atomic_file(target) as fh:
            fh.write(b"new,half")
            raise OSError(28, "No space left on device")     # ENOSPC mid-write
    assert target.read_text() == "old,whole\n" and list(tmp_path.glob("*.tmp")) == []


def test_a_link_swapped_in_under_the_temporary_name_is_not_followed(tmp_path):
    """In a folder others may write to, the temporary's name was reopened after the frames
    were rendered: a link swapped in meanwhile got the GIF written through it, and the link
    itself was renamed into place. Now every byte goes through the descriptor that created
    the file, and the rename refuses a name that no longer holds it."""
    from flm_exu._files import atomic_file

    victim = tmp_path / "victim"
    victim.write_bytes(b"precious")
    target = tmp_path / "a.gif"
    with pytest.raises(OSError, match="was replaced while it was written"):
        with atomic_file(target) as fh:
            (tmp,) = tmp_path.glob("a.gif.*.tmp")
            tmp.unlink()
            tmp.symlink_to(victim)                  # the attacker's swap
            fh.write(b"GIF89a...")
    assert victim.read_bytes() == b"precious" and not target.exists()
    assert tmp.is_symlink()                          # theirs: left alone


@pytest.fixture(scope="module")
def short_run():
    from flm_exu import BangBang, LinkParams, simulate

    return simulate("amm", LinkParams.from_preset("paper_table1"), BangBang(), 0.1)


@pytest.mark.parametrize("where, error", [
    ("missing/x.gif", FileNotFoundError),       # was created silently
    ("/dev/full/x.gif", FileNotFoundError),     # was FileExistsError after rendering
    ("folder.gif", IsADirectoryError),
    ("x.avi", ValueError),
])
def test_animate_checks_its_path_before_drawing_a_frame(short_run, tmp_path, monkeypatch,
                                                        where, error):
    """r.animate checked its path only after rendering every frame (7-11 s, then an OSError
    from PIL) and created missing parent folders silently."""
    import flm_exu.figures as figures

    (tmp_path / "folder.gif").mkdir()
    monkeypatch.setattr(figures.LinkAnimation, "_images",
                        lambda self: pytest.fail("a frame was drawn before the path check"))
    path = where if where.startswith("/") else tmp_path / where
    with pytest.raises(error):
        short_run.animate(path, max_frames=2, dpi=20)
    assert not (tmp_path / "missing").exists()


@pytest.fixture
def full_disk(tmp_path):
    """A 16 KiB tmpfs (as root), else None: a real full file system, not a mocked error."""
    mount = tmp_path / "small"
    mount.mkdir()
    if os.geteuid() != 0:
        yield None
        return
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(mount)],
                          capture_output=True)
    if done.returncode:
        yield None
        return
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


@pytest.mark.parametrize("suffix", [".gif", ".html"])
def test_an_animation_on_a_full_disk_leaves_no_truncated_file(short_run, full_disk, suffix):
    if full_disk is None:
        pytest.skip("needs root to mount a small tmpfs")
    (full_disk / "before").write_bytes(b"x" * 1024)
    with pytest.raises(OSError):
        short_run.animate(full_disk / f"x{suffix}", max_frames=60, dpi=100)
    assert sorted(p.name for p in full_disk.iterdir()) == ["before"]   # nothing half-written


def test_a_plot_on_a_full_disk_says_so_and_leaves_no_truncated_file(short_run, full_disk):
    """r.plot("y.pdf") on a full disk left a truncated PDF, and its error ('Error -2 while
    flushing: inconsistent stream state') hid the cause."""
    if full_disk is None:
        pytest.skip("needs root to mount a small tmpfs")
    (full_disk / "before").write_bytes(b"x" * 1024)
    for name in ("y.pdf", "y.png"):
        with pytest.raises(OSError, match="No space left"):
            short_run.plot(full_disk / name)
    assert sorted(p.name for p in full_disk.iterdir()) == ["before"]


def test_text_and_csv_are_written_whole(tmp_path, full_disk):
    import pandas as pd

    from flm_exu._files import write_csv, write_text

    frame = pd.DataFrame({"a": range(2000), "b": [0.5] * 2000})
    assert write_csv(frame, tmp_path / "f.csv", index=False).read_text() == \
        frame.to_csv(index=False)
    if full_disk is None:
        pytest.skip("needs root to mount a small tmpfs")
    with pytest.raises(OSError, match="No space left"):
        write_csv(frame, full_disk / "f.csv", index=False)
    with pytest.raises(OSError, match="No space left"):
        write_text(full_disk / "R.md", "x" * 40_000)
    assert list(full_disk.iterdir()) == []


def test_a_crafted_cache_file_is_recomputed_not_believed(tmp_path):
    """A cached result with its case's own metadata and hub_angle all NaN loaded as
    success=True and went into a report; raw-byte metadata ended the study (exit 3). Both are
    now cache misses: recomputed, with a note naming the file."""
    import json

    import numpy as np

    from flm_exu import BangBang, LinkParams
    from flm_exu.study import Case, ResultCache, run_cases

    p = LinkParams.from_preset("paper_table1")
    cases = [Case("amm", p.replace(payload_mass=m), BangBang(), 0.3, {"n_modes": 2})
             for m in (0.0, 0.01)]
    cache = ResultCache(tmp_path / "results")
    first = run_cases(cases, jobs=1, cache=cache, progress=False)
    assert len(first.computed) == 2
    paths = [cache.path(c.key()) for c in cases]
    with np.load(paths[0], allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    np.savez(paths[0], **{**arrays, "hub_angle": np.full_like(arrays["hub_angle"], np.nan)})
    with np.load(paths[1], allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    np.savez(paths[1], **{**arrays, "metadata": np.frombuffer(b"\x00raw", dtype=np.uint8)})
    again = run_cases(cases, jobs=1, cache=cache, progress=False)
    assert len(again.computed) == 2 and not again.cached and not again.failures
    assert len([n for n in again.notes if "recomputed" in n]) == 2, again.notes
    for case in cases:
        np.testing.assert_array_equal(again.result(case).hub_angle,
                                      first.result(case).hub_angle)
    json.dumps(again.notes)     # plain text


def test_fifos_and_giant_files_never_hang_or_eat_memory(tmp_path, monkeypatch, capsys):
    """A FIFO at a CMS basis's cache name hung `simulate --model cms` for ever; a 1 GB preset
    took 2 GB to parse; a torque-table cell over the csv module's limit was an internal
    error."""
    import warnings

    from flm_exu import BangBang, LinkParams, simulate
    from flm_exu.cli import main
    from flm_exu.models.cms import CMSSettings, cache_path

    monkeypatch.setenv("FLM_EXU_CACHE", str(tmp_path / "cache"))
    p = LinkParams.from_preset("paper_table1").replace(length=0.5)
    settings = CMSSettings(mesh_size=0.025)
    path = cache_path(p, settings)
    path.parent.mkdir(parents=True)
    os.mkfifo(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = simulate("cms", p, BangBang(), 0.01, settings)     # rebuilt, not blocked
    assert r.success and path.is_file()
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:
        fh.truncate((1 << 20) + 1)
    with pytest.raises(ValueError, match="more than a parameter file holds"):
        LinkParams.from_preset(big)
    table = tmp_path / "u.csv"
    table.write_text("0," + "1" * 200_000 + "\n1,0\n")
    assert main(["simulate", "--model", "amm", "--drive", "table", "--torque-file",
                 str(table)]) == 2
    assert "not a CSV table" in capsys.readouterr().err


def test_odd_cache_locations_are_said(monkeypatch):
    """FLM_EXU_CACHE='~nouser/x' was an internal error; HOME='' cached under /.cache."""
    from flm_exu.study import default_cache_dir

    monkeypatch.setenv("FLM_EXU_CACHE", "~nosuchuser_flm/x")
    with pytest.raises(ValueError, match="FLM_EXU_CACHE"):
        default_cache_dir()
    monkeypatch.setenv("FLM_EXU_CACHE", "  ")        # blank: unset
    monkeypatch.setenv("HOME", "")
    with pytest.raises(ValueError, match="set \\$FLM_EXU_CACHE"):
        default_cache_dir()


def test_a_cached_success_that_stops_short_is_recomputed(tmp_path):
    """A result cut at 0.15 of its 0.3 s but saying success=True was used as the case."""
    import numpy as np

    from flm_exu import BangBang, LinkParams
    from flm_exu.study import Case, ResultCache, run_cases

    case = Case("amm", LinkParams.from_preset("paper_table1"), BangBang(), 0.3, {"n_modes": 2})
    cache = ResultCache(tmp_path / "results")
    run_cases([case], jobs=1, cache=cache, progress=False)
    path = cache.path(case.key())
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    n = len(arrays["t"]) // 2
    cut = {k: (v[:n] if v.ndim and v.shape[0] == len(arrays["t"]) else v)
           for k, v in arrays.items()}
    np.savez(path, **cut)
    again = run_cases([case], jobs=1, cache=cache, progress=False)
    assert again.computed and any("says success but ends at t = 0.149 s" in note
                                  for note in again.notes)
    assert again.result(case).t[-1] == 0.3


def test_a_folder_at_a_report_name_is_refused_before_the_work(tmp_path, capsys):
    """A folder planted at REPORT.md (or the timings file, or the failure log) failed the
    study with exit 3 after every case had run."""
    from flm_exu.cli import main

    for name in ("REPORT.md", "timings_paper.csv", "failures_paper.log"):
        out = tmp_path / name.replace(".", "_")
        (out / name).mkdir(parents=True)
        assert main(["run", "paper", "--coarse", "--models", "amm", "--quiet", "--out",
                     str(out), "--cache", str(tmp_path / "c")]) == 2
        assert f"{name} there is a folder" in capsys.readouterr().err
    assert not (tmp_path / "c" / "results").exists() or \
        not any((tmp_path / "c" / "results").glob("*.npz"))      # nothing was computed


def test_a_bomb_in_a_cms_basis_file_is_refused_before_it_is_read(tmp_path, monkeypatch):
    """A 1.5 GB member appended to a 2 MB basis file took 3 GB of memory before the rebuild;
    the basis cache checks the zip directory first (as result files do), warns and rebuilds."""
    import zipfile

    from flm_exu import LinkParams
    from flm_exu.models.cms import CacheWarning, CMSSettings, cache_path, mode_basis

    monkeypatch.setenv("FLM_EXU_CACHE", str(tmp_path / "cache"))
    p = LinkParams.from_preset("paper_table1").replace(length=0.5)
    settings = CMSSettings(mesh_size=0.025)
    first = mode_basis(p, settings)
    path = cache_path(p, settings)
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("bomb.npy", bytes(64 << 20))      # 64 MiB of zeros, ~64 KB on disk
    with pytest.warns(CacheWarning, match="ratio"):
        again = mode_basis(p, settings)
    assert again.source == "built"
    assert again.clamped_frequencies[0] == pytest.approx(first.clamped_frequencies[0], rel=1e-12)
