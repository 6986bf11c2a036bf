"""Post-training int8 quantization of agilesight's ONNX models (ONNX Runtime static, QDQ).

Only the convolution trunk is quantized (per-channel int8 weights, uint8 activations, min-max
calibration): the layers that decode boxes, keypoints and heatmaps (the detector head's last 1×1
convolutions, DFL and decode; the refiner's heatmap convolution, soft-argmax and pooled heads)
stay float32, since an 8-bit grid over a whole output row would erase a keypoint's sub-pixel part.
The calibration inputs are what the model sees at run time: letterboxed frames for a one-stage
detector, the crops the two-stage pipeline cuts for a refiner or corner model, taken on images of
a dataset.

Measured on this project's models (``docs/experiments/detector.md``, session 5): the corner model
keeps its accuracy and runs 1.4× (2 threads) to 2× (1 thread) faster on 13 crops; the object refiner
loses keypoint accuracy (its heatmaps come from the quantized top-down path) and the 256 px
one-stage network is not faster (too few channels for int8 kernels to pay off), so the shipped
package quantizes the corner model only.
"""

from __future__ import annotations

import json
import re
import tempfile
from pathlib import Path

import numpy as np

from agilesight.errors import VisionError
from agilesight.vision.detect import Detector, shipped_refiner_path
from agilesight.vision.refiner import load_refiner_file

__all__ = ["TRUNK_PATTERNS", "calibration_inputs", "quantize_onnx_bytes"]

#: node names (of agilesight's own exports, named after the torch modules) of the trunk per role
TRUNK_PATTERNS = {
    "detector": r"^/(b\d+|h\d+|up(_\d+)?|Concat(_[0-3])?)(/|$)|^/head/cv\d\.\d+/cv\d\.\d+\.[01]/",
    "object": r"^/(s\d|up(_\d)?|l\d|Concat(_1)?)(/|$)",
    "corners": r"^/(s\d|up(_\d)?|l\d|Concat(_[12])?)(/|$)",
}
#: at most this many calibration rows (single crops or frames)
MAX_ROWS = 400


def calibration_inputs(
    role: str,
    model_path: Path,
    images: list[np.ndarray],
    detector: str | Path | None = None,
    seed: int = 0,
) -> list[np.ndarray]:
    """(1, C, H, W) float32 inputs of model ``model_path`` (an fp32 ONNX file of ``role``
    "detector", "object" or "corners") as the pipeline feeds it on ``images``: a refiner's
    candidates come from ``detector`` (default: the shipped one-stage model), a corner model's
    objects from ``detector`` and the shipped refiner."""
    if role == "detector":
        det = Detector.load(model_path, refiner=None, backend="onnx", threads=1)
        stage = det
    elif role == "object":
        det = Detector.load(detector, refiner=model_path, corners=None, backend="onnx", threads=1)
        stage = det.refiner
    else:
        ref = shipped_refiner_path()
        if ref is None:
            raise VisionError("a corner model is calibrated behind the shipped refiner; the package has none")
        det = Detector.load(detector, refiner=ref, corners=None, backend="onnx", threads=1)
        det.refiner.corners = load_refiner_file(model_path, 1, "onnx")
        stage = det.refiner.corners
    rows: list[np.ndarray] = []
    run = stage._run

    def tap(x: np.ndarray) -> np.ndarray:
        rows.extend(x[i : i + 1].copy() for i in range(len(x)))
        return run(x)

    stage._run = tap
    det.set_operating_point(conf=0.01)
    for im in images:
        det.detect(im)
    if not rows:
        raise VisionError(f"no {role} inputs on the {len(images)} calibration images (nothing detected)")
    if len(rows) > MAX_ROWS:
        pick = np.random.default_rng(seed).choice(len(rows), MAX_ROWS, replace=False)
        rows = [rows[i] for i in sorted(pick)]
    return rows


def quantize_onnx_bytes(
    onnx_model: bytes, role: str, rows: list[np.ndarray], note: dict | None = None
) -> bytes:
    """int8 QDQ copy of an fp32 agilesight export (its metadata kept, plus ``agilesight_int8``:
    the calibration ``note``)."""
    import onnx
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if role not in TRUNK_PATTERNS:
        raise VisionError(f"unknown model role {role!r} ({', '.join(TRUNK_PATTERNS)})")
    pattern = re.compile(TRUNK_PATTERNS[role])

    class _Rows(CalibrationDataReader):
        def __init__(self, name: str) -> None:
            self._it = iter({name: r} for r in rows)

        def get_next(self):
            return next(self._it, None)

    with tempfile.TemporaryDirectory(prefix="agilesight-int8-") as tmp:
        src, pre, out = (Path(tmp) / n for n in ("fp32.onnx", "pre.onnx", "int8.onnx"))
        src.write_bytes(onnx_model)
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        m = onnx.load(str(pre))
        nodes = [n.name for n in m.graph.node if pattern.search(n.name)]
        if not nodes:
            raise VisionError(f"no {role} trunk layers found in the model (not an agilesight {role} export?)")
        quantize_static(
            str(pre),
            str(out),
            _Rows(m.graph.input[0].name),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            nodes_to_quantize=nodes,
            calibrate_method=CalibrationMethod.MinMax,
        )
        q = onnx.load(str(out))
    keep = {p.key: p.value for p in onnx.load_from_string(onnx_model).metadata_props}
    del q.metadata_props[:]
    for k, v in {
        **keep,
        "agilesight_int8": json.dumps({**(note or {}), "quantized_nodes": len(nodes)}),
    }.items():
        p = q.metadata_props.add()
        p.key, p.value = k, v
    return q.SerializeToString()
