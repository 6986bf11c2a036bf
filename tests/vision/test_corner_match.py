"""The corner-match rule: found when a detection's corners lie on average within 10 % of the diagonal."""

from __future__ import annotations

import numpy as np
import pytest

from agilesight.detection import KeypointObject
from agilesight.vision.metrics import corner_match, object_diagonal

NAMES = {0: "gate", 1: "cylinder"}


def _gate(xy, score=1.0, v=2.0) -> KeypointObject:
    xy = np.asarray(xy, float)
    kp = np.column_stack([xy, np.full(4, v)])
    return KeypointObject(0, np.r_[xy.min(0), xy.max(0)], kp, score=score)


SQUARE = np.array([[0, 0], [100, 0], [100, 100], [0, 100]], float) + 20  # diagonal 141.4


def test_diagonal_of_a_gate_and_of_partial_labels():
    assert object_diagonal(_gate(SQUARE).keypoints) == pytest.approx(100 * np.sqrt(2))
    kp = _gate(SQUARE).keypoints.copy()
    kp[3, 2] = 0
    assert object_diagonal(kp) == pytest.approx(100 * np.sqrt(2))  # box of the 3 labelled ones


def test_found_within_ten_percent_of_the_diagonal_and_not_beyond():
    gt = [[_gate(SQUARE)]]
    near = [[_gate(SQUARE + [14.0, 0.0])]]  # 14 px < 14.14 px
    far = [[_gate(SQUARE + [14.5, 0.0])]]
    m = corner_match(near, gt, NAMES, heights=[180])["gate"]
    assert m["found"] == 1 and m["recall"] == 1 and m["precision"] == 1
    assert m["corner_px"] == pytest.approx(14.0) and m["corner_px_at_360"] == pytest.approx(28.0)
    m = corner_match(far, gt, NAMES)["gate"]
    assert m["found"] == 0 and m["recall"] == 0 and m["precision"] == 0


def test_one_to_one_by_score_and_low_scores_ignored():
    gt = [[_gate(SQUARE)], []]
    preds = [
        [_gate(SQUARE + 1, score=0.9), _gate(SQUARE + 2, score=0.8), _gate(SQUARE, score=0.1)],
        [_gate(SQUARE, score=0.5)],  # a detection on a frame without a gate
    ]
    m = corner_match(preds, gt, NAMES, conf=0.25)["gate"]
    assert (m["n_gt"], m["n_det"], m["found"]) == (1, 3, 1)
    assert m["precision"] == pytest.approx(1 / 3) and m["corner_px"] == pytest.approx(np.sqrt(2))
    assert np.isnan(corner_match(preds, gt, NAMES)["cylinder"]["recall"])


def test_recall_at_precision_over_every_threshold():
    # 4 labelled gates; by score 0.9 found, 0.8 false, 0.7 found, 0.6 found, 0.5 false, 0.05 found:
    # precision at each threshold 1, 1/2, 2/3, 3/4, 3/5, 4/6.
    gt = [[_gate(SQUARE)], [_gate(SQUARE)], [_gate(SQUARE)], [_gate(SQUARE)], []]
    preds = [
        [_gate(SQUARE, score=0.9), _gate(SQUARE + 500, score=0.8)],
        [_gate(SQUARE, score=0.7)],
        [_gate(SQUARE, score=0.6)],
        [_gate(SQUARE, score=0.05)],
        [_gate(SQUARE, score=0.5)],
    ]
    m = corner_match(preds, gt, NAMES, conf=0.25, p_min=0.8)["gate"]
    assert (m["found"], m["n_det"]) == (3, 5)  # at conf 0.25
    assert m["recall_at_p"] == pytest.approx(0.25) and m["conf_at_p"] == pytest.approx(0.9)
    m = corner_match(preds, gt, NAMES, p_min=0.7)["gate"]
    assert m["recall_at_p"] == pytest.approx(0.75) and m["conf_at_p"] == pytest.approx(0.6)
    m = corner_match(preds, gt, NAMES, p_min=0.6)["gate"]  # 4 found of 6 at the lowest score
    assert m["recall_at_p"] == pytest.approx(1.0) and m["conf_at_p"] == pytest.approx(0.05)
