"""The detector's operating point: one frozen value, checked when it is made."""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pytest

from agilesight.errors import VisionError
from agilesight.vision.operating_point import OperatingPoint


def test_defaults_are_the_shipped_operating_point():
    p = OperatingPoint()
    assert (p.conf, p.iou, p.candidate_conf, p.max_candidates) == (0.25, 0.6, 0.01, (4,))
    assert (p.second_pass_min, p.refined_iou, p.flip_min_height) == (0.05, 0.3, 64.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.conf = 0.5  # type: ignore[misc]


def test_max_candidates_is_normalised_to_a_tuple_and_caps_every_class():
    assert OperatingPoint(max_candidates=8).max_candidates == (8,)
    assert OperatingPoint(max_candidates=np.array([8, 4])).max_candidates == (8, 4)
    assert OperatingPoint(max_candidates=[8.0, 4]).max_candidates == (8, 4)
    assert OperatingPoint(max_candidates=3).caps(2) == (3, 3)
    assert OperatingPoint(max_candidates=(8, 4)).caps(2) == (8, 4)
    assert replace(OperatingPoint(), conf=np.float32(0.5)).conf == 0.5


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("conf", 1.5, r"conf 1.5: must be in \[0, 1\]"),
        ("iou", -0.1, "iou -0.1: must be in"),
        ("candidate_conf", float("nan"), "candidate_conf nan: must be in"),
        ("second_pass_min", "0.2", "second_pass_min '0.2': must be in"),
        ("refined_iou", True, "refined_iou True: must be in"),
        ("max_candidates", 0, "max_candidates 0: one whole number >= 1, or one per class"),
        ("max_candidates", 0.5, "max_candidates 0.5: one whole number"),
        ("max_candidates", (), "max_candidates"),
        ("max_candidates", [[1, 2]], "max_candidates"),
        ("flip_min_height", -1.0, "flip_min_height -1.0: a height in pixels >= 0, or None"),
    ],
)
def test_a_bad_value_is_refused_naming_its_field(field, value, match):
    with pytest.raises(VisionError, match=match):
        OperatingPoint(**{field: value})


def test_problem_checks_the_class_count_when_given():
    assert OperatingPoint.problem("max_candidates", (8, 4, 2)) is None
    assert (
        OperatingPoint.problem("max_candidates", (8, 4, 2), nc=2)
        == "one whole number >= 1, or 2 of them (one per class)"
    )
    assert OperatingPoint.problem("max_candidates", (8, 4), nc=2) is None
    assert OperatingPoint.problem("flip_min_height", None) is None
    with pytest.raises(VisionError, match="unknown operating point field 'max_det'"):
        OperatingPoint.problem("max_det", 3)
