"""Atomic file writes, the one home of the package's writers: a reader sees the old file or the whole
new one, never a part, and an interrupted write leaves no file behind."""

from __future__ import annotations

import contextlib
import glob
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TextIO

try:
    import fcntl
except ImportError:  # not on this platform
    fcntl = None  # type: ignore[assignment]

__all__ = ["DestinationBusyError", "atomic_path", "check_writable", "new_file_mode", "write_text_atomic"]


def new_file_mode() -> int:
    """The permissions `open` gives a new file (0o666 less the umask): a temporary file of `tempfile.mkstemp`
    has 0o600, which the atomic writers would otherwise leave on their results. The umask comes from /proc
    (os.umask reads it only by changing it, for every thread at once); 0o022 where /proc has none."""
    try:
        with open("/proc/self/status") as fh:
            umask = next((int(line.split()[1], 8) for line in fh if line.startswith("Umask:")), 0o022)
    except OSError:
        umask = 0o022
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside `path` to write a file of any kind (HDF5, zip, text); when the block
    ends normally the file is given `new_file_mode`'s permissions, fsynced and moved onto `path` (a reader
    sees the old file or the whole new one, never a part); on any exception it is removed and `path` is
    left as it was. Missing parent directories are created. One process writes a destination at a time
    (another gets `DestinationBusyError` at once), and temporaries left by dead writers of the same
    destination are removed. Every writer of the package goes through it: datasets, checkpoints, banks,
    policies, plots, results."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _writer_lock(path):
        _remove_stale_temporaries(path)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
        tmp = Path(name)
        try:
            yield tmp
            os.chmod(tmp, new_file_mode())
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        if os.name == "posix":  # make the rename itself durable
            dir_fd = os.open(path.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)


class DestinationBusyError(ValueError):
    """Another process is writing the same destination now."""


@contextlib.contextmanager
def _writer_lock(path: Path) -> Iterator[None]:
    """One writer per destination: an exclusive flock on `.<name>.lock` beside it, refused at once (not
    waited for) when another process holds it; the lock file is removed when the write ends."""
    if fcntl is None:  # no flock on this platform: no lock
        yield
        return
    lock = path.parent / f".{path.name}.lock"
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise DestinationBusyError(f"{path}: another process is writing it now; wait for it to finish or "
                                       f"choose another destination") from None
        try:  # the writer before us may have removed the file we locked: then lock the new one
            if os.stat(lock).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)  # while held, so a writer that opened it meanwhile tries again
        os.close(fd)


def _remove_stale_temporaries(path: Path) -> None:
    """Temporaries of `path` whose writer process is gone (killed with -9, or its machine went down)."""
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        pid = tmp.name[len(path.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            tmp.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def write_text_atomic(path: str | os.PathLike[str], write: Callable[[TextIO], object]) -> Path:
    """Call write(file) on a temporary text file beside `path` and move it onto `path` (`atomic_path`);
    returns the path (JSON and CSV results, rule files, run metadata)."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            write(fh)
    return Path(path)


def check_writable(path: str | os.PathLike[str], name: str = "path") -> Path:
    """Refuse now what the atomic write of `path` would refuse at the end of a long job: a directory, or a
    place where no file can be made (ValueError naming `name`). Creates missing parent directories, as the
    write would, and a probe file beside `path` that is removed at once; `path` itself is not touched."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{name} {path} is a directory; give a file path")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(prefix=f".{path.name}.", suffix=".probe", dir=path.parent):
            pass
    except OSError as err:
        raise ValueError(f"{name} {path}: cannot write there ({err.strerror or err})") from None
    return path
