"""ComplexYOLO inference backends side by side, and the detector in the env loop.

On real frames (point clouds of PreCrash-Overlap-v0 episodes, detection fidelity, every step; the
shipped weights of each sensor) every backend runs the whole per-frame path
(`detector.detect_frames`: BEV, dilation, network, decode, NMS, refinements), one frame at a time as the
env does, one thread, interleaved frame by frame so that ratios see the same machine:

- `torch-shipped`: what `ComplexYOLODetector` runs (BatchNorm folded, `inference_layout`, sparse early
  layers): the baseline;
- `torch-dense`: the folded model, channels_last, every layer dense;
- `onnx-fp32`: that model exported to ONNX and run by ONNX Runtime (1 intra-op thread);
- `onnx-int8`: the same graph after ONNX Runtime's dynamic quantisation (int8 weights, activations
  quantised per call).

PyTorch's dynamic quantisation (`torch.ao.quantization.quantize_dynamic`) converts Linear and recurrent
layers only; this network has none, so it is not a row. Agreement is against `torch-shipped`, frame by
frame: frames whose kept boxes differ in number, the largest centre shift (m) and score change of the
boxes that match. Then env steps/s live with each ComplexYOLO perceiver against the oracle in the same
process. Needs the `onnx` extra for the ONNX rows (`pip install -e .[onnx]`).

Run: `precrash bench backends` or `python -m benchmarks.bench_detector_backends`. Medians.
"""

from __future__ import annotations

import copy
import os
import statistics
import tempfile
import time
from typing import Any, Iterator

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from benchmarks.timing import format_cases
from perception.complexyolo.checkpoint import load_checkpoint
from perception.complexyolo.detector import (
    ComplexYOLODetector,
    detect_frames,
    networks_from_checkpoint,
    pretrained_path,
)

BACKENDS = ("torch-shipped", "torch-dense", "onnx-fp32", "onnx-int8")
ENV = "PreCrash-Overlap-v0"


def _idle_steps(config: dict, episodes: int, seed: int) -> Iterator[Any]:
    """The unwrapped env after every step of `episodes` Overlap episodes (idle actions, seeds seed, seed + 1, ...)."""
    import gymnasium as gym

    import precrash_env  # noqa: F401  (registers the ids)

    env = gym.make(ENV, config=config)
    try:
        for k in range(episodes):
            env.reset(seed=seed + k)
            done = False
            while not done:
                _, _, term, trunc, _ = env.step(0)
                done = term or trunc
                yield env.unwrapped
    finally:
        env.close()


def frames(sensor: str, episodes: int, seed: int = 0) -> list[Any]:
    """Every radar frame of `episodes` Overlap episodes (idle actions) with a target in them."""
    clouds = (base.pointcloud for base in _idle_steps({"sensor": sensor, "observation": {"type": "pointcloud"}},
                                                      episodes, seed))
    return [pc for pc in clouds if len(pc)]


class OnnxNetwork:
    """A ComplexYOLO graph run by ONNX Runtime, called like the model (`model(images)` -> head tensors)."""

    def __init__(self, path: str, config: Any, threads: int = 1) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
        self.config = config  # detect_frames reads config.anchors

    def __call__(self, images: torch.Tensor) -> list[torch.Tensor]:
        return [torch.from_numpy(h) for h in self.session.run(None, {"bev": images.numpy()})]


def export_onnx(model: torch.nn.Module, folder: str, size: tuple[int, int]) -> tuple[str, str]:
    """(fp32 path, int8 path) of the folded dense model, batch axis dynamic."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    fp32, int8 = os.path.join(folder, "net.onnx"), os.path.join(folder, "net-int8.onnx")
    x = torch.zeros(1, 3, *size)
    torch.onnx.export(model, (x,), fp32, dynamo=False, opset_version=17, input_names=["bev"],
                      dynamic_axes={"bev": {0: "batch"}})
    quantize_dynamic(fp32, int8, weight_type=QuantType.QUInt8)
    return fp32, int8


def networks(sensor: str, folder: str) -> tuple[ComplexYOLODetector, dict[str, Any]]:
    """The shipped detector of `sensor` and each backend's network."""
    det = ComplexYOLODetector.from_pretrained(sensor, sensor=_sensor(sensor))
    _, dense, _ = networks_from_checkpoint(load_checkpoint(pretrained_path(sensor)))
    dense = dense.eval().fuse_batchnorm()
    nets: dict[str, Any] = {"torch-shipped": det.model}
    onnx_paths = export_onnx(copy.deepcopy(dense), folder, tuple(det.bev.size))
    nets["torch-dense"] = dense.to(memory_format=torch.channels_last)
    nets["onnx-fp32"] = OnnxNetwork(onnx_paths[0], dense.config)
    nets["onnx-int8"] = OnnxNetwork(onnx_paths[1], dense.config)
    return det, nets


