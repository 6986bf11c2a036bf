"""KeypointObject: its typed keypoint confidences and spreads."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from agilesight.detection import KeypointObject

KP = np.array([[10.0, 10, 2], [20, 10, 2], [20, 20, 1], [10, 20, 2]])


def test_keypoint_confidence_and_spread_are_float_arrays_of_one_per_keypoint():
    o = KeypointObject(0, [10, 10, 20, 20], KP, 0.9, kpt_conf=[0.9, 0.8, 0.3, 0.7], kpt_spread=(1, 2, 3, 4))
    assert o.kpt_conf.dtype == o.kpt_spread.dtype == np.float64
    np.testing.assert_array_equal(o.kpt_spread, [1.0, 2.0, 3.0, 4.0])
    # a cylinder's padded 4th keypoint is cut, with its confidence
    c = KeypointObject(1, [0, 0, 4, 40], np.r_[KP[:3], [[0, 0, 0]]], kpt_conf=[0.9, 0.8, 0.7, 0.0])
    assert c.keypoints.shape == (3, 3) and c.kpt_conf.shape == (3,)
    # copies keep them
    assert replace(o, score=0.5).kpt_spread is not None
    assert KeypointObject(0, [10, 10, 20, 20], KP).kpt_conf is None


def test_too_few_confidences_or_spreads_are_refused():
    with pytest.raises(ValueError, match="kpt_conf needs 4 values for a gate, got 3"):
        KeypointObject(0, [10, 10, 20, 20], KP, kpt_conf=[0.9, 0.8, 0.3])
    with pytest.raises(ValueError, match="kpt_spread needs 3 values for a cylinder, got 1"):
        KeypointObject(1, [0, 0, 4, 40], KP[:3], kpt_spread=[1.0])
