"""agilesight.datasets: keypoint dataset formats, QA, statistics, augmentation, split,
auto-labelling from mocap logs and views (the renderer lives in :mod:`agilesight.datasets.synth`).

Import-light: the names below load their module on first use.

- :class:`LabelledImage`, :class:`KeypointDataset` (:mod:`.labels`): the in-memory types.
- :func:`read_dataset` (:mod:`.formats`), :func:`read_yolo` / :func:`write_yolo` /
  :class:`YoloWriter` (:mod:`.yolo`), :func:`read_coco` / :func:`write_coco` /
  :func:`read_label_studio` (:mod:`.coco`).
- :class:`AugmentConfig`, :data:`PAPER_CONFIG`, :func:`mosaic` here, and the trainer's on-the-fly
  ``augment(image, objects, rng, config)``: ``from agilesight.datasets.augment import augment``
  (the module and the function share the name, so the function is not re-exported).
- :func:`export_label_studio` /
  :func:`read_label_studio_export` (:mod:`.labelstudio`), :func:`export_cvat` / :func:`read_cvat`
  (:mod:`.cvat`): model-assisted labelling with Label Studio and CVAT.
- :func:`check_dataset` (:mod:`.check`), :func:`compute_stats` (:mod:`.stats`),
  :func:`split_dataset` (:mod:`.split`), :func:`annotate_log` / :func:`annotate_frame`
  (:mod:`.annotate`); ``from agilesight.datasets.show import show``.
"""

from __future__ import annotations

from agilesight.lazy import lazy_exports

__all__ = [
    "AugmentConfig",
    "KeypointDataset",
    "LabelledImage",
    "PAPER_CONFIG",
    "YoloWriter",
    "annotate_frame",
    "annotate_log",
    "check_dataset",
    "compute_stats",
    "export_cvat",
    "export_label_studio",
    "mosaic",
    "read_coco",
    "read_cvat",
    "read_dataset",
    "read_label_studio",
    "read_label_studio_export",
    "read_yolo",
    "split_dataset",
    "write_coco",
    "write_yolo",
]

_WHERE = {
    "AugmentConfig": "augment",
    "PAPER_CONFIG": "augment",
    "mosaic": "augment",
    "KeypointDataset": "labels",
    "LabelledImage": "labels",
    "YoloWriter": "yolo",
    "read_yolo": "yolo",
    "write_yolo": "yolo",
    "read_coco": "coco",
    "write_coco": "coco",
    "read_label_studio": "coco",
    "read_dataset": "formats",
    "check_dataset": "check",
    "compute_stats": "stats",
    "split_dataset": "split",
    "annotate_frame": "annotate",
    "annotate_log": "annotate",
    "export_label_studio": "labelstudio",
    "read_label_studio_export": "labelstudio",
    "export_cvat": "cvat",
    "read_cvat": "cvat",
}

__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
