"""A detector model folder: every stage, its config (``model.yaml``) and its model card.

Layout::

    DIR/model.yaml      # names each stage's file and input (channels, height, width)
    DIR/MODEL_CARD.md   # what it is, the data, the command, the figures
    DIR/detector.onnx   # the one-stage network (and/or detector.pt)
    DIR/refiner.onnx    # optional second stage
    DIR/corners.onnx    # optional: the refiner's keypoint-crop model

``model.yaml``::

    kind: agilesight-detector
    card: MODEL_CARD.md
    stages:
      detector: {file: detector.onnx, checkpoint: detector.pt, input: [1, 256, 256]}
      refiner: {file: refiner.onnx, checkpoint: refiner.pt, input: [1, 64, 64]}
      corners: {file: corners.onnx, checkpoint: corners.pt, input: [1, 32, 32]}

``file`` is what inference loads (.onnx or .pt), ``checkpoint`` the torch weights that training
starts from (:func:`stage_checkpoint`); either may be left out when the other is given. Reading
a folder checks every field, that each named file exists, and (on loading) that each stage's
recorded input agrees with the file's own config: VisionError, one line naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from agilesight.errors import VisionError
from agilesight.fileio import atomic_write_text

__all__ = [
    "MODEL_YAML",
    "STAGES",
    "ModelFolder",
    "is_model_folder",
    "read_model_folder",
    "write_model_yaml",
]

MODEL_YAML = "model.yaml"
KIND = "agilesight-detector"
#: the stages a folder may hold, in the order they run
STAGES = ("detector", "refiner", "corners")
_SUFFIXES = (".onnx", ".pt")
_STAGE_KEYS = ("file", "checkpoint", "input")


@dataclass
class Stage:
    """One stage: the file inference loads, the checkpoint training starts from, its input (C, H, W)."""

    file: Path | None
    checkpoint: Path | None
    input: tuple[int, int, int]

    def path_for(self, backend: str | None) -> Path:
        """The file to load with ``backend`` ("torch" needs a checkpoint unless ``file`` is one)."""
        if backend == "torch" and (self.file is None or self.file.suffix.lower() != ".pt"):
            if self.checkpoint is None:
                raise VisionError(f"{self.file}: an ONNX stage without a checkpoint runs only with onnx")
            return self.checkpoint
        return self.file if self.file is not None else self.checkpoint  # type: ignore[return-value]


@dataclass
class ModelFolder:
    """A read ``model.yaml``: the folder, its stages (role → :class:`Stage`) and its card."""

    root: Path
    stages: dict[str, Stage] = field(default_factory=dict)
    card: Path | None = None

    def stage(self, role: str) -> Stage | None:
        return self.stages.get(role)


def is_model_folder(path: str | Path | None) -> bool:
    return path is not None and Path(path).is_dir()


def _input(v: object, where: str) -> tuple[int, int, int]:
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, int) and x > 0 for x in v)):
        raise VisionError(
            f"{where}: input must be [channels, height, width] (3 whole numbers > 0), got {v!r}"
        )
    return int(v[0]), int(v[1]), int(v[2])


def _stage_file(root: Path, v: object, where: str) -> Path | None:
    if v is None:
        return None
    if not isinstance(v, str) or not v or Path(v).is_absolute() or ".." in Path(v).parts:
        raise VisionError(f"{where}: expected a file name inside the folder, got {v!r}")
    p = root / v
    if p.suffix.lower() not in _SUFFIXES:
        raise VisionError(f"{where}: {v} is not a model file (.onnx or .pt)")
    if not p.is_file():
        raise VisionError(f"{p}: stage file named in {MODEL_YAML} not found")
    return p


def read_model_folder(path: str | Path) -> ModelFolder:
    """Read and check a model folder's ``model.yaml`` (VisionError naming the file and field)."""
    import yaml

    root = Path(path)
    f = root / MODEL_YAML
    if not root.is_dir():
        raise VisionError(f"{root}: model folder not found")
    if not f.is_file():
        raise VisionError(f"{f}: missing (a model folder names its stages in {MODEL_YAML})")
    try:
        d = yaml.safe_load(f.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise VisionError(f"{f}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(d, dict):
        raise VisionError(f"{f}: expected a mapping with kind and stages")
    if d.get("kind") != KIND:
        raise VisionError(f"{f}: field kind must be {KIND!r}, got {d.get('kind')!r}")
    unknown = sorted(set(d) - {"kind", "stages", "card"})
    if unknown:
        raise VisionError(f"{f}: unknown field {unknown[0]!r} (known: kind, stages, card)")
    st = d.get("stages")
    if not isinstance(st, dict) or "detector" not in st:
        raise VisionError(f"{f}: field stages must be a mapping with at least a detector stage")
    out = ModelFolder(root)
    for role, v in st.items():
        where = f"{f}: stages.{role}"
        if role not in STAGES:
            raise VisionError(f"{where}: unknown stage (known: {', '.join(STAGES)})")
        if not isinstance(v, dict):
            raise VisionError(f"{where}: expected a mapping with file, checkpoint and input")
        bad = sorted(set(v) - set(_STAGE_KEYS))
        if bad:
            raise VisionError(f"{where}: unknown field {bad[0]!r} (known: {', '.join(_STAGE_KEYS)})")
        file = _stage_file(root, v.get("file"), f"{where}.file")
        ck = _stage_file(root, v.get("checkpoint"), f"{where}.checkpoint")
        if file is None and ck is None:
            raise VisionError(f"{where}: names no file (give file and/or checkpoint)")
        if ck is not None and ck.suffix.lower() != ".pt":
            raise VisionError(f"{where}.checkpoint: {ck.name} is not a checkpoint (.pt)")
        out.stages[role] = Stage(file, ck, _input(v.get("input"), f"{where}.input"))
    if "corners" in out.stages and "refiner" not in out.stages:
        raise VisionError(f"{f}: stages.corners needs a refiner stage")
    card = d.get("card")
    if card is not None:
        if not isinstance(card, str) or not (root / card).is_file():
            raise VisionError(f"{f}: field card {card!r}: file not found in {root}")
        out.card = root / card
    return out


def check_input(role: str, path: Path, expected: tuple[int, int, int], got: tuple[int, int, int]) -> None:
    """VisionError when a loaded stage's own input (C, H, W) disagrees with ``model.yaml``."""
    if tuple(expected) != tuple(got):
        raise VisionError(
            f"{path}: {role} stage takes input {list(got)} but {MODEL_YAML} says {list(expected)} "
            "(channels, height, width)"
        )


def write_model_yaml(root: str | Path, stages: dict[str, dict], card: str | None = "MODEL_CARD.md") -> Path:
    """Write ``root/model.yaml`` naming ``stages`` (role → {file, checkpoint, input}), then read
    it back through :func:`read_model_folder` (so a folder written is a folder that loads)."""
    import yaml

    root = Path(root)
    d: dict = {"kind": KIND}
    if card is not None:
        d["card"] = card
    d["stages"] = {
        r: {k: (list(v) if k == "input" else v) for k, v in stages[r].items() if v is not None}
        for r in STAGES
        if r in stages
    }
    f = root / MODEL_YAML
    atomic_write_text(f, yaml.safe_dump(d, sort_keys=False, default_flow_style=None))
    read_model_folder(root)
    return f
