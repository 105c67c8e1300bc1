"""Run a perceiver over recorded runs (`perception.datasets.h5.Run`) and turn them into `RunSequence`s."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np

from perception.datasets.h5 import Run
from perception.evaluation.metrics import MPS_TO_KMH, EvaluationResult, RunSequence
from perception.types import Part, Perceiver, VehicleState

__all__ = ["RunEgoMotion", "ego_motion_of_run", "frame_table_of_runs", "frame_tables_of_runs", "perceive_run",
           "perceive_runs", "run_label", "truths_from_run"]


def ego_motion_of_run(run: Run) -> np.ndarray | None:
    """(n_frames, 3) vx, vy m/s and yaw rate rad/s of the ego in its own frame per frame of `run`.

    The recorded rows (`Run.ego_motion`, format 2), else, for files without them, the
    scenario's `ego_speed_kmh` straight ahead: the scenarios keep the ego at that constant
    speed, and `precrash record` leaves it idle (an impact then goes unseen). None when the
    ego stands still and does not turn in any frame (nothing to compensate)."""
    if not isinstance(run, Run):
        raise TypeError(f"run must be a perception.datasets.h5.Run, got {type(run).__name__}")
    if run.ego_motion is not None:
        rows = np.asarray(run.ego_motion, dtype=np.float64)
    else:
        rows = np.zeros((run.n_frames, 3))
        rows[:, 0] = float(run.scenario.get("ego_speed_kmh", 0.0)) / MPS_TO_KMH
    return rows if np.any(rows) else None


class RunEgoMotion:
    """The vehicle-bus callable (`ego_motion()` -> (vx, vy, yaw_rate)) of a recorded run for a
    tracker: `perceive_run(..., ego=feed)` moves it to each frame before the update."""

    def __init__(self, run: Run) -> None:
        self.rows = ego_motion_of_run(run)
        self.run_id, self.n_frames = run.run_id, run.n_frames
        self.frame = 0

    @property
    def moving(self) -> bool:
        return self.rows is not None

    def __call__(self) -> tuple[float, float, float]:
        if self.rows is None:
            return 0.0, 0.0, 0.0
        vx, vy, w = self.rows[self.frame]
        return float(vx), float(vy), float(w)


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


def frame_table_of_runs(result: EvaluationResult, runs: Iterable[Run]) -> dict[str, np.ndarray]:
    """`result.frame_table()` plus, per truth frame, how many detections of that object its recorded frame holds
    (car_detections) and how many of them are wheel points (wheel_detections), by the simulator's labels: what a
    miss or a large error had to go on. `runs` are the recorded runs `result` was evaluated on."""
    by_id = {run.run_id: run for run in runs}
    table = result.frame_table()
    n = len(table["frame"])
    car, wheel = np.zeros(n, np.int64), np.zeros(n, np.int64)
    for i, (run_id, frame, object_id) in enumerate(zip(table["run_id"], table["frame"], table["object_id"])):
        if run_id not in by_id:
            raise ValueError(f"run {run_id!r} of the result is not among the runs given")
        pc = by_id[run_id].frames[int(frame)]
        mine = pc.object_id == object_id
        car[i], wheel[i] = int(mine.sum()), int((mine & (pc.part == int(Part.WHEEL))).sum())
    return {**table, "car_detections": car, "wheel_detections": wheel}


def frame_tables_of_runs(results: Mapping[str, EvaluationResult], runs: Sequence[Run],
                         name: str = "result") -> dict[str, np.ndarray]:
    """`frame_table_of_runs` of several results, one after the other, with a first column `name` holding each
    result's key (a tracker, a detector's database): one table for `io.write_csv`."""
    if not results:
        raise ValueError("results must name at least one EvaluationResult")
    tables = [(key, frame_table_of_runs(res, runs)) for key, res in results.items()]
    if name in tables[0][1]:
        raise ValueError(f"name must not be one of the table's columns {list(tables[0][1])}, got {name!r}")
    out = {name: np.concatenate([np.full(len(t["frame"]), key, dtype=object) for key, t in tables])}
    out.update({k: np.concatenate([t[k] for _, t in tables]) for k in tables[0][1]})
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
                 on_frame: Callable[[int], None] | None = None, ego: RunEgoMotion | None = None) -> RunSequence:
    """Reset `perceiver`, feed it every frame of `run` in order and pair its output with the truth.
    `ego`: the run's `RunEgoMotion` the perceiver was given as its `ego_motion`, moved to each frame."""
    if ego is not None and not isinstance(ego, RunEgoMotion):
        raise TypeError(f"ego must be a RunEgoMotion or None, got {type(ego).__name__}")
    if ego is not None and (ego.run_id, ego.n_frames) != (run.run_id, run.n_frames):
        raise ValueError(f"ego is the RunEgoMotion of run {ego.run_id} ({ego.n_frames} frames), not of run "
                         f"{run.run_id} ({run.n_frames} frames)")
    if not isinstance(perceiver, Perceiver):
        raise TypeError(f"perceiver must follow perception.types.Perceiver, got {type(perceiver).__name__}")
    perceiver.reset()
    estimates = []
    for i, (pc, t) in enumerate(zip(run.frames, run.frame_time)):
        if ego is not None:
            ego.frame = i
        estimates.append(list(perceiver.update(pc, float(t))))
        if on_frame is not None:
            on_frame(i)
    return RunSequence(run.run_id, run.family, estimates, truths_from_run(run), np.asarray(run.frame_time),
                       run_label(run), dict(run.scenario))


def perceive_runs(make_perceiver: Callable[[], Perceiver], runs: Iterable[Run]) -> list[RunSequence]:
    """`perceive_run` for each run with one perceiver (reset between runs), without ego motion: for
    recordings with a standing sensor (see `RunEgoMotion` for the others)."""
    p = make_perceiver()
    return [perceive_run(p, r) for r in runs]

