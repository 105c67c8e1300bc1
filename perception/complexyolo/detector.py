"""`ComplexYOLODetector`: a Perceiver that runs ComplexYOLO on the BEV image of each radar frame.

Pipeline per frame: optional input variant (a callable PointCloud -> PointCloud, e.g.
the micro-Doppler databases of `perception.microdoppler.make_variant`) -> `bev.project` ->
`bev.dilate` -> network (`ComplexYOLO.inference_layout`) -> E-RPN decode -> score threshold -> rotated NMS
-> with test-time augmentation, the same for every view and the views' boxes merged (`views`)
-> double-bounce ghost boxes dropped (`multipath.suppress_double_bounce`) -> heading direction
from the Doppler of the box's detections (`heading.resolve_heading`, fixes 180-degree flips)
-> velocity MLP -> speed and heading refined on the chassis's Doppler (`velocity.refine_speeds`,
`heading.refine_headings`) -> the box moved and turned on its detections by the weights' box refiner
(`refine.BoxRefiner`, where they hold one; its corrections averaged with those of the mirror image) ->
`ObjectEstimate` (sensor frame, m, rad, m/s).

Sensor motion. The network, the heading fix and the velocity MLP were trained with a
standing sensor (the paper's RDL set-up): Doppler = radial velocity over ground. Without
`ego_motion` the detector assumes exactly that; `speed` is then the speed over ground and
`vx, vy` = speed * (cos heading, sin heading) the velocity relative to the sensor only
because the sensor stands still. With `ego_motion` (a callable returning the sensor's
(vx, vy, yaw rate) over ground, sensor frame, as `PerceptionContext.ego_motion`), each
frame's Doppler is first turned into Doppler over ground (`heading.ego_compensated`), and
`vx, vy` are reported relative to the sensor (the sensor's velocity subtracted), as
`ObjectEstimate` defines them. The sensor's rotation is neglected.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import math
import numbers
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from perception.bev import BEVConfig, dilate, project
from perception.complexyolo.checkpoint import CheckpointError, load_checkpoint
from perception.complexyolo.config import ModelConfig
from perception.complexyolo.encoding import decode_above
from perception.complexyolo.heading import (
    HeadingConfig,
    ego_compensated,
    ego_compensated_frames,
    refine_headings,
    resolve_heading,
)
from perception.complexyolo.model import ComplexYOLO
from perception.complexyolo.multipath import suppress_double_bounce
from perception.complexyolo.refine import BoxRefiner, RefinerConfig
from perception.complexyolo.rotated import rotated_nms
from perception.complexyolo.velocity import VelocityMLP, refine_speeds
from perception.complexyolo.views import merge_views, unview_boxes, view_cloud
from perception.sensors import RadarSensor
from perception.types import ObjectEstimate, PointCloud

__all__ = ["PRETRAINED", "REFINER_KEYS", "WEIGHTS_DIR", "ComplexYOLODetector", "DetectConfig", "detect_boxes",
           "detect_frames", "estimates_from_boxes", "pretrained_path", "refiner_from_checkpoint"]

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
# shipped weights: name -> file in WEIGHTS_DIR; "<sensor>-nodil" were trained without dilation
PRETRAINED = {"rdl": "rdl.pt", "srr": "srr.pt", "rdl-nodil": "rdl-nodil.pt", "srr-nodil": "srr-nodil.pt"}


def _train_command(name: str) -> str:
    sensor, _, suffix = name.partition("-")
    return (f"precrash record --catalog paper-{sensor} --runs 60 --fidelity signal --sensor {sensor} "
            f"--out data/{sensor}.h5 && precrash train-detector --data data/{sensor}.h5 --preset small "
            f"--dilation {1 if suffix == 'nodil' else 3} --epochs 40 --lr-schedule cosine --train-frames 1000 "
            f"--out {name}_ckpt.pt")


@dataclass(frozen=True)
class DetectConfig:
    score_threshold: float = 0.3
    nms_iou: float = 0.1  # vehicles do not overlap: any real overlap is a duplicate
    max_candidates: int = 64  # best-scored boxes entering NMS
    resolve_heading: bool = True  # turn headings by pi that point against the Doppler motion
    bf16: bool = False  # network under bfloat16 autocast: faster on CPUs with AMX / AVX512-BF16 (README)
    mirror_tta: bool = False  # also run the image mirrored about the x axis and merge both views (`merge_views`)
    # test-time views rotated about the sensor by +-each angle (deg), each mirrored too with mirror_tta;
    # the network runs once per view and `views.merge_views` merges them (`detect_frames`)
    rotation_tta_deg: tuple[float, ...] = ()
    # with several views: the score a view's box needs to join the merge (None: score_threshold); the
    # merged score must still reach score_threshold. Lower, a car some views miss keeps its box (README)
    tta_view_threshold: float | None = None
    # (range m, azimuth deg), e.g. (6, 45): the one-view detector adds the mirror view (merged as with mirror_tta)
    # in the frames with a box nearer than that range from the frame's origin (the RDL: the sensor) and further
    # off its x axis than that azimuth, where one view's heading is least sure: cars beside the sensor, half out
    # of its view. It helps or hurts by a few frames (README), so it is off: None, one view everywhere. Views
    # set by mirror_tta or rotation_tta_deg run in every frame instead
    mirror_tta_near: tuple[float, float] | None = None
    suppress_ghosts: bool = True  # drop boxes where a better box's double-bounce ghost falls (`multipath`)
    refine_speed: bool = True  # MLP speed refined on the rigid chassis's Doppler (`velocity.refine_speeds`)
    refine_heading: bool = True  # heading moved towards the chassis's fitted velocity (`heading.refine_headings`)
    refine_box: bool = True  # box moved and turned on its detections by the weights' refiner (`refine`), if any
    refine_box_mirror: bool = True  # the refiner's corrections averaged with those of the mirror image (`refine`)

    def __post_init__(self) -> None:
        if not 0.0 < self.score_threshold < 1.0:
            raise ValueError(f"score_threshold must be in (0, 1), got {self.score_threshold!r}")
        if not 0.0 <= self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou must be in [0, 1], got {self.nms_iou!r}")
        if int(self.max_candidates) < 1:
            raise ValueError(f"max_candidates must be >= 1, got {self.max_candidates!r}")
        v = self.tta_view_threshold
        if v is not None and not (isinstance(v, numbers.Real) and not isinstance(v, bool) and 0.0 < v < 1.0):
            raise ValueError(f"tta_view_threshold must be None or in (0, 1), got {v!r}")
        angles = self.rotation_tta_deg
        if isinstance(angles, (str, bytes)) or not isinstance(angles, Iterable):
            raise ValueError(f"rotation_tta_deg must be a sequence of angles in (0, 45] deg, got {angles!r}")
        angles = tuple(angles)  # a list from a checkpoint, or any iterable
        if not all(isinstance(a, numbers.Real) and not isinstance(a, bool) and math.isfinite(a) and 0.0 < a <= 45.0
                   for a in angles) or len(set(angles)) < len(angles):
            raise ValueError(f"rotation_tta_deg must be distinct angles in (0, 45] deg, got {angles!r}")
        object.__setattr__(self, "rotation_tta_deg", tuple(float(a) for a in angles))
        near = self.mirror_tta_near
        if near is not None:
            given = near
            near = tuple(near) if isinstance(near, Iterable) and not isinstance(near, (str, bytes)) else ()
            ok = len(near) == 2 and all(isinstance(q, numbers.Real) and not isinstance(q, bool) and math.isfinite(q)
                                        for q in near)
            if not ok or not (near[0] > 0.0 and 0.0 <= near[1] < 180.0):
                raise ValueError("mirror_tta_near must be None or (range m > 0, azimuth deg in [0, 180)), "
                                 f"got {given!r}")
            if v is not None and len(self.views()) == 1:
                raise ValueError("mirror_tta_near cuts both views at score_threshold: tta_view_threshold applies "
                                 "to mirror_tta and rotation_tta_deg only")
            object.__setattr__(self, "mirror_tta_near", tuple(float(x) for x in near))

    def views(self) -> list[tuple[bool, float]]:
        """The test-time views (mirror, rotation rad) the network runs on, the frame itself first."""
        angles = [0.0] + [sign * math.radians(a) for a in self.rotation_tta_deg for sign in (1.0, -1.0)]
        return [(False, a) for a in angles] + ([(True, -a) for a in angles] if self.mirror_tta else [])

    def view_threshold(self, merging: bool) -> float:
        """The score a box of one view needs: `tta_view_threshold` where views are merged, else `score_threshold`."""
        return self.tta_view_threshold if merging and self.tta_view_threshold is not None else self.score_threshold


def detect_boxes(model: ComplexYOLO, images: torch.Tensor, bev: BEVConfig,
                 detect: DetectConfig = DetectConfig()) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes (K, 5) and scores (K,) per image of a (B, 3, H, W) batch after threshold and NMS, the
    mirrored image's merged in with `detect.mirror_tta` (or `mirror_tta_near`; rotated views need the point
    cloud: `detect_frames`)."""
    n = images.shape[0]
    out = _view_boxes(model, images, bev, detect, detect.view_threshold(detect.mirror_tta))
    if detect.mirror_tta:
        out = [_merge_mirror(out[i], out[n + i], detect.score_threshold) for i in range(n)]
    elif detect.mirror_tta_near is not None and not detect.rotation_tta_deg:  # (as detect_frames: one view only)
        out = _mirror_near(model, images, out, bev, detect)
    return out


