"""Export a checkpoint to ONNX (with the model config as metadata) or TorchScript.

A refiner checkpoint (:mod:`agilesight.vision.refiner`) exports to ONNX with a dynamic batch of
crops and its config in the ``agilesight_refiner`` metadata. ``int8``: an ONNX export with its
convolution trunk quantized, calibrated on a dataset's images (:mod:`agilesight.vision.quantize`).

The exported detector graph takes ``images`` (1, C, H, W) float32 in [0, 1] at the model's ``imgsz`` and
returns ``output`` (1, 4 + nc + 3K, A): the decoded boxes, class probabilities and keypoints of
:func:`agilesight.vision.model.decode_outputs` (input pixels).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

from agilesight.errors import VisionError

__all__ = ["export_model", "export_onnx_bytes", "onnx_bytes"]


def onnx_bytes(
    model, x, input_name: str, meta_key: str, meta: dict, dynamic_batch: bool = False, opset: int = 17
) -> bytes:
    """ONNX bytes of an eval-mode torch module traced on ``x`` (TorchScript-based exporter, no
    onnxscript), with ``meta`` as JSON under ``meta_key`` in the model metadata; ``dynamic_batch``
    leaves the first axis of input and output free."""
    import onnx
    import torch

    model = model.eval()
    axes = {input_name: {0: "n"}, "output": {0: "n"}} if dynamic_batch else None
    buf = io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(
            model,
            (x,),
            buf,  # type: ignore[arg-type]  # torch.onnx.export writes to a file object too
            input_names=[input_name],
            output_names=["output"],
            dynamic_axes=axes,
            opset_version=opset,
            dynamo=False,
        )
    m = onnx.load_from_string(buf.getvalue())
    prop = m.metadata_props.add()
    prop.key = meta_key
    prop.value = json.dumps(meta)
    return m.SerializeToString()


def export_onnx_bytes(model, opset: int = 17) -> bytes:
    """The ONNX bytes of an eval-mode :class:`PoseModel` (its config as ``agilesight_config``)."""
    import torch

    h, w = model.cfg.imgsz
    x = torch.zeros(1, model.cfg.in_channels, h, w)
    return onnx_bytes(model, x, "images", "agilesight_config", model.cfg.to_dict(), opset=opset)


def export_model(
    model_path: str | Path,
    fmt: str,
    out: str | Path,
    int8_data: str | Path | None = None,
    calib_images: int = 60,
    detector: str | Path | None = None,
) -> Path:
    """Write ``out`` from checkpoint ``model_path`` in ``fmt`` "onnx" or "torchscript"; with
    ``int8_data`` (a data.yaml) an int8 ONNX calibrated on ``calib_images`` of its training images
    (a refiner's candidates from ``detector``, default the shipped one-stage model)."""
    import torch

    from agilesight.fileio import atomic_write_bytes
    from agilesight.vision.checkpoint import load_checkpoint, load_model

    out = Path(out)
    if int8_data is not None and fmt != "onnx":
        raise VisionError(f"int8 quantization is for the onnx format, not {fmt}")
    if load_checkpoint(model_path).get("kind") == "refiner":
        return _export_refiner(model_path, fmt, out, int8_data, calib_images, detector)
    model, _ = load_model(model_path)
    if fmt == "onnx" and int8_data is not None:
        atomic_write_bytes(
            out,
            _int8(export_onnx_bytes(model), "detector", model.cfg.in_channels, int8_data, calib_images, None),
        )
    elif fmt == "onnx":
        atomic_write_bytes(out, export_onnx_bytes(model))
    elif fmt == "torchscript":
        h, w = model.cfg.imgsz
        x = torch.zeros(1, model.cfg.in_channels, h, w)
        with torch.no_grad():
            ts = torch.jit.trace(model, x, check_trace=False)
        buf = io.BytesIO()
        torch.jit.save(ts, buf, _extra_files={"agilesight_config.json": json.dumps(model.cfg.to_dict())})
        atomic_write_bytes(out, buf.getvalue())
    else:
        raise VisionError(f"unknown export format {fmt!r} (onnx or torchscript)")
    return out


def _export_refiner(model_path, fmt: str, out: Path, int8_data, calib_images: int, detector) -> Path:
    """A refiner checkpoint (:mod:`agilesight.vision.refiner`) → ONNX (dynamic batch of crops)."""
    from agilesight.fileio import atomic_write_bytes
    from agilesight.vision.refiner import export_refiner_onnx_bytes, load_refiner_checkpoint

    if fmt != "onnx":
        raise VisionError(f"{model_path}: a refiner exports to onnx only (not {fmt})")
    model, cfg = load_refiner_checkpoint(model_path)
    b = export_refiner_onnx_bytes(model, cfg)
    if int8_data is not None:
        b = _int8(b, cfg.role, 1, int8_data, calib_images, detector)
    atomic_write_bytes(out, b)
    return out


def _int8(fp32: bytes, role: str, channels: int, data, n_images: int, detector) -> bytes:
    """int8 bytes of the fp32 export ``fp32`` of ``role``, calibrated on ``n_images`` random
    training images of dataset ``data``."""
    import tempfile

    import numpy as np

    from agilesight.vision.data import load_split, read_image
    from agilesight.vision.quantize import calibration_inputs, quantize_onnx_bytes

    if n_images < 1:
        raise VisionError(f"--calib-images must be >= 1, got {n_images}")
    _, ims = load_split(data, "train")
    pick = np.random.default_rng(0).choice(len(ims), min(n_images, len(ims)), replace=False)
    images = [read_image(ims[i].image_path, channels) for i in sorted(pick)]
    with tempfile.TemporaryDirectory(prefix="agilesight-export-") as tmp:
        p = Path(tmp) / "fp32.onnx"
        p.write_bytes(fp32)
        rows = calibration_inputs(role, p, images, detector)
    note = {
        "data": str(data),
        "images": len(images),
        "rows": len(rows),
        "detector": str(detector or "shipped"),
    }
    return quantize_onnx_bytes(fp32, role, rows, note)
