"""Our YOLO-pose datasets read by Ultralytics itself (8.4, in the benchmark-only venv ``.venv-bench``:
``make bench-venv``), unchanged: its dataset check resolves our relative ``data.yaml`` and its
label reader returns our objects, keypoints and visibilities.

Ultralytics needs torchvision, which does not import beside the project's torch, so it runs in a
subprocess of that venv; without it the test skips (the venv is a 5 GB benchmark tool, not a test
dependency).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from agilesight.datasets.labels import FILE_OFFSET
from agilesight.datasets.yolo import read_yolo

REPO = Path(__file__).resolve().parents[2]
BENCH_PYTHON = REPO / ".venv-bench" / "bin" / "python"

_READ = """
import json, sys
import ultralytics.data.utils as du
du.check_font = lambda *a, **k: None  # plots are off; the font check would ask the network
from ultralytics.data.dataset import YOLODataset
from ultralytics.data.utils import check_det_dataset
data = check_det_dataset(sys.argv[1])
ds = YOLODataset(img_path=data["train"], data=data, task="pose", imgsz=256, augment=False)
print(json.dumps({
    "nc": data["nc"], "names": data["names"], "kpt_shape": data["kpt_shape"], "flip_idx": data["flip_idx"],
    "train": str(data["train"]),
    "labels": {l["im_file"]: {"cls": l["cls"].ravel().tolist(), "keypoints": l["keypoints"].tolist()}
               for l in ds.labels},
}))
"""


def _bench_python() -> Path:
    if not BENCH_PYTHON.is_file():
        pytest.skip(f"{BENCH_PYTHON} missing: run 'make bench-venv' (Ultralytics in its own venv)")
    return BENCH_PYTHON


def test_ultralytics_reads_our_data_yaml_and_keypoints(make_yolo, tmp_path):
    py = _bench_python()
    root = make_yolo(n_train=4, n_val=2, seed=3, mono=True)
    env = {
        **os.environ,
        "YOLO_CONFIG_DIR": str(tmp_path / "ultralytics"),
        "YOLO_OFFLINE": "1",
        "OMP_NUM_THREADS": "1",
    }
    res = subprocess.run(
        [str(py), "-c", _READ, str(root / "data.yaml")],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["nc"] == 2 and got["names"] == {"0": "gate", "1": "cylinder"}
    assert got["kpt_shape"] == [4, 3] and got["flip_idx"] == [1, 0, 3, 2]
    assert Path(got["train"]) == (root / "images" / "train").resolve()

    ours = read_yolo(root / "data.yaml", splits=["train"], read_meta=False).split("train")
    assert len(got["labels"]) == len(ours) == 4
    for im in ours:
        lab = got["labels"][str(Path(im.image_path).resolve())]
        assert lab["cls"] == [float(o.class_id) for o in im.objects]
        for o, kp in zip(im.objects, lab["keypoints"], strict=True):
            kp = np.asarray(kp)
            k = len(o.keypoints)
            xy_px = kp[:k, :2] * [im.width, im.height] - FILE_OFFSET  # Ultralytics: origin at the corner
            np.testing.assert_allclose(xy_px, o.keypoints[:, :2], atol=0.01)
            np.testing.assert_array_equal(kp[:k, 2], o.keypoints[:, 2])
            if o.class_id == 1:  # a cylinder's unused 4th keypoint: not labelled
                assert kp[3].tolist() == [0.0, 0.0, 0.0]
