"""Wheel extraction speed on an RDL frame of ~700 detections, against baselines timed in the
same process on the same frame: one scikit-learn DBSCAN over its x-y positions (the cheapest
clustering step of a radar chain) and one numpy least-squares velocity profile fit.

Run: `precrash bench microdoppler` or `python -m benchmarks.bench_microdoppler`. Medians.
"""

from __future__ import annotations

import math

import numpy as np
from sklearn.cluster import DBSCAN

from benchmarks.timing import median_ms
from perception.microdoppler import extract_wheels, ransac_velocity_profile
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL
from perception.types import Part, PointCloud

# a car passing 2.4 m beside the radar ~7 m ahead (the dense side view of the paper's RDL runs)
# and a second one driving away on the right: ~700 detections, the paper's mean frame size
CARS = [VehicleTarget(7.0, 2.4, math.pi, 20 / 3.6), VehicleTarget(10.0, -3.0, 0.0, 20 / 3.6, object_id=1)]
TARGET_DETECTIONS = 700


_median_ms = median_ms


def frame(n_target: int = TARGET_DETECTIONS, seed: int = 0) -> PointCloud:
    """A detection-fidelity RDL frame of the two cars with about `n_target` detections:
    the scan (over a few seeds) whose size is closest to it."""
    best = None
    for k in range(8):
        pc = RadarSimulator(RDL, fidelity="detection", seed=seed + k).scan(CARS)
        if best is None or abs(len(pc) - n_target) < abs(len(best) - n_target):
            best = pc
    return best


def run(repeats: int = 50) -> dict[str, float]:
    pc = frame()
    xy = np.column_stack([pc.x, pc.y])
    design = np.column_stack([np.cos(pc.azimuth), np.sin(pc.azimuth)])
    rng = np.random.default_rng(0)
    extract_wheels(pc, rng)  # warm caches and imports
    out = {"detections": float(len(pc)), "wheel_share": float(np.mean(pc.part == int(Part.WHEEL)))}
    out["extract_ms"] = _median_ms(lambda: extract_wheels(pc, rng), repeats)
    out["ransac_ms"] = _median_ms(lambda: ransac_velocity_profile(pc.azimuth, pc.doppler, rng, outlier_fraction=0.85),
                                  repeats)
    out["dbscan_ms"] = _median_ms(lambda: DBSCAN(eps=1.0, min_samples=3).fit_predict(xy), repeats)
    out["lstsq_ms"] = _median_ms(lambda: np.linalg.lstsq(design, pc.doppler, rcond=None), repeats)
    return out


def format_results(r: dict[str, float]) -> str:
    per_dbscan, per_lstsq = r["extract_ms"] / r["dbscan_ms"], r["extract_ms"] / r["lstsq_ms"]
    return "\n".join([
        f"RDL frame: {r['detections']:.0f} detections ({100 * r['wheel_share']:.0f} % wheel), medians:",
        f"  extract_wheels            {r['extract_ms']:8.2f} ms   (target <= 10 ms)",
        f"  velocity-profile RANSAC   {r['ransac_ms']:8.2f} ms   (whole frame as one cluster)",
        f"  sklearn DBSCAN (x-y)      {r['dbscan_ms']:8.2f} ms   extract / DBSCAN = {per_dbscan:.2f}",
        f"  numpy lstsq profile       {r['lstsq_ms']:8.3f} ms   extract / lstsq  = {per_lstsq:.0f}",
    ])


if __name__ == "__main__":
    print(format_results(run()))
