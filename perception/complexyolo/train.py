"""Training loop for ComplexYOLO on recorded runs (`perception.datasets.h5`).

- anchors: k-means on rotated IoU of the training boxes (seeded);
- velocity MLP: fitted on the ground-truth boxes of the training frames (as in the paper);
- detector: Adam (lr 1e-3, paper), mini-batches of augmented frames (mirror, small
  rotations; `data.augment`), shuffled per epoch by ``default_rng([seed, epoch])``;
- validation every `val_every` epochs on the test runs: loss and the simple matching rule
  of `match_metrics` (nearest estimate within 2 m of the ground truth);
- learning rate: constant, or cosine from `lr` at epoch 1 to `lr_min_ratio * lr` at epoch
  `epochs` (a function of the epoch number only, so a resumed run follows the same curve);
- a checkpoint (model, velocity MLP, configs, optimizer, epoch, history) is written
  atomically after every epoch; `resume=` continues from one (optionally on other data);
- `<out stem>.best.pt`: a copy of the checkpoint of the validated epoch with the lowest
  `selection_score` (RMSE x + RMSE y in m + FN rate), written atomically too; scores are
  compared only between epochs validated on the same data (a resume on another recording
  starts a new selection).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from perception.bev import BEVConfig
from perception.complexyolo.anchors import kmeans_anchors
from perception.complexyolo.checkpoint import (
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from perception.complexyolo.config import ModelConfig, preset
from perception.complexyolo.data import (
    Augment,
    Sample,
    augment,
    load_samples,
    make_batch,
)
from perception.complexyolo.detector import (
    REFINER_KEYS,
    DetectConfig,
    bev_from_dict,
    bev_to_dict,
    detect_frames,
    networks_from_checkpoint,
    refiner_from_checkpoint,
)
from perception.complexyolo.loss import LossWeights, yolo_loss
from perception.complexyolo.model import ComplexYOLO
from perception.complexyolo.refine import (
    BoxRefiner,
    RefinerConfig,
    RefinerJitter,
    fit_box_refiner,
)
from perception.complexyolo.velocity import (
    SpeedAugmentation,
    VelocityMLP,
    fit_velocity_mlp,
    velocity_training_set,
)
from perception.datasets.h5 import open_info
from perception.sensors import RadarSensor, get_sensor

__all__ = ["TrainOptions", "best_path", "evaluate_samples", "fit_refiner", "match_metrics", "refit_velocity",
           "selection_score",
           "train"]


@dataclass(frozen=True)
class TrainOptions:
    preset: str = "small"
    dilation: int = 3
    epochs: int = 10
    batch_size: int = 8
    lr: float = 1e-3
    seed: int = 0
    val_every: int = 1
    val_frames: int = 400  # test frames used per validation (evenly spaced), 0 = all
    train_frames: int = 0  # frames drawn per epoch (0 = all training frames)
    mirror_p: float = 0.5
    max_rotation_deg: float = 5.0
    paste_p: float = 0.0  # probability of pasting a second recorded car into a training frame (data.paste)
    sparse_body_p: float = 0.0  # probability of thinning a training frame's body detections (data.augment)
    sparse_body_min_keep: float = 0.1  # the body fraction kept is uniform in [this, 1]
    lr_schedule: str = "constant"  # "constant" | "cosine"
    lr_min_ratio: float = 0.05
    refit_velocity: bool = False  # on resume: refit the velocity MLP on this data's ground truth
    speed_augment: bool = True  # velocity MLP: teach speeds the data lacks (velocity.SpeedAugmentation)
    bf16: bool = False  # forward pass under bfloat16 autocast (loss and weights stay float32)
    image_size: int = 416
    roi_m: float = 40.0

    def __post_init__(self) -> None:
        preset(self.preset)
        for name in ("epochs", "batch_size", "val_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.dilation < 1 or self.dilation % 2 == 0:
            raise ValueError(f"dilation must be an odd integer >= 1, got {self.dilation!r}")
        if self.image_size % 32:
            raise ValueError(f"image_size must be a multiple of 32, got {self.image_size!r}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr!r}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        for name in ("mirror_p", "paste_p", "sparse_body_p", "sparse_body_min_keep"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not 0.0 < self.lr_min_ratio <= 1.0:
            raise ValueError(f"lr_min_ratio must be in (0, 1], got {self.lr_min_ratio!r}")

    def lr_at(self, epoch: int) -> float:
        """Learning rate of epoch `epoch` (1-based)."""
        if self.lr_schedule == "constant" or self.epochs == 1:
            return self.lr
        f = min(max((epoch - 1) / (self.epochs - 1), 0.0), 1.0)
        return self.lr * (self.lr_min_ratio + (1.0 - self.lr_min_ratio) * 0.5 * (1.0 + math.cos(math.pi * f)))


def selection_score(entry: dict) -> float:
    """Model-selection score of a validated history entry: RMSE x + RMSE y (m) + FN rate;
    lower is better; inf when nothing was matched."""
    v = entry.get("val_rmse_x_m", float("nan")) + entry.get("val_rmse_y_m", float("nan")) + entry.get("val_fn_rate", float("nan"))
    return v if math.isfinite(v) else float("inf")


def best_path(out: str | os.PathLike[str]) -> Path:
    """Where training keeps the best validated checkpoint next to `out`."""
    p = Path(out)
    return p.with_name(p.stem + ".best" + p.suffix)


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def match_metrics(truth: list[np.ndarray], truth_speed: list[np.ndarray], est: list[np.ndarray],
                  est_speed: list[np.ndarray], gate_m: float = 2.0) -> dict[str, float]:
    """Simple matching: each ground-truth box takes the nearest estimate within `gate_m`;
    a ground truth without one is a false negative (FN). RMSE over matched pairs:
    x, y (m), heading (deg, wrapped difference), speed (km/h). FP = unmatched estimates."""
    dx, dy, dh, dv = [], [], [], []
    fn = fp = n_gt = 0
    for t, ts, e, es in zip(truth, truth_speed, est, est_speed):
        n_gt += t.shape[0]
        if t.shape[0] == 0:
            fp += e.shape[0]
            continue
        if e.shape[0] == 0:
            fn += t.shape[0]
            continue
        d = np.hypot(t[:, None, 0] - e[None, :, 0], t[:, None, 1] - e[None, :, 1])
        j = d.argmin(1)
        ok = d[np.arange(t.shape[0]), j] <= gate_m
        fn += int((~ok).sum())
        fp += e.shape[0] - len(set(j[ok].tolist()))
        dx.append(e[j[ok], 0] - t[ok, 0])
        dy.append(e[j[ok], 1] - t[ok, 1])
        dh.append(_wrap(e[j[ok], 4] - t[ok, 4]))
        dv.append(es[j[ok]] - ts[ok])

    def rmse(parts, scale=1.0):
        v = np.concatenate(parts) if parts else np.zeros(0)
        return float(np.sqrt(np.mean((v * scale) ** 2))) if v.size else float("nan")

    return {"rmse_x_m": rmse(dx), "rmse_y_m": rmse(dy), "rmse_heading_deg": rmse(dh, 180 / math.pi),
            "rmse_speed_kmh": rmse(dv, 3.6), "fn": fn, "fp": fp, "gt": n_gt,
            "fn_rate": fn / n_gt if n_gt else float("nan")}


def evaluate_samples(model: ComplexYOLO, velocity: VelocityMLP, samples: list[Sample], bev: BEVConfig,
                     dilation: int, detect: DetectConfig = DetectConfig(), batch_size: int = 8,
                     sensor: RadarSensor | None = None, refiner: BoxRefiner | None = None) -> dict[str, float]:
    """`match_metrics` of the detector (and velocity MLP, and box refiner if any) on `samples` (no
    augmentation); `sensor`: the set-up of the data (its mount yaws for the heading check of multi-sensor
    clouds; None: one radar)."""
    model.eval()
    res = detect_frames(model, velocity, [s.pc for s in samples], bev, dilation, detect, sensor=sensor,
                        batch_size=batch_size, refiner=refiner)
    return match_metrics([s.boxes for s in samples], [s.speeds for s in samples], [r[0] for r in res],
                         [r[2] for r in res])


def _fit_velocity(samples: list[Sample], seed: int, speed_augment: bool, sensor: RadarSensor | None,
                  log: Callable[[str], None], what: str) -> VelocityMLP:
    """The velocity MLP fitted on the ground-truth boxes of `samples`, with `SpeedAugmentation` for
    `sensor` when `speed_augment` (and a sensor is known)."""
    data = velocity_training_set((s.pc, s.boxes, s.speeds) for s in samples)
    augment = SpeedAugmentation.for_sensor(sensor) if speed_augment and sensor is not None else None
    velocity, v_rmse = fit_velocity_mlp(data, None, seed=seed, augment=augment)
    how = (f", speeds augmented to {3.6 * augment.max_speed:.0f} km/h" if augment is not None else "")
    log(f"velocity MLP {what} on {data.speeds.size} ground-truth boxes{how}: training RMSE {3.6 * v_rmse:.2f} km/h")
    return velocity


def _recorded(data, bev: BEVConfig, splits: Sequence[str]) -> tuple[list[list[Sample]], RadarSensor, list]:
    """The samples of each split of one dataset or several of one sensor set-up (runs of all files
    pooled), that set-up, and the paths."""
    paths = [data] if isinstance(data, (str, os.PathLike)) else list(data)
    if not paths:
        raise ValueError("data must name at least one recorded dataset")
    sensors = sorted({str(open_info(p)["sensor"]) for p in paths})
    if len(sensors) > 1:
        raise ValueError(f"data files must hold one sensor set-up, got {sensors}")
    return [[x for p in paths for x in load_samples(p, split, bev)] for split in splits], get_sensor(sensors[0]), paths


def refit_velocity(weights: str | os.PathLike[str], data: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
                   out: str | os.PathLike[str], seed: int = 0, speed_augment: bool = True,
                   log: Callable[[str], None] = print) -> Path:
    """Refit only the velocity MLP of `weights` (a checkpoint or exported weights) on the ground-truth
    boxes of the training runs of `data` (one dataset or several of one sensor set-up; with
    `SpeedAugmentation` for that sensor unless `speed_augment` is False) and write the result to `out`
    atomically; everything else is kept and the refit is noted under "velocity_refit". Returns the
    path written."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an integer, got {seed!r}")
    ck = load_checkpoint(weights)
    (samples,), sensor, paths = _recorded(data, bev_from_dict(ck["bev"]), ("train",))
    names = "+".join(os.fspath(p) for p in paths)
    if not any(s.boxes.shape[0] for s in samples):
        raise ValueError(f"{names}: no training frame holds a target box to fit the velocity MLP on")
    velocity = _fit_velocity(samples, seed, bool(speed_augment), sensor, log, "refitted")
    payload = {k: v for k, v in ck.items() if k not in ("format", "format_version")}
    payload["velocity"] = velocity.state_dict()
    payload["velocity_refit"] = {"data": names, "seed": int(seed), "speed_augment": bool(speed_augment)}
    return save_checkpoint(out, payload)


