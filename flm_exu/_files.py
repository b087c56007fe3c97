"""Files written whole: a temporary file in the same folder, then a rename.

A reader never sees a half-written file, a full disk or a kill leaves the old file (or none)
in place, and a temporary file left by a killed writer is removed by the next process that
writes to the same folder (its name holds the writer's process id).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import socket
import tempfile
import time
import zipfile
from pathlib import Path

__all__ = ["default_cache_dir", "CACHE_ENV", "check_npz_sizes", "atomic_file", "atomic_path",
           "write_bytes", "write_text", "write_csv", "remove_stale_temporaries",
           "TEMPORARY_SUFFIX"]

TEMPORARY_SUFFIX = ".tmp"
#: a temporary of another machine's writer is removed once it is this old [s] (this machine's
#: as soon as its writer is gone)
STALE_AFTER = 3600.0
_TEMPORARY = re.compile(r".*\.pid(\d+)@([A-Za-z0-9_-]*)\.[^.]*\.tmp")


def _host() -> str:
    """This machine's name as it appears in temporary names (a shared folder may be written
    from several machines, whose process ids say nothing here)."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname())[:40]


CACHE_ENV = "FLM_EXU_CACHE"


def default_cache_dir() -> Path:
    """The folder of every cache (results, CMS bases): ``$FLM_EXU_CACHE`` (``~`` expanded)
    if set and not blank, else ``~/.cache/flm_exu``.

    Raises
    ------
    ValueError
        When ``$FLM_EXU_CACHE`` names an unknown user's home (``~nouser/x``), or when it is
        unset and there is no usable home folder (``HOME`` empty or relative): the message
        says what to set, rather than caching in ``/.cache`` or the current folder.
    """
    env = os.environ.get(CACHE_ENV, "").strip()
    if env:
        try:
            return Path(env).expanduser()
        except RuntimeError as exc:       # ~nouser: no such user
            raise ValueError(f"${CACHE_ENV} = {env!r}: {exc}; give a folder path") from None
    home = os.environ.get("HOME")
    try:
        folder = Path.home() if home is None else Path(home)
    except (RuntimeError, KeyError):
        folder = Path("")
    if not folder.is_absolute():
        raise ValueError(f"no home folder to cache in (HOME = {home!r}); set ${CACHE_ENV} "
                         f"to a folder")
    return folder / ".cache" / "flm_exu"


def check_npz_sizes(path: str | os.PathLike, *, max_bytes: int, small_bytes: int,
                    max_ratio: float = 50.0) -> None:
    """Refuse an ``.npz`` before anything in it is decompressed: ValueError if it holds an
    entry twice (a reader takes one of them: which one, it does not say), or its entries would
    inflate to more than ``max_bytes``, or, beyond ``small_bytes``, by more than ``max_ratio``
    times its size on disk (float histories compress about 1.1-3x, zeros about 1000x: a
    "zip bomb")."""
    size = max(os.stat(path).st_size, 1)
    with zipfile.ZipFile(path) as archive:
        infos = archive.infolist()
    names = [info.filename for info in infos]
    total = sum(info.file_size for info in infos)
    if len(set(names)) != len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"holds the entries {twice} more than once: not a file this "
                         f"package wrote")
    if total > max_bytes:
        raise ValueError(f"its arrays would take {total / 2**30:.3g} GiB, beyond the "
                         f"{max_bytes / 2**30:g} GiB such a file may hold")
    if total > small_bytes and total > max_ratio * size:
        raise ValueError(f"its arrays would take {total / 2**20:.4g} MiB from "
                         f"{size / 2**20:.3g} MiB on disk (ratio {total / size:.0f}, beyond "
                         f"{max_ratio:g}): not a file this package wrote")


