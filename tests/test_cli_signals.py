"""A `precrash record` killed with SIGTERM mid-write leaves neither the output nor a temporary file."""

import signal
import subprocess
import sys
import time


def test_sigterm_during_record_leaves_no_file_behind(tmp_path):
    out = tmp_path / "runs.h5"
    cmd = [sys.executable, "-c", "import sys; from precrash_cli.main import main; sys.exit(main(sys.argv[1:]))",
           "record", "--catalog", "paper-rdl", "--runs", "400", "--fidelity", "detection", "--workers", "1",
           "--no-progress", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while not any(tmp_path.iterdir()):  # the temporary file appears once the first runs are in
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(timeout=60)
    assert rc == 128 + signal.SIGTERM, proc.communicate()[1].decode()[-4000:]  # why it ended otherwise
    assert list(tmp_path.iterdir()) == []


def test_sigterm_inside_compiled_calls_is_delivered_after_them():
    """Raising inside a kernel call corrupts numba's dispatcher (SystemError, crashes): the handler defers the
    signal to the end of the `compiled_calls()` block, where it unwinds."""
    import pytest

    from perception.jit import compiled_calls
    from precrash_cli.main import _Termination

    term = _Termination()
    previous = signal.signal(signal.SIGTERM, term.handle)
    reached = []
    try:
        with pytest.raises(SystemExit) as exc:
            with compiled_calls():
                with compiled_calls():  # nested: only the outermost end delivers
                    signal.raise_signal(signal.SIGTERM)
                    for _ in range(1000):  # bytecodes run: the handler has run and did not raise
                        pass
                reached.append(term.requested)
            reached.append("after the block")  # not reached: the exit comes as the block ends
        assert reached == [False]
        assert exc.value.code == 128 + signal.SIGTERM and term.requested
    finally:
        term.done = True
        signal.signal(signal.SIGTERM, previous)
