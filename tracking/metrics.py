"""Multi-object tracking metrics: OSPA, GOSPA, and identity metrics (ID switches, fragmentation).

Pure numpy/scipy. Conventions: a "set" is an (N, d) array of points (positions, metres); ``X`` is
the truth, ``Y`` the estimates. ``c`` is the cutoff distance and ``p`` the order.

- OSPA (Schuhmacher, Vo & Vo 2008), for ``|X| = m <= n = |Y|`` (else swap)::

      d = ( (1/n) [ min_π Σ_i min(d(x_i, y_π(i)), c)^p + c^p (n - m) ] )^(1/p)

  0 for two empty sets, ``c`` when exactly one is empty; bounded by ``c``.
- GOSPA with alpha = 2 (Rahmathullah, García-Fernández & Svensson 2017)::

      d = ( min_γ Σ_{(i,j)∈γ} d(x_i, y_j)^p + c^p/2 (|X| + |Y| - 2|γ|) )^(1/p)

  over partial assignments γ with every assigned distance below ``c``; it splits into a
  localisation term, missed targets and false targets (each costing ``c^p / 2``).
- Identity metrics follow CLEAR MOT (Bernardin & Stiefelhagen 2008): per frame, keep last
  frame's truth↔track correspondences while they stay within ``threshold``, match the rest by
  Hungarian assignment on distance; an ID switch is a truth object matched to a track other than
  the one it was last matched to; a fragmentation is a truth trajectory that becomes tracked again
  after an interruption.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["GospaResult", "IdentityMetrics", "gospa", "identity_metrics", "ospa"]


def _as_set(A: np.ndarray | Iterable) -> np.ndarray:
    A = np.asarray(A, dtype=float)
    if A.size == 0:
        return A.reshape(0, A.shape[-1] if A.ndim == 2 else 0)
    return A.reshape(len(A), -1) if A.ndim != 2 else A


def _distances(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    return np.linalg.norm(X[:, None, :] - Y[None, :, :], axis=-1)


def ospa(X: np.ndarray, Y: np.ndarray, c: float, p: float = 1.0) -> float:
    """OSPA distance between point sets ``X`` (m, d) and ``Y`` (n, d) with cutoff ``c`` and order ``p``."""
    if c <= 0 or p < 1:
        raise ValueError(f"OSPA needs c > 0 and p >= 1, got c={c}, p={p}")
    X, Y = _as_set(X), _as_set(Y)
    m, n = len(X), len(Y)
    if m == 0 and n == 0:
        return 0.0
    if m == 0 or n == 0:
        return float(c)
    if m > n:
        X, Y, m, n = Y, X, n, m
    D = np.minimum(_distances(X, Y), c) ** p
    r, k = linear_sum_assignment(D)
    total = D[r, k].sum() + c**p * (n - m)
    return float((total / n) ** (1.0 / p))


@dataclass(frozen=True)
class GospaResult:
    """GOSPA distance and its decomposition.

    Attributes:
        distance: the GOSPA distance (metres).
        localisation: ``Σ d^p`` over assigned pairs (``metres^p``).
        missed: truth points left unassigned.
        false: estimates left unassigned.
        pairs: ((truth index, estimate index), ...) assigned with distance below ``c``.
    """

    distance: float
    localisation: float
    missed: int
    false: int
    pairs: tuple[tuple[int, int], ...]


def gospa(X: np.ndarray, Y: np.ndarray, c: float, p: float = 1.0) -> GospaResult:
    """GOSPA (alpha = 2) between truth ``X`` (m, d) and estimates ``Y`` (n, d)."""
    if c <= 0 or p < 1:
        raise ValueError(f"GOSPA needs c > 0 and p >= 1, got c={c}, p={p}")
    X, Y = _as_set(X), _as_set(Y)
    m, n = len(X), len(Y)
    pairs: tuple[tuple[int, int], ...] = ()
    loc = 0.0
    if m and n:
        D = _distances(X, Y)
        r, k = linear_sum_assignment(np.minimum(D, c) ** p)
        pairs = tuple((int(i), int(j)) for i, j in zip(r, k, strict=True) if D[i, j] < c)
        loc = float(sum(D[i, j] ** p for i, j in pairs))
    missed, false = m - len(pairs), n - len(pairs)
    total = loc + c**p / 2.0 * (missed + false)
    return GospaResult(float(total ** (1.0 / p)), loc, missed, false, pairs)


@dataclass(frozen=True)
class IdentityMetrics:
    """CLEAR-MOT style counts over a sequence.

    Attributes:
        id_switches: truth objects matched to a different track than last time.
        fragmentations: interruptions of a truth object's tracked state that were later resumed.
        matches: matched (truth, track) pairs over all frames.
        misses: truth objects unmatched, summed over frames.
        false_tracks: tracks unmatched, summed over frames.
        mota: ``1 - (misses + false_tracks + id_switches) / truth count``.
        motp: mean distance of matched pairs (metres; NaN when none).
        assigned: truth name → track ids it was matched to, in order of first match.
    """

    id_switches: int
    fragmentations: int
    matches: int
    misses: int
    false_tracks: int
    mota: float
    motp: float
    assigned: dict[str, tuple[str, ...]]


def identity_metrics(
    frames: Iterable[tuple[Mapping[str, np.ndarray], Mapping[str, np.ndarray]]], threshold: float = 0.5
) -> IdentityMetrics:
    """ID switches, fragmentation, MOTA/MOTP over frames of ``(truth, tracks)``.

    Args:
        frames: per frame, ``truth`` maps object name → position (d,) and ``tracks`` maps track id
            → position (d,). Compare one class at a time (call once per class).
        threshold: largest truth–track distance that counts as a match (metres).
    """
    last_match: dict[str, str] = {}  # truth → track it was last matched to
    current: dict[str, str] = {}  # correspondences of the previous frame
    was_tracked: dict[str, bool] = {}
    ever_tracked: set[str] = set()
    assigned: dict[str, list[str]] = {}
    idsw = frag = matches = misses = fps = n_truth = 0
    dist_sum = 0.0
    h: str | None
    for truth, tracks in frames:
        n_truth += len(truth)
        pairs: dict[str, str] = {}
        for g, h in current.items():  # keep valid correspondences
            if g in truth and h in tracks:
                if np.linalg.norm(np.asarray(truth[g]) - np.asarray(tracks[h])) <= threshold:
                    pairs[g] = h
        free_g = [g for g in truth if g not in pairs]
        used_h = set(pairs.values())
        free_h = [h for h in tracks if h not in used_h]
        if free_g and free_h:
            D = np.array(
                [
                    [np.linalg.norm(np.asarray(truth[g]) - np.asarray(tracks[h])) for h in free_h]
                    for g in free_g
                ]
            )
            r, k = linear_sum_assignment(np.where(D <= threshold, D, 1e9))
            for i, j in zip(r, k, strict=True):
                if D[i, j] <= threshold:
                    pairs[free_g[i]] = free_h[j]
        for g in truth:
            h = pairs.get(g)
            tracked = h is not None
            if h is not None:
                if g in last_match and last_match[g] != h:
                    idsw += 1
                last_match[g] = h
                if h not in assigned.setdefault(g, []):
                    assigned[g].append(h)
                if g in ever_tracked and not was_tracked.get(g, False):
                    frag += 1
                ever_tracked.add(g)
                dist_sum += float(np.linalg.norm(np.asarray(truth[g]) - np.asarray(tracks[h])))
            was_tracked[g] = tracked
        matches += len(pairs)
        misses += len(truth) - len(pairs)
        fps += len(tracks) - len(pairs)
        current = pairs
    mota = 1.0 - (misses + fps + idsw) / n_truth if n_truth else float("nan")
    motp = dist_sum / matches if matches else float("nan")
    return IdentityMetrics(
        idsw, frag, matches, misses, fps, mota, motp, {g: tuple(v) for g, v in assigned.items()}
    )
