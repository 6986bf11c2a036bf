"""Domain randomisation: ranges of the sampled scenes and cameras, reproducible image effects."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from agilesight.datasets.synth.randomize import (
    ImageEffects,
    apply_effects,
    sample_camera_pose,
    sample_effects,
    sample_layout,
)
from agilesight.geometry import R_B_C_FORWARD


def test_layouts_have_0_to_3_gates_and_cylinders_within_0_5_to_12_m():
    n_g, n_c, dist = set(), set(), []
    for k in range(60):
        lay = sample_layout(np.random.default_rng(k))
        n_g.add(len(lay.scene.gates))
        n_c.add(len(lay.scene.cylinders))
        cam = np.array([*lay.cam_xy, lay.cam_z])
        for o in lay.scene.labelled():
            dist.append(np.linalg.norm(o.T_W_O[:2, 3] - cam[:2]))
        for g in lay.scene.gates:  # upright, bottom bar above the floor
            assert g.T_W_O[2, 2] == pytest.approx(1.0)
            assert g.T_W_O[2, 3] - g.spec.size / 2 - g.spec.bar_width > 0
    assert n_g == {0, 1, 2, 3} and n_c == {0, 1, 2, 3}
    assert min(dist) >= 0.5 - 1e-9 and max(dist) <= 12.0 + 1e-9
    assert np.mean(np.array(dist) < 4) > 0.3


def test_camera_roll_and_pitch_reach_but_do_not_exceed_35_degrees():
    lay = sample_layout(np.random.default_rng(0))
    rp = []
    for j in range(300):
        T = sample_camera_pose(np.random.default_rng(j), lay, j % 8)
        R_W_B = T[:3, :3] @ R_B_C_FORWARD.T
        _, pitch, roll = Rotation.from_matrix(R_W_B).as_euler("ZYX")
        rp.append((abs(pitch), abs(roll)))
    rp = np.degrees(rp)
    assert rp.max() <= 35.0 + 1e-6 and rp.max(0).min() > 30.0


def test_layout_and_effects_replay_from_the_seed():
    a, b = sample_layout(np.random.default_rng(5)), sample_layout(np.random.default_rng(5))
    assert a.scene.layout_key() == b.scene.layout_key()
    assert sample_layout(np.random.default_rng(6)).scene.layout_key() != a.scene.layout_key()
    assert sample_effects(np.random.default_rng(1)) == sample_effects(np.random.default_rng(1))


def test_effects_gain_noise_blur_and_mask():
    img = np.full((60, 64, 3), 100, np.uint8)
    mask = np.ones((60, 64), bool)
    mask[:5] = False
    out = apply_effects(img, ImageEffects(gain=1.5), np.random.default_rng(0), mask)
    assert (out[5:] == 150).all() and (out[:5] == 0).all()
    n1 = apply_effects(img, ImageEffects(noise_sigma=4.0), np.random.default_rng(3), mask)
    n2 = apply_effects(img, ImageEffects(noise_sigma=4.0), np.random.default_rng(3), mask)
    np.testing.assert_array_equal(n1, n2)
    assert n1[5:].astype(float).std() == pytest.approx(4.0, rel=0.1)
    edge = np.zeros((40, 40), np.uint8)
    edge[:, 20:] = 200
    b = apply_effects(
        edge, ImageEffects(blur_px=5.0, blur_angle=0.0), np.random.default_rng(0), np.ones((40, 40), bool)
    )
    assert 0 < b[20, 19] < 200 and b[20, 0] == 0 and b[20, 39] == 200
    assert img[0, 0, 0] == 100  # the input is untouched


def test_defocus_and_vignetting():
    img = np.full((51, 51), 200, np.uint8)
    mask = np.ones((51, 51), bool)
    v = apply_effects(img, ImageEffects(vignette=0.5), np.random.default_rng(0), mask)
    assert v[25, 25] == 200 and v[25, 0] < v[25, 12] < 200
    assert v[0, 0] == pytest.approx(100, abs=1)  # the farthest pixel loses half
    dot = np.zeros((21, 21), np.uint8)
    dot[10, 10] = 255
    d = apply_effects(dot, ImageEffects(defocus_sigma=1.0), np.random.default_rng(0), np.ones((21, 21), bool))
    assert 0 < d[10, 11] < d[10, 10] < 255


def test_frame_weight_sets_the_share_of_hard_negative_frames():
    from agilesight.datasets.synth.randomize import RandomizationConfig

    def frames(cfg):
        scenes = [sample_layout(np.random.default_rng(k), cfg).scene for k in range(200)]
        kinds = [d.kind for s in scenes for d in s.distractors]
        return kinds.count("frame") / len(kinds), len(kinds)

    base, n_base = frames(RandomizationConfig())
    none, _ = frames(RandomizationConfig(frame_weight=0.0))
    many, n_many = frames(RandomizationConfig(frame_weight=1.0, max_distractors=6))
    assert none == 0.0
    assert 0.08 < base < 0.22  # weight 0.15 of 1.0
    assert 0.45 < many < 0.62  # weight 1.0 of 1.85
    assert n_many > 1.3 * n_base  # up to 6 distractors instead of 4
    # the default weights reproduce the sets rendered before the option existed
    a = sample_layout(np.random.default_rng(3), RandomizationConfig(frame_weight=0.15))
    assert a.scene.layout_key() == sample_layout(np.random.default_rng(3)).scene.layout_key()


def test_photo_textures_on_surfaces_and_none_without_photos(tmp_path):
    import cv2

    from agilesight.datasets.synth.randomize import RandomizationConfig

    photo = tmp_path / "p.png"
    cv2.imwrite(str(photo), np.random.default_rng(0).integers(0, 256, (90, 120, 3), dtype=np.uint8))
    cfg = RandomizationConfig(textures=(str(photo),), p_photo=1.0)
    scene = sample_layout(np.random.default_rng(4), cfg).scene
    apps = [scene.environment.floor, scene.environment.wall, *(g.appearance for g in scene.gates)]
    apps += [d.appearance for d in scene.distractors]
    assert all(a.texture is not None and a.texture.kind == "photo" for a in apps)
    assert {a.texture.path for a in apps} == {str(photo)}
    assert all(c.appearance.texture is None or c.appearance.texture.kind != "photo" for c in scene.cylinders)
    # no photos given: the random stream of the sets rendered before photo textures existed
    plain = RandomizationConfig(p_photo=1.0)
    a = sample_layout(np.random.default_rng(3), plain).scene
    assert a.layout_key() == sample_layout(np.random.default_rng(3)).scene.layout_key()


def test_photo_texture_is_a_seeded_crop_and_an_unreadable_file_is_named(tmp_path):
    import cv2

    from agilesight.datasets.synth.scene import TextureSpec, make_texture
    from agilesight.errors import RenderError

    img = np.zeros((100, 160, 3), np.uint8)
    img[:, :80] = (255, 0, 0)  # left half blue (BGR), right half black
    photo = tmp_path / "p.png"
    cv2.imwrite(str(photo), img)
    crops = [make_texture(TextureSpec(kind="photo", path=str(photo), seed=s, size=48)) for s in range(12)]
    assert all(c.shape == (48, 48, 3) and c.dtype == np.uint8 for c in crops)
    assert np.array_equal(crops[0], make_texture(TextureSpec(kind="photo", path=str(photo), seed=0, size=48)))
    # RGB out: blue in channel 2 wherever the crop shows the left half, never in channel 0
    assert crops[0][..., 0].max() == 0 and max(c[..., 2].max() for c in crops) == 255
    assert len({c.tobytes() for c in crops}) > 6  # crops differ by seed
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    with pytest.raises(RenderError, match="bad.png"):
        make_texture(TextureSpec(kind="photo", path=str(bad), seed=0))


def test_skimage_photographs_are_found():
    from agilesight.datasets.synth.randomize import SKIMAGE_PHOTOS, texture_photos

    files = texture_photos("skimage")
    assert len(files) == len(SKIMAGE_PHOTOS) and all(f.endswith(SKIMAGE_PHOTOS) for f in files)
