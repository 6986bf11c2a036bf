"""Trajectory files for evaluation: TUM, EuRoC ground-truth CSV and ``LOG.mcap:TOPIC``.

* TUM: one pose per line, ``t x y z qx qy qz qw`` (seconds, metres, quaternion x y z w),
  separated by spaces; ``#`` starts a comment line.
* EuRoC ground truth (``state_groundtruth_estimate0/data.csv`` and Vicon ``data.csv``):
  ``timestamp [ns], p x, p y, p z, q w, q x, q y, q z, ...`` — note **w first** — comma
  separated, extra columns (velocity, biases) ignored, ``#`` header line.
* ``LOG.mcap:TOPIC``: one topic of a ROS 2 MCAP log, of any pose-carrying type
  (``PoseStamped``, ``PoseWithCovarianceStamped``, ``TransformStamped``, ``Odometry``,
  ``PointStamped``, or ``TFMessage`` written ``/tf:CHILD`` for one link or ``/tf:PARENT.CHILD``,
  evo's form, for the chain between two frames through ``/tf`` and ``/tf_static``).

The format is detected from the content (MCAP magic bytes, commas, column count) unless given.
Stamps become exact int64 nanoseconds (TUM seconds are parsed as decimals, not floats).
Rows with NaN or a zero quaternion are skipped and unsorted rows sorted, each with a warning
naming the count; a malformed line raises :class:`~agilesight.errors.FlightLogError` naming the
file and line. Poses that share a timestamp are dropped (the first of each kept) for a
:class:`PoseSeries`, or all kept in a :class:`Trajectory` (``keep_duplicates=True``), as evo
keeps them: evo associates and counts each of them on its own.
"""

from __future__ import annotations

import decimal
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from agilesight.errors import FlightLogError
from agilesight.fileio import atomic_write_text
from agilesight.flightlog_read import (
    POSE_TYPES,
    FlightLog,
    FlightLogWarning,
    clean_pose_series,
    read_pose_topic,
)
from agilesight.trajectory import PoseSeries, checked_poses

__all__ = [
    "FORMATS",
    "Trajectory",
    "detect_format",
    "parse_trajectory_spec",
    "read_euroc",
    "read_trajectory",
    "read_tum",
    "write_tum",
]

FORMATS = ("tum", "euroc", "mcap")
_MCAP_MAGIC = b"\x89MCAP"


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Poses as a trajectory file holds them: sorted by stamp, poses that share a stamp all kept.

    Attributes:
        stamps_ns: (N,) int64 nanoseconds, non-decreasing.
        T: (N, 4, 4) poses.
        name: what the trajectory is (file, or log and topic).
    """

    stamps_ns: np.ndarray
    T: np.ndarray
    name: str = ""

    def __post_init__(self) -> None:
        s, T = checked_poses(self.stamps_ns, self.T, self.name or "Trajectory", repeats=True)
        object.__setattr__(self, "stamps_ns", s)
        object.__setattr__(self, "T", T)

    @classmethod
    def from_series(cls, series: PoseSeries) -> Trajectory:
        return cls(series.stamps_ns, series.T, series.name)

    def __len__(self) -> int:
        return len(self.stamps_ns)

    @property
    def positions_xyz(self) -> np.ndarray:
        """(N, 3) positions."""
        return self.T[:, :3, 3]

    @property
    def duplicates(self) -> int:
        """Poses whose stamp equals the one before."""
        return int(np.sum(np.diff(self.stamps_ns) == 0)) if len(self) > 1 else 0

    def series(self) -> PoseSeries:
        """The :class:`PoseSeries` of the first pose of each stamp."""
        keep = np.concatenate([[True], np.diff(self.stamps_ns) != 0]) if len(self) else np.zeros(0, bool)
        return PoseSeries(self.stamps_ns[keep], self.T[keep], self.name)


def parse_trajectory_spec(spec: str | Path) -> tuple[Path, str | None]:
    """Split ``LOG.mcap:TOPIC`` into ``(path, topic)``; a plain path gives ``(path, None)``."""
    s = str(spec)
    if Path(s).exists() or ":/" not in s:
        return Path(s), None
    i = s.index(":/")
    return Path(s[:i]), s[i + 1 :]


def detect_format(path: Path) -> str:
    """``"mcap"``, ``"euroc"`` or ``"tum"`` from the first bytes / first data line of ``path``."""
    with open(path, "rb") as f:
        head = f.read(4096)
    if head.startswith(_MCAP_MAGIC):
        return "mcap"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        raise FlightLogError(f"{path}: not a trajectory file (binary, not MCAP)") from None
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if "," in line:
            return "euroc"
        return "tum"
    raise FlightLogError(f"{path}: no data lines (is it empty?)")


def _poses(stamps_ns: np.ndarray, xyz: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses; rows with a non-finite value or a zero quaternion become NaN."""
    n = len(stamps_ns)
    T = np.tile(np.eye(4), (n, 1, 1))
    norm = np.linalg.norm(q_xyzw, axis=1)
    ok = np.isfinite(xyz).all(axis=1) & np.isfinite(q_xyzw).all(axis=1) & (norm > 1e-9)
    if ok.any():
        T[ok, :3, :3] = Rotation.from_quat(q_xyzw[ok] / norm[ok, None]).as_matrix()
        T[ok, :3, 3] = xyz[ok]
    T[~ok, :3, :] = np.nan
    return T


