"""Training loop: AdamW/SGD, linear warm-up + cosine schedule, EMA, on-the-fly augmentation,
atomic checkpoint each epoch (``last.pt``, ``best.pt``; ``epochN.pt`` with ``save_period``),
``--resume``, CSV + PNG of the history.

DDP when launched by ``torchrun`` (``WORLD_SIZE`` > 1): NCCL on CUDA, gloo with ``--device cpu``
(the path tested here: each process trains on its share of the set, rank 0 validates and
writes). CUDA: mixed precision (``torch.autocast`` + ``GradScaler``); that path and NCCL are kept
small and were not run here (no GPU).

    torchrun --standalone --nproc_per_node 2 -m agilesight vision train --data D --out O --device cpu
"""

from __future__ import annotations

import copy
import csv
import io
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from agilesight.errors import VisionError
from agilesight.fileio import atomic_write_bytes, atomic_write_text
from agilesight.objects import NUM_KEYPOINTS
from agilesight.progress import progress
from agilesight.vision.checkpoint import load_checkpoint, save_checkpoint
from agilesight.vision.data import PoseDataset, check_kpt_shape, collate, load_split
from agilesight.vision.detect import Detector
from agilesight.vision.loss import PoseLoss
from agilesight.vision.model import ModelConfig, build_model, int_pair
from agilesight.vision.val import validate

__all__ = ["ModelEMA", "TrainArgs", "train"]


@dataclass
class TrainArgs:
    data: str
    out: str
    epochs: int = 30
    batch: int = 16
    #: (height, width); None: 416×448, or with ``init`` the checkpoint's (the network is fully
    #: convolutional, so a checkpoint fine-tunes at another size too)
    imgsz: tuple[int, int] | None = None
    scale: str = "p"
    channels: int = 1
    optimizer: str = "adamw"
    lr: float = 0.0  # 0 = default per optimizer (adamw 0.002, sgd 0.01)
    lrf: float = 0.01
    weight_decay: float = 0.0005
    warmup_epochs: float = 1.0
    resume: bool = False
    seed: int = 0
    device: str = "cpu"
    workers: int = 0
    val_every: int = 1
    #: also keep the weights of every N-th epoch as ``epoch{N}.pt`` (0: only last.pt / best.pt), like
    #: Ultralytics' ``save_period``
    save_period: int = 0
    val_max_images: int = 0
    sigmas: tuple[float, ...] | None = None
    reg_max: int = 16
    head_width: int = 0
    max_train_images: int = 0
    init: str = ""  # a checkpoint to start from (fine-tune)
    threads: int = 1  # torch CPU threads (2 is ~100x slower than 1 on an oversubscribed machine)
    #: time budget of the epoch loop in wall seconds, validation and checkpoints included (0: none):
    #: the learning rate's cosine runs over it instead of over the epochs, and training stops (after
    #: validating) when it is spent
    max_seconds: float = 0.0
    #: images of different sizes in one run (e.g. a user's frames mixed with renders)
    mixed_sizes: bool = False
    #: image folder → class ids its labels leave out (a user's frames labelling gates, not poles):
    #: on its images those classes' scores are neither pushed up nor down (class loss masked)
    unlabelled_classes: dict[str, list[int]] | None = None


class ModelEMA:
    """Exponential moving average of weights, decay ``d * (1 - exp(-updates / tau))`` (Ultralytics)."""

    def __init__(self, model, decay: float = 0.9999, tau: float = 2000.0, updates: int = 0) -> None:
        self.ema = copy.deepcopy(model).eval()
        self.decay, self.tau, self.updates = decay, tau, updates
        for p in self.ema.parameters():
            p.requires_grad_(False)

    def update(self, model) -> None:
        import torch

        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        msd = model.state_dict()
        with torch.no_grad():
            for k, v in self.ema.state_dict().items():
                if v.dtype.is_floating_point:
                    v.mul_(d).add_(msd[k].detach(), alpha=1 - d)


def _param_groups(model, wd: float):
    import torch

    decay, no_decay = [], []
    for m in model.modules():
        for n, p in m.named_parameters(recurse=False):
            if n == "weight" and not isinstance(m, (torch.nn.BatchNorm2d,)):
                decay.append(p)
            else:
                no_decay.append(p)
    return [{"params": no_decay, "weight_decay": 0.0}, {"params": decay, "weight_decay": wd}]