def fit_refiner(weights: str | os.PathLike[str], data: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
                out: str | os.PathLike[str], seed: int = 0, epochs: int = 40, config: RefinerConfig = RefinerConfig(),
                jitter: RefinerJitter = RefinerJitter(), log: Callable[[str], None] = print) -> Path:
    """Fit the box refiner (`refine.fit_box_refiner`) of `weights` (a checkpoint or exported weights) on the
    ground-truth boxes of the training runs of `data` (one dataset or several of one sensor set-up) and write
    the weights with it to `out` atomically; everything else is kept, and the fit is noted under
    "refiner_fit". The refiner never sees the network's boxes, so it stays valid when the network is
    trained on (`train-detector --init` / `--resume` carry it). Returns the path written."""
    ck = load_checkpoint(weights)
    (samples,), sensor, paths = _recorded(data, bev_from_dict(ck["bev"]), ("train",))
    names = "+".join(os.fspath(p) for p in paths)
    frames = [(s.pc, s.boxes) for s in samples if s.boxes.shape[0]]
    if not frames:
        raise ValueError(f"{names}: no training frame holds a target box to fit the box refiner on")
    refiner, stats = fit_box_refiner(frames, seed, config, jitter, sensor, epochs=epochs, log=log)
    log(f"box refiner fitted on {stats['samples']} displaced truth boxes: centre error "
        f"{stats['rmse_shift_m_before']:.3f} -> {stats['rmse_shift_m']:.3f} m, heading "
        f"{stats['rmse_turn_deg_before']:.2f} -> {stats['rmse_turn_deg']:.2f} deg (training inputs)")
    payload = {k: v for k, v in ck.items() if k not in ("format", "format_version")}
    payload["refiner"] = refiner.state_dict()
    payload["refiner_config"] = config.to_dict()
    payload["refiner_fit"] = {"data": names, "seed": int(seed), "epochs": int(epochs),
                              "jitter": dataclasses.asdict(jitter), **stats}
    return save_checkpoint(out, payload)