def _sensor(name: str) -> Any:
    from perception.sensors import get_sensor

    return get_sensor(name)


def agreement(ref: tuple[np.ndarray, np.ndarray, np.ndarray], got: tuple[np.ndarray, np.ndarray, np.ndarray]
              ) -> tuple[bool, float, float]:
    """(same number of boxes, largest centre shift m, largest score change) of one frame; boxes matched
    to the nearest reference centre."""
    if len(ref[0]) != len(got[0]):
        return False, 0.0, 0.0
    if not len(ref[0]):
        return True, 0.0, 0.0
    d = np.linalg.norm(ref[0][:, None, :2] - got[0][None, :, :2], axis=2)
    j = d.argmin(axis=1)
    return True, float(d[np.arange(len(j)), j].max()), float(np.abs(ref[1] - got[1][j]).max())


def run_backends(sensor: str, episodes: int = 3) -> dict[str, Any]:
    """Per backend (call inside `run`, which sets the threads): median detector-frame ms, the ratio to torch-shipped frame by frame, and the agreement."""
    pcs = frames(sensor, episodes)
    with tempfile.TemporaryDirectory() as tmp, torch.inference_mode():
        det, nets = networks(sensor, tmp)

        def frame(net: Any, pc: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            ((b, s, v),) = detect_frames(net, det.velocity, [pc], det.bev, det.dilation, det.detect, det.sensor,
                                         det.heading, refiner=det.refiner)
            return b, s, v

        for net in nets.values():  # warm-up: first calls allocate
            frame(net, pcs[0])
        times: dict[str, list[float]] = {n: [] for n in nets}
        results: dict[str, list[Any]] = {n: [] for n in nets}
        for pc in pcs:
            for name, net in nets.items():
                t0 = time.perf_counter()
                results[name].append(frame(net, pc))
                times[name].append(1e3 * (time.perf_counter() - t0))
    out: dict[str, Any] = {"sensor": sensor, "frames": len(pcs), "boxes": sum(len(r[0]) for r in results["torch-shipped"])}
    for name in nets:
        agree = [agreement(r, g) for r, g in zip(results["torch-shipped"], results[name], strict=True)]
        out[name] = {"ms": statistics.median(times[name]),
                     "ratio": statistics.median(a / b for a, b in zip(times[name], times["torch-shipped"])),
                     "frames_differing": sum(not a[0] for a in agree),
                     "max_shift_m": max(a[1] for a in agree), "max_score_change": max(a[2] for a in agree)}
    return out


def loop_steps_per_second(perception: str, sensor: str, episodes: int, seed: int = 0) -> float:
    """Env steps/s over whole episodes (resets included) with live perception, idle actions."""
    t0 = time.perf_counter()
    steps = sum(1 for _ in _idle_steps({"perception": perception, "sensor": sensor}, episodes, seed))
    return steps / (time.perf_counter() - t0)


def run_loop(sensor: str, episodes: int = 5,
             perceptions: tuple[str, ...] = ("complexyolo", "complexyolo-chassis")) -> list[tuple[str, float, str]]:
    loop_steps_per_second(perceptions[0], sensor, 1, seed=10_000)  # loads the weights and compiles the radar
    base = loop_steps_per_second("oracle", sensor, episodes)
    rows = [(f"env steps/s, oracle, {sensor}", base, "1.00")]
    for p in perceptions:
        v = loop_steps_per_second(p, sensor, episodes)
        rows.append((f"env steps/s, {p} live, {sensor}", v, f"{v / base:.3f}"))
    return rows


def run(sensors: tuple[str, ...] = ("srr", "rdl"), episodes: int = 3, loop_episodes: int = 5,
        threads: int = 1) -> dict[str, Any]:
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with threadpool_limits(threads, user_api="blas"):
            return {"threads": threads, "backends": [run_backends(s, episodes) for s in sensors],
                    "loop": [row for s in sensors for row in run_loop(s, loop_episodes)]}
    finally:
        torch.set_num_threads(before)


def format_results(r: dict[str, Any]) -> str:
    lines = []
    for b in r["backends"]:
        lines += [f"ComplexYOLO detector frame, shipped {b['sensor']} weights, {b['frames']} Overlap frames "
                  f"({b['boxes']} boxes kept by torch-shipped), {r['threads']} thread(s), medians",
                  f"{'backend':14s} {'ms':>8s} {'x shipped':>10s} {'frames differing':>17s} {'max shift m':>12s} "
                  f"{'max score change':>17s}"]
        for name in BACKENDS:
            c = b[name]
            lines.append(f"{name:14s} {c['ms']:8.2f} {c['ratio']:10.2f} {c['frames_differing']:17d} "
                         f"{c['max_shift_m']:12.2e} {c['max_score_change']:17.2e}")
        lines.append("")
    lines.append(format_cases(r["loop"], "x oracle"))
    return "\n".join(lines)


if __name__ == "__main__":
    print(format_results(run()))
