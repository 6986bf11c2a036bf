"""``vision finetune``: adapt every stage of a model folder to a user's own labelled frames.

Steps, all under ``--out`` (``OUT/checkpoints/`` holds the work, ``OUT/`` the finished model folder):

1. check everything it reads before writing anything: the init model folder (every stage needs its
   ``.pt`` checkpoint), the dataset (train and val splits with images, readable labels, classes the
   model knows by name), the renders dataset when given;
2. normalise the labels as people make them into ``checkpoints/data`` (classes mapped onto the
   model's by name, boxes missing or not holding the keypoints rebuilt from the keypoints; a
   missing visibility column is read as v = 2 by the YOLO reader), negatives kept;
3. mix in renders so that nothing is forgotten: ``--renders DATA.yaml``, else a small set rendered
   with PyBullet into ``checkpoints/renders`` (as many as the user's train images, 16–200);
4. the before figures (the init model on the val split, and on the renders' val split);
5. train the one-stage network (:mod:`agilesight.vision.train`), then the refiner and the corner
   model (:mod:`agilesight.vision.refiner_train`, candidates from the new one-stage network), each
   from the init's weights, within its share of the time budget (:data:`STAGE_SHARE`), with a
   checkpoint each epoch; ``--resume`` goes on where a run stopped, stages done stay done;
6. write the model folder (``.pt`` and float ``.onnx`` per stage, ``model.yaml``) and its model
   card with the before/after table: recall, precision and corner error by the corner-match rule
   (:func:`agilesight.vision.metrics.corner_match`).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agilesight.datasets.labels import make_object
from agilesight.datasets.synth.dataset_writer import RenderJob, default_camera, render_dataset
from agilesight.datasets.synth.sampler import SamplerConfig
from agilesight.datasets.yolo import YoloWriter, find_data_yaml, read_data_yaml, read_yolo
from agilesight.detection import box_from_keypoints
from agilesight.errors import DatasetError, UsageError, VisionError
from agilesight.fileio import atomic_write_bytes, atomic_write_text
from agilesight.objects import FLIP_IDX, KPT_SHAPE
from agilesight.progress import progress, progress_bar
from agilesight.vision.checkpoint import load_checkpoint, load_model
from agilesight.vision.detect import Detector, shipped_model_dir
from agilesight.vision.export import export_onnx_bytes
from agilesight.vision.model_folder import read_model_folder, write_model_yaml
from agilesight.vision.refiner import export_refiner_onnx_bytes, load_refiner_checkpoint
from agilesight.vision.refiner_train import RefinerTrainArgs, train_refiner
from agilesight.vision.train import TrainArgs, train
from agilesight.vision.val import validate

__all__ = ["FinetuneArgs", "STAGE_SHARE", "VAL_SELECT", "finetune", "normalise_objects", "unlabelled_classes"]

#: each stage's share of the training time
STAGE_SHARE = {"detector": 0.5, "refiner": 0.3, "corners": 0.2}
#: val images (evenly spaced) the one-stage trainer validates on each epoch to keep its best weights
VAL_SELECT = 64
STATE = "state.json"


@dataclass
class FinetuneArgs:
    data: str
    out: str
    init: str | None = None  # a model folder; None: the shipped one
    minutes: float = 30.0
    renders: str | None = None  # a rendered dataset to mix in; None: render ``n_renders``
    n_renders: int = 0  # 0: as many as the user's train images, 16–200
    resume: bool = False
    threads: int = 1
    seed: int = 0
    batch: int = 16
    command: str = ""  # the command line, for the model card


def _model_names(names: dict[int, str]) -> dict[str, int]:
    return {str(v).lower(): int(k) for k, v in names.items()}


def _check_classes(ds, model_names: dict[int, str], where: str) -> dict[int, int]:
    """Dataset class id → the model's, by name; DatasetError naming a class the model lacks."""
    known = _model_names(model_names)
    out = {}
    for cid, name in sorted(ds.names.items()):
        key = str(name).lower()
        if key not in known:
            raise DatasetError(
                f"{where}: class {cid} {name!r} is not one the model knows "
                f"({', '.join(model_names.values())})"
            )
        out[int(cid)] = known[key]
    return out


