"""Training data from recorded runs (`perception.datasets.h5`): frames, boxes, augmentation, batches.

A sample is one radar frame with its target boxes (K, 5) = (x, y, length, width, heading)
and speeds (K,) in the sensor frame. Frames whose target truth is invalid or whose box
centre lies outside the BEV region of interest are kept as negatives (no box).

Augmentations act on the point cloud *before* projection so the radar geometry stays
consistent (the views of `views`):

- mirror about the x axis: y -> -y, azimuth -> -azimuth, heading -> -heading; the Doppler
  (radial velocity) is unchanged, because range and the radial component of every
  velocity are invariant under the reflection;
- rotation by a small angle theta about the sensor: (x, y) rotated, azimuth += theta,
  heading += theta; the Doppler is again unchanged (rotation about the sensor keeps
  ranges and radial velocities);
- sparse body (`perception.microdoppler.thin_body`): each labelled body detection of the frame's cars kept
  with one probability drawn per frame from [sparse_body_min_keep, 1], so that the network also learns to
  find a car whose body returns little (from its wheels), as real near-field bodies can;
- object paste (`paste`, the ground-truth sampling of LiDAR detectors): the car of another
  recorded frame, its detections and box, joins the frame where it overlaps no box; each
  car's detections behind the other's box (seen from the sensor) are dropped. The recorded
  catalogues hold one car per frame; without this the detector learns that there is only one.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from perception.bev import BEVConfig, dilate, metre_to_pixel, project
from perception.complexyolo.heading import ego_compensated_frames
from perception.complexyolo.views import view_boxes, view_cloud, wrap_angle
from perception.datasets.h5 import open_info, read_runs
from perception.evaluation.runs import ego_motion_of_run
from perception.microdoppler import thin_body
from perception.sensors import get_sensor
from perception.types import PointCloud

__all__ = ["Augment", "Sample", "augment", "load_samples", "make_batch", "paste", "sample_boxes"]


@dataclass(frozen=True)
class Sample:
    pc: PointCloud
    boxes: np.ndarray  # (K, 5) float64
    speeds: np.ndarray  # (K,) float64, m/s
    run_id: int = -1
    family: str = ""


@dataclass(frozen=True)
class Augment:
    mirror_p: float = 0.5
    max_rotation_deg: float = 5.0
    paste_p: float = 0.0  # probability of pasting a second recorded car into a frame (`paste`)
    sparse_body_p: float = 0.0  # probability of thinning a frame's body detections (`thin_body`)
    sparse_body_min_keep: float = 0.1  # the body fraction kept is uniform in [this, 1]

    def __post_init__(self) -> None:
        for name in ("mirror_p", "paste_p", "sparse_body_p", "sparse_body_min_keep"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not 0.0 <= self.max_rotation_deg <= 45.0:
            raise ValueError(f"max_rotation_deg must be in [0, 45], got {self.max_rotation_deg!r}")


def sample_boxes(truth: np.ndarray, valid: bool, bev: BEVConfig) -> tuple[np.ndarray, np.ndarray]:
    """(boxes (K, 5), speeds (K,)) of one truth row; empty when invalid or off the image."""
    if not valid:
        return np.zeros((0, 5)), np.zeros(0)
    row, col = metre_to_pixel(truth["x"], truth["y"], bev)
    if not (0 <= row < bev.size[0] and 0 <= col < bev.size[1]):
        return np.zeros((0, 5)), np.zeros(0)
    box = np.array([[truth["x"], truth["y"], truth["length"], truth["width"], wrap_angle(truth["heading"])]])
    return box, np.array([float(truth["speed"])])


def load_samples(path: str | os.PathLike[str], split: str | None, bev: BEVConfig) -> list[Sample]:
    """Every frame of the runs of `split` ("train", "test" or None for all) as samples, the Doppler
    compensated by each run's ego motion (`ego_motion_of_run`) as evaluation and the env do."""
    sensor = get_sensor(str(open_info(path)["sensor"]))
    out = []
    for run in read_runs(path, split):
        for i, pc in enumerate(ego_compensated_frames(run.frames, ego_motion_of_run(run), sensor)):
            boxes, speeds = sample_boxes(run.truth[i], bool(run.truth_valid[i]), bev)
            out.append(Sample(pc, boxes, speeds, run.run_id, run.family))
    return out