def _evenly(samples: list, n: int) -> list:
    if n <= 0 or n >= len(samples):
        return samples
    return [samples[i] for i in np.linspace(0, len(samples) - 1, n).round().astype(int)]


def train(data: str | os.PathLike[str] | Sequence[str | os.PathLike[str]], out: str | os.PathLike[str],
          options: TrainOptions = TrainOptions(),
          resume: str | os.PathLike[str] | None = None, progress: bool = True,
          log: Callable[[str], None] = print, samples: tuple[list[Sample], list[Sample]] | None = None,
          init: str | os.PathLike[str] | None = None) -> dict:
    """Train (or resume) a detector on the runs of `data`: one dataset, or several of one sensor set-up
    (the train runs of all files train, the test runs of all files validate); checkpoint to `out`
    after each epoch.

    Returns the final checkpoint payload's ``train`` section (epoch, history, options).
    `samples` = (train, test) replaces reading `data` (used by tests). `init`: weights (a checkpoint or
    exported weights, e.g. the shipped ones) that a new run starts from, with a fresh optimizer and
    epoch 1 (fine-tuning); `resume` instead continues a run with its optimizer and history.
    """
    bev = BEVConfig(roi=(options.roi_m, options.roi_m), size=(options.image_size, options.image_size))
    sensor = None
    if samples is None:
        (train_s, test_s), sensor, paths = _recorded(data, bev, ("train", "test"))
    else:
        train_s, test_s = samples
    if not train_s:
        raise ValueError(f"{data}: no training frames")
    if resume is not None and init is not None:
        raise ValueError("give resume (continue a run) or init (start from weights), not both")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(options.seed)
        return _train(train_s, test_s, bev, out, options, resume, progress, log,
                      "+".join(os.fspath(p) for p in paths) if samples is None else "<samples>", sensor, init)