def normalise_objects(objects: list, class_map: dict[int, int], width: int, height: int) -> list:
    """Labels as people make them → what training wants: the model's class ids; a box that is
    missing (degenerate) or does not hold the labelled keypoints is grown to hold them."""
    out = []
    for o in objects:
        kp = np.array(o.keypoints, float)
        vis = kp[:, 2] > 0
        if not vis.any():
            continue
        kb = box_from_keypoints(kp)
        b = np.asarray(o.box_xyxy, float)
        if b[2] - b[0] < 1 or b[3] - b[1] < 1:
            b = kb
        else:
            b = np.array([min(b[0], kb[0]), min(b[1], kb[1]), max(b[2], kb[2]), max(b[3], kb[3])])
        b = np.clip(b, -0.5, [width - 0.5, height - 0.5, width - 0.5, height - 0.5])
        out.append(make_object(class_map[o.class_id], kp, b, name=o.name))
    return out


def unlabelled_classes(images: list, class_map: dict[int, int], model_names: dict[int, str]) -> list[int]:
    """The model's classes that no train label uses while another class is labelled: classes the
    user's labels leave out (gates labelled, poles not), whose scores training then leaves alone on
    the user's frames instead of teaching that those objects are background."""
    used = {class_map[o.class_id] for im in images for o in im.objects if o.class_id in class_map}
    return sorted(set(model_names) - used) if used else []


def _read(data: str, model_names: dict[int, str], need_val: bool = True):
    """(dataset, class map, train images, val images) of a YOLO dataset, checked."""
    yml = find_data_yaml(data)
    ds = read_yolo(yml, read_meta=False)
    cmap = _check_classes(ds, model_names, str(yml))
    tr, va = ds.split("train"), ds.split("val")
    if not tr:
        raise DatasetError(f"{yml}: split 'train' has no images")
    if need_val and not va:
        raise DatasetError(f"{yml}: split 'val' has no images (the before/after table is measured on it)")
    for im in tr + va:
        if im.width < 32 or im.height < 32:
            raise DatasetError(f"{im.image_path}: image size {im.width}x{im.height} is under 32 px")
    return ds, cmap, tr, va


def _init_folder(init: str | None):
    root = Path(init) if init is not None else shipped_model_dir()
    folder = read_model_folder(root)
    for role in ("detector", "refiner", "corners"):
        st = folder.stage(role)
        if st is None:
            raise VisionError(f"{root / 'model.yaml'}: no {role} stage (finetune adapts all three)")
        if st.checkpoint is None and (st.file is None or st.file.suffix.lower() != ".pt"):
            raise VisionError(f"{root / 'model.yaml'}: stage {role} has no checkpoint (.pt) to train from")
    det = Detector.load(root, threads=1)  # checks every stage against model.yaml
    return root, folder, det


def _ckpt(folder, role: str) -> Path:
    st = folder.stage(role)
    return st.checkpoint if st.checkpoint is not None else st.file


def _state(ck: Path) -> dict:
    f = ck / STATE
    return json.loads(f.read_text()) if f.is_file() else {}


def _save_state(ck: Path, state: dict) -> None:
    atomic_write_text(ck / STATE, json.dumps(state, indent=1) + "\n")


def _trainer_spent(last: Path) -> float:
    """Training seconds recorded in a trainer's ``last.pt`` (0 when there is none)."""
    if not last.is_file():
        return 0.0
    return float(load_checkpoint(last).get("elapsed_s", 0.0))


def _start_stage(state: dict, role: str, ck: Path, elapsed: float) -> tuple[bool, float]:
    """(resume the stage's trainer?, seconds it has trained already); records the stage as the
    current one in ``state``."""
    last = ck / role / "last.pt"
    if state.get("current") != role:
        state["current"], state["current_started"] = role, elapsed
    return last.is_file(), _trainer_spent(last)


def _end_stage(state: dict, role: str, seconds: float) -> None:
    state["stage_seconds"][role] = seconds
    state["done"].append(role)
    state.pop("current", None)
    state.pop("current_started", None)


def _figures(det, ims: list) -> dict:
    m = validate(det, ims, progress_desc=None)
    return {"corner_match": m["corner_match"], "kpt_px_error_mean": m["kpt_px_error_mean"]}


