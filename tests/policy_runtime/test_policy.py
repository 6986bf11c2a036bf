"""Loaders: SB3 PPO .zip, torch state dicts and ONNX give the same action as their source."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from agilesight.errors import PolicyError
from agilesight.policy_runtime.actor import HIDDEN_SIZES, ActorWeights, build_torch_actor
from agilesight.policy_runtime.observation import OBS_SIZE
from agilesight.policy_runtime.policy import export_onnx, load_policy, save_torch_policy

torch.set_num_threads(1)


def _sb3_model(
    obs_size: int, tmp_path: Path, pi=(512, 512, 256, 128), name: str = "ppo.zip", layout=None, act_size=4
):
    gym = pytest.importorskip("gymnasium")
    sb3 = pytest.importorskip("stable_baselines3")

    class TinyEnv(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_size,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (act_size,), np.float32)

        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(obs_size, np.float32), {}

        def step(self, action):
            return np.zeros(obs_size, np.float32), 0.0, False, False, {}

    model = sb3.PPO(
        "MlpPolicy",
        TinyEnv(),
        policy_kwargs=dict(net_arch=dict(pi=list(pi), vf=[64, 64]), activation_fn=torch.nn.ReLU),
        n_steps=64,
        batch_size=32,
        device="cpu",
        seed=3,
    )
    # Scale the head so some actions exceed [-1, 1] and predict()'s clipping is exercised.
    with torch.no_grad():
        model.policy.action_net.weight.mul_(1000.0)
    if layout is not None:
        model.agilesight_obs_layout = layout
    path = tmp_path / name
    model.save(path)
    return model, path


@pytest.fixture(scope="module")
def sb3_std(tmp_path_factory):
    """One SB3 PPO model of the paper's actor, saved once for the module."""
    return _sb3_model(OBS_SIZE, tmp_path_factory.mktemp("sb3"))


def test_sb3_zip_matches_predict_deterministic(sb3_std, rng) -> None:
    model, path = sb3_std
    pol = load_policy(path)
    assert pol.kind == "sb3" and pol.obs_size == OBS_SIZE
    clipped = 0
    for _ in range(20):
        obs = rng.normal(size=OBS_SIZE).astype(np.float32)
        ref, _ = model.predict(obs, deterministic=True)
        got = pol.act(obs)
        assert got.shape == (4,)
        np.testing.assert_allclose(got, ref, atol=2e-5)
        clipped += int(np.any(np.abs(ref) >= 1.0))
    assert clipped > 0  # the comparison covered SB3's clipping to the action space


def test_sb3_zip_is_read_without_unpickling_data(sb3_std, monkeypatch) -> None:
    _, path = sb3_std
    import pickle

    def boom(*a, **k):
        raise AssertionError("pickle.loads called")

    monkeypatch.setattr(pickle, "loads", boom)
    load_policy(path)  # the JSON part and a weights_only torch.load suffice


def test_sb3_zip_wrong_observation_size_names_both_layouts(tmp_path) -> None:
    _, path = _sb3_model(12, tmp_path)
    with pytest.raises(PolicyError, match=r"takes 12 observation values.*drone_position\[3\].*has 30"):
        load_policy(path)


def test_sb3_zip_wrong_action_size_names_both_layouts(tmp_path) -> None:
    _, path = _sb3_model(OBS_SIZE, tmp_path, act_size=3)
    with pytest.raises(
        PolicyError, match=r"gives 3 action values, but agilesight action layout \[vx, vy, vz, vmax\] has 4"
    ):
        load_policy(path)


def test_torch_wrong_action_size_names_both_layouts(tmp_path) -> None:
    import torch.nn as nn

    m = nn.Sequential(nn.Linear(OBS_SIZE, 512), nn.ReLU(), nn.Linear(512, 512), nn.ReLU(), nn.Linear(512, 2))
    p = tmp_path / "two.pt"
    torch.save(m.state_dict(), p)
    with pytest.raises(PolicyError, match=r"gives 2 action values.*\[vx, vy, vz, vmax\] has 4"):
        load_policy(p)


def test_sb3_zip_wrong_layer_shape_fails_at_load(tmp_path) -> None:
    _, path = _sb3_model(OBS_SIZE, tmp_path, pi=(256, 256))
    with pytest.raises(PolicyError, match=r"actor layers \[30->256, 256->256, 256->4\] do not match"):
        load_policy(path)


def test_torch_state_dict_matches_torch_module(tmp_path, rng) -> None:
    torch.manual_seed(0)
    net = build_torch_actor(OBS_SIZE)
    path = tmp_path / "actor.pt"
    torch.save(net.state_dict(), path)
    pol = load_policy(path)
    obs = rng.normal(size=(8, OBS_SIZE)).astype(np.float32)
    with torch.no_grad():
        ref = net(torch.from_numpy(obs)).numpy()
    for o, r in zip(obs, ref, strict=True):
        np.testing.assert_allclose(pol.act(o), r, atol=2e-5)


