"""Radar simulator speed: signal fidelity (RDL cube 256 x 512 x 16, one car at 8 m) against the FFT floor and a
naive per-scatterer loop measured in the same run; detection fidelity frames per second.

Run: `precrash bench radar` or `python -m benchmarks.bench_radar`. Medians of repeated runs.
"""

from __future__ import annotations

import math
import statistics

import numpy as np
import scipy.fft

from benchmarks.timing import interleaved_ms, median_ms, median_ratio
from perception.radar import LinkBudget, RadarSimulator, VehicleTarget
from perception.radar.cube import chirp_times, range_doppler_power, synthesize_cube
from perception.sensors import RDL, SPEED_OF_LIGHT, SRR

CAR = [VehicleTarget(8.0, 2.5, math.pi, 20 / 3.6)]


def _median_time(fn, repeats: int) -> float:
    return 1e-3 * median_ms(fn, repeats)


def naive_cube(sensor, sc, link, sensor_z: float) -> np.ndarray:
    """The textbook loop: one scatterer at a time, its full (samples x chirps x antennas) signal."""
    cube = np.zeros((sensor.n_samples, sensor.n_chirps, sensor.n_virtual), np.complex64)
    n = np.arange(sensor.n_samples)[:, None, None]
    k = np.arange(sensor.n_virtual)[None, None, :]
    tm = chirp_times(sensor)
    lam0 = SPEED_OF_LIGHT / sensor.start_frequency_hz
    beat = 2.0 * sensor.slope_hz_per_s / SPEED_OF_LIGHT / sensor.sample_rate_hz
    for i in range(len(sc)):
        one = sc.select(np.array([i]))
        r = one.ranges(tm, sensor_z)[0][None, :, None]
        az = one.azimuth(0.5 * sensor.cpi_s)[0]
        a = link.amplitude(sensor, one.amplitude, r[0, sensor.n_chirps // 2], np.array([az]))[0]
        cube += (a * np.exp(1j * (2 * np.pi * beat * r * n + one.phase[0] + 4 * np.pi * r / lam0
                                  + np.pi * k * math.sin(az)))).astype(np.complex64)
    return cube


def run(repeats: int = 11) -> dict[str, float]:
    sim = RadarSimulator(RDL, "signal", seed=0)
    sc = sim.scatterers(CAR, RDL.mounts[0])
    rng = np.random.default_rng(0)
    cube = synthesize_cube(RDL, sc, sim.link, rng, sensor_z=0.3)
    out = {"scatterers": float(len(sc))}
    # round by round, so that the ratios compare calls that saw the same machine
    times = interleaved_ms({
        "fftn_floor_ms": lambda: scipy.fft.fftn(cube, axes=(0, 1), workers=-1),
        "signal_frame_ms": lambda: sim.scan(CAR),
        "synthesis_ms": lambda: synthesize_cube(RDL, sc, sim.link, rng, sensor_z=0.3),
        "range_doppler_ms": lambda: range_doppler_power(RDL, sc, sim.link, rng, sensor_z=0.3),
    }, repeats)
    out.update({name: statistics.median(t) for name, t in times.items()})
    out["frame_over_floor"] = median_ratio(times, "signal_frame_ms", "fftn_floor_ms")
    sub = sc.select(np.arange(min(40, len(sc))))  # the loop is slow: time 40 scatterers, scale linearly
    out["naive_loop_ms"] = 1e3 * _median_time(lambda: naive_cube(RDL, sub, LinkBudget(), 0.3), 1) * len(sc) / len(sub)
    for sensor in (RDL, SRR):
        det = RadarSimulator(sensor, "detection", seed=0)
        t = _median_time(lambda: [det.scan(CAR) for _ in range(50)], repeats) / 50
        out[f"detection_{sensor.name}_frames_per_s"] = 1.0 / t
    return out


def format_results(r: dict[str, float]) -> str:
    return "\n".join([
        f"signal fidelity, RDL 256 x 512 x 16, one car at 8 m ({r['scatterers']:.0f} scatterers):",
        f"  frame (synthesis + FFTs + CFAR + peaks)  {r['signal_frame_ms']:8.1f} ms   "
        f"= {r['frame_over_floor']:.1f} x the fftn floor (median of per-round ratios)",
        f"  IF cube synthesis alone (with noise)     {r['synthesis_ms']:8.1f} ms",
        f"  synthesis + FFTs + power map (fused)     {r['range_doppler_ms']:8.1f} ms",
        f"  scipy.fft.fftn of the cube (floor)       {r['fftn_floor_ms']:8.1f} ms",
        f"  naive per-scatterer loop (extrapolated)  {r['naive_loop_ms']:8.1f} ms   "
        f"= {r['naive_loop_ms'] / r['synthesis_ms']:.0f} x slower than the synthesis",
        "detection fidelity:",
        f"  RDL  {r['detection_rdl_frames_per_s']:8.0f} frames/s",
        f"  SRR  {r['detection_srr_frames_per_s']:8.0f} frames/s (four sensors)",
    ])


def main() -> None:
    print(format_results(run()))


if __name__ == "__main__":
    main()