def _from_weights(path, options: TrainOptions, train_s, log, sensor=None
                  ) -> tuple[ModelConfig, ComplexYOLO, VelocityMLP, dict]:
    """Model, velocity MLP and box-refiner entries (`REFINER_KEYS`) of the weights at `path`, checked
    against `options`."""
    ck = load_checkpoint(path)
    if int(ck["dilation"]) != options.dilation:
        raise ValueError(f"init weights {path} were trained with dilation {ck['dilation']}, "
                         f"options ask for {options.dilation}")
    size, roi = int(ck["bev"]["size"][0]), float(ck["bev"]["roi"][0])
    if (size, roi) != (options.image_size, options.roi_m):
        raise ValueError(f"init weights {path} take {size} px images of {roi} m, options ask for "
                         f"{options.image_size} px of {options.roi_m} m")
    mcfg, model, velocity = networks_from_checkpoint(ck)
    log(f"initialised from {path}")
    if options.refit_velocity:
        velocity = _fit_velocity(train_s, options.seed, options.speed_augment, sensor, log, "refitted")
    return mcfg, model, velocity, {k: v for k, v in ck.items() if k in REFINER_KEYS}


def _train(train_s, test_s, bev, out, options, resume, progress, log, data_id, sensor=None, init=None):
    carried = {}  # the box refiner of the weights trained on: it does not depend on the network (`fit_refiner`)
    if init is not None:
        mcfg, model, velocity, carried = _from_weights(init, options, train_s, log, sensor)
        start, history, best = 1, [], {}
        ck = None
    elif resume is not None:
        ck = load_checkpoint(resume)
        if "train" not in ck or "optimizer" not in ck["train"]:
            raise CheckpointError(f"{resume}: has no training state (shipped weights cannot be resumed)")
        mcfg, model, velocity = networks_from_checkpoint(ck)
        carried = {k: v for k, v in ck.items() if k in REFINER_KEYS}
        start = int(ck["train"]["epoch"]) + 1
        history = list(ck["train"]["history"])
        best = dict(ck["train"].get("best", {}))
        if best.get("data") != data_id:
            best = {}
        log(f"resumed from {resume} after epoch {start - 1}")
        if options.refit_velocity:
            velocity = _fit_velocity(train_s, options.seed, options.speed_augment, sensor, log, "refitted")
    else:
        boxes = np.concatenate([s.boxes for s in train_s if s.boxes.shape[0]] or [np.zeros((0, 5))])
        anchors = kmeans_anchors(boxes, np.random.default_rng([options.seed, 1]))
        mcfg = preset(options.preset, anchors=anchors)
        model = ComplexYOLO(mcfg)
        velocity = _fit_velocity(train_s, options.seed, options.speed_augment, sensor, log, "fitted")
        log("anchors (l, w, heading deg): " + ", ".join(f"({a[0]:.2f}, {a[1]:.2f}, {math.degrees(a[2]):.0f})"
                                                          for a in anchors))
        start, history, best = 1, [], {}
        ck = None
    model = model.to(memory_format=torch.channels_last)
    refiner = refiner_from_checkpoint(carried)
    opt = torch.optim.Adam(model.parameters(), lr=options.lr)
    if ck is not None:
        opt.load_state_dict(ck["train"]["optimizer"])
    aug = Augment(options.mirror_p, options.max_rotation_deg, options.paste_p, options.sparse_body_p,
                  options.sparse_body_min_keep)
    weights = LossWeights()
    detect = DetectConfig()
    val_s = _evenly(test_s, options.val_frames)
    for epoch in range(start, options.epochs + 1):
        rng = np.random.default_rng([options.seed, epoch])
        order = rng.permutation(len(train_s))
        if options.train_frames:
            order = order[:options.train_frames]
        for group in opt.param_groups:
            group["lr"] = options.lr_at(epoch)
        model.train()
        t0 = time.perf_counter()
        total, n_batches = 0.0, 0
        bar = tqdm(range(0, len(order), options.batch_size), desc=f"epoch {epoch}/{options.epochs}",
                   disable=not progress, unit="batch")
        for k in bar:
            batch = [augment(train_s[i], rng, aug, train_s) for i in order[k:k + options.batch_size]]
            x, targets = make_batch(batch, bev, options.dilation)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=options.bf16):
                heads = model(x)
            loss, _parts = yolo_loss([h.float() for h in heads], targets, mcfg.anchors, bev, weights)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach())
            n_batches += 1
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
        elapsed = time.perf_counter() - t0
        entry = {"epoch": epoch, "lr": options.lr_at(epoch), "train_loss": total / max(n_batches, 1),
                 "frames_per_s": len(order) / elapsed if elapsed > 0 else float("nan")}
        if val_s and (epoch % options.val_every == 0 or epoch == options.epochs):
            entry.update({f"val_{k}": v for k, v in
                          evaluate_samples(model, velocity, val_s, bev, options.dilation, detect,
                                           sensor=sensor, refiner=refiner).items()})
        history.append(entry)
        log("  ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in entry.items()))
        payload = {
            "model_config": mcfg.to_dict(), "bev": bev_to_dict(bev), "dilation": options.dilation,
            "model": model.state_dict(), "velocity": velocity.state_dict(),
            "detect": dataclasses.asdict(detect), **carried,
            "train": {"epoch": epoch, "history": history, "options": dataclasses.asdict(options),
                      "optimizer": opt.state_dict(), "best": best},
        }
        score = selection_score(entry)
        if "val_fn" in entry and score < best.get("score", float("inf")):
            best.update(score=score, epoch=epoch, data=data_id)
            save_checkpoint(best_path(out), payload)
            log(f"best so far (epoch {epoch}, score {score:.4f}): {best_path(out)}")
        save_checkpoint(out, payload)
    return {"epoch": options.epochs, "history": history, "options": dataclasses.asdict(options)}
