"""Labels from geometry: keypoint order as seen, visibility (outside / occluded / visible), boxes."""

from __future__ import annotations

import numpy as np
import pytest

from agilesight.calib import FisheyeCamera
from agilesight.datasets.synth.labels import _visible, label_objects, segment_boxes, truth_keypoints
from agilesight.datasets.synth.render import FisheyeRenderer, Lighting, RenderOutput
from agilesight.datasets.synth.scene import (
    Appearance,
    CylinderObject,
    Distractor,
    Environment,
    GateObject,
    PyBulletScene,
    SceneSpec,
)
from agilesight.geometry import R_B_C_FORWARD, make_T, rot_z

RED = Appearance(rgba=(0.9, 0.1, 0.1, 1.0))
BLUE = Appearance(rgba=(0.1, 0.2, 0.9, 1.0))
T_W_C = make_T(R_B_C_FORWARD, [0.0, 0.0, 1.5])


@pytest.fixture(scope="module")
def rig():
    cam = FisheyeCamera.t265().scaled(0.5)  # 212×200: fast
    with PyBulletScene() as scene:
        yield cam, FisheyeRenderer(cam), scene


def _label(rig, spec: SceneSpec, T: np.ndarray = T_W_C):
    cam, r, scene = rig
    scene.build(spec)
    out = r.render(T, scene.client, Lighting())
    return label_objects(spec, T, cam, out, scene.body_of), out, scene


def _gate(x: float = 4.0, y: float = 0.0, yaw: float = np.pi, name: str = "gate_1") -> GateObject:
    return GateObject(name, make_T(rot_z(yaw), [x, y, 1.5]), appearance=RED)


def test_gate_keypoints_ordered_as_seen_from_either_side(rig):
    for yaw in (np.pi + 0.3, 0.3):  # camera on the +x side, then on the −x side of the gate
        (obj,), _, _ = _label(rig, SceneSpec(gates=(_gate(yaw=yaw),)))
        kp = obj.keypoints
        assert (kp[:, 2] == 2).all()
        assert kp[0, 0] < kp[1, 0] and kp[3, 0] < kp[2, 0]  # left before right
        assert kp[0, 1] < kp[3, 1] and kp[1, 1] < kp[2, 1]  # top above bottom


def test_cylinder_keypoints_top_middle_bottom(rig):
    c = CylinderObject("cylinder_1", make_T(np.eye(3), [3.0, 0.3, 1.0]), appearance=BLUE)
    (obj,), _, _ = _label(rig, SceneSpec(cylinders=(c,)))
    assert obj.class_id == 1 and obj.keypoints.shape == (3, 3)
    assert obj.keypoints[0, 1] < obj.keypoints[1, 1] < obj.keypoints[2, 1]
    assert (obj.keypoints[:, 2] == 2).all()


def test_occluded_corners_are_visibility_1(rig):
    # A box 2 m ahead hides the left half of a gate 5 m ahead (left = +y in the world).
    occluder = Distractor("box", make_T(np.eye(3), [2.0, 0.45, 1.5]), (0.05, 0.4, 1.0), BLUE)
    (obj,), _, _ = _label(rig, SceneSpec(gates=(_gate(5.0),), distractors=(occluder,)))
    v = obj.keypoints[:, 2]
    assert v.tolist() == [1.0, 2.0, 2.0, 1.0]


def test_fully_hidden_object_is_not_labelled(rig):
    wall = Distractor("box", make_T(np.eye(3), [2.0, 0.0, 1.5]), (0.05, 1.0, 1.0), BLUE)
    c = CylinderObject("cylinder_1", make_T(np.eye(3), [4.0, 0.0, 1.0]), appearance=RED)
    objs, _, _ = _label(rig, SceneSpec(cylinders=(c,), distractors=(wall,)))
    assert objs == []
    # ... but the geometric truth still projects it inside the image.
    (t,) = truth_keypoints(SceneSpec(cylinders=(c,)), T_W_C, rig[0])
    assert (t.keypoints[:, 2] == 2).all()


def test_a_keypoint_at_the_rim_of_the_image_circle_is_not_visible_through_the_black_outside():
    """Pixels outside the circle have distance +inf like open sky, but show nothing: a keypoint on
    the rim whose inside neighbours show a nearer occluder is occluded, not visible."""
    H = W = 9
    inside = np.zeros((H, W), bool)
    inside[:, :5] = True  # the circle's edge between columns 4 and 5
    dist = np.full((H, W), np.inf, np.float32)
    dist[inside] = 1.0  # an occluder at 1 m in front of a keypoint at 3 m
    frame = RenderOutput(np.zeros((H, W, 3), np.uint8), np.full((H, W), 7, np.int32), dist, inside)
    assert not _visible(np.array([4.4, 4.0]), 3.0, 2, frame, radius=1, tol=0.05)
    dist[4, 3] = 5.0  # background beyond the keypoint, inside the circle, within the radius
    assert _visible(np.array([4.4, 4.0]), 3.0, 2, frame, radius=1, tol=0.05)
    frame.seg[4, 4] = 2  # or the object itself
    dist[4, 3] = 1.0
    assert _visible(np.array([4.4, 4.0]), 3.0, 2, frame, radius=1, tol=0.05)


