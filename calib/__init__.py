"""Camera models and fisheye calibration.

The models are pure numpy; file formats live in :mod:`agilesight.calib.formats`. Names resolve
lazily so that the command line parser (which imports ``agilesight.app.cli_calib``) stays cheap.
"""

from __future__ import annotations

from agilesight.lazy import lazy_exports

__all__ = ["Camera", "FisheyeCamera", "PinholeCamera"]

__getattr__, __dir__ = lazy_exports(__name__, {name: "camera" for name in __all__})
