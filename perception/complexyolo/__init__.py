"""ComplexYOLO (CSP-Darknet53 + SPP + PANet + E-RPN heads) on radar BEV images, with a velocity MLP.

Modules: config (presets), model, rotated (rotated IoU / NMS in torch), encoding (E-RPN
encode / decode), anchors (k-means on rotated IoU), loss, data (HDF5 runs, augmentation),
velocity (MLP; speed refined on the chassis's Doppler), heading (Doppler direction fix of
180-degree flips; heading refined on the chassis's velocity profile), multipath (double-bounce ghost
boxes), views (mirror and rotation views of a frame, merging the boxes of several: test-time
augmentation), refine (second stage: the box moved and turned on its detections), train (loop),
checkpoint (format, export), detector (`ComplexYOLODetector`), evaluate (the paper's
Tables II-IV on recorded runs). Shipped weights: perception/weights/<sensor>.pt.
"""

from perception.complexyolo.config import PRESETS, ModelConfig, preset
from perception.complexyolo.detector import ComplexYOLODetector, DetectConfig

__all__ = ["PRESETS", "ComplexYOLODetector", "DetectConfig", "ModelConfig", "preset"]
