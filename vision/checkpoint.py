"""Checkpoints: save atomically, load safely (``torch.load(weights_only=True)``), rebuild the model.

A checkpoint is a dict of plain types and tensors: ``config`` (:meth:`ModelConfig.to_dict`),
``model`` (state dict of the weights to use, EMA when training had it), optionally ``ema``,
``optimizer``, ``epoch``, ``best_fitness``, ``train_args``, ``sigmas``, ``history``.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path

from agilesight.errors import VisionError
from agilesight.fileio import atomic_write_bytes

__all__ = ["built_from", "load_checkpoint", "load_model", "save_checkpoint"]


def save_checkpoint(path: str | Path, ckpt: dict) -> None:
    """Write ``ckpt`` with ``torch.save`` through an atomic file."""
    import torch

    buf = io.BytesIO()
    torch.save(ckpt, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint with ``weights_only=True``; VisionError (one line) when it is not one."""
    import torch

    p = Path(path)
    if not p.is_file():
        raise VisionError(f"{p}: model file not found")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, zipfile.BadZipFile, EOFError, ValueError, OSError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise VisionError(f"{p}: not a readable agilesight checkpoint ({msg[:120]})") from None
    if not isinstance(ck, dict) or "config" not in ck or "model" not in ck:
        raise VisionError(f"{p}: not an agilesight detector checkpoint (needs fields config and model)")
    return ck


def load_model(path: str | Path, key: str = "model"):
    """(PoseModel in eval mode, checkpoint dict) from a checkpoint file."""
    # vision.model imports torch at its top
    from agilesight.vision.model import ModelConfig, build_model

    ck = load_checkpoint(path)
    model, _ = built_from(path, ck, ModelConfig.from_dict, build_model, "the recorded config", key)
    model.eval()
    return model, ck


def built_from(path, ck: dict, config_from_dict, build, what: str, key: str = "model"):
    """``(model, config)``: the network ``build(config)`` of checkpoint ``ck`` (read from ``path``) with
    its weights ``ck[key]``; a VisionError naming the file when the config or the weights do not fit
    (``what``: the config, as the message names it)."""
    try:
        cfg = config_from_dict(ck["config"])
    except (KeyError, TypeError, ValueError) as e:
        raise VisionError(f"{path}: field config is invalid ({e})") from None
    model = build(cfg)
    try:
        model.load_state_dict(ck[key])
    except (RuntimeError, KeyError, TypeError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise VisionError(f"{path}: weights do not fit {what} ({first[:120]})") from None
    return model, cfg
