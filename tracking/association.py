"""Hypothesiser and data associator: Mahalanobis gating and global nearest neighbour.

For every (track, measurement) pair of one class the squared Mahalanobis distance of the
innovation of the measurement's association components (all but a trailing angle: gates are
associated on position, their yaw is handled robustly by the updater), ``d² = yᵀ S⁻¹ y`` with
``y = residual(z, H x̂)`` and ``S = H P̂ Hᵀ + R``, is compared with the chi-square quantile of the
gate probability for that many components; pairs inside the gate are assigned one-to-one
minimising the summed ``d²`` (scipy's ``linear_sum_assignment``, i.e. a 2-D assignment / GNN, as
Stone Soup's ``GNNWith2DAssignment``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.special import chdtri

from agilesight.tracking.models import ObjectModel

__all__ = ["Assignment", "GNNAssociator", "MahalanobisHypothesiser", "chi2_gate"]


@lru_cache(maxsize=64)
def chi2_gate(probability: float, dim: int) -> float:
    """Squared-distance threshold holding ``probability`` of a ``dim``-D Gaussian.

    ``chi2.ppf(probability, dim)``, computed as ``chdtri(dim, 1 - probability)`` (scipy.special,
    so that importing the tracker does not load scipy.stats).
    """
    return float(chdtri(dim, 1.0 - probability))


class MahalanobisHypothesiser:
    """Squared Mahalanobis distances between predicted tracks and measurements of one class."""

    def __init__(self, probability: float = 0.9999) -> None:
        if not 0.0 < probability < 1.0:
            raise ValueError(f"gate probability must be in (0, 1), got {probability}")
        self.probability = probability

    def distances(
        self,
        model: ObjectModel,
        xs: np.ndarray,
        Ps: np.ndarray,
        zs: Sequence[np.ndarray],
        Rs: Sequence[np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pairwise distances.

        Args:
            model: the class's model (measurement matrix, residual).
            xs: (T, n) predicted states; Ps: (T, n, n) their covariances.
            zs: M measurement vectors; Rs: their (m, m) covariances (lengths may differ).

        Returns:
            ``(d2 (T, M), gate (M,))``: squared distances over each measurement's association
            components (``model.association_dims``) and each measurement's threshold.
        """
        T, M = len(xs), len(zs)
        d2 = np.full((T, M), np.inf)
        gate = np.empty(M)
        if T == 0 or M == 0:
            for j, z in enumerate(zs):
                gate[j] = chi2_gate(self.probability, model.association_dims(len(z)))
            return d2, gate
        dims = np.array([model.association_dims(len(z)) for z in zs])
        for m in np.unique(dims):
            cols = np.flatnonzero(dims == m)
            H = model.H(int(m))
            Z = np.stack([zs[j][:m] for j in cols.tolist()])  # (Mc, m)
            R = np.stack([Rs[j][:m, :m] for j in cols.tolist()])  # (Mc, m, m)
            HX = model.h(xs, int(m))  # (T, m)
            HPH = H @ Ps @ H.T  # (T, m, m)
            Y = model.residual(Z[None, :, :], HX[:, None, :])  # (T, Mc, m)
            S = HPH[:, None] + R[None]  # (T, Mc, m, m)
            sol = np.linalg.solve(S, Y[..., None])[..., 0]
            d2[:, cols] = np.einsum("tmi,tmi->tm", Y, sol)
            gate[cols] = chi2_gate(self.probability, int(m))
        return d2, gate


@dataclass(frozen=True)
class Assignment:
    """Result of one association: ``pairs`` of (track index, measurement index) and the leftovers."""

    pairs: tuple[tuple[int, int], ...]
    unassigned_tracks: tuple[int, ...]
    unassigned_measurements: tuple[int, ...]


class GNNAssociator:
    """Global nearest neighbour: one-to-one assignment minimising the summed gated ``d²``."""

    _BIG = 1e12

    def associate(self, d2: np.ndarray, gate: np.ndarray) -> Assignment:
        """Assign measurements (columns of ``d2`` (T, M)) to tracks (rows) inside ``gate`` (M,)."""
        T, M = d2.shape
        if T == 0 or M == 0:
            return Assignment((), tuple(range(T)), tuple(range(M)))
        inside = d2 <= gate[None, :]
        cost = np.where(inside, d2, self._BIG)
        rows, cols = linear_sum_assignment(cost)
        pairs = tuple((int(r), int(c)) for r, c in zip(rows, cols, strict=True) if inside[r, c])
        used_t = {p[0] for p in pairs}
        used_m = {p[1] for p in pairs}
        return Assignment(
            pairs,
            tuple(i for i in range(T) if i not in used_t),
            tuple(j for j in range(M) if j not in used_m),
        )
