"""ComplexYOLO beyond the paper catalogues: recall on random one-car poses (by aspect) and on two-car scenes,
and the speed error of the found cars (the paper catalogues drive at 20 km/h only).

Run: `python -m benchmarks.detector_scenes [--weights rdl|PATH ...] [--scenes 150]`. Simulated RDL
frames (detection fidelity, standing sensor), cars 4-19 m away within +-52 deg, any heading, 0-8 m/s (0-29 km/h);
in two-car scenes the centres are >= 6 m apart. A car with >= 10 detections of its own counts; it is
found when a box centre lies within 1 m of its centre. Aspect: the angle between the car's heading and
its line of sight to the sensor (0: driving at the sensor). Speed: median |estimate - truth| (km/h) of
the found one-car boxes, by the car's speed. Seeded: the same scenes for every model.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from perception.complexyolo import ComplexYOLODetector
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL
from precrash_env.recording import POSE_CATALOGUES, RANDOM_POSES

ASPECTS = (("driving at the sensor (< 45 deg)", 0.0, 45.0), ("broadside (45-135 deg)", 45.0, 135.0),
           ("receding (> 135 deg)", 135.0, 180.1))
SPEEDS_KMH = ((0.0, 10.0), (10.0, 20.0), (20.0, 29.0))


def _pose(rng: np.random.Generator) -> tuple[float, float, float, float]:
    # the poses of the random-poses recordings (the held-out scenes have their own seed)
    poses = POSE_CATALOGUES[RANDOM_POSES]
    r, az = rng.uniform(*poses.range_m), rng.uniform(-poses.azimuth_rad, poses.azimuth_rad)
    return r * math.cos(az), r * math.sin(az), rng.uniform(-math.pi, math.pi), rng.uniform(0.0, poses.max_speed_mps)


def scenes(n: int, seed: int = 123) -> list[tuple[tuple, tuple]]:
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        a, b = _pose(rng), _pose(rng)
        if math.hypot(a[0] - b[0], a[1] - b[1]) >= 6.0:
            out.append((a, b))
    return out


def _aspect_deg(car: VehicleTarget) -> float:
    return abs(math.degrees((car.heading - math.atan2(-car.y, -car.x) + math.pi) % (2 * math.pi) - math.pi))


def run(detector: ComplexYOLODetector, n_scenes: int = 150) -> dict[str, float]:
    found: dict[str, list[bool]] = {name: [] for name, _, _ in ASPECTS}
    found["two cars"] = []
    speed_err: dict[tuple[float, float], list[float]] = {band: [] for band in SPEEDS_KMH}
    false_boxes = 0
    for k, (a, b) in enumerate(scenes(n_scenes)):
        for two in (False, True):
            cars = [VehicleTarget(*a, object_id=0)] + ([VehicleTarget(*b, object_id=1)] if two else [])
            pc = RadarSimulator(RDL, "detection", seed=k).scan(cars)
            boxes, _scores, speeds = detector.boxes(pc)
            for car in cars:
                if (pc.object_id == car.object_id).sum() < 10:
                    continue
                d = np.hypot(boxes[:, 0] - car.x, boxes[:, 1] - car.y)
                hit = bool(len(boxes)) and float(d.min()) < 1.0
                if two:
                    found["two cars"].append(hit)
                    continue
                found[next(n for n, lo, hi in ASPECTS if lo <= _aspect_deg(car) < hi)].append(hit)
                band = next((bd for bd in SPEEDS_KMH if bd[0] <= 3.6 * car.speed < bd[1]), None)
                if hit and band is not None:
                    speed_err[band].append(abs(3.6 * (float(speeds[int(np.argmin(d))]) - car.speed)))
            false_boxes += sum(min(math.hypot(x - c.x, y - c.y) for c in cars) > 2.0 for x, y in boxes[:, :2])
    one = [h for name, _, _ in ASPECTS for h in found[name]]
    out = {"one car": float(np.mean(one)), "one car n": float(len(one)), "false boxes": float(false_boxes)}
    for name, hits in found.items():
        out[name] = float(np.mean(hits)) if hits else math.nan
        out[f"{name} n"] = float(len(hits))
    for (lo, hi), errs in speed_err.items():
        out[f"speed {lo:g}-{hi:g} km/h"] = float(np.median(errs)) if errs else math.nan
        out[f"speed {lo:g}-{hi:g} km/h n"] = float(len(errs))
    return out


def format_results(name: str, r: dict[str, float]) -> str:
    lines = [f"{name}: recall (box centre within 1 m)"]
    for key in ("one car", *(n for n, _, _ in ASPECTS), "two cars"):
        lines.append(f"  {key:34s} {r[key]:6.2f}  of {int(r[key + ' n'])} cars")
    lines.append(f"  boxes > 2 m from every car: {int(r['false boxes'])}")
    lines.append("  speed, median |estimate - truth| (found one-car boxes)")
    for lo, hi in SPEEDS_KMH:
        key = f"speed {lo:g}-{hi:g} km/h"
        lines.append(f"  {'cars at ' + key[6:]:34s} {r[key]:6.2f} km/h of {int(r[key + ' n'])}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", nargs="+", default=["rdl"], help="shipped names or checkpoint paths")
    p.add_argument("--scenes", type=int, default=150)
    args = p.parse_args(argv)
    for w in args.weights:
        det = (ComplexYOLODetector.from_checkpoint(w, sensor=RDL) if w.endswith(".pt")
               else ComplexYOLODetector.from_pretrained(w, sensor=RDL))
        print(format_results(w, run(det, args.scenes)))


if __name__ == "__main__":
    main()
