"""Loading a trained actor: Stable-Baselines3 PPO ``.zip``, torch state dicts and ONNX alike.

Every loader returns a :class:`Policy` with ``act(obs) -> (4,)`` raw action ``[vx, vy, vz, vmax]``
and checks, at load time, that the network takes the observation of
:data:`~agilesight.policy_runtime.observation.OBS_LAYOUT` and has the paper's layer shapes; a
mismatch raises :class:`~agilesight.errors.PolicyError` naming the file's layout and ours.

- SB3 ``.zip``: only the JSON part of ``data`` is read (spaces, ``policy_kwargs``); nothing is
  unpickled. A trainer records the layout by setting ``model.agilesight_obs_layout =
  layout_metadata()`` before ``model.save(...)`` (SB3 stores JSON-able attributes in ``data``);
  when present it must equal ours. ``policy.pth`` is read with ``torch.load(weights_only=True)`` and
  ``mlp_extractor.policy_net.*`` + ``action_net`` become the actor. ``act`` clips to the saved
  action space, exactly as ``PPO.predict(obs, deterministic=True)`` does.
- torch (``.pt``/``.pth``): our own file (:func:`save_torch_policy`, which carries the layout),
  a bare ``build_torch_actor`` state dict, an SB3 policy state dict, or ``{"state_dict": ...}``.
- ONNX (``.onnx``): one float input (N, OBS) and one output (N, 4), run by onnxruntime;
  :func:`export_onnx` writes one (with the layout in its metadata).
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from agilesight.errors import PolicyError
from agilesight.fileio import atomic_write_bytes
from agilesight.policy_runtime.actor import ACT_SIZE, HIDDEN_SIZES, ActorWeights
from agilesight.policy_runtime.observation import OBS_LAYOUT, OBS_LAYOUT_VERSION, OBS_SIZE, layout_string

__all__ = [
    "LAYOUT_METADATA_KEY",
    "Policy",
    "NumpyPolicy",
    "OnnxPolicy",
    "export_onnx",
    "layout_metadata",
    "load_policy",
    "save_torch_policy",
]

LAYOUT_METADATA_KEY = "agilesight.obs_layout"
#: Attribute a trainer sets on the SB3 model (saved in the zip's ``data`` JSON).
SB3_LAYOUT_ATTR = "agilesight_obs_layout"
TORCH_FORMAT = "agilesight-actor"


class Policy:
    """A loaded actor. ``act(obs (OBS_SIZE,)) -> (4,)`` float32 raw action; ``source`` the file."""

    kind: str = ""
    source: str = ""
    obs_size: int = OBS_SIZE

    def act(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(kind={self.kind!r}, source={self.source!r})"


class NumpyPolicy(Policy):
    """The actor as numpy arrays (SB3 and torch files); ``clip`` = (low (4,), high (4,)) or None."""

    def __init__(
        self,
        weights: ActorWeights,
        kind: str,
        source: str,
        clip: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.weights = weights
        self.kind = kind
        self.source = source
        self.obs_size = weights.obs_size
        self.clip = clip

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = self.weights.forward(np.asarray(obs, dtype=np.float32).reshape(self.obs_size))
        if self.clip is not None:
            a = np.clip(a, self.clip[0], self.clip[1])
        return a


class OnnxPolicy(Policy):
    """An ONNX actor run by onnxruntime on the CPU (one thread)."""

    def __init__(self, session: Any, source: str) -> None:
        self.session = session
        self.kind = "onnx"
        self.source = source
        self._in = session.get_inputs()[0].name
        self._buf = np.zeros((1, OBS_SIZE), np.float32)

    def act(self, obs: np.ndarray) -> np.ndarray:
        self._buf[0] = np.asarray(obs, dtype=np.float32).reshape(OBS_SIZE)
        return np.asarray(self.session.run(None, {self._in: self._buf})[0], np.float32).reshape(ACT_SIZE)


def load_policy(path: str | Path) -> Policy:
    """Load an actor from an SB3 PPO ``.zip``, a torch ``.pt``/``.pth`` or an ``.onnx`` file.

    Raises:
        PolicyError: missing/unreadable file, or a network whose observation size, layout or layer
            shapes do not match :data:`OBS_LAYOUT` and the paper's actor (one line naming both).
    """
    p = Path(path)
    if not p.is_file():
        raise PolicyError(f"{p}: policy file not found")
    suffix = p.suffix.lower()
    if suffix == ".zip":
        return _load_sb3(p)
    if suffix in (".pt", ".pth"):
        return _load_torch(p)
    if suffix == ".onnx":
        return _load_onnx(p)
    raise PolicyError(f"{p}: unknown policy format '{suffix}' (expected .zip (SB3 PPO), .pt/.pth or .onnx)")


# -- layout checks -------------------------------------------------------------------------------


def layout_metadata() -> dict[str, Any]:
    """``{"version": OBS_LAYOUT_VERSION, "layout": [[name, size], ...]}``: what files carry."""
    return {"version": OBS_LAYOUT_VERSION, "layout": [[k, s] for k, s in OBS_LAYOUT]}


def _check_obs_size(src: str, n: int, what: str) -> None:
    if n != OBS_SIZE:
        raise PolicyError(
            f"{src}: {what} takes {n} observation values, but agilesight observation layout "
            f"{layout_string()} has {OBS_SIZE}"
        )


#: The action layout every loader expects (the paper's gym-pybullet-drones velocity action).
ACT_LAYOUT: str = "[vx, vy, vz, vmax]"


def _check_act_size(src: str, n: int, what: str) -> None:
    if n != ACT_SIZE:
        raise PolicyError(
            f"{src}: {what} gives {n} action values, but agilesight action layout {ACT_LAYOUT} has "
            f"{ACT_SIZE} (observation layout {layout_string()})"
        )


def _check_layout(src: str, layout: Any, version: Any) -> None:
    """Compare a layout stored in a file (list of [name, size]) with ours."""
    try:
        lay = tuple((str(k), int(s)) for k, s in layout)
        ver = int(version) if version is not None else None
    except (TypeError, ValueError):
        raise PolicyError(f"{src}: malformed observation layout field {layout!r}") from None
    if lay != OBS_LAYOUT or (ver is not None and ver != OBS_LAYOUT_VERSION):
        raise PolicyError(
            f"{src}: policy observation layout {layout_string(lay, ver)} does not match agilesight "
            f"observation layout {layout_string()}"
        )


# -- Stable-Baselines3 -----------------------------------------------------------------------------


def _parse_np_repr(s: Any) -> np.ndarray:
    """``'[-1. -1. -1.]'`` (numpy's str of a 1-D array, as SB3's JSON stores it) → array."""
    if isinstance(s, list):
        return np.asarray(s, dtype=float)
    txt = str(s).replace("[", " ").replace("]", " ").replace("\n", " ")
    return np.array([float(x) for x in txt.split()], dtype=float)


def _load_sb3(p: Path) -> Policy:
    import torch

    src = str(p)
    try:
        with zipfile.ZipFile(p) as z:
            names = set(z.namelist())
            if "data" not in names or "policy.pth" not in names:
                raise PolicyError(
                    f"{src}: not a Stable-Baselines3 model (needs 'data' and 'policy.pth' in the zip)"
                )
            data = json.loads(z.read("data").decode("utf-8"))
            with z.open("policy.pth") as f:
                sd = torch.load(io.BytesIO(f.read()), map_location="cpu", weights_only=True)
    except zipfile.BadZipFile:
        raise PolicyError(f"{src}: not a zip file (expected a Stable-Baselines3 PPO .zip)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PolicyError(f"{src}: 'data' is not JSON ({e})") from None
    except PolicyError:
        raise
    except Exception as e:  # torch's unpickler refusing non-tensor content, truncated file, ...
        raise PolicyError(f"{src}: cannot read policy.pth ({_one_line(e)})") from None
    if not isinstance(sd, dict):
        raise PolicyError(f"{src}: policy.pth is not a state dict")
    pk = data.get("policy_kwargs") or {}
    if pk.get("squash_output"):
        raise PolicyError(f"{src}: policy_kwargs.squash_output=True is not supported (tanh-squashed actor)")
    act = pk.get("activation_fn")
    if act is not None and "ReLU" not in str(act):
        raise PolicyError(f"{src}: policy_kwargs.activation_fn is {act}, the actor needs torch.nn.ReLU")
    meta = data.get(SB3_LAYOUT_ATTR)
    if meta is not None:
        if not isinstance(meta, dict):
            raise PolicyError(f"{src}: data field {SB3_LAYOUT_ATTR} is not a JSON object")
        _check_layout(src, meta.get("layout"), meta.get("version"))
    obs_space = data.get("observation_space") or {}
    shape = obs_space.get("_shape")
    if shape is not None:
        if len(shape) != 1:
            raise PolicyError(f"{src}: observation_space shape {shape} is not a flat vector of {OBS_SIZE}")
        _check_obs_size(src, int(shape[0]), "observation_space")
    if "action_net.weight" not in sd:
        raise PolicyError(f"{src}: policy.pth has no 'action_net.weight' (not an SB3 actor-critic policy)")
    try:
        w = ActorWeights.from_state_dict(sd, prefix="mlp_extractor.policy_net.", head="action_net")
    except KeyError as e:
        raise PolicyError(f"{src}: policy.pth lacks {e}") from None
    _check_obs_size(src, w.obs_size, "the network's first layer")
    _check_act_size(src, w.shapes[-1][1], "the network's last layer")
    w.check(OBS_SIZE, HIDDEN_SIZES, src)
    clip = None
    a_space = data.get("action_space") or {}
    if "low" in a_space and "high" in a_space:
        try:
            lo, hi = _parse_np_repr(a_space["low"]), _parse_np_repr(a_space["high"])
        except ValueError:
            raise PolicyError(f"{src}: action_space.low/high unreadable") from None
        if lo.shape != hi.shape or lo.ndim != 1:
            raise PolicyError(f"{src}: action_space low/high shapes {lo.shape}/{hi.shape} unreadable")
        _check_act_size(src, len(lo), "action_space")
        clip = (lo.astype(np.float32), hi.astype(np.float32))
    return NumpyPolicy(w, "sb3", src, clip)


# -- torch -----------------------------------------------------------------------------------------


def save_torch_policy(path: str | Path, weights: ActorWeights) -> None:
    """Write our torch file: the state dict of :func:`build_torch_actor` plus the obs layout."""
    import torch

    sd = {}
    for k, (W, b) in enumerate(weights.layers):
        sd[f"{2 * k}.weight"] = torch.from_numpy(W.copy())
        sd[f"{2 * k}.bias"] = torch.from_numpy(b.copy())
    blob = {
        "format": TORCH_FORMAT,
        "obs_layout_version": OBS_LAYOUT_VERSION,
        "obs_layout": [[k, s] for k, s in OBS_LAYOUT],
        "state_dict": sd,
    }
    buf = io.BytesIO()
    torch.save(blob, buf)
    atomic_write_bytes(path, buf.getvalue())


def _load_torch(p: Path) -> Policy:
    import torch

    src = str(p)
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:
        raise PolicyError(f"{src}: cannot read as a torch state dict ({_one_line(e)})") from None
    if not isinstance(obj, dict):
        raise PolicyError(f"{src}: expected a state dict, got {type(obj).__name__}")
    if "obs_layout" in obj:
        _check_layout(src, obj["obs_layout"], obj.get("obs_layout_version"))
    sd = obj.get("state_dict", obj)
    if not isinstance(sd, dict):
        raise PolicyError(f"{src}: 'state_dict' is not a dict")
    try:
        if "action_net.weight" in sd:
            w = ActorWeights.from_state_dict(sd, prefix="mlp_extractor.policy_net.", head="action_net")
        else:
            prefix = ""
            if "0.weight" not in sd:
                cands = sorted({k[: -len("0.weight")] for k in sd if k.endswith(".0.weight")})
                if len(cands) != 1:
                    raise PolicyError(
                        f"{src}: no actor layers found (expected keys '0.weight', '2.weight', ... or "
                        f"SB3's 'mlp_extractor.policy_net.*' + 'action_net.*')"
                    )
                prefix = cands[0]
            w = ActorWeights.from_state_dict(sd, prefix=prefix)
    except KeyError as e:
        raise PolicyError(f"{src}: state dict lacks {e}") from None
    _check_obs_size(src, w.obs_size, "the network's first layer")
    _check_act_size(src, w.shapes[-1][1], "the network's last layer")
    w.check(OBS_SIZE, HIDDEN_SIZES, src)
    return NumpyPolicy(w, "torch", src)


# -- ONNX ------------------------------------------------------------------------------------------


def export_onnx(weights: ActorWeights, path: str | Path, opset: int = 17) -> None:
    """Write the actor as ONNX (Gemm + Relu), input ``obs`` (N, OBS), output ``action`` (N, 4).

    The observation layout goes into the model's metadata under :data:`LAYOUT_METADATA_KEY`.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, inits = [], []
    x = "obs"
    last = len(weights.layers) - 1
    for i, (W, b) in enumerate(weights.layers):
        inits += [numpy_helper.from_array(W, f"W{i}"), numpy_helper.from_array(b, f"b{i}")]
        y = "action" if i == last else f"g{i}"
        nodes.append(helper.make_node("Gemm", [x, f"W{i}", f"b{i}"], [y], transB=1))
        if i < last:
            nodes.append(helper.make_node("Relu", [y], [f"h{i}"]))
            x = f"h{i}"
    graph = helper.make_graph(
        nodes,
        "agilesight_actor",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", weights.obs_size])],
        [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", ACT_SIZE])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = min(model.ir_version, 9)
    add_onnx_layout_metadata(model)
    onnx.checker.check_model(model)
    atomic_write_bytes(path, model.SerializeToString())


def add_onnx_layout_metadata(model: Any) -> None:
    """Store ``OBS_LAYOUT`` (JSON) in an ``onnx.ModelProto``'s metadata (e.g. after torch export)."""
    entry = model.metadata_props.add()
    entry.key = LAYOUT_METADATA_KEY
    entry.value = json.dumps(layout_metadata())


def _one_line(e: BaseException) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return f"{type(e).__name__}: {lines[0]}" if lines else type(e).__name__


def _dim(d: Any) -> int | None:
    return d if isinstance(d, int) and d > 0 else None


def _load_onnx(p: Path) -> Policy:
    import onnxruntime as ort

    src = str(p)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    try:
        sess = ort.InferenceSession(str(p), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as e:
        raise PolicyError(f"{src}: cannot load as ONNX ({_one_line(e)})") from None
    meta = sess.get_modelmeta().custom_metadata_map or {}
    if LAYOUT_METADATA_KEY in meta:
        try:
            m = json.loads(meta[LAYOUT_METADATA_KEY])
        except json.JSONDecodeError:
            raise PolicyError(f"{src}: metadata '{LAYOUT_METADATA_KEY}' is not JSON") from None
        _check_layout(src, m.get("layout"), m.get("version"))
    ins, outs = sess.get_inputs(), sess.get_outputs()
    if len(ins) != 1 or len(outs) < 1:
        raise PolicyError(
            f"{src}: expected one input (N, {OBS_SIZE}) and one output (N, 4), got {len(ins)} inputs"
        )
    ishape, oshape = list(ins[0].shape), list(outs[0].shape)
    n_in = _dim(ishape[-1]) if ishape else None
    if n_in is not None:
        _check_obs_size(src, n_in, f"input '{ins[0].name}' {ishape}")
    n_out = _dim(oshape[-1]) if oshape else None
    if n_out is not None:
        _check_act_size(src, int(n_out), f"output '{outs[0].name}' {oshape}")
    pol = OnnxPolicy(sess, src)
    try:  # shapes unknown from the graph: one probe run settles them at load time
        a = sess.run(None, {ins[0].name: np.zeros((1, OBS_SIZE), np.float32)})[0]
    except Exception as e:
        raise PolicyError(
            f"{src}: the model does not run on a (1, {OBS_SIZE}) observation of layout {layout_string()} "
            f"({type(e).__name__})"
        ) from None
    if np.asarray(a).size != ACT_SIZE:
        n = np.asarray(a).size
        raise PolicyError(f"{src}: output has {n} values per observation, expected {ACT_SIZE}")
    return pol
