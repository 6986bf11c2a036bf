"""agilesight.vision: the keypoint detector (and, in :mod:`agilesight.vision.pose`, pose solvers).

Import-light: nothing heavy (torch, onnxruntime) is imported until used. The public entry point::

    from agilesight.vision import Detector
    det = Detector.load()            # the shipped model
    objects = det.detect(image)      # list[agilesight.detection.KeypointObject], image pixels
"""

from __future__ import annotations

from agilesight.lazy import lazy_exports

__all__ = ["Detector"]

__getattr__, __dir__ = lazy_exports(__name__, {"Detector": "detect"})