def _write_history(out: Path, history: list[dict]) -> None:
    if not history:
        return
    keys = list(history[0].keys())
    for h in history:
        keys += [k for k in h if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, keys)
    w.writeheader()
    for h in history:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in h.items()})
    atomic_write_text(out / "results.csv", buf.getvalue())
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots = [k for k in keys if k not in ("epoch", "lr", "time_s", "batches")]
    cols = 4
    rows = max(1, math.ceil(len(plots) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
    ep = [h["epoch"] for h in history]
    for ax, k in zip(axes.ravel(), plots, strict=False):
        ax.plot(ep, [h.get(k, float("nan")) for h in history], marker=".")
        ax.set_title(k, fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(plots) :]:
        ax.axis("off")
    fig.tight_layout()
    b = io.BytesIO()
    fig.savefig(b, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(out / "results.png", b.getvalue())


def _fitness(m: dict) -> float:
    """Model selection: strict keypoint mAP, then keypoint mAP, then box mAP."""
    return 0.6 * m["kpt_map50_95_strict"] + 0.3 * m["kpt_map50_95"] + 0.1 * m["box_map50_95"]


def train(a: TrainArgs) -> dict:
    """Train; returns the final validation metrics (of the best weights) and the paths written."""
    import torch

    torch.set_num_threads(max(1, a.threads))
    torch.set_flush_denormal(True)
    out = Path(a.out)
    proc = _start_process(a)
    resume_ck = _resume_checkpoint(a, out)
    torch.manual_seed(a.seed)
    ds_tr, ims_tr, ims_va = _split_images(a)
    f = _set_up(a, proc, out, resume_ck, ds_tr, ims_tr, ims_va)
    start_epoch, history, best = 0, [], -1.0
    spent0 = 0.0  # wall seconds of the epoch loop before this process (a resumed run's)
    if resume_ck is not None:
        spent0 = float(resume_ck.get("elapsed_s", 0.0))
        start_epoch = int(resume_ck["epoch"]) + 1
        history = list(resume_ck.get("history", []))
        best = float(resume_ck.get("best_fitness", -1.0))

    def spent_now() -> float:
        """Wall seconds of the epoch loop so far (validation and checkpoints included): the budget's."""
        return spent0 + time.perf_counter() - t_loop

    out.mkdir(parents=True, exist_ok=True)
    metrics: dict = {}
    n_imgs, t_train = 0, 0.0
    t_loop = time.perf_counter()
    for epoch in range(start_epoch, a.epochs):
        if a.max_seconds > 0 and spent_now() >= a.max_seconds:
            break
        sums, n, dt = _train_epoch(f, epoch, spent_now)
        n_imgs += n
        t_train += dt
        if proc.rank != 0:
            continue
        m, best = _end_epoch(f, epoch, sums, t_train, history, best, spent_now)
        metrics = m if m is not None else metrics
    if proc.ddp:
        import torch.distributed as dist

        dist.destroy_process_group()
    return {
        "metrics": metrics,
        "best": str(out / "best.pt"),
        "last": str(out / "last.pt"),
        "train_images_per_s": n_imgs * proc.world / t_train if t_train > 0 else float("nan"),  # all processes
        "epochs": a.epochs,
        "rank": proc.rank,
    }


@dataclass(frozen=True)
class _Process:
    """This training process: ``world`` processes in all (``ddp`` when more than one), its
    ``rank``, and the torch device it trains on."""

    world: int
    ddp: bool
    rank: int
    device: Any


def _start_process(a: TrainArgs) -> _Process:
    """The process group (under torchrun) and device of this process; VisionError when ``--device``
    asks for CUDA on a machine without it."""
    import torch

    world = int(os.environ.get("WORLD_SIZE", "1"))
    ddp = world > 1
    rank = int(os.environ.get("RANK", "0"))
    if ddp:  # torchrun: one process per GPU (NCCL), or per CPU share (gloo) with --device cpu
        import torch.distributed as dist

        local = int(os.environ.get("LOCAL_RANK", "0"))
        if a.device.startswith("cuda") and torch.cuda.is_available():
            torch.cuda.set_device(local)
            dist.init_process_group("nccl")
            device = torch.device("cuda", local)
        elif a.device.startswith("cuda"):
            raise VisionError(
                f"--device {a.device}: CUDA is not available on this machine (use --device cpu)"
            )
        else:
            dist.init_process_group("gloo")
            device = torch.device("cpu")
    else:
        if a.device.startswith("cuda") and not torch.cuda.is_available():
            raise VisionError(f"--device {a.device}: CUDA is not available on this machine")
        device = torch.device(a.device)
    return _Process(world, ddp, rank, device)


def _resume_checkpoint(a: TrainArgs, out: Path) -> dict | None:
    """With ``--resume``, ``out/last.pt`` (its run's architecture, optimizer and seed set on ``a``,
    and at least its epochs); else None."""
    if not a.resume:
        return None
    last = out / "last.pt"
    if not last.is_file():
        raise VisionError(f"{last}: nothing to resume (no last.pt in --out)")
    resume_ck = load_checkpoint(last)
    saved = resume_ck.get("train_args", {})
    for k in ("scale", "channels", "imgsz", "reg_max", "head_width", "optimizer", "seed"):
        if k in saved:
            setattr(a, k, tuple(saved[k]) if k == "imgsz" else saved[k])
    a.epochs = max(a.epochs, int(saved.get("epochs", a.epochs)))
    return resume_ck


def _split_images(a: TrainArgs):
    """(the training dataset, its training images, the validation images): at most
    ``max_train_images`` of the first, ``val_max_images`` evenly spaced of the last."""
    ds_tr, ims_tr = load_split(a.data, "train")
    ds_va, ims_va = load_split(a.data, "val")
    if a.max_train_images:
        ims_tr = ims_tr[: a.max_train_images]
    if a.val_max_images and len(ims_va) > a.val_max_images:  # evenly spaced over the split
        keep = np.unique(np.linspace(0, len(ims_va) - 1, a.val_max_images).round().astype(int))
        ims_va = [ims_va[i] for i in keep]
    return ds_tr, ims_tr, ims_va


def _model_config(a: TrainArgs, ds_tr, resume_ck: dict | None):
    """The network's :class:`ModelConfig`: from the options and the dataset, or the resumed /
    ``--init`` checkpoint's (at the options' ``imgsz`` when given, for ``--init``)."""
    # vision.model imports torch at its top

    names = dict(ds_tr.names)
    nk = ds_tr.kpt_shape[0]
    class_kpts = tuple(NUM_KEYPOINTS.get(names[c], nk) for c in sorted(names))
    cfg = ModelConfig(
        scale=a.scale,
        nc=len(names),
        kpt_shape=tuple(ds_tr.kpt_shape),
        class_kpts=class_kpts,
        in_channels=a.channels,
        imgsz=int_pair(a.imgsz or (416, 448)),
        reg_max=a.reg_max,
        names=names,
        head_width=a.head_width,
    )
    if resume_ck is not None or a.init:
        ck = resume_ck if resume_ck is not None else load_checkpoint(a.init)
        saved_cfg = ModelConfig.from_dict(ck["config"])
        check_kpt_shape(ds_tr, saved_cfg.kpt_shape, str(a.data))
        cfg = saved_cfg
        if a.imgsz is not None and resume_ck is None:
            cfg = replace(cfg, imgsz=int_pair(a.imgsz))
    return cfg


def _loader(a: TrainArgs, cfg, nk: int, ims_tr: list, ims_va: list, ddp: bool):
    """(training dataset, its DataLoader, its DistributedSampler or None); the validation images
    are checked to fit the model's input too."""
    import torch
    from torch.utils.data import DataLoader, DistributedSampler

    one_size = not a.mixed_sizes
    train_ds = PoseDataset(
        ims_tr,
        cfg.imgsz,
        cfg.in_channels,
        nk,
        augment=True,
        seed=a.seed,
        one_size=one_size,
        ignore_classes=ignored_classes(ims_tr, a.unlabelled_classes),
    )
    PoseDataset(ims_va, cfg.imgsz, cfg.in_channels, nk, one_size=one_size)  # validates sizes

    # PoseDataset is a map-style dataset by its __getitem__ and __len__, not a torch Dataset subclass
    sampler: DistributedSampler | None = (
        DistributedSampler(train_ds, seed=a.seed) if ddp else None  # type: ignore[arg-type]
    )
    g = torch.Generator().manual_seed(a.seed)
    loader: DataLoader = DataLoader(
        train_ds,  # type: ignore[arg-type]
        batch_size=a.batch,
        shuffle=sampler is None,
        sampler=sampler,
        num_workers=a.workers,
        collate_fn=collate,
        drop_last=len(train_ds) > a.batch,
        generator=g,
    )
    return train_ds, loader, sampler


def _optimizer(a: TrainArgs, model):
    """(optimizer, its base learning rate): AdamW or SGD, no weight decay on biases and norms."""
    import torch

    lr0 = a.lr or (0.002 if a.optimizer == "adamw" else 0.01)
    groups = _param_groups(model, a.weight_decay)
    opt: torch.optim.Optimizer
    if a.optimizer == "adamw":
        opt = torch.optim.AdamW(groups, lr=lr0, betas=(0.937, 0.999))
    elif a.optimizer == "sgd":
        opt = torch.optim.SGD(groups, lr=lr0, momentum=0.937, nesterov=True)
    else:
        raise VisionError(f"--optimizer {a.optimizer!r}: choose adamw or sgd")
    return opt, lr0


def _lr_schedule(a: TrainArgs, lr0: float, warm: int, total_iters: int):
    """``lr_at(iteration, seconds spent)``: linear warm-up over ``warm`` iterations, then a cosine
    to ``lrf`` of ``lr0`` over the iterations (or over the time budget)."""

    def lr_at(it: int, spent: float = 0.0) -> float:
        if it < warm:
            return lr0 * (it + 1) / warm
        if a.max_seconds > 0:
            t = min(1.0, spent / a.max_seconds)
        else:
            t = (it - warm) / max(1, total_iters - warm)
        return lr0 * (a.lrf + (1 - a.lrf) * 0.5 * (1 + math.cos(math.pi * t)))

    return lr_at


@dataclass(frozen=True)
class _Fit:
    """What every epoch of one :func:`train` run works on."""

    a: TrainArgs
    proc: _Process
    out: Path
    cfg: Any
    model: Any
    #: ``model``, or its DistributedDataParallel wrapper
    train_model: Any
    ema: ModelEMA
    opt: Any
    scaler: Any
    crit: Any
    train_ds: PoseDataset
    loader: Any
    sampler: Any
    ims_va: list
    lr_at: Callable[..., float]

    @property
    def nb(self) -> int:
        """Batches per epoch (per process)."""
        return len(self.loader)


def _set_up(a: TrainArgs, proc: _Process, out: Path, resume_ck, ds_tr, ims_tr, ims_va) -> _Fit:
    """The network (its weights from the resumed run or ``--init``), data, loss, optimizer, EMA
    and schedule of a run."""
    import torch

    # vision.loss and vision.model import torch at their top

    device = proc.device
    amp = device.type == "cuda"
    cfg = _model_config(a, ds_tr, resume_ck)
    a.imgsz = cfg.imgsz
    model = build_model(cfg).to(device)
    train_ds, loader, sampler = _loader(a, cfg, ds_tr.kpt_shape[0], ims_tr, ims_va, proc.ddp)
    nb = len(loader)
    crit = PoseLoss(cfg, a.sigmas).to(device)
    opt, lr0 = _optimizer(a, model)
    total_iters = max(1, a.epochs * nb)
    ema = ModelEMA(model, tau=float(max(20, min(2000, total_iters // 8))))
    warm = max(1, int(a.warmup_epochs * nb)) if a.warmup_epochs > 0 else 0
    scaler = torch.amp.GradScaler("cuda", enabled=amp)
    if resume_ck is not None:
        model.load_state_dict(resume_ck["raw_model"])
        ema.ema.load_state_dict(resume_ck["model"])
        ema.updates = int(resume_ck.get("ema_updates", 0))
        opt.load_state_dict(resume_ck["optimizer"])
    elif a.init:
        init_ck = load_checkpoint(a.init)
        model.load_state_dict(init_ck["model"])
        ema = ModelEMA(model, tau=ema.tau)
    train_model: torch.nn.Module = model
    if proc.ddp:
        from torch.nn.parallel import DistributedDataParallel

        train_model = DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    lr_at = _lr_schedule(a, lr0, warm, total_iters)
    return _Fit(
        a=a,
        proc=proc,
        out=out,
        cfg=cfg,
        model=model,
        train_model=train_model,
        ema=ema,
        opt=opt,
        scaler=scaler,
        crit=crit,
        train_ds=train_ds,
        loader=loader,
        sampler=sampler,
        ims_va=ims_va,
        lr_at=lr_at,
    )


def _train_epoch(f: _Fit, epoch: int, spent_now: Callable[[], float]) -> tuple[np.ndarray, int, float]:
    """One pass over the training batches (cut short when the time budget is spent): (the summed
    loss items, images seen, seconds taken)."""
    import torch

    a, model, opt, nb, device = f.a, f.model, f.opt, f.nb, f.proc.device
    amp = device.type == "cuda"
    model.train()
    f.train_ds.epoch = epoch
    if f.sampler is not None:
        f.sampler.set_epoch(epoch)
    sums = np.zeros(5)
    n_imgs = 0
    t0 = time.perf_counter()
    bar = progress(f.loader, f"epoch {epoch + 1}/{a.epochs}", total=nb, disable=True if f.proc.rank else None)
    for i, (imgs, targets, _) in enumerate(bar):
        it = epoch * nb + i
        if a.max_seconds > 0 and i > 0 and spent_now() >= a.max_seconds:
            break
        for gr in opt.param_groups:
            gr["lr"] = f.lr_at(it, spent_now())
        imgs = imgs.to(device, non_blocking=True)
        with torch.autocast(device.type, enabled=amp):
            feats = f.train_model(imgs)
        loss, items = f.crit([x.float() for x in feats], targets)
        opt.zero_grad(set_to_none=True)
        f.scaler.scale(loss).backward()
        f.scaler.unscale_(opt)
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        f.scaler.step(opt)
        f.scaler.update()
        f.ema.update(model)
        sums += items.cpu().numpy()
        n_imgs += imgs.shape[0]
        if hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{float(loss) / imgs.shape[0]:.3f}")
    return sums, n_imgs, time.perf_counter() - t0


def _end_epoch(
    f: _Fit,
    epoch: int,
    sums: np.ndarray,
    t_train: float,
    history: list[dict],
    best: float,
    spent_now: Callable[[], float],
) -> tuple[dict | None, float]:
    """Rank 0 after an epoch: validate (every ``val_every`` epochs and at the last), append the
    epoch's row to ``history``, write ``last.pt``, ``best.pt`` when the fitness improved,
    ``epochN.pt`` every ``save_period`` epochs and the history files. Returns (the validation
    metrics, None when not validated; the best fitness so far)."""
    a, nb, out = f.a, f.nb, f.out
    row: dict = {"epoch": epoch + 1, "lr": f.lr_at((epoch + 1) * nb - 1, spent_now())}
    loss_names = ("box_loss", "pose_loss", "kobj_loss", "cls_loss", "dfl_loss")
    for k, v in zip(loss_names, sums / max(nb, 1), strict=True):
        row[k] = float(v)
    metrics = None
    do_val = (epoch + 1) % max(1, a.val_every) == 0 or epoch + 1 == a.epochs
    if do_val:
        metrics = _validate_model(f.ema.ema, f.ims_va)
        row.update({k: metrics[k] for k in _HIST_KEYS})
        fit = _fitness(metrics)
    else:
        fit = -1.0
    row["time_s"] = round(t_train, 1)
    row["batches"] = nb  # per process: the dataset split over ``world`` processes
    history.append(row)
    ck = {
        "config": f.cfg.to_dict(),
        "model": f.ema.ema.state_dict(),
        "raw_model": f.model.state_dict(),
        "ema_updates": f.ema.updates,
        "optimizer": f.opt.state_dict(),
        "epoch": epoch,
        "history": history,
        "best_fitness": max(best, fit),
        "elapsed_s": spent_now(),
        "train_args": {**asdict(a), "imgsz": list(f.cfg.imgsz), "world_size": f.proc.world},
        "sigmas": list(f.crit.sigmas.tolist()),
    }
    save_checkpoint(out / "last.pt", ck)
    weights = {k: ck[k] for k in ("config", "model", "epoch", "history", "sigmas", "train_args")}
    if fit > best or not (out / "best.pt").is_file():
        best = max(best, fit)
        save_checkpoint(out / "best.pt", weights)
    if a.save_period > 0 and (epoch + 1) % a.save_period == 0:
        save_checkpoint(out / f"epoch{epoch + 1}.pt", weights)
    _write_history(out, history)
    return metrics, best


def ignored_classes(images: list, unlabelled: dict[str, list[int]] | None) -> list[tuple[int, ...]] | None:
    """Per image, the classes its labels leave out (the first folder of ``unlabelled`` it lies in)."""
    if not unlabelled:
        return None
    folders = [(Path(f).resolve(), tuple(int(c) for c in cs)) for f, cs in unlabelled.items()]
    out = []
    for im in images:
        p = Path(im.image_path).resolve()
        out.append(next((cs for f, cs in folders if p.is_relative_to(f)), ()))
    return out


_HIST_KEYS = (
    "box_map50_95",
    "kpt_map50_95",
    "kpt_map50_95_strict",
    "kpt_px_error_mean",
    "kpt_px_error_median",
)


def _validate_model(model, images: list) -> dict:
    import torch

    model.eval()

    def run(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            p = next(model.parameters())
            return model(torch.from_numpy(x).to(p.device)).float().cpu().numpy()

    det = Detector(model.cfg, run, "torch")
    return validate(det, images)
