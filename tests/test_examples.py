"""The examples run as documented (subprocesses, as a user would start them)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> str:
    done = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_quickstart_protects_the_occupant():
    out = _run("examples/quickstart.py")
    assert out.startswith("outcome protected: contact at ")


def test_compare_perception_prints_one_row_per_perceiver():
    out = _run("examples/compare_perception.py", "--episodes", "2", "--env", "PreCrash-Overlap-v0",
               "--perception", "oracle", "imm-eot")
    rows = [line.split() for line in out.splitlines()[1:]]
    assert [r[1] for r in rows] == ["oracle", "imm-eot"]
    assert rows[0][2] == "2" and rows[0][3] == "100.0"  # both seeds collide; the oracle fires in the window


def test_finetune_detector_compares_shipped_and_fine_tuned(tmp_path):
    out = _run("examples/finetune_detector.py", "--runs", "4", "--epochs", "1", "--frames", "16", "--val-frames", "16",
               "--out", str(tmp_path))
    lines = out.splitlines()
    assert lines[0].startswith("shipped rdl") and lines[1].startswith("fine-tuned")
    assert all("RMSE x" in line and "FN" in line for line in lines)
    assert (tmp_path / "rdl.h5").is_file() and (tmp_path / "ft.best.pt").is_file()
