"""ComplexYOLO speed on this CPU: inference ms per 416 x 416 frame (batch 1, eval,
channels_last) of the small and paper presets, next to a baseline measured in the same
process (one plain 3 -> 16 3x3 conv layer at 416 x 416), on a random (dense) image and, in the inference
layout, on the car frame's BEV image (its first layers sparse, `perception.complexyolo.sparse`); the full per-frame detector path
(projection + dilation + network + decode + NMS) of the small preset, its network in
`ComplexYOLO.inference_layout`; the box refiner's second stage
on the car's detections (`refine.BoxRefiner`, ms per box, untrained weights: the cost is the same;
the detector frame above is measured without it, add the two); training throughput
(frames/s, batch 8, small preset, loss and backward included).

Run: `precrash bench detector` or `python -m benchmarks.bench_detector`. Medians.
"""

from __future__ import annotations

import copy
import math
import statistics

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from benchmarks.timing import interleaved_ms, median_ms, median_ratio
from perception.bev import BEVConfig, dilate, project
from perception.complexyolo.config import preset
from perception.complexyolo.data import Sample, make_batch
from perception.complexyolo.detector import ComplexYOLODetector, DetectConfig
from perception.complexyolo.loss import yolo_loss
from perception.complexyolo.model import ComplexYOLO
from perception.complexyolo.refine import BoxRefiner
from perception.complexyolo.velocity import VelocityMLP
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL

#: test-time augmentation settings measured: name -> DetectConfig fields (views: `DetectConfig.views`)
TTA = {"tta2": {"mirror_tta": True}, "tta6": {"mirror_tta": True, "rotation_tta_deg": (3.0,)},
       "tta10": {"mirror_tta": True, "rotation_tta_deg": (3.0, 5.0)}}


def _median_ms(fn, repeats: int, warmup: int = 1) -> float:
    return median_ms(fn, repeats, warmup)


def _car_cloud():
    """The benchmark's radar frame: one car at 8 m, RDL detection fidelity."""
    return RadarSimulator(RDL, fidelity="detection", seed=0).scan([VehicleTarget(8.0, 2.5, math.pi, 20 / 3.6)])


def _beside_cloud():
    """A car beside the sensor (5.2 m, 54 deg off the boresight): DetectConfig(mirror_tta_near=(6, 45)) adds the
    mirror view."""
    return RadarSimulator(RDL, fidelity="detection", seed=0).scan([VehicleTarget(3.0, 4.2, -math.pi / 2, 10 / 3.6)])


