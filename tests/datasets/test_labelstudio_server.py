"""A real Label Studio server (label-studio 1.23.2 in .venv-labelstudio, ``make labelstudio``):
pre-label rendered frames with the detector, hand them to Label Studio as pre-annotations, submit
a corrected annotation through its API, export, import back, check.

The server runs on 127.0.0.1 on a free port, its SQLite data in tmp_path, images served as local
files from the export folder; it is stopped in every case.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from agilesight.app.cli import main

REPO = Path(__file__).resolve().parents[2]
LS_BIN = REPO / ".venv-labelstudio" / "bin" / "label-studio"
START_TIMEOUT_S = 300.0

pytestmark = pytest.mark.slow


def _label_studio() -> Path:
    if LS_BIN.is_file():
        return LS_BIN
    msg = f"{LS_BIN} missing: run 'make labelstudio' (label-studio 1.23.2 in its own venv)"
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(msg)
    pytest.skip(msg)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A Label Studio process and a small JSON client for its REST API (legacy token auth)."""

    def __init__(self, url: str, token: str, proc: subprocess.Popen, log: Path) -> None:
        self.url, self.token, self.proc, self.log = url, token, proc, log

    def call(self, method: str, path: str, body: object = None) -> object:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.url + path, data=data, method=method)
        req.add_header("Authorization", f"Token {self.token}")
        if data is not None:
            req.add_header("Content-Type", "application/json")
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                raw = r.read()
        except urllib.error.HTTPError as e:
            raise AssertionError(f"{method} {path}: HTTP {e.code}: {e.read()[:2000]!r}") from None
        return json.loads(raw) if raw else None

    def get_bytes(self, path: str) -> bytes:
        req = urllib.request.Request(self.url + path)
        req.add_header("Authorization", f"Token {self.token}")
        with urllib.request.urlopen(req, timeout=60) as r:
            return r.read()


@pytest.fixture
def label_studio(tmp_path):
    """A started Label Studio whose local-files document root is tmp_path/ls (the export folder)."""
    exe = _label_studio()
    port = _free_port()
    token = "agilesight-test-token-0123456789"
    env = dict(os.environ)
    env.update(
        LABEL_STUDIO_BASE_DATA_DIR=str(tmp_path / "ls-data"),
        LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED="true",
        LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT=str(tmp_path / "ls"),
        LABEL_STUDIO_DISABLE_SIGNUP_WITHOUT_LINK="true",
        SENTRY_DSN="",
        FRONTEND_SENTRY_DSN="",
    )
    log = tmp_path / "label-studio.log"
    cmd = [
        str(exe), "start", "--no-browser", "--host", "127.0.0.1", "--port", str(port),
        "--username", "test@agilesight.local", "--password", "agilesight-pass",
        "--user-token", token, "--enable-legacy-api-token",
    ]  # fmt: skip
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    server = Server(f"http://127.0.0.1:{port}", token, proc, log)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"label-studio exited ({proc.returncode}):\n{log.read_text()[-3000:]}")
            try:
                with urllib.request.urlopen(server.url + "/health", timeout=5) as r:
                    if r.status == 200:
                        break
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                pass
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"label-studio not up after {START_TIMEOUT_S} s:\n{log.read_text()[-3000:]}"
                )
            time.sleep(1.0)
        yield server
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=30)


def _points(result: list[dict]) -> dict[tuple[str, str], np.ndarray]:
    """(rectangle id, point label) → (x, y) in file pixels (origin at the image corner) of the
    keypoint regions of one annotation."""
    return {
        (r["parentID"], r["value"]["keypointlabels"][0]): np.array([r["value"]["x"], r["value"]["y"]])
        * np.array([r["original_width"], r["original_height"]])
        / 100.0
        for r in result
        if r["type"] == "keypointlabels"
    }