def augment(sample: Sample, rng: np.random.Generator, config: Augment = Augment(),
            donors: Sequence[Sample] = ()) -> Sample:
    """Paste a car from a random one of `donors` (probability `paste_p`; `paste`), thin the body detections
    (probability `sparse_body_p`; `thin_body`), then mirror (probability `mirror_p`) and rotate (uniform
    +-`max_rotation_deg`) a sample. A draw is taken only for an augmentation that is on, so the draws of the
    others do not depend on it being there."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    if config.paste_p > 0.0 and len(donors) and rng.random() < config.paste_p:
        sample = paste(sample, donors[int(rng.integers(len(donors)))]) or sample
    if config.sparse_body_p > 0.0 and rng.random() < config.sparse_body_p:
        keep = rng.uniform(config.sparse_body_min_keep, 1.0)
        sample = Sample(thin_body(sample.pc, keep, rng), sample.boxes, sample.speeds, sample.run_id, sample.family)
    mirror = rng.random() < config.mirror_p
    theta = np.radians(rng.uniform(-config.max_rotation_deg, config.max_rotation_deg))
    return Sample(view_cloud(sample.pc, mirror, theta), view_boxes(sample.boxes, mirror, theta), sample.speeds.copy(),
                  sample.run_id, sample.family)


def paste(sample: Sample, donor: Sample, clearance_m: float = 0.5) -> Sample | None:
    """`sample` with the car of `donor` (its detections with an object id, its one box and speed) added, or
    None when the donor has not exactly one box or its box comes within `clearance_m` of one of the
    sample's (bounding circles). The pasted detections get a fresh object id; detections of either car
    whose line of sight from the sensor (the origin: one radar, as the paper's RDL) crosses the other
    car's box are dropped (perception.scene.occluded, the scene model's slab test)."""
    from perception.scene import occluded

    if donor.boxes.shape[0] != 1:
        return None
    b = donor.boxes[0]
    reach = 0.5 * np.hypot(sample.boxes[:, 2], sample.boxes[:, 3]) + 0.5 * np.hypot(b[2], b[3]) + clearance_m
    if np.any(np.hypot(sample.boxes[:, 0] - b[0], sample.boxes[:, 1] - b[1]) < reach):
        return None
    own = sample.pc
    new_id = int(own.data["object_id"].max(initial=-1)) + 1
    d = donor.pc.data[donor.pc.data["object_id"] >= 0].copy()
    d["object_id"] = new_id
    pasted = PointCloud(d, own.t)
    # boxes as the occlusion test takes them, (x, y, heading, length, width); an id none of the tested
    # detections carries, so that every box may hide them
    as_occluder = [0, 1, 4, 2, 3]
    keep_own = ~occluded(own, b[None, as_occluder], np.array([new_id]))
    keep_pasted = ~occluded(pasted, sample.boxes[:, as_occluder], np.full(len(sample.boxes), -2))
    merged = np.concatenate([own.data[keep_own], d[keep_pasted]])
    return Sample(PointCloud(merged, own.t), np.concatenate([sample.boxes, donor.boxes]),
                  np.concatenate([sample.speeds, donor.speeds]), sample.run_id, sample.family)


def bev_image(pc: PointCloud, bev: BEVConfig, dilation: int) -> np.ndarray:
    """The detector's input for one frame: projection then dilation, (3, H, W) float32."""
    return dilate(project(pc, config=bev), dilation)


def make_batch(samples: list[Sample], bev: BEVConfig, dilation: int) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """(images (B, 3, H, W) float32 channels_last, list of (K_i, 5) float32 box tensors)."""
    imgs = np.stack([bev_image(s.pc, bev, dilation) for s in samples])
    x = torch.from_numpy(imgs).contiguous(memory_format=torch.channels_last)
    return x, [torch.from_numpy(s.boxes.astype(np.float32)) for s in samples]