def test_own_torch_file_round_trip_and_layout_check(tmp_path, rng) -> None:
    torch.manual_seed(1)
    w = ActorWeights.from_torch(build_torch_actor(OBS_SIZE))
    path = tmp_path / "actor.pth"
    save_torch_policy(path, w)
    obs = rng.normal(size=OBS_SIZE).astype(np.float32)
    np.testing.assert_allclose(load_policy(path).act(obs), w.forward(obs), atol=1e-6)
    # same file with another layout written in it
    blob = torch.load(path, weights_only=True)
    blob["obs_layout"] = [["drone_position", 3], ["target_rel_position", 3]] + blob["obs_layout"][2:]
    bad = tmp_path / "bad.pth"
    torch.save(blob, bad)
    with pytest.raises(PolicyError, match=r"policy observation layout .* does not match agilesight"):
        load_policy(bad)


def test_torch_state_dict_wrong_input_size(tmp_path) -> None:
    path = tmp_path / "small.pt"
    torch.save(build_torch_actor(12).state_dict(), path)
    with pytest.raises(PolicyError, match=r"small\.pt: the network's first layer takes 12 .* has 30"):
        load_policy(path)


def test_onnx_export_matches_torch_module(tmp_path, rng) -> None:
    torch.manual_seed(2)
    net = build_torch_actor(OBS_SIZE)
    path = tmp_path / "actor.onnx"
    export_onnx(ActorWeights.from_torch(net), path)
    pol = load_policy(path)
    assert pol.kind == "onnx"
    obs = rng.normal(size=(5, OBS_SIZE)).astype(np.float32)
    with torch.no_grad():
        ref = net(torch.from_numpy(obs)).numpy()
    for o, r in zip(obs, ref, strict=True):
        np.testing.assert_allclose(pol.act(o), r, atol=2e-5)


def test_onnx_wrong_input_size_fails_at_load(tmp_path) -> None:
    path = tmp_path / "small.onnx"
    export_onnx(ActorWeights.from_torch(build_torch_actor(12)), path)
    with pytest.raises(PolicyError, match=r"small\.onnx: .* layout .*does not match|takes 12"):
        load_policy(path)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_torch_onnx_export_loads_too(tmp_path, rng) -> None:
    torch.manual_seed(4)
    net = build_torch_actor(OBS_SIZE).eval()
    path = tmp_path / "torch_export.onnx"
    try:
        torch.onnx.export(net, (torch.zeros(1, OBS_SIZE),), str(path), dynamo=False)
    except Exception as e:  # exporter backends vary between torch builds
        pytest.skip(f"torch.onnx.export unavailable here: {type(e).__name__}")
    pol = load_policy(path)
    obs = rng.normal(size=OBS_SIZE).astype(np.float32)
    with torch.no_grad():
        ref = net(torch.from_numpy(obs[None]))[0].numpy()
    np.testing.assert_allclose(pol.act(obs), ref, atol=2e-5)


@pytest.mark.parametrize(
    "name, content, match",
    [
        ("x.zip", b"not a zip", "not a zip file"),
        ("x.pt", b"garbage", "cannot read as a torch state dict"),
        ("x.onnx", b"garbage", "cannot load as ONNX"),
        ("x.txt", b"", "unknown policy format"),
    ],
)
def test_bad_policy_files_raise_one_line(tmp_path, name, content, match) -> None:
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(PolicyError, match=match) as ei:
        load_policy(p)
    assert "\n" not in str(ei.value)


def test_zip_without_sb3_parts(tmp_path) -> None:
    p = tmp_path / "other.zip"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("readme.txt", "hi")
    with pytest.raises(PolicyError, match="not a Stable-Baselines3 model"):
        load_policy(p)


def test_missing_file(tmp_path) -> None:
    with pytest.raises(PolicyError, match="policy file not found"):
        load_policy(tmp_path / "none.zip")


def test_numpy_forward_batch_equals_single(rng) -> None:
    w = ActorWeights.from_torch(build_torch_actor(OBS_SIZE))
    obs = rng.normal(size=(4, OBS_SIZE)).astype(np.float32)
    batch = w.forward(obs)
    for o, b in zip(obs, batch, strict=True):
        np.testing.assert_allclose(w.forward(o), b, atol=1e-5)
    assert [o for _, o in w.shapes] == [*HIDDEN_SIZES, 4]


def test_package_import_is_light() -> None:
    import subprocess
    import sys

    code = (
        "import sys, agilesight.policy_runtime as p; assert 'torch' not in sys.modules; "
        "p.load_policy; assert 'torch' not in sys.modules and 'onnxruntime' not in sys.modules"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_sb3_zip_layout_attribute_is_checked(tmp_path, rng) -> None:
    from agilesight.policy_runtime.policy import layout_metadata

    model, ok = _sb3_model(OBS_SIZE, tmp_path, layout=layout_metadata(), name="ok.zip")
    obs = rng.normal(size=OBS_SIZE).astype(np.float32)
    np.testing.assert_allclose(load_policy(ok).act(obs), model.predict(obs, deterministic=True)[0], atol=2e-5)
    other = layout_metadata()
    other["version"] = 0
    _, bad = _sb3_model(OBS_SIZE, tmp_path, layout=other, name="bad.zip")
    with pytest.raises(PolicyError, match=r"bad\.zip: policy observation layout v0 .* does not match .* v1"):
        load_policy(bad)
