"""Result files: atomic, shareable writes and checked loading.

Every damaged or foreign file must raise one exception type, ResultFileError, whose message
names the file and says what is wrong; nothing is ever unpickled.
"""

import json
import os
import pickle
import re
import stat

import numpy as np
import pytest

from flm_exu import BangBang, LinkParams, simulate
from flm_exu.results import (ResultFileError, SimulationResult, load_result_and_metadata,
                             save_npz_atomic)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A real (short, 2-mode AMM) result on disk, and its arrays as saved."""
    result = simulate("amm", LinkParams.from_preset("paper_table1"), BangBang(), 0.3,
                      {"n_modes": 2})
    path = result.save(tmp_path_factory.mktemp("res") / "run.npz")
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    return result, path, arrays


def _write(path, arrays):
    np.savez(path, **arrays)
    return path


def _meta(arrays):
    return json.loads(str(arrays["metadata"]))


def _with_meta(arrays, **changes):
    meta = {**_meta(arrays), **changes}
    return {**arrays, "metadata": np.array(json.dumps(meta))}


def test_round_trip_keeps_arrays_and_annotations(saved, tmp_path):
    result, path, _ = saved
    back = SimulationResult.load(path)
    for name in SimulationResult.SERIES:
        np.testing.assert_array_equal(getattr(back, name), getattr(result, name))
    np.testing.assert_array_equal(back.tip_position, result.tip_position)
    np.testing.assert_array_equal(back.extra["modal_coordinates"],
                                  result.extra["modal_coordinates"])
    assert back.params == result.params and back.success
    again, meta = load_result_and_metadata(result.save(tmp_path / "a.npz",
                                                       annotations={"case": {"x": 1}}))
    assert meta["annotations"] == {"case": {"x": 1}}


def _error(path):
    with pytest.raises(ResultFileError) as info:
        SimulationResult.load(path)
    message = str(info.value)
    assert str(path) in message, message       # the message names the file
    return message


def test_missing_empty_and_not_npz(tmp_path):
    assert "no such file" in _error(tmp_path / "nothing.npz")
    (tmp_path / "empty.npz").write_bytes(b"")
    assert "empty" in _error(tmp_path / "empty.npz")
    (tmp_path / "text.npz").write_text("hello, not a result")
    assert "not an .npz" in _error(tmp_path / "text.npz")
    np.save(tmp_path / "array.npy", np.arange(3.0))
    assert ".npy array" in _error(tmp_path / "array.npy")


def test_pickle_is_never_loaded(tmp_path):
    """A pickle planted as a result file is refused without being unpickled."""
    class Boom:
        def __reduce__(self):
            return (os.system, ("touch " + str(tmp_path / "PWNED"),))

    (tmp_path / "evil.npz").write_bytes(pickle.dumps(Boom()))
    assert "not an .npz" in _error(tmp_path / "evil.npz")
    # an npz whose entry is a pickled object array
    np.savez(tmp_path / "objects.npz", metadata=np.array([Boom()], dtype=object))
    _error(tmp_path / "objects.npz")
    assert not (tmp_path / "PWNED").exists()


def test_truncated_file(saved, tmp_path):
    _, path, _ = saved
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 30, 100):
        (tmp_path / "cut.npz").write_bytes(data[:cut])
        assert "truncated" in _error(tmp_path / "cut.npz")


def test_foreign_npz(saved, tmp_path):
    _, _, arrays = saved
    message = _error(_write(tmp_path / "foreign.npz", {"x": np.arange(3.0)}))
    assert "not a flm_exu result" in message and "'x'" in message
    message = _error(_write(tmp_path / "notjson.npz", {**arrays, "metadata": np.array("{")}))
    assert "not JSON" in message
    message = _error(_write(tmp_path / "extra.npz", {**arrays, "weights": np.zeros(3)}))
    assert "unexpected entries" in message and "weights" in message
    no_t = {k: v for k, v in arrays.items() if k != "hub_angle"}
    assert "missing arrays hub_angle" in _error(_write(tmp_path / "no_t.npz", no_t))


def test_wrong_format_version(saved, tmp_path):
    _, _, arrays = saved
    message = _error(_write(tmp_path / "v2.npz", _with_meta(arrays, format=2)))
    assert "format version 2" in message and "reads version 1" in message


def test_mismatched_lengths_and_shapes(saved, tmp_path):
    _, _, arrays = saved
    n = len(arrays["t"])
    cases = {
        "hub_angle": arrays["hub_angle"][:-1],                 # one sample short
        "tip_position": arrays["tip_position"][:, 0],          # (n,) instead of (n, 2)
        "energy.strain": np.zeros(n + 1),
        "extra.modal_coordinates": arrays["extra.modal_coordinates"][:-2],
    }
    for name, values in cases.items():
        message = _error(_write(tmp_path / f"bad_{name}.npz", {**arrays, name: values}))
        assert repr(name) in message and "shape" in message, message
    backwards = {**arrays, "t": arrays["t"][::-1].copy()}
    assert "increase strictly" in _error(_write(tmp_path / "backwards.npz", backwards))


def test_invalid_metadata_content(saved, tmp_path):
    _, _, arrays = saved
    params = {**_meta(arrays)["params"], "length": -1.0}
    message = _error(_write(tmp_path / "params.npz", _with_meta(arrays, params=params)))
    assert "invalid parameters" in message and "length" in message
    message = _error(_write(tmp_path / "success.npz", _with_meta(arrays, success="yes")))
    assert "'success'" in message


def test_saved_file_respects_umask(saved, tmp_path):
    """tempfile.mkstemp creates 0600; a shared cache needs what open() would give."""
    result, _, _ = saved
    old = os.umask(0o022)
    try:
        path = result.save(tmp_path / "shared.npz")
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
        os.umask(0o002)
        save_npz_atomic(tmp_path / "group.npz", {"x": np.zeros(2)})
        assert stat.S_IMODE((tmp_path / "group.npz").stat().st_mode) == 0o664
        os.umask(0o077)
        save_npz_atomic(tmp_path / "private.npz", {"x": np.zeros(2)})
        assert stat.S_IMODE((tmp_path / "private.npz").stat().st_mode) == 0o600
    finally:
        os.umask(old)
    assert not list(tmp_path.glob("*.tmp"))


# ------------------------------------------------------------------ file names
@pytest.mark.parametrize("name, written", [
    ("case_m0.05", "case_m0.05.npz"),     # was case_m0.npz: "05" taken for a suffix
    ("run.v2", "run.v2.npz"),             # was run.npz
    ("run", "run.npz"),
    ("run.npz", "run.npz"),
])
def test_save_appends_npz_and_load_finds_it(saved, tmp_path, name, written):
    result, _, _ = saved
    path = result.save(tmp_path / "sv" / name)
    assert path == tmp_path / "sv" / written and path.is_file()
    assert sorted(p.name for p in (tmp_path / "sv").iterdir()) == [written]
    back = SimulationResult.load(tmp_path / "sv" / name)     # the name given to save
    np.testing.assert_array_equal(back.hub_angle, result.hub_angle)


def test_two_payload_names_do_not_overwrite_each_other(saved, tmp_path):
    """The data loss: case_m0.05 and case_m0.2 both went to case_m0.npz."""
    result, _, _ = saved
    a = result.save(tmp_path / "case_m0.05")
    b = result.save(tmp_path / "case_m0.2")
    assert a != b and a.is_file() and b.is_file()


def test_load_prefers_what_save_wrote(saved, tmp_path):
    """``load("c")`` reads ``c.npz`` (what ``save("c")`` wrote) even beside a file ``c``."""
    result, _, _ = saved
    (tmp_path / "c").write_text("not a result")
    result.save(tmp_path / "c")
    assert SimulationResult.load(tmp_path / "c").success
    message = _error(tmp_path / "nothing")
    assert "no such file (nor nothing.npz)" in message


def test_save_refuses_a_folder(saved, tmp_path):
    result, _, _ = saved
    (tmp_path / "folder").mkdir()
    (tmp_path / "taken.npz").mkdir()
    for bad in (tmp_path / "folder", f"{tmp_path}/new/", tmp_path / "taken", ""):
        with pytest.raises(IsADirectoryError, match="folder"):
            result.save(bad)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder", "taken.npz"]
    assert not list((tmp_path / "folder").iterdir())


def test_dataframe_columns_keep_their_order_after_load(saved, tmp_path):
    """The extra histories' columns come back in the order they were saved (they came from
    a set: any order)."""
    result, _, _ = saved
    n = len(result.t)
    names = ["zeta", "alpha", "mu", "beta", "omega", "kappa", "delta"]
    extra = {name: np.full(n, float(i)) for i, name in enumerate(names)}
    shuffled = SimulationResult(**{**{f.name: getattr(result, f.name)
                                      for f in __import__("dataclasses").fields(result)},
                                   "extra": {**result.extra, **extra}})
    back = SimulationResult.load(shuffled.save(tmp_path / "order"))
    assert list(back.extra) == list(shuffled.extra)
    assert list(back.to_dataframe().columns) == list(shuffled.to_dataframe().columns)


def _crafted(saved, **entries):
    """The saved result's arrays with some entries replaced (metadata changes via _with_meta)."""
    return {**saved[2], **entries}


