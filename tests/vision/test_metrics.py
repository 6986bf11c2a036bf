"""COCO keypoint AP against pycocotools itself; eval-keypoints CLI."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from agilesight.app.cli import main
from agilesight.vision.metrics import coco_evaluate

pycocotools = pytest.importorskip("pycocotools")


def _random_case(rng: np.random.Generator, k: int = 4, n_img: int = 10):
    images = [{"id": i + 1, "width": 424, "height": 400} for i in range(n_img)]
    cats = [
        {"id": c, "name": f"c{c}", "keypoints": [f"k{j}" for j in range(k)], "skeleton": []} for c in (1, 2)
    ]
    anns, dts = [], []
    for im in images:
        for _ in range(int(rng.integers(0, 4))):
            c = int(rng.integers(1, 3))
            x, y = rng.uniform(0, 300, 2)
            w, h = rng.uniform(8, 120, 2)
            kp = np.column_stack(
                [x + rng.uniform(0, w, k), y + rng.uniform(0, h, k), rng.choice([0, 1, 2], k)]
            )
            kp[kp[:, 2] == 0, :2] = 0
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": im["id"],
                    "category_id": c,
                    "bbox": [x, y, w, h],
                    "area": w * h * rng.uniform(0.4, 1.0),
                    "iscrowd": 0,
                    "keypoints": kp.ravel().tolist(),
                    "num_keypoints": int((kp[:, 2] > 0).sum()),
                }
            )
            for _ in range(int(rng.integers(0, 3))):  # duplicates and misses
                d = kp.copy()
                base = np.where(kp[:, 2:3] > 0, kp[:, :2], [x + w / 2, y + h / 2])
                d[:, :2] = base + rng.normal(0, rng.uniform(0.3, 10), (k, 2))
                d[:, 2] = 1
                dts.append(
                    {
                        "image_id": im["id"],
                        "category_id": c,
                        "keypoints": d.ravel().tolist(),
                        "score": float(rng.random()),
                    }
                )
        for _ in range(int(rng.integers(0, 2))):  # false positives
            d = np.column_stack([rng.uniform(0, 400, (k, 2)), np.ones(k)])
            dts.append(
                {
                    "image_id": im["id"],
                    "category_id": int(rng.integers(1, 3)),
                    "keypoints": d.ravel().tolist(),
                    "score": float(rng.random()),
                }
            )
    return {"images": images, "annotations": anns, "categories": cats}, dts


def _pycoco(gt: dict, dts: list, sigmas: np.ndarray) -> np.ndarray:
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        cg = COCO()
        cg.dataset = json.loads(json.dumps(gt))
        cg.createIndex()
        cd = cg.loadRes(json.loads(json.dumps(dts)))
        e = COCOeval(cg, cd, "keypoints")
        e.params.kpt_oks_sigmas = sigmas
        e.evaluate()
        e.accumulate()
        e.summarize()
    return e.stats[:3]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_keypoint_ap_equals_pycocotools_on_random_cases(seed):
    rng = np.random.default_rng(seed)
    gt, dts = _random_case(rng)
    sigmas = rng.uniform(0.02, 0.3, 4)
    ref = _pycoco(gt, dts, sigmas)
    ours = coco_evaluate(gt, dts, "keypoints", sigmas)
    assert [ours["AP"], ours["AP50"], ours["AP75"]] == pytest.approx(list(ref), abs=1e-3)


def test_eval_keypoints_cli_matches_pycocotools_with_given_sigmas(tmp_path, capsys):
    gt, dts = _random_case(np.random.default_rng(7))
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "pred.json").write_text(json.dumps(dts))
    sig = [0.025, 0.05, 0.1, 0.2]
    rc = main(
        [
            "vision",
            "eval-keypoints",
            str(tmp_path / "gt.json"),
            str(tmp_path / "pred.json"),
            "--sigmas",
            ",".join(map(str, sig)),
            "--json",
        ]
    )
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    ref = _pycoco(gt, dts, np.array(sig))
    assert res["AP"] == pytest.approx(ref[0], abs=1e-3) and res["AP50"] == pytest.approx(ref[1], abs=1e-3)


def test_perfect_predictions_score_one():
    gt, _ = _random_case(np.random.default_rng(3))
    dts = [
        {
            "image_id": a["image_id"],
            "category_id": a["category_id"],
            "keypoints": a["keypoints"],
            "score": 0.9,
        }
        for a in gt["annotations"]
    ]
    assert coco_evaluate(gt, dts, "keypoints", np.full(4, 0.05))["AP"] == pytest.approx(1.0)


def test_eval_keypoints_rejects_bad_json(tmp_path, capsys):
    (tmp_path / "gt.json").write_text("{not json")
    (tmp_path / "pred.json").write_text("[]")
    rc = main(["vision", "eval-keypoints", str(tmp_path / "gt.json"), str(tmp_path / "pred.json")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "gt.json:1" in err and len(err.splitlines()) == 1


def test_eval_keypoints_rejects_detection_without_score(tmp_path, capsys):
    gt, _ = _random_case(np.random.default_rng(4))
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "pred.json").write_text(
        json.dumps([{"image_id": 1, "category_id": 1, "keypoints": [0] * 12}])
    )
    rc = main(["vision", "eval-keypoints", str(tmp_path / "gt.json"), str(tmp_path / "pred.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "'score'" in err


def test_val_keypoint_error_by_object_height():
    """Gates of 20, 30, 60, 150 and 300 px whose predicted corners sit 0.5, 1, 2, 4 and 8 px off:
    each height band reports its own offset; a hidden (v = 1) corner and a low-score detection
    count nowhere."""
    from agilesight.detection import KeypointObject
    from agilesight.vision.val import evaluate_detections

    preds, gts = [], []
    for h, off in ((20, 0.5), (30, 1.0), (60, 2.0), (150, 4.0), (300, 8.0)):
        box = np.array([10.0, 10.0, 10.0 + h, 10.0 + h])
        kp = np.array([[12, 12, 2], [8 + h, 12, 2], [8 + h, 8 + h, 2], [12, 8 + h, 1]], float)
        gts.append([KeypointObject(0, box, kp, 1.0)])
        pk = kp.copy()
        pk[:, 0] += off
        preds.append([KeypointObject(0, box, pk, 0.9), KeypointObject(0, box + 1, pk + 50, 0.1)])
    m = evaluate_detections(preds, gts, {0: "gate"}, conf=0.25, nkpt=4)
    rows = m["per_class"]["gate"]["by_height"]
    assert [(r["min_px"], r["max_px"]) for r in rows] == [(0, 24), (24, 48), (48, 96), (96, 200), (200, None)]
    assert [r["n_keypoints"] for r in rows] == [3] * 5
    np.testing.assert_allclose([r["mean"] for r in rows], [0.5, 1.0, 2.0, 4.0, 8.0])
    np.testing.assert_allclose([r["median"] for r in rows], [0.5, 1.0, 2.0, 4.0, 8.0])
    assert m["kpt_px_error_mean_24px"] == pytest.approx((1 + 2 + 4 + 8) / 4)
    assert [r["n_objects"] for r in rows] == [1] * 5 and [r["recall"] for r in rows] == [1.0] * 5


def test_val_recall_by_object_height():
    """Recall per height band at conf: a 60 px gate found only below conf counts as missed in its
    band, a 30 px one not detected at all too, the found ones in theirs; an empty band is NaN."""
    from agilesight.detection import KeypointObject
    from agilesight.vision.val import evaluate_detections

    def gate(h, x0=10.0, score=0.9):
        box = np.array([x0, 10.0, x0 + h, 10.0 + h])
        x1 = x0 + h - 2
        kp = np.array([[x0 + 2, 12, 2], [x1, 12, 2], [x1, 8 + h, 2], [x0 + 2, 8 + h, 2]], float)
        return KeypointObject(0, box, kp, score)

    gts = [[gate(30), gate(30, 100)], [gate(60), gate(60, 150)], [gate(150)]]
    preds = [[gate(30)], [gate(60), gate(60, 150, score=0.1)], [gate(150)]]
    m = evaluate_detections(preds, gts, {0: "gate"}, conf=0.25, nkpt=4)
    rows = m["per_class"]["gate"]["by_height"]
    assert [r["n_objects"] for r in rows] == [0, 2, 2, 1, 0]
    assert [r["recall"] for r in rows[1:4]] == [0.5, 0.5, 1.0]
    assert np.isnan(rows[0]["recall"]) and np.isnan(rows[4]["recall"])
    assert m["per_class"]["gate"]["recall"] == pytest.approx(3 / 5)


def _pycoco_per_category(gt: dict, dts: list, sigmas: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
    """pycocotools' precision array (T, R, K=1, A, M) and first three summary numbers per category:
    COCOeval takes one sigma vector, so each category is evaluated alone with its own."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    out = {}
    with contextlib.redirect_stdout(io.StringIO()):
        cg = COCO()
        cg.dataset = json.loads(json.dumps(gt))
        cg.createIndex()
        cd = cg.loadRes(json.loads(json.dumps(dts)))
        for c, sig in sigmas.items():
            e = COCOeval(cg, cd, "keypoints")
            e.params.catIds = [c]
            e.params.kpt_oks_sigmas = np.asarray(sig, dtype=float)
            e.evaluate()
            e.accumulate()
            e.summarize()
            out[c] = (e.eval["precision"][:, :, 0, 0, -1], e.stats[:3])
    return out