def _render(ck: Path, n: int, seed: int, mono: bool, log) -> Path:

    out = ck / "renders"
    job = RenderJob(
        out=out,
        n_images=n,
        config=SamplerConfig(seed=seed, mono=mono, seq_len=2, val_fraction=0.2),
        camera=default_camera(),
    )
    log(f"rendering {n} synthetic frames to mix in → {out}")
    render_dataset(job, progress=lambda it, total: progress(it, "render", total))
    return out / "data.yaml"


def _write_mix(ck: Path, data_yaml: Path, renders_yaml: Path, names: dict[int, str]) -> Path:
    import yaml

    mine, rend = read_data_yaml(data_yaml), read_data_yaml(renders_yaml)
    d = {
        "train": [str(p.resolve()) for p in mine.splits["train"] + rend.splits.get("train", [])],
        "val": [str(p.resolve()) for p in mine.splits["val"]],
        "names": {int(k): v for k, v in names.items()},
        "kpt_shape": list(KPT_SHAPE),
        "flip_idx": list(FLIP_IDX),
    }
    f = ck / "mix.yaml"
    atomic_write_text(f, yaml.safe_dump(d, sort_keys=False, default_flow_style=None))
    return f


def _export(ck: Path, out: Path) -> dict:
    """Copy each stage's trained checkpoint into ``out``, export it to float ONNX beside it,
    write model.yaml; returns the stages (role → file, checkpoint, input)."""
    stages: dict[str, dict] = {}
    src = ck / "detector" / "best.pt"
    model, _ = load_model(src)
    atomic_write_bytes(out / "detector.pt", src.read_bytes())
    atomic_write_bytes(out / "detector.onnx", export_onnx_bytes(model))
    c = model.cfg
    stages["detector"] = {
        "file": "detector.onnx",
        "checkpoint": "detector.pt",
        "input": [c.in_channels, *c.imgsz],
    }
    for role in ("refiner", "corners"):
        src = ck / role / "refiner.pt"
        m, cfg = load_refiner_checkpoint(src)
        atomic_write_bytes(out / f"{role}.pt", src.read_bytes())
        atomic_write_bytes(out / f"{role}.onnx", export_refiner_onnx_bytes(m, cfg))
        stages[role] = {"file": f"{role}.onnx", "checkpoint": f"{role}.pt", "input": [1, cfg.crop, cfg.crop]}
    return stages


def _num(v, digits: int) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _row(name: str, cls: str, g: dict) -> str:
    cells = [
        _num(g["recall"], 3),
        _num(g["precision"], 3),
        _num(g["corner_px"], 2),
        _num(g["corner_px_at_360"], 2),
    ]
    return f"| {name} | {cls} | {g['n_gt']} | " + " | ".join(cells) + " |"


