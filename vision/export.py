"""Export a checkpoint to ONNX (with the model config as metadata) or TorchScript.

A refiner checkpoint (:mod:`agilesight.vision.refiner`) exports to ONNX with a dynamic batch of
crops and its config in the ``agilesight_refiner`` metadata.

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
            buf,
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


def export_model(model_path: str | Path, fmt: str, out: str | Path) -> Path:
    """Write ``out`` from checkpoint ``model_path`` in ``fmt`` "onnx" or "torchscript"."""
    import torch

    from agilesight.fileio import atomic_write_bytes
    from agilesight.vision.checkpoint import load_checkpoint, load_model

    out = Path(out)
    if load_checkpoint(model_path).get("kind") == "refiner":
        return _export_refiner(model_path, fmt, out)
    model, _ = load_model(model_path)
    if fmt == "onnx":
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


def _export_refiner(model_path: str | Path, fmt: str, out: Path) -> Path:
    """A refiner checkpoint (:mod:`agilesight.vision.refiner`) → ONNX (dynamic batch of crops)."""
    from agilesight.fileio import atomic_write_bytes
    from agilesight.vision.refiner import export_refiner_onnx_bytes, load_refiner_checkpoint

    if fmt != "onnx":
        raise VisionError(f"{model_path}: a refiner exports to onnx only (not {fmt})")
    model, cfg = load_refiner_checkpoint(model_path)
    atomic_write_bytes(out, export_refiner_onnx_bytes(model, cfg))
    return out
