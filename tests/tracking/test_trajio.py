"""Trajectory readers: TUM, EuRoC CSV and LOG.mcap:TOPIC, on the real logs and on bad files."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from agilesight.errors import FlightLogError
from agilesight.flightlog import FlightLogWarning, FlightLogWriter
from agilesight.geometry import make_T
from agilesight.tracking.trajio import detect_format, parse_trajectory_spec, read_trajectory, write_tum


def _quiet(spec: str | Path, fmt: str | None = None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlightLogWarning)
        return read_trajectory(spec, fmt)


def test_euroc_csv_quaternion_is_w_first(real_data: Path) -> None:
    s = _quiet(real_data / "V102_groundtruth.csv")
    assert len(s) == 16702
    assert s.stamps_ns[0] == 1403715524907143168  # exact int ns, no float rounding
    np.testing.assert_allclose(s.positions_xyz[0], [0.515356, 1.996773, 0.971104])
    q_wxyz = np.array([0.161996, 0.789985, -0.205376, 0.554528])
    R = Rotation.from_quat(q_wxyz[[1, 2, 3, 0]] / np.linalg.norm(q_wxyz)).as_matrix()
    np.testing.assert_allclose(s.T[0, :3, :3], R, atol=1e-12)


def test_tum_with_comments_and_exact_decimal_stamps(real_data: Path) -> None:
    s = _quiet(real_data / "fr2_desk_groundtruth.txt")
    assert s.stamps_ns[0] == 1311868163869700000
    np.testing.assert_allclose(s.positions_xyz[0], [-0.1357, -1.4217, 1.4764])
    q = np.array([0.6453, -0.5498, 0.3363, -0.4101])
    np.testing.assert_allclose(
        s.T[0, :3, :3], Rotation.from_quat(q / np.linalg.norm(q)).as_matrix(), atol=1e-12
    )
    e = _quiet(real_data / "V102.txt", "tum")
    assert e.stamps_ns[0] == 1403715529112143517


def test_duplicate_stamps_in_real_estimate_are_dropped_with_count(real_data: Path) -> None:
    with pytest.warns(FlightLogWarning, match="V102.txt: dropped 4 poses with duplicate timestamps"):
        s = read_trajectory(real_data / "V102.txt")
    assert len(s) == 803 and np.all(np.diff(s.stamps_ns) > 0)


def test_duplicate_stamps_are_kept_on_request_with_one_warning(real_data: Path) -> None:
    from agilesight.tracking.trajio import Trajectory

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FlightLogWarning)
        t = read_trajectory(real_data / "V102.txt", keep_duplicates=True)
    msgs = [str(w.message) for w in caught if issubclass(w.category, FlightLogWarning)]
    assert msgs == [f"{real_data / 'V102.txt'}: kept 4 poses with duplicate timestamps (as evo does)"]
    assert isinstance(t, Trajectory) and len(t) == 807 and t.duplicates == 4
    assert np.all(np.diff(t.stamps_ns) >= 0)
    first = t.series()  # the first pose of each stamp, as the PoseSeries reader keeps them
    np.testing.assert_array_equal(first.T, _quiet(real_data / "V102.txt").T)


def test_kept_duplicates_stay_in_file_order(tmp_path: Path) -> None:
    p = tmp_path / "d.txt"
    p.write_text("2.0 2 0 0 0 0 0 1\n1.0 1 0 0 0 0 0 1\n1.0 5 0 0 0 0 0 1\n3.0 3 0 0 0 0 0 1\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", FlightLogWarning)
        t = read_trajectory(p, keep_duplicates=True)
    msgs = [str(w.message) for w in caught]
    assert msgs == [
        f"{p}: 1 timestamps out of order; sorted 4 poses by stamp",
        f"{p}: kept 1 poses with duplicate timestamps (as evo does)",
    ]
    assert t.stamps_ns.tolist() == [10**9, 10**9, 2 * 10**9, 3 * 10**9]
    assert t.positions_xyz[:, 0].tolist() == [1.0, 5.0, 2.0, 3.0]


def test_mcap_topic_spec_reads_any_pose_type(real_data: Path) -> None:
    log = real_data / "nav2_turtlebot.mcap"
    amcl = _quiet(f"{log}:/amcl_pose")
    odom = _quiet(f"{log}:/odom")
    tf = _quiet(f"{log}:/tf:base_link")
    assert len(amcl) > 100 and len(odom) > 1000
    assert amcl.name == "nav2_turtlebot.mcap:/amcl_pose"
    # odom → base_link on /tf is the same motion as /odom
    np.testing.assert_allclose(tf.positions_xyz[:50], odom.positions_xyz[:50], atol=1e-9)


def test_mcap_without_topic_lists_pose_topics(real_data: Path) -> None:
    with pytest.raises(
        FlightLogError, match=r"needs a topic: .*pose topics: /amcl_pose, /odom, /tf, /tf_static"
    ):
        _quiet(real_data / "nav2_turtlebot.mcap")
    with pytest.raises(FlightLogError, match="topic /nope not in the log"):
        _quiet(f"{real_data / 'nav2_turtlebot.mcap'}:/nope")


def test_format_detection_and_override(real_data: Path, tmp_path: Path) -> None:
    assert detect_format(real_data / "V102_groundtruth.csv") == "euroc"
    assert detect_format(real_data / "fr2_desk_ORB.txt") == "tum"
    assert detect_format(real_data / "nav2_turtlebot.mcap") == "mcap"
    with pytest.raises(
        FlightLogError,
        match=r"line 2: expected 8 numbers 't x y z qx qy qz qw' \(TUM\), got 1 \(the line is comma-sep",
    ):
        read_trajectory(real_data / "V102_groundtruth.csv", "tum")
    with pytest.raises(FlightLogError, match="unknown trajectory format 'kitti'"):
        read_trajectory(real_data / "V102.txt", "kitti")


def test_spec_parsing() -> None:
    assert parse_trajectory_spec("a/b.mcap:/tf:base_link") == (Path("a/b.mcap"), "/tf:base_link")
    assert parse_trajectory_spec("a/b.txt") == (Path("a/b.txt"), None)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n", "line 2: expected 8 numbers"),
        ("# c\n1.0 0 0 0 0 0 0 1\n2.0 0 0 x 0 0 0 1\n", "line 3: not a number"),
        ("# only comments\n", "no data lines"),
        ("", "no data lines"),
        ("1,2,3\n", "line 1: expected at least 8 columns"),
    ],
)
def test_bad_trajectory_files_name_the_line(tmp_path: Path, text: str, match: str) -> None:
    p = tmp_path / "t.txt"
    p.write_text(text)
    with pytest.raises(FlightLogError, match=match):
        read_trajectory(p)


def test_missing_file_and_binary_file(tmp_path: Path) -> None:
    with pytest.raises(FlightLogError, match="trajectory file not found"):
        read_trajectory(tmp_path / "none.txt")
    (tmp_path / "b.bin").write_bytes(b"\x00\xff\xfe" * 10)
    with pytest.raises(FlightLogError, match="binary, not MCAP"):
        read_trajectory(tmp_path / "b.bin")


def test_nan_and_zero_quaternion_rows_are_skipped_with_count(tmp_path: Path) -> None:
    p = tmp_path / "t.txt"
    p.write_text("1.0 0 0 0 0 0 0 1\n2.0 nan 0 0 0 0 0 1\n3.0 1 0 0 0 0 0 0\n4.0 1 1 1 0 0 0 1\n")
    with pytest.warns(FlightLogWarning, match="skipped 2 of 4 poses"):
        s = read_trajectory(p)
    np.testing.assert_array_equal(s.stamps_ns, [1_000_000_000, 4_000_000_000])


def test_tum_round_trip_and_mcap_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    n = 20
    T = np.stack([make_T(Rotation.random(random_state=i).as_matrix(), rng.normal(size=3)) for i in range(n)])
    stamps = 1_600_000_000_123_456_789 + np.arange(n, dtype=np.int64) * 5_000_000
    with FlightLogWriter(tmp_path / "f.mcap") as w:
        for t, Ti in zip(stamps, T, strict=True):
            w.pose(int(t), Ti, name="drone")
    s = read_trajectory(f"{tmp_path / 'f.mcap'}:/mocap/drone")
    np.testing.assert_array_equal(s.stamps_ns, stamps)
    np.testing.assert_allclose(s.T, T, atol=1e-12)
    write_tum(tmp_path / "t.txt", s)
    s2 = read_trajectory(tmp_path / "t.txt")
    np.testing.assert_array_equal(s2.stamps_ns, stamps)
    np.testing.assert_allclose(s2.T, T, atol=1e-8)