@pytest.fixture
def two_class_coco(tmp_path):
    """agilesight's own COCO export (data convert --to coco) of a small gate + cylinder dataset,
    and detections: the truth moved by noise, some dropped, some false."""
    from agilesight.datasets.labels import make_object
    from agilesight.datasets.yolo import YoloWriter

    rng = np.random.default_rng(11)
    ds = tmp_path / "ds"
    with YoloWriter(ds) as w:
        for i in range(12):
            objs = []
            for _ in range(int(rng.integers(1, 3))):
                c = rng.uniform(80, 300, 2)
                s = rng.uniform(15, 60)
                sq = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * s
                objs.append(make_object(0, np.column_stack([c + sq, np.full(4, 2.0)])))
            if i % 3:
                top = rng.uniform(50, 200, 2)
                L = rng.uniform(40, 150)
                kp = np.array([[*top, 2], [top[0], top[1] + L / 2, 2], [top[0], top[1] + L, 2]])
                objs.append(make_object(1, kp, np.array([top[0] - 5, top[1], top[0] + 5, top[1] + L])))
            w.add("val", f"f_{i:03d}", rng.integers(0, 255, (400, 424), dtype=np.uint8), objs)
    assert main(["data", "convert", str(ds), "--to", "coco", "--out", str(tmp_path / "coco")]) == 0
    gt_path = tmp_path / "coco" / "val.json"
    gt = json.loads(gt_path.read_text())
    dts = []
    for a in gt["annotations"]:
        if rng.random() < 0.15:
            continue
        kp = np.array(a["keypoints"], dtype=float).reshape(-1, 3)
        kp[:, :2] += rng.normal(0, rng.uniform(0.5, 6), (len(kp), 2))
        dts.append(
            {
                "image_id": a["image_id"],
                "category_id": a["category_id"],
                "keypoints": kp.ravel().tolist(),
                "score": float(rng.random()),
            }
        )
        if rng.random() < 0.2:
            fp = np.column_stack([rng.uniform(0, 400, (len(kp), 2)), np.ones(len(kp))])
            dts.append({**dts[-1], "keypoints": fp.ravel().tolist(), "score": float(rng.random())})
    pred_path = tmp_path / "pred.json"
    pred_path.write_text(json.dumps(dts))
    return gt_path, pred_path, gt, dts


