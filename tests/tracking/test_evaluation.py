"""APE equal to evo's on the real logs, Umeyama alignment, and the latency (time offset) estimate."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from agilesight.errors import TrackingError
from agilesight.flightlog import FlightLogWarning
from agilesight.geometry import make_T
from agilesight.tracking.evaluation import ape, associate, estimate_offset, seconds, umeyama
from agilesight.tracking.trajio import read_trajectory
from agilesight.trajectory import PoseSeries

STATS = ("rmse", "mean", "median", "std", "min", "max")


def _quiet(p: Path | str) -> PoseSeries:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlightLogWarning)
        return read_trajectory(p)


def _evo_ape(ref, est, align: bool, t_max_diff: float = 0.01, t_offset: float = 0.0) -> dict:
    from evo.core import metrics, sync

    a, b = sync.associate_trajectories(ref, est, max_diff=t_max_diff, offset_2=t_offset)
    if align:
        b.align(a)
    m = metrics.APE(metrics.PoseRelation.translation_part)
    m.process_data((a, b))
    out = m.get_all_statistics()
    out["n"] = len(m.error)
    return out


def _assert_equal_to_evo(ours: dict, evo: dict) -> None:
    assert ours["n"] == evo["n"]
    for k in STATS:
        assert ours[k] == pytest.approx(evo[k], abs=1e-9), k
    assert ours["sse"] == pytest.approx(evo["sse"], rel=1e-12)


def _keep(p: Path | str):  # noqa: ANN202 - a trajio.Trajectory
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FlightLogWarning)
        return read_trajectory(p, keep_duplicates=True)


def _evo_ape_main(ref, est, align: bool, t_max_diff: float = 0.01) -> dict:
    """What ``evo_ape … [--align]`` computes: its association, then ``evo.main_ape.ape``."""
    from evo import main_ape
    from evo.core import metrics, sync

    a, b = sync.associate_trajectories(ref, est, max_diff=t_max_diff)
    r = main_ape.ape(a, b, metrics.PoseRelation.translation_part, align=align)
    return {**r.stats, "n": len(r.np_arrays["error_array"])}


def _real_pairs(real_data: Path):  # noqa: ANN202 - (name, ours ref, ours est, evo ref, evo est, t_max_diff)
    from evo.tools import file_interface
    from rosbags.rosbag2 import Reader

    v_gt, v_est = real_data / "V102_groundtruth.csv", real_data / "V102.txt"
    f_gt, f_est = real_data / "fr2_desk_groundtruth.txt", real_data / "fr2_desk_ORB.txt"
    log = real_data / "nav2_turtlebot.mcap"
    with Reader(log) as r:
        odom = file_interface.read_bag_trajectory(r, "/odom")
        amcl = file_interface.read_bag_trajectory(r, "/amcl_pose")
    return [
        (
            "V102",
            v_gt,
            v_est,
            file_interface.read_euroc_csv_trajectory(v_gt),
            file_interface.read_tum_trajectory_file(v_est),
            0.01,
        ),
        (
            "fr2_desk",
            f_gt,
            f_est,
            file_interface.read_tum_trajectory_file(f_gt),
            file_interface.read_tum_trajectory_file(f_est),
            0.01,
        ),
        ("nav2", f"{log}:/odom", f"{log}:/amcl_pose", odom, amcl, 0.05),
    ]


@pytest.mark.parametrize("align", [False, True])
def test_ape_of_the_three_real_pairs_equals_evo_ape_with_duplicate_stamps_kept(
    real_data: Path, align: bool
) -> None:
    for name, gt, est, evo_ref, evo_est, tmd in _real_pairs(real_data):
        evo = _evo_ape_main(evo_ref, evo_est, align, tmd)
        ours = ape(_keep(gt), _keep(est), align=align, t_max_diff=tmd).stats
        assert ours["n"] == evo["n"], name
        for k in STATS:
            assert ours[k] == pytest.approx(evo[k], abs=1e-9), (name, k)
        if name == "V102":
            assert ours["n"] == 798  # 4 of its 807 poses share a stamp: evo counts them too
            if align:
                assert 0.01 < ours["rmse"] < 0.5  # a VIO estimate after alignment


def test_dropping_duplicate_stamps_equals_evo_on_the_deduplicated_file(
    real_data: Path, tmp_path: Path
) -> None:
    from evo.tools import file_interface

    seen: set[str] = set()
    lines = []
    for line in (real_data / "V102.txt").read_text().splitlines():
        if line.split()[0] not in seen:
            seen.add(line.split()[0])
            lines.append(line)
    dedup = tmp_path / "V102_dedup.txt"
    dedup.write_text("\n".join(lines) + "\n")
    gt = real_data / "V102_groundtruth.csv"
    for align in (False, True):
        ours = ape(_quiet(gt), _quiet(real_data / "V102.txt"), align=align).stats
        evo_ref = file_interface.read_euroc_csv_trajectory(gt)
        evo = _evo_ape(evo_ref, file_interface.read_tum_trajectory_file(dedup), align)
        _assert_equal_to_evo(ours, evo)
        assert ours["n"] == 794


@pytest.mark.parametrize(("align", "t_offset"), [(False, 0.0), (True, 0.0), (True, 0.013)])
def test_ape_on_tum_fr2_desk_equals_evo(real_data: Path, align: bool, t_offset: float) -> None:
    from evo.tools import file_interface

    gt, est = real_data / "fr2_desk_groundtruth.txt", real_data / "fr2_desk_ORB.txt"
    ours = ape(_quiet(gt), _quiet(est), align=align, t_offset=t_offset).stats
    evo = _evo_ape(
        file_interface.read_tum_trajectory_file(gt),
        file_interface.read_tum_trajectory_file(est),
        align,
        0.01,
        t_offset,
    )
    _assert_equal_to_evo(ours, evo)
    assert ours["t_offset"] == t_offset


def test_association_matches_evo_indices_both_ways(real_data: Path) -> None:
    from evo.core.sync import matching_time_indices

    g = _quiet(real_data / "fr2_desk_groundtruth.txt")
    e = _quiet(real_data / "fr2_desk_ORB.txt")
    for off in (0.0, -0.02, 0.0371):
        i_ref, i_est = associate(g.stamps_ns, e.stamps_ns, 0.01, off)
        j_est, j_ref = matching_time_indices(seconds(e.stamps_ns), seconds(g.stamps_ns), 0.01, -off)
        np.testing.assert_array_equal(i_est, j_est)
        np.testing.assert_array_equal(i_ref, j_ref)
    # estimate longer than reference: evo then searches in the estimate's stamps
    i_est2, i_ref2 = associate(e.stamps_ns, g.stamps_ns, 0.01, 0.0)
    j_est2, j_ref2 = matching_time_indices(seconds(e.stamps_ns), seconds(g.stamps_ns), 0.01, 0.0)
    np.testing.assert_array_equal(i_est2, j_est2)
    np.testing.assert_array_equal(i_ref2, j_ref2)


def test_umeyama_recovers_a_known_transform_and_equals_evo(rng: np.random.Generator) -> None:
    from evo.core.geometry import umeyama_alignment

    x = rng.normal(size=(50, 3))
    R = Rotation.from_rotvec([0.3, -0.5, 1.1]).as_matrix()
    t = np.array([1.0, -2.0, 0.5])
    y = 1.7 * x @ R.T + t + rng.normal(scale=1e-3, size=x.shape)
    for scale in (False, True):
        ours = umeyama(x, y, with_scale=scale)
        ref = umeyama_alignment(x.T, y.T, scale)
        np.testing.assert_allclose(ours[0], ref[0], atol=1e-12)
        np.testing.assert_allclose(ours[1], ref[1], atol=1e-12)
        assert ours[2] == pytest.approx(ref[2], abs=1e-12)
    np.testing.assert_allclose(umeyama(x, y, True)[0], R, atol=1e-3)


def test_degenerate_alignment_and_no_overlap_are_errors() -> None:
    t = np.arange(10) * 10_000_000
    T = np.tile(np.eye(4), (10, 1, 1))
    line = T.copy()
    line[:, 0, 3] = np.arange(10)
    ref = PoseSeries(t, T, "ref")
    with pytest.raises(TrackingError, match="degenerate"):
        ape(ref, PoseSeries(t, T, "est"), align=True)
    late = PoseSeries(t + 10**9, line, "late")
    with pytest.raises(TrackingError, match=r"no matching timestamps between ref \(0.000–0.090 s\) and late"):
        ape(ref, late)


def _delayed_estimate(
    truth: PoseSeries, delay_ns: int, rng: np.random.Generator, hz: float = 30.0
) -> PoseSeries:
    step = int(1e9 / hz)
    t = np.arange(truth.stamps_ns[0] + 10**9, truth.stamps_ns[-1] - 10**9, step)
    T, ok = truth.interpolate(t)
    T[:, :3, 3] += rng.normal(0.0, 0.01, (len(t), 3))
    return PoseSeries(t + delay_ns, T, "est")


def test_latency_of_37_ms_is_recovered_within_2_ms_on_real_mocap(
    real_data: Path, rng: np.random.Generator
) -> None:
    truth = _quiet(real_data / "V102_groundtruth.csv")
    est = _delayed_estimate(truth, 37_000_000, rng)
    r = estimate_offset(truth, est)
    assert r.observable
    assert r.latency == pytest.approx(0.037, abs=0.002)
    assert r.rmse < r.rmse_at_zero
    # finer than one frame (33 ms) and than one truth sample (5 ms)
    assert abs(r.latency - 0.037) < 0.005


def test_latency_with_alignment_for_an_estimate_in_its_own_frame(
    real_data: Path, rng: np.random.Generator
) -> None:
    truth = _quiet(real_data / "V102_groundtruth.csv")
    est = _delayed_estimate(truth, -21_000_000, rng, hz=20.0)
    G = make_T(Rotation.from_rotvec([0, 0, 2.0]).as_matrix(), [5.0, -3.0, 1.0])
    moved = PoseSeries(est.stamps_ns, G @ est.T, "moved")
    r = estimate_offset(truth, moved, align=True, max_offset=0.2)
    assert r.t_offset == pytest.approx(0.021, abs=0.002)


def test_static_truth_makes_latency_unobservable() -> None:
    t = np.arange(200) * 5_000_000
    T = np.tile(make_T(np.eye(3), [1.0, 2.0, 0.0]), (200, 1, 1))
    r = estimate_offset(
        PoseSeries(t, T, "gate"), PoseSeries(t[40:160:6], T[40:160:6], "track"), max_offset=0.1
    )
    assert not r.observable


def test_offset_needs_overlap() -> None:
    t = np.arange(20) * 10_000_000
    T = np.tile(np.eye(4), (20, 1, 1))
    with pytest.raises(TrackingError, match="only 0 estimate poses"):
        estimate_offset(PoseSeries(t, T), PoseSeries(t + 10**10, T, "est"), max_offset=0.05)


@pytest.mark.parametrize("align", [False, True])
def test_ape_on_nav2_mcap_topics_equals_evo_reading_the_bag(real_data: Path, align: bool) -> None:
    from evo.tools import file_interface
    from rosbags.rosbag2 import Reader

    log = real_data / "nav2_turtlebot.mcap"
    with Reader(log) as r:
        ref = file_interface.read_bag_trajectory(r, "/odom")
        est = file_interface.read_bag_trajectory(r, "/amcl_pose")
    evo = _evo_ape(ref, est, align, t_max_diff=0.05)
    ours = ape(_quiet(f"{log}:/odom"), _quiet(f"{log}:/amcl_pose"), align=align, t_max_diff=0.05).stats
    _assert_equal_to_evo(ours, evo)
