"""Trackers on radar point clouds: `StandardTracker` (centre of gravity + CV Kalman) and
`IMMEOTTracker` (IMM over CV / CA / CT with random-matrix extent and HTG pseudo-measurements).

Both follow `perception.types.Perceiver`: `reset()`, `update(pointcloud, t) -> list[ObjectEstimate]`,
and are composed of parts in their own modules: `models` (motion models), `kalman`,
`rmm` (extent), `htg` (truncation bounds, pseudo-measurements), `imm` (log-domain mixing),
`measurement` (DBSCAN clusters), `management` (association, initiation, deletion).
Both take an optional `ego_motion()` callable (the vehicle bus: sensor velocity over ground
and yaw rate, see `perception.tracking.base`) and then report speed and heading over ground.
"""

from perception.tracking.base import MAX_FRAME_DETECTIONS
from perception.tracking.imm_eot import IMMEOTConfig, IMMEOTTracker
from perception.tracking.management import ManagementConfig
from perception.tracking.measurement import ClusterConfig
from perception.tracking.models import CAModel, CTModel, CVModel
from perception.tracking.standard import StandardTracker, StandardTrackerConfig

__all__ = ["MAX_FRAME_DETECTIONS", "CAModel", "CTModel", "CVModel", "ClusterConfig", "IMMEOTConfig", "IMMEOTTracker", "ManagementConfig",
           "StandardTracker", "StandardTrackerConfig"]