@pytest.mark.parametrize("given", [False, True])
def test_eval_keypoints_scores_the_two_class_export_as_pycocotools_per_category(
    two_class_coco, capsys, given
):
    gt_path, pred_path, gt, dts = two_class_coco
    cats = {c["name"]: c for c in gt["categories"]}
    assert len(cats["gate"]["keypoints"]) == 4 and len(cats["cylinder"]["keypoints"]) == 3
    sig = {cats["gate"]["id"]: [0.025, 0.03, 0.035, 0.04], cats["cylinder"]["id"]: [0.05, 0.02, 0.05]}
    extra = ["--sigmas", "0.025,0.03,0.035,0.04", "--sigmas", "0.05,0.02,0.05"] if given else []
    if not given:
        sig = {c: [1 / len(v)] * len(v) for c, v in ((c["id"], c["keypoints"]) for c in gt["categories"])}
    assert main(["vision", "eval-keypoints", str(gt_path), str(pred_path), *extra, "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    ref = _pycoco_per_category(gt, dts, sig)
    for c, (_, stats) in ref.items():
        ours = res["per_class"][str(c)]
        assert ours["sigmas"] == pytest.approx(sig[c])
        assert [ours["AP"], ours["AP50"], ours["AP75"]] == pytest.approx(list(stats), abs=1e-3), ours["name"]
        assert 0.05 < ours["AP"] < 0.95  # neither trivial nor empty
    P = np.stack([p for p, _ in ref.values()], -1)
    assert res["AP"] == pytest.approx(float(np.mean(P[P > -1])), abs=1e-3)  # COCOeval's mean over categories
    assert res["sigmas"] == {"gate": pytest.approx(sig[1]), "cylinder": pytest.approx(sig[2])}


def test_eval_keypoints_text_names_each_category_and_its_sigmas(two_class_coco, capsys):
    gt_path, pred_path, _, _ = two_class_coco
    assert main(["vision", "eval-keypoints", str(gt_path), str(pred_path)]) == 0
    out = capsys.readouterr().out
    assert "(gate, 4 keypoints, sigmas 0.25,0.25,0.25,0.25)" in out
    assert "(cylinder, 3 keypoints, sigmas 0.333333,0.333333,0.333333)" in out


@pytest.mark.parametrize(
    ("sigmas", "match"),
    [
        (["0.1,0.1"], r"--sigmas: 2 values, but no category has 2 keypoints \(gate 4, cylinder 3\)"),
        (["0.1,0.1,0.1,0.1"], r"--sigmas: none of 3 values for category cylinder"),
        (["0.1,0.1,0.1", "0.2,0.2,0.2"], "two vectors of 3 values"),
    ],
)
def test_eval_keypoints_sigmas_that_fit_no_category_are_one_line_errors(
    two_class_coco, capsys, sigmas, match
):
    import re

    gt_path, pred_path, _, _ = two_class_coco
    argv = ["vision", "eval-keypoints", str(gt_path), str(pred_path)]
    for s in sigmas:
        argv += ["--sigmas", s]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(match, err[0]), err


def test_eval_keypoints_names_a_detection_with_the_wrong_keypoint_count(two_class_coco, capsys):
    gt_path, pred_path, _, dts = two_class_coco
    i = next(i for i, d in enumerate(dts) if d["category_id"] == 2)
    dts[i] = {**dts[i], "keypoints": dts[i]["keypoints"] + [0, 0, 0]}
    pred_path.write_text(json.dumps(dts))
    assert main(["vision", "eval-keypoints", str(gt_path), str(pred_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"pred.json: detection {i} (cylinder): 12 keypoint values, category cylinder has 3" in err
