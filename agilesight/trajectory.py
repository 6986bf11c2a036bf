"""Time series of poses: the one in-memory type for mocap bodies, estimates and trajectories.

Convention: ``stamps_ns`` are int64 nanoseconds (log time base); ``T`` holds the poses
``T_W_X`` (N×4×4) of body X in the series' reference frame (usually world W).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from agilesight.geometry import interpolate_poses

__all__ = ["PoseSeries", "checked_poses"]


def checked_poses(
    stamps_ns: np.ndarray, T: np.ndarray, what: str, repeats: bool
) -> tuple[np.ndarray, np.ndarray]:
    """``(stamps_ns, T)`` as (N,) int64 and (N, 4, 4) float; a ValueError naming ``what`` when the shapes
    disagree or the stamps go back in time (or, without ``repeats``, repeat)."""
    s = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    T = np.asarray(T, dtype=float)
    if T.shape != (len(s), 4, 4):
        raise ValueError(f"{what}: T must be N×4×4 for N={len(s)}, got {T.shape}")
    if len(s) > 1 and np.any(np.diff(s) < 0 if repeats else np.diff(s) <= 0):
        raise ValueError(f"{what}: stamps must be {'sorted' if repeats else 'strictly increasing'}")
    return s, T


@dataclass(frozen=True, eq=False)
class PoseSeries:
    """Poses of one body over time, sorted by time, no duplicate stamps.

    Attributes:
        stamps_ns: (N,) int64 nanoseconds, strictly increasing.
        T: (N, 4, 4) poses.
        name: what the series is (topic, body name or file).
    """

    stamps_ns: np.ndarray
    T: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        s, T = checked_poses(self.stamps_ns, self.T, self.name or "PoseSeries", repeats=False)
        object.__setattr__(self, "stamps_ns", s)
        object.__setattr__(self, "T", T)

    @classmethod
    def from_arrays(
        cls, t_s: np.ndarray, positions_xyz: np.ndarray, quats_xyzw: np.ndarray, name: str = ""
    ) -> PoseSeries:
        """Series from float seconds, N×3 positions and N×4 quaternions (x, y, z, w)."""
        n = len(t_s)
        T = np.tile(np.eye(4), (n, 1, 1))
        T[:, :3, :3] = Rotation.from_quat(np.asarray(quats_xyzw, dtype=float)).as_matrix()
        T[:, :3, 3] = positions_xyz
        return cls(np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64), T, name)

    def __len__(self) -> int:
        return len(self.stamps_ns)

    @property
    def t(self) -> np.ndarray:
        """(N,) float seconds."""
        return self.stamps_ns.astype(float) * 1e-9

    @property
    def positions_xyz(self) -> np.ndarray:
        """(N, 3) positions."""
        return self.T[:, :3, 3]

    @property
    def quats_xyzw(self) -> np.ndarray:
        """(N, 4) quaternions x, y, z, w."""
        return Rotation.from_matrix(self.T[:, :3, :3]).as_quat()

    def interpolate(self, stamps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Poses at ``stamps_ns`` (M,) → ``(T (M, 4, 4), valid (M,))``; outside the span invalid."""
        base = self.stamps_ns[0]
        return interpolate_poses(
            (np.asarray(stamps_ns, dtype=np.int64) - base).astype(float),
            (self.stamps_ns - base).astype(float),
            self.T,
        )
