"""The perception seam: perceivers selected by name in `config["perception"]`.

A perceiver follows `perception.types.Perceiver` (`reset()`,
`update(pointcloud, t) -> list[ObjectEstimate]`). Radar-based perceivers
(trackers, ComplexYOLO) register here with `needs_pointcloud=True` and get
the radar frame of every cycle; the oracle reads ground truth instead.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from perception.sensors import RadarSensor
from perception.types import ObjectEstimate, Perceiver, PointCloud, VehicleState


@dataclass(frozen=True)
class PerceptionContext:
    """What the environment hands a perceiver factory."""

    sensor: RadarSensor
    rng: np.random.Generator
    # Ground truth of the objects visible now, in the sensor (fusion) frame,
    # each with its velocity relative to the ego: ((state, (vx_rel, vy_rel)), ...).
    truth: Callable[[], list[tuple[VehicleState, tuple[float, float]]]]
    # Every object of the scene in the sensor frame, visible or not (for a radar
    # simulator that does its own occlusion), same layout as `truth`.
    scene: Callable[[], list[tuple[VehicleState, tuple[float, float]]]] | None = None
    # The vehicle bus (CAN speed, yaw rate) now: the sensor frame's velocity over ground
    # (vx, vy) in m/s, sensor axes, and its yaw rate in rad/s. None: a standing sensor.
    ego_motion: Callable[[], tuple[float, float, float]] | None = None


@dataclass(frozen=True)
class PerceiverSpec:
    factory: Callable[[PerceptionContext], Perceiver]
    needs_pointcloud: bool
    doc: str
    uses_torch: bool = False  # run on one torch thread where results must not depend on the thread count
    # what else the estimates depend on, for a perception bank's fingerprint (e.g. the weights' digest)
    identity: Callable[[RadarSensor], dict] | None = None


_REGISTRY: dict[str, PerceiverSpec] = {}


def register_perceiver(name: str, factory: Callable[[PerceptionContext], Perceiver],
                       needs_pointcloud: bool = True, doc: str = "", uses_torch: bool = False,
                       identity: Callable[[RadarSensor], dict] | None = None) -> None:
    if not name or not isinstance(name, str):
        raise ValueError("perceiver name must be a non-empty string")
    _REGISTRY[name] = PerceiverSpec(factory, needs_pointcloud, doc, uses_torch, identity)


def perceiver_names() -> list[str]:
    return sorted(_REGISTRY)


def perceiver_spec(name: str) -> PerceiverSpec:
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown perception {name!r}; known: {perceiver_names()}") from None


class OraclePerceiver:
    """Ground truth of the objects visible at the frame's time. Like every perceiver it reports the
    current frame; the env delays all of them alike (`config["perception_latency_cycles"]`)."""

    def __init__(self, truth: Callable[[], list[tuple[VehicleState, tuple[float, float]]]]) -> None:
        self._truth = truth

    def reset(self) -> None:
        pass

    def update(self, pointcloud: PointCloud, t: float) -> list[ObjectEstimate]:
        return [ObjectEstimate(s.x, s.y, v[0], v[1], s.heading, s.length, s.width, abs(s.speed), 1.0, s.object_id)
                for s, v in self._truth()]


# the identity refuses banks recorded when the oracle delayed its own output (a second delay)
register_perceiver("oracle", lambda ctx: OraclePerceiver(ctx.truth), needs_pointcloud=False,
                   doc="ground truth of the visible objects",
                   identity=lambda sensor: {"reports": "the current frame"})


def _tracker_factory(kind: str) -> Callable[[PerceptionContext], Perceiver]:
    def make(ctx: PerceptionContext) -> Perceiver:
        from perception.tracking import IMMEOTTracker, StandardTracker

        cls = StandardTracker if kind == "standard" else IMMEOTTracker
        # a gap of 20 radar cycles without frames restarts the tracks
        return cls(ctx.sensor, max_dt=20.0 * ctx.sensor.cycle_time_s, ego_motion=ctx.ego_motion)

    return make


register_perceiver("standard", _tracker_factory("standard"), needs_pointcloud=True,
                   doc="DBSCAN + centre-of-gravity constant-velocity Kalman tracker (perception.tracking)")
register_perceiver("imm-eot", _tracker_factory("imm-eot"), needs_pointcloud=True,
                   doc="IMM (CV/CA/CT) extended-object tracker, random matrices + HTG (perception.tracking)")


# --- ComplexYOLO single-frame detector (perception.complexyolo), loaded lazily ---------------
# The sensor of the context picks the shipped weights (perception/weights/<sensor>.pt);
# the variants transform the input at run time (perception.microdoppler.make_variant), the
# model being the one trained on native data, as in the paper.

def _complexyolo_factory(variant: str, weights_suffix: str = "", **detect: object
                         ) -> Callable[[PerceptionContext], Perceiver]:
    """`detect`: DetectConfig fields set over the checkpoint's."""
    def make(ctx: PerceptionContext) -> Perceiver:
        from perception.complexyolo.detector import ComplexYOLODetector, pretrained_path

        # FileNotFoundError naming the missing file, what exists and the training command
        path = pretrained_path(ctx.sensor.name + weights_suffix)
        det = ComplexYOLODetector.from_checkpoint(
            path, variant=variant, seed=int(ctx.rng.integers(2**31)), sensor=ctx.sensor, ego_motion=ctx.ego_motion)
        if detect:
            det.detect = replace(det.detect, **detect)
        return det

    return make


def _weights_identity(weights_suffix: str = "") -> Callable[[RadarSensor], dict]:
    def identity(sensor: RadarSensor) -> dict:
        import hashlib

        from perception.complexyolo.detector import pretrained_path

        path = pretrained_path(sensor.name + weights_suffix)
        return {"weights": path.name, "weights_sha256": hashlib.sha256(path.read_bytes()).hexdigest()}

    return identity


def _register_complexyolo(name: str, variant: str, weights_suffix: str = "", doc: str = "", **detect: object) -> None:
    register_perceiver(name, _complexyolo_factory(variant, weights_suffix, **detect), needs_pointcloud=True, doc=doc,
                       uses_torch=True, identity=_weights_identity(weights_suffix))


_register_complexyolo("complexyolo", "native",
                      doc="ComplexYOLO radar detector, BEV with 3x3 dilation (perception.complexyolo)")
_register_complexyolo("complexyolo-chassis", "chassis",
                      doc="ComplexYOLO on the Chassis variant (micro-Doppler replaced at run time)")
_register_complexyolo("complexyolo-wheelext", "wheelext",
                      doc="ComplexYOLO on the WheelExt variant (wheel detections removed at run time)")
_register_complexyolo("complexyolo-nodil", "native", "-nodil",
                      doc="ComplexYOLO trained and run without radar-image dilation (weights <sensor>-nodil.pt)")
_register_complexyolo("complexyolo-tta", "native", mirror_tta=True, rotation_tta_deg=(3.0, 5.0),
                      doc="ComplexYOLO with test-time augmentation: 10 views (mirror, +-3, +-5 deg), 10 network runs")
