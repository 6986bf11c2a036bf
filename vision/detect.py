"""Inference: :class:`Detector` (ONNX Runtime or torch) → :class:`agilesight.detection.KeypointObject`.

Example::

    det = Detector.load()              # the model folder shipped in agilesight/vision/weights
    det = Detector.load("runs/mine")   # a model folder (vision finetune writes one), or one .onnx/.pt
    objects = det.detect(image_uint8)  # mono H×W or BGR H×W×3, any size

Convention: returned boxes and keypoints are in the pixels of the image passed in (pixel-centre
convention; the letterbox is undone); keypoints are (K, 3) ``x, y, v`` with K = 4 for gates and
3 for cylinders and ``v`` = 2 when the predicted visibility probability is ≥ 0.5, else 1.
The predicted visibility probability is ``KeypointObject.kpt_conf``; with a refiner, the spread of
each keypoint (px) is ``KeypointObject.kpt_spread``. Every threshold is in
:attr:`Detector.operating_point` (:class:`~agilesight.vision.operating_point.OperatingPoint`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agilesight.detection import KeypointObject
from agilesight.errors import VisionError
from agilesight.vision.backend import export_onnx_bytes, load_onnx, onnx_session, torch_runner
from agilesight.vision.checkpoint import load_model
from agilesight.vision.data import letterbox, to_channels
from agilesight.vision.model_folder import check_input, read_model_folder
from agilesight.vision.nms import box_iou_matrix, postprocess
from agilesight.vision.operating_point import OperatingPoint
from agilesight.vision.refine import refine_gate_corners
from agilesight.vision.refiner import load_refiner

if TYPE_CHECKING:
    from agilesight.vision.model_folder import ModelFolder

__all__ = ["Detector", "OperatingPoint", "shipped_model_dir", "shipped_model_path", "shipped_refiner_path"]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def shipped_model_dir() -> Path:
    """The shipped model folder (see :mod:`agilesight.vision.model_folder`)."""
    return WEIGHTS_DIR


def shipped_model_path() -> Path:
    """The shipped model's one-stage network file; VisionError if the package has none."""
    return read_model_folder(WEIGHTS_DIR).stages["detector"].path_for(None)