@pytest.mark.parametrize("make, words", [
    # raw bytes where the metadata text belongs (was AttributeError)
    (lambda a: _crafted(a, metadata=np.frombuffer(b"\x00\x01garbage", dtype=np.uint8)),
     "not a text"),
    (lambda a: _crafted(a, metadata=np.array("[" * 100_000)), "not a usable result"),  # Recursion
    (lambda a: _with_meta(a[2], params={**_meta(a[2])["params"], "length": 10**400}),
     "not a usable result|invalid parameters"),                                    # Overflow
])
def test_crafted_metadata_is_a_result_file_error(saved, tmp_path, make, words):
    """What a crafted file holds is ResultFileError (a cache recomputes it), never an internal
    error that ends a study."""
    assert re.search(words, _error(_write(tmp_path / "c.npz", make(saved))))


@pytest.mark.parametrize("name, values, words", [
    ("hub_angle", lambda v: np.full_like(v, np.nan), "non-finite"),
    ("energy.kinetic", lambda v: np.full_like(v, np.inf), "non-finite"),
    ("t", lambda v: np.ones(v.shape, dtype=bool), "not numeric"),
    ("energy.input_work", lambda v: 10 * v + 1.0, "energy residual .* exceeds its own"),
    ("tip_deflection", lambda v: v + 0.5, "tip deflection .* exceeds its own max_deflection"),
])
def test_a_loaded_result_passes_the_contract_of_a_computed_one(saved, tmp_path, name, values,
                                                               words):
    """A result file with its case's own metadata but impossible content (NaN angles, infinite
    energies, a boolean time, a broken energy balance, a deflection beyond the model's own
    limit) loaded as success=True and went into a report."""
    arrays = _crafted(saved, **{name: values(saved[2][name])})
    assert re.search(words, _error(_write(tmp_path / "c.npz", arrays)))


