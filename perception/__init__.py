"""Standalone automotive-radar perception toolkit (types, sensors, simulators, detectors, trackers).

Nothing here imports `precrash_env` or `policies` (checked by import-linter in `make test`).
"""

from perception.types import ObjectEstimate, Part, Perceiver, PointCloud, VehicleState

__all__ = ["ObjectEstimate", "Part", "Perceiver", "PointCloud", "VehicleState"]
