"""Run a perceiver over recorded runs (`perception.datasets.h5.Run`) and turn them into `RunSequence`s."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from perception.datasets.h5 import Run
from perception.evaluation.metrics import RunSequence
from perception.types import Perceiver, VehicleState

__all__ = ["perceive_run", "perceive_runs", "run_label", "truths_from_run"]


def truths_from_run(run: Run, object_id: int = 1) -> list[list[VehicleState]]:
    """Ground truth per frame of a recorded run: [] where not valid, else [the target's VehicleState]."""
    if not isinstance(run, Run):
        raise TypeError(f"run must be a perception.datasets.h5.Run, got {type(run).__name__}")
    out: list[list[VehicleState]] = []
    for rec, ok in zip(run.truth, run.truth_valid):
        if not ok:
            out.append([])
            continue
        out.append([VehicleState(float(rec["x"]), float(rec["y"]), float(rec["heading"]), float(rec["speed"]),
                                 float(rec["length"]), float(rec["width"]), object_id=object_id)])
    return out


def run_label(run: Run) -> str:
    """Short variant label of a run from its scenario (the paper names its runs by colour)."""
    sc = run.scenario
    parts = [f"#{run.run_id}"]
    for key in ("approach", "direction", "manoeuvre", "side"):
        if key in sc:
            parts.append(str(sc[key]))
    if "angle_deg" in sc:
        parts.append(f"{float(sc['angle_deg']):g}deg")
    if "target_speed_kmh" in sc:
        parts.append(f"{float(sc['target_speed_kmh']):g}kmh")
    return " ".join(parts)


def perceive_run(perceiver: Perceiver, run: Run,
                 on_frame: Callable[[int], None] | None = None) -> RunSequence:
    """Reset `perceiver`, feed it every frame of `run` in order and pair its output with the truth."""
    if not isinstance(perceiver, Perceiver):
        raise TypeError(f"perceiver must follow perception.types.Perceiver, got {type(perceiver).__name__}")
    perceiver.reset()
    estimates = []
    for i, (pc, t) in enumerate(zip(run.frames, run.frame_time)):
        estimates.append(list(perceiver.update(pc, float(t))))
        if on_frame is not None:
            on_frame(i)
    return RunSequence(run.run_id, run.family, estimates, truths_from_run(run), np.asarray(run.frame_time),
                       run_label(run), dict(run.scenario))


def perceive_runs(make_perceiver: Callable[[], Perceiver], runs: Iterable[Run]) -> list[RunSequence]:
    """`perceive_run` for each run with one perceiver (reset between runs)."""
    p = make_perceiver()
    return [perceive_run(p, r) for r in runs]