def _umask() -> int:
    """The process's umask (read from /proc where possible: setting it to read it back is a
    race with other threads creating files)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike):
    """Yield a binary file object open on a new temporary file beside ``path``; on success
    it is renamed to ``path``.

    Everything is written through the descriptor that created the file (O_EXCL, never by
    its name again), and the rename happens only if the name still holds that same file: in
    a folder others can write to, a link swapped in under the temporary's name is neither
    written through nor moved into place. The file gets the permissions an ordinary
    ``open()`` gives (0o666 less the umask, not mkstemp's 0o600). On any error, a full disk
    or an interrupt the temporary file is removed and ``path`` keeps what it held.
    """
    path = Path(path)
    _clean_once(path.parent)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{path.name}.pid{os.getpid()}@{_host()}.",
                               suffix=TEMPORARY_SUFFIX)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())     # a full disk shows here, not after the rename
            mine = os.fstat(fh.fileno())
        now = os.lstat(tmp)
        if (now.st_ino, now.st_dev) != (mine.st_ino, mine.st_dev):
            raise OSError(errno.EEXIST, f"the temporary file {tmp} was replaced while it was "
                                        f"written (another user in this folder?); {path} was "
                                        f"not written")
        os.replace(tmp, path)
    except OSError as exc:
        _unlink_own(tmp)
        if exc.filename is None and path.name not in str(exc):
            # say which file could not be written (a full disk named none)
            raise OSError(exc.errno, f"{exc.strerror or exc}: writing {path}") from exc
        raise
    except BaseException:
        _unlink_own(tmp)
        raise


def _unlink_own(tmp: str) -> None:
    """Remove our temporary file (not a link someone put under its name: that is theirs)."""
    try:
        if not os.path.islink(tmp):
            os.unlink(tmp)
    except OSError:
        pass


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """For writers that need a file name (ffmpeg): yield a path in a new private folder
    (mode 0o700: no other user can put anything there), whose bytes are then written to
    ``path`` whole by :func:`atomic_file`."""
    path = Path(path)
    with tempfile.TemporaryDirectory(prefix=".flm_exu_private.") as private:
        inner = Path(private) / path.name
        yield inner
        data = inner.read_bytes()
    write_bytes(path, data)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # another user's process: alive
        return True
    return True


_CLEANED: set = set()       # folders this process has cleaned (the first write to each)


def _clean_once(folder: Path) -> None:
    """:func:`remove_stale_temporaries` at this process's first write to ``folder`` (a study
    writes hundreds of results into one folder: one scan is enough)."""
    key = (os.getpid(), os.path.abspath(folder))    # a forked child scans for itself
    if key not in _CLEANED:
        _CLEANED.add(key)
        remove_stale_temporaries(folder)


def remove_stale_temporaries(folder: str | os.PathLike, now: float | None = None) -> int:
    """Remove the temporary files that killed writers left in ``folder``; return how many.

    Only names that :func:`atomic_file` makes are considered (``NAME.pidPID@HOST.x.tmp``):
    one of this machine whose process is gone is removed at once, another machine's once it
    is :data:`STALE_AFTER` seconds old; any other file, ``*.tmp`` or not, is never touched.
    Errors (a file another process removes first, a read-only folder) are ignored.
    """
    now = time.time() if now is None else now
    removed = 0
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    for entry in entries:
        if not entry.name.endswith(TEMPORARY_SUFFIX):
            continue
        try:
            if not entry.is_file(follow_symlinks=False):
                continue
            match = _TEMPORARY.fullmatch(entry.name)
            if match is None:
                continue             # not ours: never removed, whatever its age
            if match.group(2) == _host():
                pid = int(match.group(1))
                stale = pid != os.getpid() and not _alive(pid)
            else:        # another machine's: only once clearly abandoned
                stale = now - entry.stat(follow_symlinks=False).st_mtime > STALE_AFTER
            if stale:
                os.unlink(entry.path)
                removed += 1
        except OSError:
            continue
    return removed


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` whole (:func:`atomic_file`); returns the path. On a full
    disk the OSError (ENOSPC, naming the file) is the one raised, and ``path`` keeps what it
    held."""
    path = Path(path)
    with atomic_file(path) as fh:
        fh.write(data)
    return path


def write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """:func:`write_bytes` of ``text`` encoded (UTF-8 by default)."""
    return write_bytes(path, text.encode(encoding))


def write_csv(frame, path: str | os.PathLike, **kwargs) -> Path:
    """``frame.to_csv(path, **kwargs)`` written whole (a kill or a full disk mid-row left a
    CSV cut in the middle of a line)."""
    return write_text(path, frame.to_csv(**kwargs))
