"""Atomic writes: all or nothing, one writer per destination, temporaries of dead writers removed; and the
pool's workers do not outlive a killed parent."""

import os
import signal
import subprocess
import sys
import time

import pytest

from perception.atomic import DestinationBusyError, atomic_path, check_writable, write_text_atomic

HOLD = """
import sys, time
from perception.atomic import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.write_text("half")
    print(tmp, flush=True)
    time.sleep(60)
"""


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_a_failed_write_leaves_the_old_file_and_no_litter(tmp_path):
    out = tmp_path / "r.json"
    write_text_atomic(out, lambda fh: fh.write("old"))
    with pytest.raises(RuntimeError):
        write_text_atomic(out, lambda fh: (fh.write("new"), (_ for _ in ()).throw(RuntimeError("boom"))))
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_a_second_writer_is_refused_and_a_killed_writers_temporary_is_removed(tmp_path):
    out = tmp_path / "bank.h5"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True,
                              cwd=os.getcwd())
    try:
        tmp = holder.stdout.readline().strip()
        assert tmp and os.path.exists(tmp)
        with pytest.raises(DestinationBusyError, match="another process is writing it now"):
            write_text_atomic(out, lambda fh: fh.write("mine"))
        assert not out.exists()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert os.path.exists(tmp)  # a kill -9 leaves its temporary behind...
    write_text_atomic(out, lambda fh: fh.write("mine"))  # ...and the next write of the destination removes it
    assert out.read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["bank.h5"]


def test_temporaries_of_live_writers_and_other_files_are_kept(tmp_path):
    live = subprocess.Popen(["sleep", "30"])
    try:
        keep = [tmp_path / f".x.json.{live.pid}.abc.tmp", tmp_path / ".y.json.1.abc.tmp", tmp_path / "x.json.tmp"]
        stale = tmp_path / f".x.json.{_dead_pid()}.abc.tmp"
        for p in (*keep, stale):
            p.write_text("")
        write_text_atomic(tmp_path / "x.json", lambda fh: fh.write("{}"))
        assert all(p.exists() for p in keep) and not stale.exists()
    finally:
        live.kill()
        live.wait()


def test_check_writable(tmp_path):
    with pytest.raises(ValueError, match="is a directory"):
        check_writable(tmp_path, "--out")
    assert check_writable(tmp_path / "a" / "b.json") == tmp_path / "a" / "b.json"
    assert list((tmp_path / "a").iterdir()) == []  # the probe is gone
    with pytest.raises(ValueError, match="--out /proc/none/x: cannot write there"):
        check_writable("/proc/none/x", "--out")


def test_with_atomic_path_a_destination_is_written_once_per_block(tmp_path):
    out = tmp_path / "f.bin"
    with atomic_path(out) as tmp:
        tmp.write_bytes(b"abc")
        with pytest.raises(DestinationBusyError):
            with atomic_path(out):
                pass
    assert out.read_bytes() == b"abc"


POOL = """
import os, sys, time
from precrash_env.pool import ordered_map

def slow(i):
    print(os.getpid(), flush=True)
    time.sleep(60)
    return i

if __name__ == "__main__":
    list(ordered_map(slow, range(4), 2))
"""


def test_pool_workers_exit_when_the_parent_is_killed(tmp_path):
    script = tmp_path / "pool_job.py"
    script.write_text(POOL)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, cwd=os.getcwd(),
                              env={**os.environ, "PYTHONPATH": os.getcwd()})
    workers = {int(parent.stdout.readline()), int(parent.stdout.readline())}
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(_running(p) for p in workers):
        time.sleep(0.2)
    assert not any(_running(p) for p in workers)


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ")[-1][0] != "Z"
    except FileNotFoundError:
        return False