class Detector:
    """A loaded detector: letterbox → network → NMS → image-pixel :class:`KeypointObject` list."""

    def __init__(
        self,
        config,
        run,
        backend: str,
        point: OperatingPoint | None = None,
        subpixel_corners: bool = False,
        refiner=None,
    ) -> None:
        self.config = config
        self._run = run
        self.backend = backend
        #: move gate corners onto the image's intensity corners (``cv2.cornerSubPix``,
        #: :mod:`agilesight.vision.refine`) after the networks
        self.subpixel_corners = subpixel_corners
        self.refiner = refiner
        self.operating_point = point if point is not None else OperatingPoint()
        #: the model folder it was loaded from (None for a single file)
        self.folder: ModelFolder | None = None

    @property
    def operating_point(self) -> OperatingPoint:
        """Every threshold of this detector (frozen: assign a new one, or
        :meth:`set_operating_point`)."""
        return self._point

    @operating_point.setter
    def operating_point(self, point: OperatingPoint) -> None:
        p = OperatingPoint.problem("max_candidates", point.max_candidates, self.config.nc)
        if p is not None:
            raise VisionError(f"max_candidates {point.max_candidates!r}: {p}")
        self._point = point

    @staticmethod
    def load(
        path: str | Path | None = None,
        backend: str | None = None,
        conf: float = 0.25,
        iou: float = 0.6,
        subpixel_corners: bool = False,
        threads: int = 2,
        refiner: str | Path | None = "auto",
        corners: str | Path | None = "auto",
    ) -> Detector:
        """Load a model folder (:mod:`agilesight.vision.model_folder`), or one stage from a
        checkpoint (.pt) or an ONNX export; ``None`` = the shipped model folder.

        ``backend`` "onnx" (ONNX Runtime) or "torch"; default: onnx for .onnx files, torch for .pt
        (a folder's stages: their ``file``; "torch" takes their ``checkpoint``).
        ``refiner``: a second-stage :mod:`agilesight.vision.refiner` file, ``"auto"`` = the folder's
        refiner (none behind a single detector file), ``None`` = one stage only.
        ``corners``: the refiner's keypoint-crop model, ``"auto"`` = the corner model of the folder
        whose refiner is used (however the refiner was named), else none.
        ``conf``, ``iou``: of the :class:`OperatingPoint` (the rest at its defaults);
        ``subpixel_corners``: see :attr:`subpixel_corners`.
        """
        folder = read_model_folder(WEIGHTS_DIR if path is None else path) if _is_dir(path) else None
        ref_stage = None
        if refiner == "auto":
            ref_stage = folder.stage("refiner") if folder is not None else None
            refiner = ref_stage.path_for(backend) if ref_stage is not None else None
        if corners == "auto":  # the corner model goes with its folder's refiner, however named
            corners = None
            if refiner is not None:
                owner = _folder_of_refiner(refiner, folder)
                if owner is not None and owner.stage("corners") is not None:
                    ref_stage = owner.stage("refiner")
                    corners = owner.stage("corners")
        ref = None
        if refiner is not None:
            corner_stage = corners if not isinstance(corners, (str, Path)) else None
            corner_path = corner_stage.path_for(backend) if corner_stage is not None else corners
            ref = load_refiner(refiner, threads, backend, corners=corner_path)
            if ref_stage is not None:
                check_input("refiner", Path(refiner), ref_stage.input, (1, ref.cfg.crop, ref.cfg.crop))
                if corner_stage is not None:
                    c = ref.corners.cfg
                    check_input("corners", Path(corner_path), corner_stage.input, (1, c.crop, c.crop))
        if folder is not None:
            st = folder.stages["detector"]
            p = st.path_for(backend)
            det = Detector._load_stage1(p, backend, threads)
            check_input("detector", p, st.input, (det.config.in_channels, *det.config.imgsz))
        else:
            det = Detector._load_stage1(path, backend, threads)
        det.refiner = ref
        det.subpixel_corners = subpixel_corners
        det.operating_point = replace(det.operating_point, conf=conf, iou=iou)
        det.folder = folder
        return det

    def set_operating_point(
        self,
        max_candidates: int | Sequence[int] | None = None,
        candidate_conf: float | None = None,
        second_pass_min: float | None = None,
        conf: float | None = None,
    ) -> None:
        """Replace the operating point with one whose given settings differ (None leaves a setting
        as it is): the refiner's one-stage candidates per class (one number or one per class, each
        >= 1), their lowest score, the refiner score a candidate needs after its first pass to be
        cropped again, and ``conf`` (all in [0, 1]). All are checked before any is set
        (VisionError); a one-stage detector takes none but ``conf``."""
        named = (
            ("max_candidates", max_candidates),
            ("candidate_conf", candidate_conf),
            ("second_pass_min", second_pass_min),
        )
        given: dict[str, Any] = {k: v for k, v in named if v is not None}
        if given and self.refiner is None:
            raise VisionError(f"{next(iter(given))}: only with a refiner (this detector runs one stage)")
        if conf is not None:
            given["conf"] = conf
        if given:
            self.operating_point = replace(self.operating_point, **given)

    @staticmethod
    def _load_stage1(path, backend, threads) -> Detector:
        p = Path(path)
        if p.suffix.lower() not in (".onnx", ".pt") and p.is_file():
            raise VisionError(f"{p}: not a model file (a model folder, .onnx or .pt)")
        if not p.is_file():
            raise VisionError(f"{p}: model file not found")
        is_onnx = p.suffix.lower() == ".onnx"
        backend = backend or ("onnx" if is_onnx else "torch")
        if backend not in ("onnx", "torch"):
            raise VisionError(f"unknown backend {backend!r} (onnx or torch)")
        if is_onnx and backend == "torch":
            raise VisionError(f"{p}: an ONNX file runs only with the onnx backend")
        if is_onnx:
            cfg, run = load_onnx(p, threads)
        elif backend == "onnx":
            model, _ = load_model(p)
            cfg = model.cfg
            run, _ = onnx_session(export_onnx_bytes(model), threads, str(p))
        else:
            import torch

            torch.set_num_threads(threads)
            model, _ = load_model(p)
            cfg = model.cfg
            run = torch_runner(model)

        return Detector(cfg, run, backend)

    def preprocess(self, image: np.ndarray):
        """uint8 image → ((1, C, H, W) float32 input, Letterbox)."""
        img = to_channels(image, self.config.in_channels)
        if img.shape[0] < 8 or img.shape[1] < 8:
            raise VisionError(f"image of {img.shape[1]}x{img.shape[0]} px is too small (at least 8×8)")
        H, W = self.config.imgsz
        # a camera's full frame (1920×1080 at a 256 px input) letterboxes fine; beyond 8× it is not a frame
        if img.shape[0] > 8 * H or img.shape[1] > 8 * W:
            raise VisionError(
                f"image of {img.shape[1]}x{img.shape[0]} px is far larger than the model input {W}x{H}"
            )
        lb_img, lb = letterbox(img, tuple(self.config.imgsz))
        chw = lb_img[None] if lb_img.ndim == 2 else lb_img.transpose(2, 0, 1)
        return (chw[None].astype(np.float32) / 255.0), lb

    def raw(self, image: np.ndarray) -> np.ndarray:
        """(4 + nc + 3K, A) decoded network output for one image (input pixels)."""
        x, _ = self.preprocess(image)
        return self._run(x)[0]

    def detect(self, image: np.ndarray, hints: Sequence[KeypointObject] = ()) -> list[KeypointObject]:
        """Detections in image pixels, best first (see the module docstring for conventions).

        ``hints``: more candidates for the second stage, e.g. where a tracker predicts its confirmed
        objects (:func:`agilesight.tracking.pipeline.track_hints`); the refiner scores and places each
        as it does the first stage's, so a hint with nothing there is dropped. A hint of a class
        whose first-stage candidate already covers it (box IoU ≥ ``HINT_IOU``) is skipped; a
        one-stage detector ignores hints.
        """
        objs = self._candidates(image)
        if self.refiner is not None:
            objs = self.refiner.apply(image, objs + _new_hints(objs, hints), self.operating_point)
        if self.subpixel_corners:
            objs = [refine_gate_corners(image, o) if o.class_id == 0 else o for o in objs]
        return objs

    def _candidates(self, image: np.ndarray) -> list[KeypointObject]:
        """The one-stage network's detections (score ≥ ``conf``); with a refiner, its candidates
        (score ≥ ``candidate_conf``, at most ``max_candidates`` per class)."""
        point = self.operating_point
        x, lb = self.preprocess(image)
        out = self._run(x)[0]
        nk = self.config.kpt_shape[0]
        first_conf = point.candidate_conf if self.refiner is not None else point.conf
        rows = postprocess(out, self.config.nc, nk, first_conf, point.iou)
        if self.refiner is not None:
            row_cls = rows[:, 5].astype(int)
            rank = np.array([(row_cls[:i] == c).sum() for i, c in enumerate(row_cls)], dtype=int)
            rows = rows[rank < np.array(point.caps(self.config.nc))[row_cls]]
        objs = []
        for r in rows:
            cls = int(r[5])
            box = lb.to_image(r[:4].reshape(2, 2)).reshape(4)
            kp = r[6:].reshape(nk, 3).astype(float)
            kconf = kp[:, 2].copy()
            kp[:, :2] = lb.to_image(kp[:, :2])
            kp[:, 2] = np.where(kconf >= 0.5, 2.0, 1.0)
            n = self.config.class_kpts[cls] if cls < len(self.config.class_kpts) else nk
            objs.append(KeypointObject(cls, box, kp[:n], score=float(r[4]), kpt_conf=kconf[:n]))
        return objs