def table(state: dict) -> str:
    """The before/after table (Markdown) of a run's state: per split, each class labelled in it."""
    lines = [
        "| model, split | class | labelled | recall | precision | corner error px | at 360 px height |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for key, label in (("val", "val"), ("renders_val", "renders val")):
        figs = {w: state.get(w, {}).get(key) for w in ("before", "after")}
        classes = [c for f in figs.values() if f for c in f["corner_match"]]
        for cls in dict.fromkeys(classes):
            labelled = [f["corner_match"][cls] for f in figs.values() if f and cls in f["corner_match"]]
            if not any(g["n_gt"] for g in labelled) and cls != classes[0]:
                continue  # a class this split has no labels of (the first class always shows)
            for when, f in figs.items():
                if f and cls in f["corner_match"]:
                    lines.append(_row(f"{when}, {label}", cls, f["corner_match"][cls]))
    return "\n".join(lines)


def _card(a: FinetuneArgs, init_root: Path, state: dict, init_card: Path | None = None) -> str:
    """The fine-tuned folder's MODEL_CARD.md; ``init_card``, the card of the folder it started from,
    is named for the architecture, the original training data and figures, and the known limits."""
    s = state
    t = s.get("stage_seconds", {})
    origin = ""
    if init_card is not None and init_card.is_file():
        origin = f"\nArchitecture, original training data, figures and known limits: `{init_card}`.\n"
    return f"""# agilesight detector, fine-tuned

What: the detector of `{init_root}` (one-stage network, refiner and corner model) adapted to the
frames of `{a.data}` by `agilesight vision finetune`: every stage trained on from its weights, with
rendered frames mixed in so that the synthetic figures stay. `Detector.load(DIR)` and every `--model DIR`
take this folder; `model.yaml` names the stages (`.onnx` for inference, `.pt` checkpoints; float ONNX).
{origin}
## Data

- fine-tuning frames: {s["n_train"]} train images ({s["n_train_objects"]} objects), val split
  {s["n_val"]} images ({s["n_val_objects"]} objects), from `{a.data}`
- renders mixed in: {s["n_renders_train"]} train images from `{s["renders"]}`

## Command

```
{a.command or "agilesight vision finetune --data " + a.data + " --out " + a.out}
```

Time budget {a.minutes:g} min; used: detector {t.get("detector", 0):.0f} s,
refiner {t.get("refiner", 0):.0f} s, corner model {t.get("corners", 0):.0f} s,
{s.get("elapsed_s", 0) / 60:.1f} min in all (torch threads {a.threads}).

## Figures

Corner-match rule: a labelled gate counts as found when a detected gate's corners lie on average
within 10 % of its diagonal; precision = found / detections (score ≥ 0.25); corner error = mean
distance of the found gates' corners, in the images' pixels and scaled to a 360 px tall image.

{table(s)}
"""


def finetune(a: FinetuneArgs, log=print) -> dict:
    """Run a fine-tune (see the module docstring); returns the before/after figures and paths."""

    t_start = time.perf_counter()
    if not a.minutes > 0:
        raise UsageError(f"--minutes {a.minutes}: must be > 0")
    if a.n_renders < 0:
        raise UsageError(f"--n-renders {a.n_renders}: must be >= 0")
    out = Path(a.out)
    ck = out / "checkpoints"
    init_root, folder, det0 = _init_folder(a.init)
    _check_out(a, out, ck, init_root)
    names = det0.config.names
    ds, cmap, tr, va = _read(a.data, names)
    renders_yaml = None
    if a.renders is not None:
        renders_yaml = find_data_yaml(a.renders)
        _read(str(renders_yaml), names, need_val=False)
    # everything read is checked: from here on, write into OUT
    ck.mkdir(parents=True, exist_ok=True)
    state = _state(ck) if a.resume else {}
    if not state:
        state = {"args": asdict(a), "done": [], "elapsed_s": 0.0, "stage_seconds": {}}
        _save_state(ck, state)
    spent0 = float(state["elapsed_s"])
    cur = state.get("current")
    if cur is not None:  # stopped inside a stage: its trainer's checkpoint knows the time it spent
        spent0 = max(spent0, float(state["current_started"]) + _trainer_spent(ck / cur / "last.pt"))
    total_s = a.minutes * 60.0
    bar = progress_bar(int(total_s), "finetune (s)", initial=int(min(spent0, total_s)))
    r = _Run(a, out, ck, state, t_start, spent0, total_s, bar, log)
    data_dir = _write_data(r, tr, va, cmap, names)
    renders_yaml = _renders(r, renders_yaml, len(tr), det0.config.in_channels == 1)
    absent = _warn_about_labels(tr, va, cmap, names, log)
    mix = _write_mix(ck, data_dir / "data.yaml", renders_yaml, names)
    r.tick()
    val_ims = read_yolo(data_dir / "data.yaml", read_meta=False).split("val")
    rval = read_yolo(renders_yaml, read_meta=False).split("val")
    if "before" not in state:
        _measure_before(r, det0, init_root, val_ims, rval)
    r.tick()
    unlabelled = {str(data_dir / "images" / "train"): absent} if absent else None
    _train_detector(r, mix, folder, unlabelled)
    r.tick()
    _train_refiners(r, mix, folder, unlabelled)
    stages = _export(ck, out)
    if "after" not in state:
        _measure_after(r, stages, val_ims, rval)
    r.checkpoint_state()
    write_model_yaml(out, stages)
    atomic_write_text(out / "MODEL_CARD.md", _card(a, init_root, state, folder.card))
    r.checkpoint_state()
    r.tick()
    bar.close()
    return {
        "out": str(out),
        "init": str(init_root),
        "before": state["before"],
        "after": state["after"],
        "stage_seconds": state["stage_seconds"],
        "minutes": state["elapsed_s"] / 60.0,
        "table": table(state),
    }


def _check_out(a: FinetuneArgs, out: Path, ck: Path, init_root: Path) -> None:
    """UsageError when ``--out`` is the folder it starts from (or the shipped one), holds no run to
    ``--resume``, or (without ``--resume``) is not empty."""
    for protected in (init_root, shipped_model_dir()):
        if out.resolve() == protected.resolve():
            raise UsageError(f"--out {out}: is the model folder it starts from; choose another --out")
    if a.resume:
        if not (ck / STATE).is_file():
            raise UsageError(f"{ck / STATE}: nothing to resume (no fine-tune run in --out)")
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):  # the CLI's prepare_out_dir says more
        raise UsageError(f"--out {out}: folder is not empty (another --out, or --resume to go on)")


