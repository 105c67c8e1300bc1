"""FMCW radar simulation and signal processing.

`RadarSimulator(sensor, fidelity="signal"|"detection", seed=0).scan(targets, t)` -> PointCloud.
Stages: `scene` (scatterers) -> `cube` (IF cube) -> `dsp` (FFT, Burg, integration, peaks) ->
`cfar`; `detection` is the fast statistical model of the same chain.
"""

from perception.radar.cube import LinkBudget
from perception.radar.simulator import FIDELITIES, ProcessingConfig, RadarSimulator
from perception.scene import PointTarget, SceneConfig, VehicleTarget

__all__ = ["FIDELITIES", "LinkBudget", "PointTarget", "ProcessingConfig", "RadarSimulator", "SceneConfig",
           "VehicleTarget"]