def _finish(
    path: Path,
    stamps: list[int],
    rows: list[list[float]],
    q_cols: slice,
    w_first: bool,
    keep_duplicates: bool,
) -> PoseSeries | Trajectory:
    if not stamps:
        raise FlightLogError(f"{path}: no poses")
    a = np.asarray(rows, dtype=float)
    q = a[:, q_cols]
    if w_first:
        q = q[:, [1, 2, 3, 0]]
    s = np.asarray(stamps, dtype=np.int64)
    T = _poses(s, a[:, 0:3], q)
    if not keep_duplicates:
        ps, _ = clean_pose_series(s, T, path.name, where=str(path))
        if len(ps) == 0:
            raise FlightLogError(f"{path}: no valid poses")
        return ps
    finite = np.isfinite(T).all(axis=(1, 2))
    if not finite.all():
        msg = f"{path}: skipped {int((~finite).sum())} of {len(s)} poses with NaN/inf or invalid quaternion"
        warnings.warn(msg, FlightLogWarning, stacklevel=3)
        s, T = s[finite], T[finite]
    if len(s) == 0:
        raise FlightLogError(f"{path}: no valid poses")
    if np.any(np.diff(s) < 0):
        n_bad = int(np.sum(np.diff(s) < 0))
        msg = f"{path}: {n_bad} timestamps out of order; sorted {len(s)} poses by stamp"
        warnings.warn(msg, FlightLogWarning, stacklevel=3)
        order = np.argsort(s, kind="stable")
        s, T = s[order], T[order]
    traj = Trajectory(s, T, path.name)
    if traj.duplicates:
        msg = f"{path}: kept {traj.duplicates} poses with duplicate timestamps (as evo does)"
        warnings.warn(msg, FlightLogWarning, stacklevel=3)
    return traj


def _data_lines(path: Path) -> Iterator[tuple[int, str]]:
    """``(line number, stripped text)`` of the non-empty, non-comment lines of a text file."""
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            s = line.strip()
            if s and not s.startswith("#"):
                yield lineno, s


def _seconds_to_ns(tok: str) -> int:
    return int(decimal.Decimal(tok).scaleb(9).to_integral_value(rounding=decimal.ROUND_HALF_EVEN))


def read_tum(path: str | Path, keep_duplicates: bool = False) -> PoseSeries | Trajectory:
    """A TUM file (``t x y z qx qy qz qw``) as a :class:`PoseSeries` (a :class:`Trajectory`
    with ``keep_duplicates``)."""
    path = Path(path)
    stamps: list[int] = []
    rows: list[list[float]] = []
    for lineno, s in _data_lines(path):
        tok = s.split()
        if len(tok) != 8:
            hint = " (the line is comma-separated: EuRoC CSV?)" if "," in s else ""
            raise FlightLogError(
                f"{path} line {lineno}: expected 8 numbers 't x y z qx qy qz qw' (TUM), got {len(tok)}{hint}"
            )
        try:
            stamps.append(_seconds_to_ns(tok[0]))
            rows.append([float(v) for v in tok[1:]])
        except (ValueError, decimal.InvalidOperation):
            raise FlightLogError(f"{path} line {lineno}: not a number in {s[:60]!r}") from None
    return _finish(path, stamps, rows, slice(3, 7), w_first=False, keep_duplicates=keep_duplicates)