def run(repeats: int = 20, paper: bool = True, train_steps: int = 5, threads: int = 1) -> dict[str, float]:
    """Medians (ms, frames/s) with `threads` torch threads (restored afterwards). One thread is
    the default: on a 2-core machine shared with other processes a 2-thread parallel region
    waits for its descheduled partner (measured: a 3 -> 16 conv takes 0.8 ms or 16 ms)."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with threadpool_limits(threads, user_api="blas"):  # (the sparse layers' products run on BLAS)
            return _run(repeats, paper, train_steps)
    finally:
        torch.set_num_threads(before)


def _run(repeats: int, paper: bool, train_steps: int) -> dict[str, float]:
    torch.manual_seed(0)
    x = torch.randn(1, 3, 416, 416).contiguous(memory_format=torch.channels_last)
    out: dict[str, float] = {"threads": float(torch.get_num_threads())}
    with torch.inference_mode():
        conv = torch.nn.Conv2d(3, 16, 3, padding=1).eval().to(memory_format=torch.channels_last)
        out["baseline_conv_ms"] = _median_ms(lambda: conv(x), repeats)
        small = ComplexYOLO(preset("small")).eval()
        out["small_default_format_ms"] = _median_ms(lambda: small(x.contiguous()), max(1, repeats // 4))
        small = small.to(memory_format=torch.channels_last)
        out["small_ms"] = _median_ms(lambda: small(x), repeats)
        fused = copy.deepcopy(small).fuse_batchnorm()
        with torch.autocast("cpu", dtype=torch.bfloat16):  # DetectConfig(bf16=True)
            out["small_fused_bf16_ms"] = _median_ms(lambda: fused(x), repeats)
        laid_out, xn = copy.deepcopy(fused).inference_layout(), x.contiguous()  # what the detector runs
        car_image = torch.from_numpy(dilate(project(_car_cloud(), config=BEVConfig()), 3))[None]
        # round by round: the folded channels_last model, the inference layout on a dense image (no sparse
        # layers) and on the car frame (sparse to stage 3), so that their ratios see the same machine
        times = interleaved_ms({"small_fused_ms": lambda: fused(x), "small_layout_ms": lambda: laid_out(xn),
                                "small_sparse_ms": lambda: laid_out(car_image)}, repeats)
        out.update({name: statistics.median(t) for name, t in times.items()})
        out["sparse_over_fused"] = median_ratio(times, "small_sparse_ms", "small_fused_ms")
        if paper:
            big = ComplexYOLO(preset("paper")).eval().fuse_batchnorm().to(memory_format=torch.channels_last)
            out["paper_ms"] = _median_ms(lambda: big(x), max(1, repeats // 5))
            out["paper_params_m"] = sum(p.numel() for p in big.parameters()) / 1e6
            del big
    out["small_params_m"] = sum(p.numel() for p in small.parameters()) / 1e6
    pc = _car_cloud()
    det = ComplexYOLODetector(ComplexYOLO(preset("small")), VelocityMLP(), BEVConfig(), 3, DetectConfig(0.3))
    out["detector_frame_ms"] = _median_ms(lambda: det.update(pc, 0.0), repeats)
    det.detect = DetectConfig(0.3, bf16=True)
    out["detector_frame_bf16_ms"] = _median_ms(lambda: det.update(pc, 0.0), repeats)
    for name, config in TTA.items():  # test-time augmentation: the network on every view, one batch
        for bf16 in (False, True):
            det.detect = DetectConfig(0.3, bf16=bf16, **config)
            out[f"detector_frame_{name}{'_bf16' if bf16 else ''}_ms"] = _median_ms(lambda: det.update(pc, 0.0),
                                                                                max(1, repeats // 4))
    out["detections"] = float(len(pc))
    # the shipped weights (the refinements on), the mirror view added for cars near and beside the sensor
    shipped = ComplexYOLODetector.from_pretrained("rdl", detect=DetectConfig(mirror_tta_near=(6.0, 45.0)))
    beside = _beside_cloud()
    times = interleaved_ms({"shipped_ahead_ms": lambda: shipped.update(pc, 0.0),
                            "shipped_beside_ms": lambda: shipped.update(beside, 0.0)}, repeats)
    out.update({name: statistics.median(t) for name, t in times.items()})
    refiner, car = BoxRefiner().eval(), np.array([[8.0, 2.5, 4.5, 1.8, math.pi]])
    out["refiner_box_ms"] = _median_ms(lambda: refiner.refine(pc, car, np.array([0.9])), repeats)
    out["refiner_box_mirror_ms"] = _median_ms(lambda: refiner.refine(pc, car, np.array([0.9]), mirror=True), repeats)
    # training throughput
    bev = BEVConfig()
    batch = [Sample(pc, np.array([[8.0, 2.5, 4.5, 1.8, math.pi]]), np.array([20 / 3.6]))] * 8
    model = ComplexYOLO(preset("small")).to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)

    def step(bf16: bool):
        xb, tb = make_batch(batch, bev, 3)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):  # TrainOptions(bf16=...)
            heads = model(xb)
        loss, _ = yolo_loss([h.float() for h in heads], tb, model.config.anchors, bev)
        opt.zero_grad()
        loss.backward()
        opt.step()

    out["train_frames_per_s"] = 8 / (_median_ms(lambda: step(False), train_steps) / 1e3)
    out["train_bf16_frames_per_s"] = 8 / (_median_ms(lambda: step(True), train_steps) / 1e3)
    return out


def format_results(r: dict[str, float]) -> str:
    base = r["baseline_conv_ms"]
    lines = [f"ComplexYOLO on this CPU ({int(r['threads'])} torch threads), 416 x 416, batch 1, medians",
             f"{'':48s} {'ms':>9s} {'x baseline':>11s}",
             f"{'baseline: one 3->16 3x3 conv (channels_last)':48s} {base:9.2f} {1.0:11.1f}",
             f"{'small preset, default memory format':48s} {r['small_default_format_ms']:9.2f} "
             f"{r['small_default_format_ms'] / base:11.1f}",
             f"{'small preset, channels_last (%.2f M params)' % r['small_params_m']:48s} {r['small_ms']:9.2f} "
             f"{r['small_ms'] / base:11.1f}"]
    if "paper_ms" in r:
        lines.append(f"{'paper preset, channels_last + BN folded (%.1f M)' % r['paper_params_m']:48s} {r['paper_ms']:9.1f} "
                     f"{r['paper_ms'] / base:11.1f}")
    lines.append(f"{'small preset, channels_last + BatchNorm folded':48s} {r['small_fused_ms']:9.2f} "
                 f"{r['small_fused_ms'] / base:11.1f}")
    lines.append(f"{'  the same under bfloat16 autocast':48s} {r['small_fused_bf16_ms']:9.2f} "
                 f"{r['small_fused_bf16_ms'] / base:11.1f}")
    lines.append(f"{'  in the inference layout (NCHW to stage 2)':48s} {r['small_layout_ms']:9.2f} "
                 f"{r['small_layout_ms'] / base:11.1f}")
    lines.append(f"{'  the same on the car frame (sparse to stage 3)':48s} {r['small_sparse_ms']:9.2f} "
                 f"{r['small_sparse_ms'] / base:11.1f}   {r['sparse_over_fused']:.2f} x the folded row, round by round")
    lines.append(f"{'small detector frame (BEV + DIL-3 + net + NMS)':48s} {r['detector_frame_ms']:9.2f} "
                 f"{r['detector_frame_ms'] / base:11.1f}")
    lines.append(f"{'  the same with DetectConfig(bf16=True)':48s} {r['detector_frame_bf16_ms']:9.2f} "
                 f"{r['detector_frame_bf16_ms'] / base:11.1f}")
    for name, config in TTA.items():
        label = f"  with {len(DetectConfig(**config).views())}-view TTA (fp32 / bf16)"
        fp32, bf16 = r[f"detector_frame_{name}_ms"], r[f"detector_frame_{name}_bf16_ms"]
        lines.append(f"{label:48s} {fp32:9.2f} {fp32 / base:11.1f}   bf16 {bf16:.2f} ms")
    lines.append(f"{'shipped rdl weights, mirror_tta_near, car ahead':48s} {r['shipped_ahead_ms']:9.2f} "
                 f"{r['shipped_ahead_ms'] / base:11.1f}")
    lines.append(f"{'  a car beside the sensor (+ the mirror view)':48s} {r['shipped_beside_ms']:9.2f} "
                 f"{r['shipped_beside_ms'] / base:11.1f}")
    lines.append(f"{'box refiner, one car (%d detections)' % r['detections']:48s} {r['refiner_box_ms']:9.2f} "
                 f"{r['refiner_box_ms'] / base:11.1f}")
    lines.append(f"{'  averaged with its mirror image (the default)':48s} {r['refiner_box_mirror_ms']:9.2f} "
                 f"{r['refiner_box_mirror_ms'] / base:11.1f}")
    lines.append(f"training throughput, small preset, batch 8: {r['train_frames_per_s']:.1f} frames/s, "
                 f"bfloat16 autocast {r['train_bf16_frames_per_s']:.1f} frames/s")
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_results(run()))