#: A hint whose box overlaps a first-stage candidate of its class this much adds nothing.
HINT_IOU = 0.5


def _new_hints(candidates: list[KeypointObject], hints: Sequence[KeypointObject]) -> list[KeypointObject]:
    out = []
    for h in hints:
        same = [c.box_xyxy for c in candidates if c.class_id == h.class_id]
        if not same or float(box_iou_matrix(h.box_xyxy, np.array(same)).max()) < HINT_IOU:
            out.append(h)
    return out


def shipped_refiner_path(role: str = "refiner") -> Path | None:
    """The shipped second-stage refiner (role ``refiner``) or its corner model (``corners``), or
    None when the package has none."""
    try:
        st = read_model_folder(WEIGHTS_DIR).stage(role)
    except VisionError:
        return None
    return st.path_for(None) if st is not None else None


def _is_dir(path: str | Path | None) -> bool:
    return path is None or Path(path).is_dir()


def _folder_of_refiner(refiner: str | Path, folder):
    """The model folder (the one loaded, else the shipped one) whose refiner stage is ``refiner``."""
    r = Path(refiner).resolve()
    cands = [folder] if folder is not None else []
    if folder is None or folder.root.resolve() != WEIGHTS_DIR.resolve():
        try:
            cands.append(read_model_folder(WEIGHTS_DIR))
        except VisionError:
            pass
    for fd in cands:
        st = fd.stage("refiner")
        if st is not None and any(p is not None and p.resolve() == r for p in (st.file, st.checkpoint)):
            return fd
    return None