def read_euroc(path: str | Path, keep_duplicates: bool = False) -> PoseSeries | Trajectory:
    """A EuRoC ground-truth CSV (``ns, px, py, pz, qw, qx, qy, qz, ...``) as a :class:`PoseSeries`
    (a :class:`Trajectory` with ``keep_duplicates``)."""
    path = Path(path)
    stamps: list[int] = []
    rows: list[list[float]] = []
    for lineno, s in _data_lines(path):
        tok = [t.strip() for t in s.split(",")]
        if len(tok) < 8:
            raise FlightLogError(
                f"{path} line {lineno}: expected at least 8 columns 'ns, px, py, pz, qw, qx, qy, qz' "
                f"(EuRoC), got {len(tok)}"
            )
        try:
            stamps.append(int(tok[0]) if tok[0].lstrip("-").isdigit() else int(float(tok[0])))
            rows.append([float(v) for v in tok[1:8]])
        except ValueError:
            raise FlightLogError(f"{path} line {lineno}: not a number in {s[:60]!r}") from None
    return _finish(path, stamps, rows, slice(3, 7), w_first=True, keep_duplicates=keep_duplicates)


def read_trajectory(
    spec: str | Path, fmt: str | None = None, keep_duplicates: bool = False
) -> PoseSeries | Trajectory:
    """Read ``spec`` (a TUM / EuRoC file or ``LOG.mcap:TOPIC``); ``fmt`` overrides detection.

    A :class:`PoseSeries`, or with ``keep_duplicates`` a :class:`Trajectory` that keeps every pose
    of a shared stamp (a log topic's duplicates are dropped as the flight-log reader drops them).
    Raises :class:`FlightLogError` (one line naming the file, line or topic) on bad input.
    """
    path, topic = parse_trajectory_spec(spec)
    if fmt is not None and fmt not in FORMATS:
        raise FlightLogError(f"{spec}: unknown trajectory format {fmt!r} (use {', '.join(FORMATS)})")
    if not path.exists():
        raise FlightLogError(f"{path}: trajectory file not found")
    if not path.is_file():
        raise FlightLogError(f"{path}: not a file")
    fmt = fmt or detect_format(path)
    if fmt == "mcap":
        if topic is None:
            raise FlightLogError(f"{path}: an MCAP log needs a topic: {path}:TOPIC ({_pose_topics(path)})")
        ps = read_pose_topic(path, topic)
        ps = PoseSeries(ps.stamps_ns, ps.T, f"{path.name}:{topic}")
        return Trajectory.from_series(ps) if keep_duplicates else ps
    if topic is not None:
        raise FlightLogError(f"{spec}: a topic is only meaningful for an MCAP log, but this is {fmt}")
    if fmt == "euroc":
        return read_euroc(path, keep_duplicates)
    return read_tum(path, keep_duplicates)


def _pose_topics(path: Path) -> str:
    try:
        topics = FlightLog.read(path).topics
    except FlightLogError as e:
        return str(e)
    pose = sorted(t for t, ty in topics.items() if ty in POSE_TYPES)
    return "pose topics: " + (", ".join(pose) if pose else "none")


def write_tum(path: str | Path, series: PoseSeries) -> None:
    """Write ``series`` as a TUM file (atomically; seconds with 9 decimals)."""
    q = series.quats_xyzw
    p = series.positions_xyz
    lines = []
    for s, pi, qi in zip(series.stamps_ns, p, q, strict=True):
        sec, ns = divmod(int(s), 1_000_000_000)
        vals = " ".join(f"{v:.9f}" for v in (*pi, *qi))
        lines.append(f"{sec}.{ns:09d} {vals}")
    atomic_write_text(path, "# timestamp tx ty tz qx qy qz qw\n" + "\n".join(lines) + "\n")