@torch.inference_mode()
def _view_boxes(model: ComplexYOLO, images: torch.Tensor, bev: BEVConfig, detect: DetectConfig, threshold: float
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes and scores of every image after `threshold` and NMS, in the image's own coordinates; with
    `detect.mirror_tta` those of the mirrored images follow, B more."""
    if detect.mirror_tta:
        images = torch.cat([images, _mirrored(images)])
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=detect.bf16):
        heads = model(images)
    out = []
    for b, s in decode_above([h.float() for h in heads], model.config.anchors, bev, threshold):
        if s.numel() > detect.max_candidates:
            top = s.topk(detect.max_candidates).indices
            b, s = b[top], s[top]
        k = rotated_nms(b.float(), s.float(), detect.nms_iou)
        out.append((b[k].double().numpy(), s[k].double().numpy()))
    return out


def detect_frames(model: ComplexYOLO, velocity: VelocityMLP, pcs: list[PointCloud], bev: BEVConfig, dilation: int,
                  detect: DetectConfig = DetectConfig(), sensor: RadarSensor | None = None,
                  heading: HeadingConfig | None = None, batch_size: int = 8, refiner: BoxRefiner | None = None
                  ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The whole per-frame pipeline after any input variant, batched: (boxes (K, 5),
    scores (K,), speeds (K,) m/s) per point cloud. `sensor`: the set-up, for the mount yaws
    of multi-sensor clouds in the heading fix (None: one radar); `refiner`: the second stage
    (`refine.BoxRefiner`, applied where `detect.refine_box`; None: none)."""
    if refiner is not None and not isinstance(refiner, BoxRefiner):
        raise TypeError(f"refiner must be a BoxRefiner or None, got {type(refiner).__name__}")
    views = detect.views()
    angles = [a for mirror, a in views if not mirror]  # a mirrored view is the flipped image of a rotated one
    out = []
    for k in range(0, len(pcs), batch_size):
        chunk = pcs[k:k + batch_size]
        x = torch.from_numpy(np.stack([dilate(project(view_cloud(pc, False, a) if a else pc, config=bev), dilation)
                                       for a in angles for pc in chunk]))
        # view-major: views[v] of chunk[i] at v * len(chunk) + i
        found = _view_boxes(model, x, bev, detect, detect.view_threshold(len(views) > 1))
        n = len(chunk)
        merged = [found[i] if len(views) == 1 else
                  merge_views([(unview_boxes(found[v * n + i][0], mirror, a), found[v * n + i][1])
                               for v, (mirror, a) in enumerate(views)], detect.score_threshold)
                  for i in range(n)]
        if detect.mirror_tta_near is not None and len(views) == 1:
            merged = _mirror_near(model, x, merged, bev, detect)
        for pc, (boxes, scores) in zip(chunk, merged):
            if detect.suppress_ghosts and boxes.shape[0] > 1:
                keep = suppress_double_bounce(boxes, scores, sensor)
                boxes, scores = boxes[keep], scores[keep]
            if detect.resolve_heading and boxes.shape[0]:
                boxes, _flipped = resolve_heading(pc, boxes, sensor, heading)
            speeds = velocity.predict(pc, boxes) if boxes.shape[0] else np.zeros(0)
            if detect.refine_speed and boxes.shape[0]:
                speeds = refine_speeds(pc, boxes, speeds, sensor)
            if detect.refine_heading and boxes.shape[0]:
                boxes = refine_headings(pc, boxes, speeds, sensor)
            if detect.refine_box and refiner is not None and boxes.shape[0]:  # last: validation runs prefer it
                boxes = refiner.refine(pc, boxes, scores, sensor, mirror=detect.refine_box_mirror)
            out.append((boxes, scores, speeds))
    return out


def _mirror_near(model: ComplexYOLO, images: torch.Tensor, found: list[tuple[np.ndarray, np.ndarray]],
                 bev: BEVConfig, detect: DetectConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """`detect.mirror_tta_near`: the frames of `images` (one view each, boxes `found`) with a box nearer than the
    range and further off the boresight than the azimuth get their mirror image's boxes merged in, as with
    `mirror_tta` (`merge_views`); the others keep their one view."""
    max_range, min_azimuth = detect.mirror_tta_near
    near = [i for i, (boxes, _) in enumerate(found) if boxes.shape[0] and np.any(
        (np.hypot(boxes[:, 0], boxes[:, 1]) < max_range)
        & (np.abs(np.degrees(np.arctan2(boxes[:, 1], boxes[:, 0]))) > min_azimuth))]
    if not near:
        return found
    plain = dataclasses.replace(detect, mirror_tta_near=None)
    mirrored = _view_boxes(model, _mirrored(images[near]), bev, plain, detect.score_threshold)
    out = list(found)
    for i, m in zip(near, mirrored):
        out[i] = _merge_mirror(found[i], m, detect.score_threshold)
    return out


def _mirrored(images: torch.Tensor) -> torch.Tensor:
    """The BEV images mirrored about the x axis: y -> -y is a flip of the columns (the origin sits between two)."""
    return images.flip(-1)


def _merge_mirror(plain: tuple[np.ndarray, np.ndarray], mirrored: tuple[np.ndarray, np.ndarray], threshold: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """A frame's boxes and scores merged with those of its mirror image (in the mirror's coordinates)."""
    return merge_views([plain, (unview_boxes(mirrored[0], True, 0.0), mirrored[1])], threshold)


def pretrained_path(name: str) -> Path:
    """Path of the shipped weights `name` ("rdl" or "srr"); FileNotFoundError, listing what
    exists and how to train them, when absent."""
    if name not in PRETRAINED:
        raise ValueError(f"name must be one of {sorted(PRETRAINED)}, got {name!r}")
    path = WEIGHTS_DIR / PRETRAINED[name]
    if not path.is_file():
        present = sorted(p.name for p in WEIGHTS_DIR.glob("*.pt")) if WEIGHTS_DIR.is_dir() else []
        raise FileNotFoundError(
            f"no shipped ComplexYOLO weights for {name!r}: {path} is missing (present in {WEIGHTS_DIR}: "
            f"{', '.join(present) or 'none'}); train them with `{_train_command(name)}` and copy the "
            f"stripped checkpoint there with `precrash export-detector --checkpoint <ckpt> --out {path}`")
    return path


_THREADPOOLS = None  # threadpoolctl's controller, made at first use (the BLAS libraries loaded by then)


@contextlib.contextmanager
def _threads(n: int | None) -> Iterator[None]:
    """n torch and BLAS threads inside the block (both change the network's last bits), restored after."""
    global _THREADPOOLS
    if n is None:
        yield
        return
    if _THREADPOOLS is None:
        from threadpoolctl import ThreadpoolController

        _THREADPOOLS = ThreadpoolController()
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        with _THREADPOOLS.limit(limits=n, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(previous)


class ComplexYOLODetector:
    """Single-frame radar object detector (Perceiver protocol: `reset`, `update`)."""

    def __init__(self, model: ComplexYOLO, velocity: VelocityMLP, bev: BEVConfig, dilation: int,
                 detect: DetectConfig = DetectConfig(),
                 variant: str | Callable[[PointCloud], PointCloud] | None = None, seed: int = 0,
                 sensor: RadarSensor | None = None, heading: HeadingConfig | None = None,
                 ego_motion: Callable[[], tuple[float, float, float]] | None = None,
                 refiner: BoxRefiner | None = None, threads: int | None = 1) -> None:
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads must be None or an int >= 1, got {threads!r}")
        # torch and BLAS threads of `update` / `boxes` (set around the network, restored after): a fixed count makes a
        # frame's result independent of the caller's torch setting (a perception bank replays live runs bit
        # for bit), and one thread is the fastest in the env loop; None leaves torch's setting alone
        self.threads = threads
        if not isinstance(model, ComplexYOLO):
            raise TypeError(f"model must be a ComplexYOLO, got {type(model).__name__}")
        if not isinstance(velocity, VelocityMLP):
            raise TypeError(f"velocity must be a VelocityMLP, got {type(velocity).__name__}")
        dilate(np.zeros((1, 1), dtype=np.float32), dilation)  # validates dilation
        # a private, BatchNorm-folded copy (the caller's model stays trainable); a model already folded
        # for inference is shared as it is (from_checkpoint's per-process cache)
        self.model = model if model.inference_ready else copy.deepcopy(model).eval().fuse_batchnorm().inference_layout()
        self.velocity = velocity.eval()
        if refiner is not None and not isinstance(refiner, BoxRefiner):
            raise TypeError(f"refiner must be a BoxRefiner or None, got {type(refiner).__name__}")
        self.refiner = refiner.eval() if refiner is not None else None
        self.bev = bev
        self.dilation = int(dilation)
        self.detect = detect
        self.seed = int(seed)
        if sensor is not None and not isinstance(sensor, RadarSensor):
            raise TypeError(f"sensor must be a RadarSensor or None, got {type(sensor).__name__}")
        self.sensor = sensor
        self.heading = heading
        if ego_motion is not None and not callable(ego_motion):
            raise TypeError("ego_motion must be None or a callable returning (vx, vy, yaw_rate)")
        self.ego_motion = ego_motion
        self.variant_name, self._variant = self._make_variant(variant)
        self.reset()

    def _make_variant(self, variant):
        if variant is None or variant == "native":
            return "native", None
        if callable(variant):
            return getattr(variant, "__name__", "custom"), variant
        if not isinstance(variant, str):
            raise TypeError(f"variant must be None, a variant name or a callable PointCloud -> PointCloud, got {variant!r}")
        try:
            from perception.microdoppler import (  # lazy: optional sibling module
                VARIANTS,
                make_variant,
            )
        except ImportError as exc:
            raise ValueError(f"variant {variant!r} needs perception.microdoppler.make_variant: {exc}") from exc
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS} or a callable, got {variant!r}")

        def transform(pc: PointCloud) -> PointCloud:
            # the sensor's mounts give each detection's line of sight on a multi-radar set-up (SRR)
            return make_variant(pc, variant, rng=self._rng, sensor=self.sensor)

        return variant, transform

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def boxes(self, pointcloud: PointCloud) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(boxes (K, 5), scores (K,), speeds (K,) m/s) of one frame, variant applied; detections with a
        non-finite or absurd field are dropped first (`PointCloud.usable`)."""
        if not isinstance(pointcloud, PointCloud):
            raise TypeError(f"pointcloud must be a PointCloud, got {type(pointcloud).__name__}")
        pc = self._variant(pointcloud.usable()) if self._variant is not None else pointcloud.usable()
        ego = self._ego_velocity()
        if ego is not None:
            pc = ego_compensated(pc, ego, self.sensor)
        with _threads(self.threads):
            ((boxes, scores, speeds),) = detect_frames(self.model, self.velocity, [pc], self.bev, self.dilation,
                                                       self.detect, self.sensor, self.heading, refiner=self.refiner)
        return boxes, scores, speeds

    def _ego_velocity(self) -> tuple[float, float] | None:
        if self.ego_motion is None:
            return None
        vx, vy, _yaw_rate = self.ego_motion()
        return float(vx), float(vy)

    def frames(self, pointclouds: list[PointCloud], ego_motion: np.ndarray | None = None
               ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """`boxes` of many frames, batched (evaluation). The variant's generator runs through
        the frames in order, as with `update`. `ego_motion`: None (the sensor stands still) or
        (n_frames, 3) vx, vy m/s, yaw rate rad/s per frame (`Run.ego_motion`), whose velocity
        compensates each frame's Doppler as `update` does with the `ego_motion` callable (which
        this method does not call)."""
        for i, pc in enumerate(pointclouds):
            if not isinstance(pc, PointCloud):
                raise TypeError(f"pointclouds[{i}] must be a PointCloud, got {type(pc).__name__}")
        pcs = [pc.usable() for pc in pointclouds]  # a NaN Doppler would reach the speed estimate
        pcs = [self._variant(pc) if self._variant is not None else pc for pc in pcs]
        pcs = ego_compensated_frames(pcs, ego_motion, self.sensor)
        return detect_frames(self.model, self.velocity, pcs, self.bev, self.dilation, self.detect, self.sensor,
                             self.heading, refiner=self.refiner)

    def update(self, pointcloud: PointCloud, t: float) -> list[ObjectEstimate]:
        if isinstance(t, bool) or not (isinstance(t, numbers.Real) and math.isfinite(t)):
            raise ValueError(f"t must be a finite time in s, got {t!r}")
        boxes, scores, speeds = self.boxes(pointcloud)
        return estimates_from_boxes(boxes, scores, speeds, self._ego_velocity())

    # --- construction from files ---
    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str], variant=None, dilation: int | None = None,
                        detect: DetectConfig | None = None, seed: int = 0, sensor: RadarSensor | None = None,
                        heading: HeadingConfig | None = None,
                        ego_motion: Callable[[], tuple[float, float, float]] | None = None) -> ComplexYOLODetector:
        """Load a checkpoint written by training (`perception.complexyolo.train`).

        `dilation` overrides the one trained with (e.g. 1 for the no-dilation variant). The box refiner
        comes with the file (`precrash fit-refiner`); a file without one detects without it."""
        model, vel, refiner, ck = _inference_network(path)
        try:
            bev = bev_from_dict(ck["bev"])
            det = detect or DetectConfig(**ck["detect"])
        except (TypeError, ValueError) as err:
            raise CheckpointError(f"{os.fspath(path)}: bev or detect settings: {err}") from None
        return cls(model, vel, bev, ck["dilation"] if dilation is None else dilation, det, variant, seed,
                   sensor, heading, ego_motion, refiner)

    @classmethod
    def from_pretrained(cls, name: str, variant=None, **kwargs) -> ComplexYOLODetector:
        """Shipped small-preset weights (perception/weights/<name>.pt): "rdl", "srr" (DIL-3) or
        "rdl-nodil", "srr-nodil" (trained without dilation)."""
        return cls.from_checkpoint(pretrained_path(name), variant=variant, **kwargs)


def networks_from_checkpoint(ck: dict) -> tuple[ModelConfig, ComplexYOLO, VelocityMLP]:
    """(model config, detector network, velocity MLP) with the weights of a loaded checkpoint (`load_checkpoint`)."""
    try:
        mcfg = ModelConfig.from_dict(ck["model_config"])
        model = ComplexYOLO(mcfg)
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"model_config: {err}") from None
    _load_weights(model, ck["model"], "detector")
    velocity = VelocityMLP()
    _load_weights(velocity, ck["velocity"], "velocity MLP")
    return mcfg, model, velocity


def _load_weights(net: torch.nn.Module, state: Any, name: str) -> None:
    """load_state_dict, with a mismatch reported as CheckpointError naming the keys and shapes."""
    try:
        net.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as err:
        detail = " ".join(str(err).split())
        raise CheckpointError(f"the {name} weights do not fit its architecture: {detail}") from None


#: checkpoint keys of the box refiner: weights, `RefinerConfig` fields, how it was fitted
REFINER_KEYS = ("refiner", "refiner_config", "refiner_fit")


def refiner_from_checkpoint(ck: dict) -> BoxRefiner | None:
    """The box refiner of a loaded checkpoint, or None where it holds none."""
    if "refiner" not in ck:
        return None
    try:
        refiner = BoxRefiner(RefinerConfig(**ck["refiner_config"]))
        refiner.load_state_dict(ck["refiner"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"the checkpoint's box refiner is unreadable: {err!r}") from err
    return refiner.eval()


#: Loaded checkpoints, folded for inference, by (real path, mtime, size): an env builds a detector on every reset
_NETWORKS: dict[tuple[str, int, int], tuple[ComplexYOLO, VelocityMLP, BoxRefiner | None, dict]] = {}
_NETWORKS_MAX = 4


def _inference_network(path: str | os.PathLike[str]) -> tuple[ComplexYOLO, VelocityMLP, BoxRefiner | None, dict]:
    """(inference-ready model, velocity MLP, box refiner or None, checkpoint fields bev / dilation / detect) of
    `path`, loaded once per process and file version; detectors share them (inference does not change them)."""
    if not os.path.isfile(path):
        load_checkpoint(path)  # raises the FileNotFoundError that names the file
    st = os.stat(path)
    key = (os.path.realpath(path), st.st_mtime_ns, st.st_size)
    hit = _NETWORKS.get(key)
    if hit is None:
        ck = load_checkpoint(path)
        try:
            _, model, vel = networks_from_checkpoint(ck)
            refiner = refiner_from_checkpoint(ck)
        except CheckpointError as err:
            raise CheckpointError(f"{os.fspath(path)}: {err}") from None
        model = model.eval().fuse_batchnorm().inference_layout()
        if len(_NETWORKS) >= _NETWORKS_MAX:
            _NETWORKS.pop(next(iter(_NETWORKS)))
        hit = _NETWORKS[key] = (model, vel.eval(), refiner,
                                {k: ck[k] for k in ("bev", "dilation", "detect")})
    return hit


def estimates_from_boxes(boxes: np.ndarray, scores: np.ndarray, speeds: np.ndarray,
                         sensor_velocity: tuple[float, float] | None = None) -> list[ObjectEstimate]:
    """`ObjectEstimate`s of detector boxes (K, 5), scores and speeds over ground (m/s):
    vx, vy = speed (cos heading, sin heading) minus the sensor's velocity (None: standing)."""
    ex, ey = sensor_velocity if sensor_velocity is not None else (0.0, 0.0)
    return [
        ObjectEstimate(x=float(b[0]), y=float(b[1]), vx=float(v * math.cos(b[4]) - ex),
                       vy=float(v * math.sin(b[4]) - ey), heading=float(b[4]), length=float(b[2]),
                       width=float(b[3]), speed=float(v), score=float(s))
        for b, s, v in zip(boxes, scores, speeds)
    ]


def bev_to_dict(bev: BEVConfig) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(bev).items()}


def bev_from_dict(d: dict) -> BEVConfig:
    """The `BEVConfig` a checkpoint stores (`bev_to_dict`)."""
    return BEVConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
