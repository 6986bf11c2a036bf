"""The detector's operating point: every threshold between the networks, in one frozen value.

A :class:`~agilesight.vision.detect.Detector` holds one :class:`OperatingPoint`; changing a
threshold replaces it (:meth:`Detector.set_operating_point` or assigning
``Detector.operating_point``). Its values are checked once, when it is made
(:meth:`OperatingPoint.problem` is that check, which the command line also asks to name its own
options); the detector checks the one thing that depends on the model, that ``max_candidates``
has one number or one per class.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from typing import TypeGuard

import numpy as np

from agilesight.errors import VisionError

__all__ = ["OperatingPoint"]

#: fields that are probabilities / scores / IoUs in [0, 1]
_UNIT = ("conf", "iou", "candidate_conf", "second_pass_min", "refined_iou")


@dataclass(frozen=True)
class OperatingPoint:
    """Thresholds of a (one- or two-stage) detector.

    Attributes:
        conf: lowest score of a returned detection (the refiner's score with a refiner, else the
            one-stage network's).
        iou: NMS IoU among the one-stage network's detections.
        candidate_conf: with a refiner, lowest one-stage score of a candidate it is handed (not
            ``min(conf, …)``: validation lowers ``conf`` and must measure what ``detect()`` does).
        max_candidates: with a refiner, candidates per class, one number for every class or one per
            class (a frame full of gate fragments must not crowd out the poles, scored low by the
            first stage); normalised to a tuple.
        second_pass_min: refiner score a candidate needs after its first pass to be cropped again.
        refined_iou: class-aware NMS IoU among refined detections (duplicates of one object, from
            candidates on its parts, overlap less than one-stage duplicates; chosen on the training
            set's val split).
        flip_min_height: boxes at least this tall (px) are also refined in the mirrored crop and the
            two predictions averaged; None: none are.
    """

    conf: float = 0.25
    iou: float = 0.6
    candidate_conf: float = 0.01
    max_candidates: tuple[int, ...] = (4,)
    second_pass_min: float = 0.05
    refined_iou: float = 0.3
    flip_min_height: float | None = 64.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            p = self.problem(f.name, v)
            if p is not None:
                raise VisionError(f"{f.name} {v!r}: {p}")
        caps = self.max_candidates
        object.__setattr__(self, "max_candidates", tuple(int(x) for x in _as_tuple(caps)))
        for k in _UNIT:
            object.__setattr__(self, k, float(getattr(self, k)))
        if self.flip_min_height is not None:
            object.__setattr__(self, "flip_min_height", float(self.flip_min_height))

    @staticmethod
    def problem(name: str, value: object, nc: int | None = None) -> str | None:
        """What is wrong with ``value`` for field ``name`` (None: nothing); ``nc``, when given, the
        class count that ``max_candidates`` must fit."""
        if name == "max_candidates":
            n = _as_tuple(value)
            many = f"{nc} of them (one per class)" if nc is not None else "one per class"
            fits = nc is None or len(n) in (1, nc)
            if not n or not fits or not all(_whole(x) and x >= 1 for x in n):
                return f"one whole number >= 1, or {many}"
            return None
        if name == "flip_min_height":
            if value is None or (_real(value) and float(value) >= 0):
                return None
            return "a height in pixels >= 0, or None"
        if name in _UNIT:
            return None if _real(value) and 0.0 <= float(value) <= 1.0 else "must be in [0, 1]"
        raise VisionError(f"unknown operating point field {name!r}")

    def caps(self, nc: int) -> tuple[int, ...]:
        """``max_candidates`` per class for a detector of ``nc`` classes."""
        return self.max_candidates * nc if len(self.max_candidates) == 1 else self.max_candidates


def _as_tuple(value: object) -> tuple:
    if isinstance(value, (list, tuple)):
        return tuple(value)
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):
        return ()
    return tuple(a.ravel().tolist()) if a.ndim <= 1 else ()


def _real(v: object) -> TypeGuard[numbers.Real]:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))


def _whole(v: object) -> bool:
    return _real(v) and float(v).is_integer()
