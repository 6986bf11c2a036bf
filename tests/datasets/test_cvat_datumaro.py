"""Our CVAT files read by CVAT's format library, datumaro 1.13 (PyPI, in .venv-datumaro: ``make datumaro``).

datumaro 1.13's "cvat" importer has no ``<skeleton>`` element (its shapes: box, polygon, polyline,
points, mask): it reads each skeleton's ``<points>`` children as plain Points annotations labelled
with the keypoint's name, which is what is compared here, point by point. Its YOLO importers take
5-column (box) lines only: Ultralytics YOLO Pose is not among its formats, which the last test
pins down.
"""

from __future__ import annotations

import json
import os
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.datasets.labels import DEFAULT_KEYPOINT_NAMES, FILE_OFFSET
from agilesight.datasets.yolo import read_yolo

REPO = Path(__file__).resolve().parents[2]
DM_PYTHON = REPO / ".venv-datumaro" / "bin" / "python"

_READ = """
import json, sys
from datumaro.components.annotation import AnnotationType
from datumaro.components.dataset import Dataset
ds = Dataset.import_from(sys.argv[1], sys.argv[2])
cats = ds.categories()[AnnotationType.label]
def row(a):
    return [cats[a.label].name, [float(v) for v in a.points], bool(a.attributes.get("occluded"))]
print(json.dumps({item.id: [row(a) for a in item.annotations] for item in ds}))
"""


def _datumaro() -> Path:
    if DM_PYTHON.is_file():
        return DM_PYTHON
    msg = f"{DM_PYTHON} missing: run 'make datumaro' (datumaro 1.13 in its own venv)"
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(msg)
    pytest.skip(msg)


def _read(path: Path, fmt: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(_datumaro()), "-c", _READ, str(path), fmt], capture_output=True, text=True, timeout=120
    )


def test_datumaro_reads_our_cvat_skeleton_points(make_yolo, tmp_path):
    src = make_yolo(3, 1)
    out = tmp_path / "cvat"
    assert main(["data", "export", str(src), "--to", "cvat", "--out", str(out)]) == 0
    r = _read(out / "annotations.xml", "cvat")
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout)
    ours = {f"{im.split}/{im.stem}": im for im in read_yolo(src).images}
    assert set(got) == set(ours)
    n = 0
    for key, im in ours.items():
        expected = [
            (name, kp[:2] + FILE_OFFSET, kp[2] == 1)
            for o in im.objects
            for name, kp in zip(DEFAULT_KEYPOINT_NAMES[o.class_id], o.keypoints, strict=True)
            if kp[2] > 0
        ]
        points = [p for p in got[key] if p[1] != [0.0, 0.0]]  # datumaro keeps outside="1" points at 0,0
        assert [p[0] for p in points] == [e[0] for e in expected]
        assert [p[2] for p in points] == [e[2] for e in expected]
        # datumaro stores float32: 1e-4 px at these magnitudes
        np.testing.assert_allclose([p[1] for p in points], [e[1] for e in expected], atol=0.01)
        n += len(points)
    assert n > 20


def test_datumaro_has_no_ultralytics_pose_importer(make_yolo, tmp_path):
    src = make_yolo(1, 0)
    main(["data", "export", str(src), "--to", "cvat", "--out", str(tmp_path / "cvat")])
    with zipfile.ZipFile(tmp_path / "cvat" / "ultralytics_pose.zip") as z:
        z.extractall(tmp_path / "pose")
    r = _read(tmp_path / "pose", "yolo_ultralytics")
    assert r.returncode != 0 and "Failed to import dataset 'yolo_ultralytics'" in r.stderr, r.stderr[-2000:]
