"""IMM-EOT update time per frame for one target: SRR (~10 detections) and RDL (~450; ~900 merged).

Run: `precrash bench tracking` or `python -m benchmarks.bench_tracking`. Frames come from
the detection-fidelity radar simulator (an oncoming car, seeded; `frames`); every
tracker update of the sequence is timed after a warm-up of 5 frames. Baselines measured
in the same process on the same frames: the StandardTracker update and one scikit-learn
DBSCAN of the frame (perception.clustering); "clusters ms" is the trackers' own measurement
step (`extract_clusters`: exact single linkage on small min_samples-1 frames, DBSCAN on dense
ones, plus the cluster statistics). Medians; ratios IMM-EOT / baseline and DBSCAN / clusters.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from perception.clustering import dbscan
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL, SRR, RadarSensor
from perception.tracking import IMMEOTTracker, StandardTracker
from perception.tracking.measurement import (
    ClusterConfig,
    SensorGeometry,
    one_thread,
    extract_clusters,
)
from perception.types import PointCloud

WARMUP = 5


def frames(sensor: RadarSensor, n: int, seed: int = 0, scans: int = 1) -> list[PointCloud]:
    """n frames of one oncoming car 1.5 m to the left, 5 m/s, from 12 m (SRR) or 8 m (RDL) closing in.

    `scans` > 1 merges that many independent scans of the same scene per frame (a denser
    cloud: the paper's RDL frames hold ~710 detections, the simulator ~450 at 4-8 m).
    """
    sims = [RadarSimulator(sensor, "detection", seed=seed + i) for i in range(scans)]
    dt = sensor.cycle_time_s
    x0 = 12.0 if sensor.range_resolution_m >= 0.3 else 8.0
    out = []
    for k in range(n):
        t = k * dt
        target = [VehicleTarget(x0 - 5.0 * t, 1.5, math.pi, 5.0, object_id=1)]
        data = np.concatenate([sim.scan(target, t).data for sim in sims])
        out.append(PointCloud(data, t))
    return out


def time_updates(make, seq: list[PointCloud]) -> list[float]:
    tr = make()
    out = []
    for i, pc in enumerate(seq):
        t0 = time.perf_counter()
        tr.update(pc, pc.t)
        if i >= WARMUP:
            out.append(time.perf_counter() - t0)
    return out


def time_dbscan(seq: list[PointCloud], cfg: ClusterConfig) -> list[float]:
    out = []
    for pc in seq[WARMUP:]:
        xy = np.column_stack([pc.x, pc.y])
        t0 = time.perf_counter()
        with one_thread():
            dbscan(xy, cfg.eps_xy, cfg.min_samples)
        out.append(time.perf_counter() - t0)
    return out


def time_extract(seq: list[PointCloud], sensor: RadarSensor) -> list[float]:
    geometry, cfg = SensorGeometry.from_sensor(sensor), ClusterConfig.for_sensor(sensor)
    out = []
    for pc in seq[WARMUP:]:
        t0 = time.perf_counter()
        extract_clusters(pc, geometry, cfg)
        out.append(time.perf_counter() - t0)
    return out


def run(n_frames: int = 40, repeats: int = 3) -> list[dict]:
    rows = []
    for label, sensor, scans in (("srr", SRR, 1), ("rdl", RDL, 1), ("rdl x2", RDL, 2)):
        seq = frames(sensor, n_frames, scans=scans)
        dets = statistics.median(len(pc) for pc in seq)
        imm = [x for _ in range(repeats) for x in time_updates(lambda s=sensor: IMMEOTTracker(s), seq)]
        std = [x for _ in range(repeats) for x in time_updates(lambda s=sensor: StandardTracker(s), seq)]
        db = [x for _ in range(repeats) for x in time_dbscan(seq, ClusterConfig.for_sensor(sensor))]
        ex = [x for _ in range(repeats) for x in time_extract(seq, sensor)]
        rows.append({"sensor": label, "detections": dets, "imm_ms": 1e3 * statistics.median(imm),
                     "standard_ms": 1e3 * statistics.median(std), "dbscan_ms": 1e3 * statistics.median(db),
                     "clusters_ms": 1e3 * statistics.median(ex)})
    return rows


def format_rows(rows: list[dict]) -> str:
    head = (f"{'frames':7s} {'det/frame':>9s} {'IMM-EOT ms':>10s} {'standard ms':>11s} {'DBSCAN ms':>9s} "
            f"{'clusters ms':>11s} {'IMM/std':>7s} {'IMM/DBSCAN':>10s} {'DBSCAN/clusters':>15s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['sensor']:7s} {r['detections']:9.0f} {r['imm_ms']:10.2f} {r['standard_ms']:11.2f} "
                     f"{r['dbscan_ms']:9.2f} {r['clusters_ms']:11.2f} {r['imm_ms'] / r['standard_ms']:7.2f} "
                     f"{r['imm_ms'] / r['dbscan_ms']:10.2f} {r['dbscan_ms'] / r['clusters_ms']:15.2f}")
    lines.append("medians of per-frame update times (one target, detection-fidelity frames); goals: "
                 "<= 2 ms SRR, <= 10 ms RDL")
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_rows(run()))
