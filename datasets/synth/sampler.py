"""One labelled synthetic image from (seed, index): layout, camera, render, labels, effects.

Images are grouped into sequences of ``seq_len`` consecutive indices that share a scene layout
(the camera moves between them), so a dataset split can keep correlated frames together. The
content of image ``i`` depends only on ``(seed, i)`` and the configuration, never on which images
were rendered before in the same process, so shards and workers produce identical files.

A sequence goes to val when its draw ``u`` (from ``(seed, seq)``) is below ``val_fraction``.
Given the set's size (:func:`sequence_splits`), a set whose draws put no sequence in val (or
none in train, for ``0 < val_fraction < 1``) moves the sequence with the lowest (highest) draw
there, so val is never empty when asked for; a set of one sequence cannot be split and is
refused (:func:`check_splittable`).

Convention: images are RGB (colour) or 8-bit grey (mono) uint8; keypoints in pixel-centre
coordinates; ``T_W_C`` maps camera points into the world.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from agilesight.calib import Camera, FisheyeCamera
from agilesight.calib.formats import camera_to_dict
from agilesight.datasets.synth.labels import label_objects, project_object
from agilesight.datasets.synth.randomize import (
    RandomizationConfig,
    apply_effects,
    sample_camera_pose,
    sample_effects,
    sample_layout,
)
from agilesight.datasets.synth.render import FisheyeRenderer
from agilesight.datasets.synth.scene import GateObject, PyBulletScene
from agilesight.detection import KeypointObject
from agilesight.errors import RenderError

__all__ = ["Sample", "SampleRenderer", "SamplerConfig", "check_splittable", "sequence_splits"]


@dataclass(frozen=True)
class SamplerConfig:
    """What, besides (seed, index), decides an image."""

    seed: int = 0
    mono: bool = False
    seq_len: int = 8
    val_fraction: float = 0.1
    quality: float = 1.0
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)


@dataclass(frozen=True)
class Sample:
    """A rendered, labelled image and its metadata (JSON-serialisable)."""

    index: int
    image: np.ndarray
    objects: list[KeypointObject]
    meta: dict[str, Any]

    @property
    def split(self) -> str:
        return str(self.meta["split"])


def _split_draw(seed: int, seq: int) -> float:
    return float(np.random.default_rng([seed, seq, 2]).random())


def n_sequences(config: SamplerConfig, n_images: int) -> int:
    """Sequences a set of ``n_images`` images spans."""
    return -(-int(n_images) // max(int(config.seq_len), 1))


def check_splittable(config: SamplerConfig, n_images: int) -> None:
    """RenderError when ``0 < val_fraction < 1`` but the set is one sequence (nothing to split)."""
    vf = config.val_fraction
    if 0.0 < vf < 1.0 and n_images > 0 and n_sequences(config, n_images) < 2:
        raise RenderError(
            f"--val-fraction {vf:g}: {n_images} images make one sequence of --seq-len {config.seq_len}, "
            "which cannot be split into train and val; render more images, use a shorter --seq-len, "
            "or --val-fraction 0 (all train) or 1 (all val)"
        )


def sequence_splits(config: SamplerConfig, n_images: int) -> dict[int, str]:
    """Split of every sequence of a set of ``n_images`` images (see the module docstring)."""
    n = n_sequences(config, n_images)
    vf = config.val_fraction
    draws = [_split_draw(config.seed, q) for q in range(n)]
    out = {q: ("val" if u < vf else "train") for q, u in enumerate(draws)}
    if 0.0 < vf < 1.0 and n >= 2:
        if "val" not in out.values():
            out[int(np.argmin(draws))] = "val"
        if "train" not in out.values():
            out[int(np.argmax(draws))] = "train"
    return out


class SampleRenderer:
    """Renders samples of one configuration through one camera (holds a PyBullet client).

    With ``n_images`` (the size of the whole set), splits follow :func:`sequence_splits`.
    """

    def __init__(
        self, config: SamplerConfig, camera: Camera | None = None, n_images: int | None = None
    ) -> None:
        self.config = config
        self._splits = sequence_splits(config, n_images) if n_images is not None else {}
        self.camera = camera if camera is not None else FisheyeCamera.t265()
        self.renderer = FisheyeRenderer(self.camera, quality=config.quality)
        self.scene = PyBulletScene()

    def close(self) -> None:
        self.scene.close()

    def __enter__(self) -> SampleRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def split_of(self, seq: int) -> str:
        """``train`` or ``val`` for a sequence (decided by (seed, seq) and the set's size)."""
        if seq in self._splits:
            return self._splits[seq]
        return "val" if _split_draw(self.config.seed, seq) < self.config.val_fraction else "train"

    def render(self, index: int) -> Sample:
        """Render image ``index``."""
        cfg = self.config
        seq, frame = divmod(int(index), max(int(cfg.seq_len), 1))
        layout = sample_layout(np.random.default_rng([cfg.seed, seq, 0]), cfg.randomization)
        rng = np.random.default_rng([cfg.seed, seq, 1, frame])
        T_W_C = sample_camera_pose(rng, layout, frame, cfg.randomization)
        effects = sample_effects(rng, cfg.randomization)
        self.scene.build(layout.scene)
        out = self.renderer.render(
            T_W_C, self.scene.client, layout.lighting, background_rgb=layout.scene.environment.sky_rgb
        )
        objects = label_objects(layout.scene, T_W_C, self.camera, out, self.scene.body_of)
        img = out.image
        if cfg.mono:
            import cv2

            img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        img = apply_effects(img, effects, rng, self.renderer.inside)
        labelled = {o.name: o for o in objects}
        meta_objs = []
        for o in layout.scene.labelled():
            uv, ok, _ = project_object(o, T_W_C, self.camera)
            lab = labelled.get(o.name)
            d: dict[str, Any] = {
                "name": o.name,
                "class": "gate" if isinstance(o, GateObject) else "cylinder",
                "T_W_O": o.T_W_O.tolist(),
                "labelled": lab is not None,
                "keypoints_px": (
                    lab.keypoints.tolist()
                    if lab is not None
                    else np.c_[np.where(ok[:, None], uv, 0.0), 2.0 * ok].tolist()
                ),
            }
            if isinstance(o, GateObject):
                d.update(size=o.spec.size, bar_width=o.spec.bar_width, depth=o.spec.depth)
            else:
                d.update(length=o.spec.length, diameter=o.spec.diameter)
            if lab is not None:
                d.update(box_xyxy=lab.box_xyxy.tolist(), pixels=lab.meta["pixels"])
            meta_objs.append(d)
        meta = {
            "index": int(index),
            "seed": int(cfg.seed),
            "seq": f"s{int(cfg.seed)}_q{int(seq):06d}",  # unique across seeds, for split grouping
            "seq_index": int(seq),
            "frame": int(frame),
            "split": self.split_of(seq),
            "mono": bool(cfg.mono),
            "camera": camera_to_dict(self.camera),
            "T_W_C": T_W_C.tolist(),
            "objects": meta_objs,
            "effects": asdict(effects),
        }
        return Sample(index=int(index), image=img, objects=objects, meta=meta)
