"""``agilesight policy train``: a real (tiny) PPO run, resume, the shipped-file format, bad inputs."""

from __future__ import annotations

import csv
import json
import zipfile

import numpy as np
import pytest

from agilesight.app.cli import main

TINY = ["--envs", "2", "--n-steps", "256", "--batch", "128", "--epochs", "1", "--time-limit", "3"]


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    return err


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo") / "run"
    assert main(["policy", "train", "--out", str(out), "--steps", "512", "--seed", "1", *TINY]) == 0
    return out


def _rows(out):
    with open(out / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_train_writes_the_run_folder(run_dir) -> None:
    for name in ("config.json", "progress.csv", "curves.png", "last.zip", "policy.zip", "summary.json"):
        assert (run_dir / name).is_file(), name
    rows = _rows(run_dir)
    assert [int(r["timesteps"]) for r in rows] == [512]
    assert float(rows[0]["steps_per_s"]) > 0
    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["n_steps"] == 256 and cfg["gamma"] == 0.99 and cfg["ent_coef"] == 0.01
    assert cfg["obs_layout"]["layout"][0] == ["drone_position", 3]
    assert (run_dir / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_policy_zip_is_slim_and_loads_as_predict(run_dir) -> None:
    from stable_baselines3 import PPO

    from agilesight.policy_runtime.policy import load_policy

    with zipfile.ZipFile(run_dir / "policy.zip") as z:
        names = set(z.namelist())
    assert "policy.optimizer.pth" not in names and "policy.pth" in names
    assert (run_dir / "policy.zip").stat().st_size < 5e6
    pol = load_policy(run_dir / "policy.zip")
    model = PPO.load(run_dir / "last.zip", device="cpu")
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs = rng.normal(size=30).astype(np.float32)
        np.testing.assert_allclose(pol.act(obs), model.predict(obs, deterministic=True)[0], atol=2e-5)


def test_resume_continues_the_run(run_dir, tmp_path) -> None:
    import shutil

    out = tmp_path / "run"
    shutil.copytree(run_dir, out)
    assert main(["policy", "train", "--out", str(out), "--steps", "1024", "--resume", *TINY]) == 0
    assert [int(r["timesteps"]) for r in _rows(out)] == [512, 1024]
    assert json.loads((out / "summary.json").read_text())["timesteps"] == 1024


def test_fresh_run_refuses_a_used_folder(run_dir, capsys) -> None:
    before = (run_dir / "last.zip").read_bytes()
    assert main(["policy", "train", "--out", str(run_dir), "--steps", "512", *TINY]) == 2
    assert "--out folder is not empty" in _err(capsys)
    assert (run_dir / "last.zip").read_bytes() == before


def test_resume_without_a_run_exits_2(tmp_path, capsys) -> None:
    assert main(["policy", "train", "--out", str(tmp_path / "none"), "--resume", *TINY]) == 2
    assert "nothing to resume" in _err(capsys)
    assert not (tmp_path / "none").exists()


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--steps", "0"], "--steps must be >= 1"),
        (["--envs", "0"], "--envs must be >= 1"),
        (["--batch", "100000"], "--batch 100000: must lie in"),
        (["--mix", "paper:1,case9:1"], "unknown task kind 'case9'"),
        (["--mix", "paper:x"], "weight 'x' of 'paper' is not a number"),
        (["--mix", "paper:0"], "all weights are zero"),
        (["--time-limit", "0"], "--time-limit must be > 0"),
    ],
)
def test_bad_options_exit_2_with_one_line(tmp_path, capsys, args, msg) -> None:
    out = tmp_path / "x"
    assert main(["policy", "train", "--out", str(out), *TINY, *args]) == 2
    assert msg in _err(capsys)
    assert not (out / "last.zip").exists()


def test_help_has_examples(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["policy", "train", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "examples:" in out and "--resume" in out


def test_bc_warm_start_clones_the_teacher(tmp_path) -> None:
    from agilesight.policy_runtime.env import BatchFlightEnv
    from agilesight.policy_runtime.policy import load_policy
    from agilesight.policy_runtime.teacher import teacher_actions

    out = tmp_path / "bc"
    args = ["--envs", "2", "--n-steps", "64", "--batch", "64", "--epochs", "1", "--lr", "1e-9"]
    assert main(["policy", "train", "--out", str(out), "--steps", "128", "--bc-steps", "12800", *args]) == 0
    bc = json.loads((out / "bc.json").read_text())
    assert bc["bc_samples"] > 1000 and sum(bc["teacher_outcomes"].values()) > 0
    pol = load_policy(out / "policy.zip")
    env = BatchFlightEnv(4, seed=5)
    obs = env.reset()
    err = []
    for _ in range(40):
        a = teacher_actions(obs)
        err.append(np.abs(pol.weights.forward(obs) - a).mean())
        obs, *_ = env.step(a)
    assert float(np.mean(err)) < 0.15  # an untrained actor is ~0.5 off


def test_teacher_flies_the_cases() -> None:
    from collections import Counter

    from agilesight.policy_runtime.env import BatchFlightEnv
    from agilesight.policy_runtime.teacher import teacher_actions

    env = BatchFlightEnv(10, seed=9, mix={"case2": 1.0})
    obs = env.reset()
    res: Counter = Counter()
    while sum(res.values()) < 10:
        obs, _, done, infos = env.step(teacher_actions(obs))
        for i in np.flatnonzero(done):
            res[infos[i]["outcome"]] += 1
    assert res["success"] >= 8, res