def test_a_decompression_bomb_is_refused_before_it_is_read(saved, tmp_path):
    """1 GB of zeros in an extra history of valid shape compresses to ~1 MB and was loaded;
    96 MB of them (beyond the 64 MiB a file may inflate to at any ratio) show the rule."""
    n = saved[2]["t"].shape[0]
    arrays = _crafted(saved, **{"extra.bomb": np.zeros((n, (96 << 20) // (8 * n)))})
    path = tmp_path / "bomb.npz"
    np.savez_compressed(path, **arrays)
    assert path.stat().st_size < 5 << 20
    assert "ratio" in _error(path)


def _zip_with_duplicate(arrays, tmp_path):
    import zipfile

    path = tmp_path / "dup.npz"
    _write(path, arrays)
    with zipfile.ZipFile(path, "a") as archive, pytest.warns(UserWarning):
        archive.writestr("hub_angle.npy", archive.read("hub_angle.npy"))   # a second copy
    return path


@pytest.mark.parametrize("craft, words", [
    (lambda a, d: _write(d / "c.npz", {**a, "t": a["t"] + 10.0}), "start at 0"),
    (lambda a, d: _write(d / "c.npz", {**a, "t": np.zeros_like(a["t"])}), "increase strictly"),
    (lambda a, d: _write(d / "c.npz", {**a, "hub_angle": a["hub_angle"].astype(np.float16)}),
     "dtype float16"),
    (lambda a, d: _write(d / "c.npz", {**a, "hub_angle": (a["hub_angle"] * 0).astype(np.int8)}),
     "dtype int8"),                                  # upcast 8x in memory
    (lambda a, d: _write(d / "c.npz", {**a, "hub_angle": a["hub_angle"].astype(">f8")}),
     "dtype >f8"),
    (lambda a, d: _write(d / "c.npz", _with_meta(a, wall_time=float("nan"))), "wall_time"),
    (lambda a, d: _write(d / "c.npz", _with_meta(a, wall_time=-1e300)), "wall_time"),
    (lambda a, d: _write(d / "c.npz", {**a, "metadata": np.array(
        str(a["metadata"]).replace('"success": true', '"success": false, "success": true'))}),
     "twice"),
    (_zip_with_duplicate, "more than once"),
])
def test_a_crafted_file_that_looked_good_is_refused(saved, tmp_path, craft, words):
    """Each of these loaded as a good result and went into a study's report (an
    adversarial tester's list): time not from rest, a frozen clock, narrow or foreign dtypes,
    a wall time that is not a duration, a key or an entry given twice."""
    assert re.search(words, _error(craft(saved[2], tmp_path)))


def test_a_fifo_or_odd_path_is_refused_without_hanging(tmp_path):
    fifo = tmp_path / "r.npz"
    os.mkfifo(fifo)
    assert "not a regular file" in _error(fifo)       # was a read blocked for ever
    for odd in ("a" * 5000, "x\0y", b"run.npz"):
        with pytest.raises(ResultFileError):
            SimulationResult.load(odd)
