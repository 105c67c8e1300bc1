"""Detection statistics of the simulator per distance interval, beside the paper's database figures.

A car passes the sensor set-up at 20 km/h (the paper's RDL runs) with a lateral
offset; every frame is binned by the distance of the car's box centre from the
sensor: I1 >= 12 m, 12 > I2 >= 5 m, I3 < 5 m (the paper's intervals).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.radar.simulator import RadarSimulator
from perception.scene import VehicleTarget
from perception.sensors import RadarSensor
from perception.types import Part

INTERVALS = (("I1 >= 12 m", 12.0, math.inf), ("I2 5-12 m", 5.0, 12.0), ("I3 < 5 m", 0.0, 5.0))

# Paper (REFERENCE.md): RDL-NativeDB ~710 detections per frame, 67 % wheels; SRR ~9.4 per fused frame.
PAPER = {"rdl": {"detections_per_frame": 710.0, "wheel_share": 0.67, "micro_doppler_up_to_m": 14.0},
         "srr": {"detections_per_frame": 9.4, "wheel_share": None, "micro_doppler_up_to_m": None}}


@dataclass
class IntervalStats:
    name: str
    frames: int
    detections_per_frame: float
    car_detections_per_frame: float
    wheel_share: float
    ghost_per_frame: float
    clutter_per_frame: float
    doppler_spread_mps: float  # median per-frame span of the car's Doppler


def passing_frames(sensor: RadarSensor, lateral_m: float = 2.5, speed_kmh: float = 20.0, start_m: float = 22.0,
                   end_m: float = 1.0, step_m: float = 0.5) -> list[VehicleTarget]:
    """The car at every step of a pass, oncoming, in the set-up's fusion frame, ahead of its first mount."""
    m = sensor.mounts[0]
    xs = np.arange(start_m, end_m - 1e-9, -step_m)
    return [VehicleTarget(m.x + float(x), m.y + lateral_m, math.pi, speed_kmh / 3.6) for x in xs]


def sensor_statistics(sensor: RadarSensor, fidelity: str = "detection", seed: int = 0,
                      passes: int = 3) -> tuple[list[IntervalStats], float]:
    """Per-interval statistics over `passes` passes, and the micro-Doppler visibility: the far edge of the
    farthest 1 m distance bin whose wheel detections make up at least 10 % of the car's (pooled over the
    bin's frames, so one lucky frame does not count)."""
    sim = RadarSimulator(sensor, fidelity, seed=seed)
    m = sensor.mounts[0]
    rows: list[tuple[float, int, int, int, int, int, float]] = []
    for p in range(passes):
        for tgt in passing_frames(sensor, lateral_m=2.0 + 0.5 * p):
            pc = sim.scan([tgt])
            car = pc.object_id == 0
            dist = math.hypot(tgt.x - m.x, tgt.y - m.y)
            spread = float(np.ptp(pc.doppler[car])) if car.any() else 0.0
            rows.append((dist, len(pc), int(car.sum()), int(np.sum(pc.part[car] == Part.WHEEL)),
                         int(np.sum(pc.part == Part.GHOST)), int(np.sum(pc.part == Part.CLUTTER)), spread))
    a = np.array(rows)
    out = []
    for name, lo, hi in INTERVALS:
        sel = a[(a[:, 0] >= lo) & (a[:, 0] < hi)]
        n = max(len(sel), 1)
        out.append(IntervalStats(name, len(sel), sel[:, 1].sum() / n, sel[:, 2].sum() / n,
                                 sel[:, 3].sum() / max(sel[:, 2].sum(), 1), sel[:, 4].sum() / n, sel[:, 5].sum() / n,
                                 float(np.median(sel[:, 6])) if len(sel) else 0.0))
    bins = np.floor(a[:, 0]).astype(np.int64)
    car_n = np.bincount(bins, a[:, 2])
    wheel_n = np.bincount(bins, a[:, 3])
    visible = np.nonzero((car_n > 0) & (wheel_n >= 0.1 * car_n))[0]
    md_range = float(visible.max() + 1) if len(visible) else 0.0
    return out, md_range


def format_report(sensor: RadarSensor, stats: list[IntervalStats], md_range: float, fidelity: str) -> str:
    paper = PAPER.get(sensor.name, {})
    lines = [f"{sensor.name.upper()} ({fidelity} fidelity), a car passing at 20 km/h, 2.0-3.0 m lateral offset",
             f"{'interval':12s} {'frames':>6s} {'det/frame':>9s} {'car det':>8s} {'wheel %':>8s} "
             f"{'ghost':>6s} {'clutter':>7s} {'Doppler span m/s':>17s}"]
    for s in stats:
        lines.append(f"{s.name:12s} {s.frames:6d} {s.detections_per_frame:9.1f} {s.car_detections_per_frame:8.1f} "
                     f"{100 * s.wheel_share:8.1f} {s.ghost_per_frame:6.1f} {s.clutter_per_frame:7.1f} "
                     f"{s.doppler_spread_mps:17.2f}")
    lines.append(f"micro-Doppler (wheels >= 10 % of the car's detections) visible up to {md_range:.1f} m")
    if paper:
        wheel = "-" if paper["wheel_share"] is None else f"{100 * paper['wheel_share']:.0f} % wheels"
        md = "" if paper["micro_doppler_up_to_m"] is None else f", micro-Doppler up to ~{paper['micro_doppler_up_to_m']:.0f} m"
        lines.append(f"paper ({sensor.name.upper()} database): ~{paper['detections_per_frame']:g} detections per frame, "
                     f"{wheel}{md}")
    return "\n".join(lines)