def test_corners_outside_the_field_of_view_are_visibility_0(rig):
    # A gate beside the camera: the near corners are beyond the 170° field of view.
    g = GateObject("gate_1", make_T(rot_z(np.pi / 2), [0.5, 1.2, 1.5]), appearance=RED)
    (obj,), _, _ = _label(rig, SceneSpec(gates=(g,)))
    v = obj.keypoints[:, 2]
    assert (v == 0).any() and (v == 2).any()
    assert (obj.keypoints[v == 0, :2] == 0).all()


def test_box_is_the_extent_of_the_visible_pixels(rig):
    objs, out, scene = _label(rig, SceneSpec(gates=(_gate(3.0, 0.3),)))
    (obj,) = objs
    ys, xs = np.nonzero(out.seg == scene.body_of["gate_1"])
    np.testing.assert_allclose(obj.box_xyxy, [xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5])
    kp = obj.keypoints
    assert (kp[:, 0] > obj.box_xyxy[0]).all() and (kp[:, 0] < obj.box_xyxy[2]).all()
    assert obj.meta["pixels"] == len(xs)


def test_segment_boxes_skips_absent_ids():
    seg = np.full((5, 6), -1, np.int32)
    seg[1:3, 2:5] = 3
    boxes = segment_boxes(seg, [3, 7])
    assert list(boxes) == [3]
    np.testing.assert_allclose(boxes[3][0], [1.5, 0.5, 4.5, 2.5])
    assert boxes[3][1] == 6


def test_environment_walls_render(rig):
    cam, r, scene = rig
    spec = SceneSpec(environment=Environment(walls=True, room_size=10.0, sky_rgb=(1, 2, 3)))
    scene.build(spec)
    out = r.render(T_W_C, scene.client, Lighting(), background_rgb=(1, 2, 3))
    # Looking horizontally inside the room, the walls fill the horizon (no sky).
    row = cam.height // 2
    assert (out.seg[row][out.inside[row]] >= 1).all()
    assert len(np.unique(out.seg[out.inside])) >= 4  # sky, floor, several walls


def test_box_holds_occluded_keypoints_and_thin_objects_get_a_minimum_box(rig):
    occluder = Distractor("box", make_T(np.eye(3), [2.0, 0.45, 1.5]), (0.05, 0.4, 1.0), BLUE)
    (obj,), _, _ = _label(rig, SceneSpec(gates=(_gate(5.0),), distractors=(occluder,)))
    kp = obj.keypoints[obj.keypoints[:, 2] > 0]
    b = obj.box_xyxy
    assert (kp[:, 0] >= b[0]).all() and (kp[:, 0] <= b[2]).all()
    assert (kp[:, 1] >= b[1]).all() and (kp[:, 1] <= b[3]).all()
    far = CylinderObject("cylinder_1", make_T(np.eye(3), [9.0, 0.0, 1.0]), appearance=RED)
    (c,), _, _ = _label(rig, SceneSpec(cylinders=(far,)))
    assert c.box_xyxy[2] - c.box_xyxy[0] == pytest.approx(3.0)


def test_object_without_a_keypoint_in_the_image_is_not_labelled():
    from agilesight.calib import PinholeCamera

    cam = PinholeCamera.from_fov(120, 100, np.deg2rad(40))
    g = GateObject("gate_1", make_T(rot_z(np.pi), [1.2, -0.825, 1.5]), appearance=RED)  # its right bar
    spec = SceneSpec(gates=(g,))
    with PyBulletScene() as scene:
        scene.build(spec)
        out = FisheyeRenderer(cam).render(T_W_C, scene.client, Lighting())
        assert (out.seg == scene.body_of["gate_1"]).sum() > 100
        assert label_objects(spec, T_W_C, cam, out, scene.body_of) == []


def test_frame_distractor_renders_and_is_not_labelled(rig):
    frame = Distractor("frame", make_T(rot_z(np.pi), [3.0, 0.0, 1.5]), (0.02, 0.9, 0.35), BLUE)
    objs, out, scene = _label(rig, SceneSpec(distractors=(frame,)))
    assert objs == []
    assert len(np.unique(out.seg[out.inside])) >= 3  # sky, floor and the frame