@dataclass(frozen=True)
class _Run:
    """One fine-tune run: its options, folders, ``state`` (saved in ``ck/state.json``), clock and
    progress bar."""

    a: FinetuneArgs
    out: Path
    ck: Path
    state: dict
    t_start: float
    #: seconds spent before this process (a resumed run's)
    spent0: float
    total_s: float
    bar: Any
    log: Callable[[str], Any]

    def elapsed(self) -> float:
        return self.spent0 + time.perf_counter() - self.t_start

    def checkpoint_state(self) -> None:
        self.state["elapsed_s"] = self.elapsed()
        _save_state(self.ck, self.state)

    def tick(self) -> None:
        self.bar.n = int(min(self.elapsed(), self.total_s))
        self.bar.refresh()

    def budget(self, role: str) -> float:
        """The stage's share of the time left (stages before it may have overrun theirs); a
        resumed stage's own time so far is already spent."""
        reserve = 1.5 * self.state["eval_s"] + 20.0  # the after figures and the export
        left = [r for r in STAGE_SHARE if r not in self.state["done"]]
        share = STAGE_SHARE[role] / sum(STAGE_SHARE[r] for r in left)
        return max(share * (self.total_s - self.elapsed() - reserve), 1.0)


def _write_data(r: _Run, tr: list, va: list, cmap: dict[int, int], names: dict[int, str]) -> Path:
    """The user's frames with their labels normalised (:func:`normalise_objects`) as a YOLO dataset
    in ``ck/data`` (once per run); returns that folder."""
    data_dir = r.ck / "data"
    state = r.state
    if "data" not in state["done"]:
        if data_dir.exists():
            shutil.rmtree(data_dir)
        with YoloWriter(data_dir, names) as w:
            for im in tr + va:
                objs = normalise_objects(im.objects, cmap, im.width, im.height)
                w.add(im.split, im.stem, im.image_path, objs, size=(im.width, im.height))
        state["n_train"], state["n_val"] = len(tr), len(va)
        state["n_train_objects"] = sum(len(im.objects) for im in tr)
        state["n_val_objects"] = sum(len(im.objects) for im in va)
        state["done"].append("data")
        r.checkpoint_state()
    return data_dir


def _renders(r: _Run, renders_yaml: Path | None, n_train: int, mono: bool) -> Path:
    """The data.yaml of the rendered frames mixed in: ``--renders``, else rendered (once per run;
    ``--n-renders``, or as many as the user's train images, 16–200)."""
    state = r.state
    if "renders" not in state["done"]:
        if renders_yaml is None:
            n = r.a.n_renders or int(np.clip(n_train, 16, 200))
            renders_yaml = _render(r.ck, n, r.a.seed + 1000, mono, r.log)
        state["renders"] = str(renders_yaml)
        rd = read_yolo(renders_yaml, read_meta=False)
        state["n_renders_train"] = len(rd.split("train"))
        state["done"].append("renders")
        r.checkpoint_state()
    return Path(state["renders"])


def _warn_about_labels(tr: list, va: list, cmap: dict[int, int], names: dict[int, str], log) -> list[int]:
    """Say when the val split has no labelled objects and which classes the labels leave out;
    returns those classes (:func:`unlabelled_classes`)."""
    if not any(im.objects for im in va):
        log(
            "warning: the val split has no labelled objects, so the before/after table on it is empty "
            "(put frames with objects in val, e.g. another stretch of the flight)"
        )
    absent = unlabelled_classes(tr, cmap, names)
    if absent:
        log(
            "the labels leave out "
            + ", ".join(repr(names[c]) for c in absent)
            + ": the one-stage network is not taught that they are background on your frames"
        )
    return absent


