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


def test_sparse_body_near_field_prints_a_row_per_keep_and_threshold(tmp_path):
    out = _run("examples/sparse_body_near_field.py", "--runs", "2", "--seed", "11000", "--out", str(tmp_path),
               "--keep", "1", "0", "--thresholds", "0.3", "0.5", "--bootstrap", "50", "--threads", "1")
    lines = out.splitlines()
    assert lines[0].startswith("2 runs of ") and (tmp_path / "near.h5").is_file()
    rows = [line.replace("/", " ").replace("..", " ").split() for line in lines[2:]]
    assert [(r[0], r[1]) for r in rows] == [("1.00", "0.30"), ("1.00", "0.50"), ("0.00", "0.30"), ("0.00", "0.50")]
    fn = {(r[0], r[1]): [int(v) for v in r[2:8]] for r in rows}  # native, chassis, wheelext: all / near
    assert all(float(r[8]) <= float(r[9]) for r in rows)
    for t in ("0.30", "0.50"):
        # no body and no wheels leave nothing of the car: more misses than the full native frame
        assert fn["0.00", t][4] > fn["1.00", t][0]
        assert all(near <= total for total, near in zip(fn["1.00", t][::2], fn["1.00", t][1::2]))


def test_policy_results_writes_the_results_page(tmp_path):
    out = tmp_path / "policies.md"
    _run("examples/policy_results.py", "--episodes", "6", "--workers", "1", "--out", str(out), "--banks", str(tmp_path))
    text = out.read_text()
    assert text.startswith("# Results: learned policies")
    for env in ("PreCrash-Mixed-v0", "PreCrash-Passing-v0"):
        for perception in ("oracle", "imm-eot"):
            assert f"### {env}, {perception} perception, srr" in text
    assert "| rl-mixed-imm-eot | " in text and "| ppo-mixed-oracle | " in text and "Paired difference, policy - ttc-tuned-mixed-oracle" in text


def test_study_results_writes_the_results_page_and_its_plots(tmp_path):
    out = tmp_path / "docs" / "study.md"
    out.parent.mkdir()
    _run("examples/study_results.py", "--episodes", "4", "--workers", "1", "--study", str(tmp_path / "s"),
         "--rdl-study", str(tmp_path / "r"), "--envs", "PreCrash-Sudden-v0,PreCrash-Passing-v0",
         "--rdl-envs", "PreCrash-Sudden-v0", "--perceivers", "oracle,standard,complexyolo",
         "--policies", "ttc", "--out", str(out), "--no-progress")
    text = out.read_text()
    assert text.startswith("# Results: time-to-trigger study")
    for sensor in ("srr", "rdl"):
        assert f"## Findings, {sensor}" in text and f"**1. Single-frame detection against settling trackers ({sensor}).**" in text
        assert f"- **Sudden, {sensor}, ttc:** complexyolo" in text and f"### Sudden, {sensor}" in text
    assert "**3. False fires (srr).**" in text and "### Passing, srr" in text and "| ttc | standard | " in text
    for prefix in ("", "rdl-"):
        assert all((out.parent / "study" / f"{prefix}{f}").stat().st_size > 1000 for f in ("lead_time_ecdf.png", "outcomes.png"))
