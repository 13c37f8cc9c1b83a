"""Estimators: pure numpy/scipy, no bytes, ports or simulators (see DESIGN.md).

Sub-modules: `frontend` (LiDAR scan -> cylinder detections), `sync` (time alignment), `frames`
(initial relative-frame bootstrap); the filters live in their own modules.
"""