def _measure_before(r: _Run, det0, init_root: Path, val_ims: list, rval: list) -> None:
    """The starting model's figures on the val images (and the renders'), and how long that took."""
    t0 = time.perf_counter()
    r.log(f"before: {init_root} on {len(val_ims)} val images" + (f" and {len(rval)} renders" if rval else ""))
    r.state["before"] = {"val": _figures(det0, val_ims)}
    if rval:
        r.state["before"]["renders_val"] = _figures(det0, rval)
    r.state["eval_s"] = time.perf_counter() - t0
    r.checkpoint_state()


def _train_detector(r: _Run, mix: Path, folder, unlabelled: dict[str, list[int]] | None) -> None:
    """Stage 1: the one-stage network trained on from the init's weights on ``mix``, in its share
    of the time budget (resumed when its trainer has a ``last.pt``)."""
    a, ck, state = r.a, r.ck, r.state
    if "detector" in state["done"]:
        return
    resume, before = _start_stage(state, "detector", ck, r.elapsed())
    r.checkpoint_state()
    b = r.budget("detector")
    r.log(f"detector: fine-tuning the one-stage network ({b:.0f} s)")
    ta = TrainArgs(
        data=str(mix),
        out=str(ck / "detector"),
        epochs=100000,
        batch=a.batch,
        lr=0.0005,
        warmup_epochs=0.2,
        init="" if resume else str(_ckpt(folder, "detector")),
        resume=resume,
        threads=a.threads,
        seed=a.seed,
        max_seconds=before + b,
        mixed_sizes=True,
        val_max_images=VAL_SELECT,
        unlabelled_classes=unlabelled,
    )
    with contextlib.redirect_stdout(sys.stderr):  # stdout is for the table (or --json)
        train(ta)
    state.pop("after", None)
    _end_stage(state, "detector", r.elapsed() - state["current_started"])
    r.checkpoint_state()


def _train_refiners(r: _Run, mix: Path, folder, unlabelled: dict[str, list[int]] | None) -> None:
    """Stages 2 and 3: the refiner and the corner model trained on from the init's weights behind
    the fine-tuned one-stage network, each in its share of the time budget."""
    a, ck, state = r.a, r.ck, r.state
    for role, batch, lr in (("refiner", 64, 5e-4), ("corners", 64, 5e-4)):
        if role in state["done"]:
            continue
        resume, before = _start_stage(state, role, ck, r.elapsed())
        r.checkpoint_state()
        what = "refiner" if role == "refiner" else "corner model"
        b = r.budget(role)
        r.log(f"{role}: fine-tuning the {what} ({b:.0f} s)")
        ra = RefinerTrainArgs(
            data=str(mix),
            out=str(ck / role),
            detector=str(ck / "detector" / "best.pt"),
            epochs=100000,
            batch=batch,
            lr=lr,
            threads=a.threads,
            seed=a.seed,
            role="object" if role == "refiner" else "corners",
            init=None if resume else str(_ckpt(folder, role)),
            init_config=True,
            resume=resume,
            max_seconds=before + b,
            unlabelled_classes=unlabelled,
        )
        with contextlib.redirect_stdout(sys.stderr):
            train_refiner(ra)
        state.pop("after", None)  # measured anew on the model the stages now make
        _end_stage(state, role, r.elapsed() - state["current_started"])
        r.checkpoint_state()
        r.tick()


def _measure_after(r: _Run, stages: dict, val_ims: list, rval: list) -> None:
    """The fine-tuned folder's figures on the same images; the folder is made loadable first."""
    out = r.out
    # the card comes last; model.yaml names it, so a placeholder makes the folder loadable first
    atomic_write_text(out / "MODEL_CARD.md", "# agilesight detector, fine-tuned (being measured)\n")
    write_model_yaml(out, stages)
    det1 = Detector.load(out, threads=1)
    r.log(f"after: {out} on the same images")
    r.state["after"] = {"val": _figures(det1, val_ims)}
    if rval:
        r.state["after"]["renders_val"] = _figures(det1, rval)
