"""The networks of the detector and the refiner as callables, shared by both stages.

- :func:`onnx_bytes` / :func:`export_onnx_bytes`: ONNX bytes of a torch module (a :class:`PoseModel`
  with its config as metadata);
- :func:`onnx_session`, :func:`torch_runner`: an ONNX Runtime session or a torch module as
  ``(B, …) float32 array → output array``;
- :func:`load_onnx`: the config and runner of an agilesight ONNX export.

torch, onnx and onnxruntime load when a function here first needs them.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from agilesight.errors import VisionError

__all__ = ["export_onnx_bytes", "load_onnx", "onnx_bytes", "onnx_session", "torch_runner"]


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


def onnx_session(model: str | bytes, threads: int, where: str):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")  # shared CPUs: no busy-wait
    try:
        sess = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own exception types
        raise VisionError(f"{where}: not a loadable ONNX model ({str(e).splitlines()[0][:120]})") from None
    name = sess.get_inputs()[0].name

    def run(x: np.ndarray) -> np.ndarray:
        return sess.run(None, {name: x})[0]

    return run, sess


def torch_runner(model):
    """``(B, …) float32 array → output array`` through a torch module, without autograd."""
    import torch

    def run(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return model(torch.from_numpy(x)).numpy()

    return run


def load_onnx(
    p: Path,
    threads: int,
    key: str = "agilesight_config",
    parse=None,
    hint: str = "export it with vision export",
):
    """(config, run) of an agilesight ONNX export: its config is JSON under metadata ``key``,
    read by ``parse`` (default :meth:`ModelConfig.from_dict`)."""
    # vision.model imports torch at its top; an ONNX detector's config class comes from there
    from agilesight.vision.model import ModelConfig

    parse = parse or ModelConfig.from_dict
    run, sess = onnx_session(str(p), threads, str(p))
    meta = sess.get_modelmeta().custom_metadata_map
    if key not in meta:
        raise VisionError(f"{p}: ONNX file lacks the {key} metadata ({hint})")
    try:
        cfg = parse(json.loads(meta[key]))
    except (KeyError, TypeError, ValueError) as e:
        raise VisionError(f"{p}: {key} metadata is invalid ({e})") from None
    return cfg, run
