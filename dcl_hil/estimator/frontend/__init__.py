"""LiDAR front end: scan -> typed cylinder detections -> associated measurements (reference §6).

detector = CylinderDetector(FrontEndConfig(cylinders=(CylinderClass("robot", 0.06),
                                                      CylinderClass("landmark", 0.05))))
found = detector.detect(scan)                       # ScanDetections
result = associate(found.detections, [Target.from_position("robot2", p, P), ...])
for d in result.associated: ... d.t, d.z, d.R, d.target
"""

from dcl_hil.estimator.frontend.association import Association, Target, associate
from dcl_hil.estimator.frontend.config import CylinderClass, FrontEndConfig
from dcl_hil.estimator.frontend.detection import Detection, DetectionStatus, ScanDetections
from dcl_hil.estimator.frontend.pipeline import CylinderDetector

__all__ = [
    "Association",
    "CylinderClass",
    "CylinderDetector",
    "Detection",
    "DetectionStatus",
    "FrontEndConfig",
    "ScanDetections",
    "Target",
    "associate",
]
