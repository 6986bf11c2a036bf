"""data prelabel: the detector's detections as a YOLO-pose dataset, scores kept for Label Studio."""

from __future__ import annotations

import json

import pytest
import yaml

from agilesight.app.cli import main


def test_prelabel_keeps_scores_and_exports_them_as_prediction_scores(tmp_path, capsys):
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
    pre = tmp_path / "pre"
    capsys.readouterr()
    assert main(["data", "prelabel", str(tmp_path / "frames" / "images"), "--out", str(pre), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["images"] == 3 and res["objects"] > 0 and res["model_version"] == "agilesight:detector.onnx"
    assert "path" not in yaml.safe_load((pre / "data.yaml").read_text())
    capsys.readouterr()
    main(["data", "check", str(pre)])  # its labels are sound; it has no val split (not a training set yet)
    out = capsys.readouterr()
    assert "1 errors" in out.out + out.err and "split val is empty" in out.out + out.err
    metas = [json.loads(p.read_text()) for p in sorted((pre / "meta" / "train").glob("*.json"))]
    scores = [lab["meta"]["score"] for m in metas for lab in m["labels"]]
    assert len(scores) == res["objects"] and all(0.25 <= s <= 1 for s in scores)
    assert main(["data", "export", str(pre), "--to", "labelstudio", "--out", str(tmp_path / "ls")]) == 0
    tasks = json.loads((tmp_path / "ls" / "tasks.json").read_text())
    pred_scores = [
        r["score"] for t in tasks for r in t["predictions"][0]["result"] if r["type"] == "rectanglelabels"
    ]
    assert sorted(pred_scores) == pytest.approx(sorted(scores))
    assert all(t["predictions"][0]["model_version"] == "agilesight:detector.onnx" for t in tasks)


def test_prelabel_bad_inputs(tmp_path, capsys):
    assert main(["data", "prelabel", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "none: images folder not found" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["data", "prelabel", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "empty: no images" in capsys.readouterr().err
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "x.png").write_bytes(b"not a png")
    assert main(["data", "prelabel", str(tmp_path / "bad"), "--out", str(tmp_path / "o")]) == 2
    assert "x.png: unreadable image" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
