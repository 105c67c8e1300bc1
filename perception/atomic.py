"""Atomic file writes, the one home of the package's writers: a reader sees the old file or the whole
new one, never a part, and an interrupted write leaves no file behind."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TextIO

__all__ = ["atomic_path", "check_writable", "new_file_mode", "write_text_atomic"]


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
    left as it was. Missing parent directories are created. Every writer of the package goes through it:
    datasets, checkpoints, banks, policies, plots, results."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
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