def test_round_trip_through_a_label_studio_server(tmp_path, label_studio, capsys):
    ls = label_studio
    assert (
        main(
            [
                "data",
                "render",
                "--out",
                str(tmp_path / "frames"),
                "--images",
                "3",
                "--seed",
                "0",
                "--val-fraction",
                "0",
            ]
        )
        == 0
    )
    assert (
        main(["data", "prelabel", str(tmp_path / "frames" / "images"), "--out", str(tmp_path / "pre")]) == 0
    )
    assert (
        main(["data", "export", str(tmp_path / "pre"), "--to", "labelstudio", "--out", str(tmp_path / "ls")])
        == 0
    )
    tasks = json.loads((tmp_path / "ls" / "tasks.json").read_text())
    n_predicted = sum(len(_points(t["predictions"][0]["result"])) for t in tasks)
    assert n_predicted >= 4, "the detector found too few objects in the rendered frames"

    project = ls.call(
        "POST",
        "/api/projects",
        {"title": "agilesight gates", "label_config": (tmp_path / "ls" / "label_config.xml").read_text()},
    )
    pid = project["id"]
    ls.call(
        "POST",
        "/api/storages/localfiles",
        {"project": pid, "title": "frames", "path": str(tmp_path / "ls" / "images"), "use_blob_urls": False},
    )
    ls.call("POST", f"/api/projects/{pid}/import", tasks)
    server_tasks = ls.call("GET", f"/api/tasks?project={pid}&page_size=100&fields=all")
    server_tasks = server_tasks["tasks"] if isinstance(server_tasks, dict) else server_tasks
    assert len(server_tasks) == len(tasks)
    # the images are served from the export folder as the task URLs say
    first = server_tasks[0]["data"]["image"]
    assert ls.get_bytes(first) == (tmp_path / "ls" / first.split("?d=")[1]).read_bytes()

    # a labeller moves every predicted point by up to 3 px and submits
    rng = np.random.default_rng(0)
    submitted: dict[str, dict[tuple[str, str], np.ndarray]] = {}
    for t in server_tasks:
        preds = t.get("predictions") or []
        assert preds and preds[0]["model_version"].startswith("agilesight:")
        assert 0 < preds[0]["score"] <= 1
        result = json.loads(json.dumps(preds[0]["result"]))
        for r in result:
            if r["type"] == "keypointlabels":
                W, H = r["original_width"], r["original_height"]
                d = rng.uniform(-3, 3, 2)  # pixels
                r["value"]["x"] = float(np.clip(r["value"]["x"] + 100 * d[0] / W, 0.5, 99.5))
                r["value"]["y"] = float(np.clip(r["value"]["y"] + 100 * d[1] / H, 0.5, 99.5))
        ls.call("POST", f"/api/tasks/{t['id']}/annotations", {"result": result, "was_cancelled": False})
        submitted[Path(t["data"]["image"].split("?d=")[1]).stem] = _points(result)
    exported = ls.call("GET", f"/api/projects/{pid}/export?exportType=JSON&download_all_tasks=true")
    export_file = tmp_path / "export.json"
    export_file.write_text(json.dumps(exported))

    out = tmp_path / "labelled"
    capsys.readouterr()
    rc = main(["data", "import", str(export_file), "--from", "labelstudio", "--images", str(tmp_path / "ls"),
               "--out", str(out)])  # fmt: skip
    assert rc == 0, capsys.readouterr()
    # an import is all train (data check says so: an empty val split); split it, then check
    assert main(["data", "check", str(out), "--quiet"]) == 2
    assert main(["data", "split", str(out), "--val", "0.34", "--cut-sequences", "--block", "1"]) == 0
    assert main(["data", "check", str(out / "split.yaml"), "--quiet"]) == 0, capsys.readouterr()

    from agilesight.datasets.labels import DEFAULT_KEYPOINT_NAMES, FILE_OFFSET
    from agilesight.datasets.yolo import read_yolo

    back = {im.stem: im for im in read_yolo(out).images}
    assert set(back) == set(submitted)
    n = 0
    for stem, pts in submitted.items():
        objs = back[stem].objects
        for (rid, label), xy_file in pts.items():
            o = objs[int(rid[1:])]
            k = DEFAULT_KEYPOINT_NAMES[o.class_id].index(label.split("_", 1)[1])
            assert label.startswith(o.class_name)
            np.testing.assert_allclose(o.keypoints[k, :2] + FILE_OFFSET, xy_file, atol=0.01)
            n += 1
    assert n == n_predicted
    pre = {im.stem: im for im in read_yolo(tmp_path / "pre").images}
    moved = [
        np.abs(o.keypoints[o.visible, :2] - p.keypoints[o.visible, :2]).max()
        for stem, im in back.items()
        for o, p in zip(im.objects, pre[stem].objects, strict=True)
    ]
    assert max(moved) > 0.5  # the submitted corners, not the predictions, came back
    assert "label-studio" not in sys.modules  # the server ran in its own venv, not in ours
