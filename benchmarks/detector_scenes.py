"""ComplexYOLO beyond the paper catalogues: recall on random one-car poses (by aspect) and on two-car scenes.

Run: `python -m benchmarks.detector_scenes [--weights rdl|PATH ...] [--scenes 150]`. Simulated RDL
frames (detection fidelity, standing sensor), cars 4-19 m away within +-52 deg, any heading, 0-8 m/s;
in two-car scenes the centres are >= 6 m apart. A car with >= 10 detections of its own counts; it is
found when a box centre lies within 1 m of its centre. Aspect: the angle between the car's heading and
its line of sight to the sensor (0: driving at the sensor). Seeded: the same scenes for every model.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from perception.complexyolo import ComplexYOLODetector
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL

ASPECTS = (("driving at the sensor (< 45 deg)", 0.0, 45.0), ("broadside (45-135 deg)", 45.0, 135.0),
           ("receding (> 135 deg)", 135.0, 180.1))


def _pose(rng: np.random.Generator) -> tuple[float, float, float, float]:
    r, az = rng.uniform(4.0, 19.0), rng.uniform(-0.9, 0.9)
    return r * math.cos(az), r * math.sin(az), rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 8.0)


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
    false_boxes = 0
    for k, (a, b) in enumerate(scenes(n_scenes)):
        for two in (False, True):
            cars = [VehicleTarget(*a, object_id=0)] + ([VehicleTarget(*b, object_id=1)] if two else [])
            pc = RadarSimulator(RDL, "detection", seed=k).scan(cars)
            boxes = detector.boxes(pc)[0]
            for car in cars:
                if (pc.object_id == car.object_id).sum() < 10:
                    continue
                hit = bool(len(boxes)) and float(np.hypot(boxes[:, 0] - car.x, boxes[:, 1] - car.y).min()) < 1.0
                if two:
                    found["two cars"].append(hit)
                else:
                    found[next(n for n, lo, hi in ASPECTS if lo <= _aspect_deg(car) < hi)].append(hit)
            false_boxes += sum(min(math.hypot(x - c.x, y - c.y) for c in cars) > 2.0 for x, y in boxes[:, :2])
    one = [h for name, _, _ in ASPECTS for h in found[name]]
    out = {"one car": float(np.mean(one)), "one car n": float(len(one)), "false boxes": float(false_boxes)}
    for name, hits in found.items():
        out[name] = float(np.mean(hits)) if hits else math.nan
        out[f"{name} n"] = float(len(hits))
    return out


def format_results(name: str, r: dict[str, float]) -> str:
    lines = [f"{name}: recall (box centre within 1 m)"]
    for key in ("one car", *(n for n, _, _ in ASPECTS), "two cars"):
        lines.append(f"  {key:34s} {r[key]:6.2f}  of {int(r[key + ' n'])} cars")
    lines.append(f"  boxes > 2 m from every car: {int(r['false boxes'])}")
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
