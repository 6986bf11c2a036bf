"""A hand-written pilot on the observation vector: the warm start of the PPO actor.

``teacher_actions(obs)`` maps observations (N, OBS_SIZE) to raw actions ``[vx, vy, vz, vmax]``
with nothing but what the policy itself sees (no privileged state, no memory), so a network can
represent it exactly: fly at full speed at a point just beyond the (moving) gate centre along the
passage direction, then at the final target, slowing down in the last two metres; a cylinder
ahead on the path bends the direction sideways, away from the side the cylinder is on.

It is deliberately crude (it does not reason about pairs of obstacles or about the gate's frame):
``agilesight policy train --bc-steps N`` clones it into the actor and critic before PPO, which
then has to learn the rest. Convention: the observation layout and scales of
:mod:`agilesight.policy_runtime.observation`.
"""

from __future__ import annotations

import numpy as np

from agilesight.policy_runtime.observation import ObsScales

__all__ = ["teacher_actions"]


def teacher_actions(obs: np.ndarray, scales: ObsScales = ObsScales(), beyond: float = 0.7) -> np.ndarray:
    """Raw actions (N, 4) for observations (N, OBS_SIZE) (see the module docstring)."""
    o = np.asarray(obs, dtype=float)
    s = scales
    rel = o[:, 12:15] * s.position
    is_gate = o[:, 18] > 0.5
    h = o[:, 16:18]
    tv = o[:, 19:22] * s.velocity
    dist = np.linalg.norm(rel, axis=1)
    aim = rel.copy()
    lead = tv * np.clip(dist / 2.5, 0.0, 1.5)[:, None]
    aim[is_gate] += lead[is_gate]
    aim[is_gate, :2] += beyond * h[is_gate]
    vmax = np.where(is_gate, 1.0, np.clip(dist / 2.0, 0.2, 1.0))
    # a cylinder ahead on the path: bend sideways, away from it
    present = o[:, 29] > 0.5
    oc = o[:, 22:24] * s.position
    r_o = o[:, 25] * s.size / 2 + 0.15
    n_aim = np.linalg.norm(aim[:, :2], axis=1)
    d = aim[:, :2] / np.maximum(n_aim, 1e-9)[:, None]
    along = np.einsum("ij,ij->i", oc, d)
    lateral = d[:, 0] * oc[:, 1] - d[:, 1] * oc[:, 0]  # > 0: the cylinder is on the left
    band = r_o + 0.45
    ahead = present & (along > 0) & (along < n_aim + 0.5) & (np.abs(lateral) < band) & (along < 2.5)
    side = np.where(lateral > 0, -1.0, 1.0)
    k = np.where(ahead, 2.0 * (band - np.abs(lateral)) / band * np.clip(1.5 - along / 2.5, 0.0, 1.0), 0.0)
    perp = np.stack([-d[:, 1], d[:, 0]], 1) * side[:, None]
    dirn = np.concatenate([d + k[:, None] * perp, (aim[:, 2] / np.maximum(n_aim, 1e-9))[:, None]], 1)
    dirn /= np.maximum(np.linalg.norm(dirn, axis=1), 1e-9)[:, None]
    return np.concatenate([dirn, vmax[:, None]], 1).astype(np.float32)
