"""Accuracy, consistency and speed of the pose solvers against exact fisheye projections.

T265 half-resolution camera (424×400), upright gates facing the camera within ±60°, centred within
60° of the optical axis, 1–8 m; vertical poles likewise. Keypoint noise is Gaussian per coordinate.

Prints: per distance band the median / p95 position and yaw error at 0.5 px; how often the true IPPE
solution is chosen with the attitude known; mean NEES against the dimension; LM-refined against
plain IPPE at 1 px on the same draws; time per solve (covariance included) with the anchor of a
bare ``cv2.solvePnPGeneric(SOLVEPNP_IPPE_SQUARE)`` timed in the same run.

Usage: ``python benchmarks/bench_pose.py [--draws 1000] [--seed 0] [--json FILE]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from agilesight.calib.camera import FisheyeCamera  # noqa: E402
from agilesight.fileio import atomic_write_text  # noqa: E402
from agilesight.vision.pose import solve_cylinder, solve_gate, to_world  # noqa: E402
from agilesight.vision.pose.synthetic import (  # noqa: E402
    gate_yaw_error,
    pose_error,
    random_cylinder_view,
    random_gate_view,
    rotation_angle,
)

BANDS = [(1.0, 2.0), (2.0, 4.0), (4.0, 6.0), (6.0, 8.0)]


def accuracy(cam: FisheyeCamera, rng: np.random.Generator, draws: int) -> dict:
    """Per band: errors at 0.5 px for three configurations, truth-choice rate, NEES, 1 px comparison."""
    configs = {
        "free": {},
        "attitude": {"use_R": True},
        "upright": {"use_R": True, "upright": True},
    }
    out: dict = {"bands": {}, "nees": {}, "choice": {}, "refine_vs_ippe": {}}
    nees6, nees4, nees4_up, nees_cyl, nees_cyl_free = [], [], [], [], []
    chosen_ok = chosen_all = 0
    chosen_ok_free = 0
    ambiguous = 0
    for lo, hi in BANDS:
        band = f"{lo:g}-{hi:g} m"
        err = {k: {"pos": [], "yaw": []} for k in configs}
        cyl = {"pos_vertical": [], "pos_collinear": []}
        n_free0 = len(nees_cyl_free)
        cmp = {"ippe_pos": [], "lm_pos": [], "ippe_yaw": [], "lm_yaw": [], "ippe_rep": [], "lm_rep": []}
        for _ in range(draws):
            v = random_gate_view(rng, cam, distance=(lo, hi))
            uv = v.keypoints_px + rng.normal(0.0, 0.5, (4, 2))
            for name, c in configs.items():
                r = solve_gate(
                    uv,
                    cam,
                    R_W_C=v.R_W_C if c.get("use_R") else None,
                    upright=bool(c.get("upright")),
                    sigma_px=0.5,
                )
                if not r.ok:
                    err[name]["pos"].append(math.inf)
                    err[name]["yaw"].append(math.inf)
                    continue
                err[name]["pos"].append(float(np.linalg.norm(r.T_C_G[:3, 3] - v.T_C_G[:3, 3])))
                err[name]["yaw"].append(
                    math.degrees(gate_yaw_error(v.R_W_C, r.T_C_G[:3, :3], v.T_C_G[:3, :3]))
                )
                if name in ("attitude", "upright"):
                    if name == "attitude":
                        e = pose_error(r.T_C_G, v.T_C_G)
                        nees6.append(float(e @ np.linalg.solve(r.covariance, e)))
                    m = to_world(r, _T(v.R_W_C))
                    T_W_G = _T(v.R_W_C) @ v.T_C_G
                    yaw_t = math.atan2(T_W_G[1, 0], T_W_G[0, 0])
                    ez = np.concatenate([m.z[:3] - T_W_G[:3, 3], [math.remainder(m.z[3] - yaw_t, math.pi)]])
                    (nees4 if name == "attitude" else nees4_up).append(float(ez @ np.linalg.solve(m.R, ez)))
            # Which IPPE solution was chosen (before refinement), attitude known and not.
            R_true = v.T_C_G[:3, :3]
            for use_R in (True, False):
                r0 = solve_gate(uv, cam, R_W_C=v.R_W_C if use_R else None, sigma_px=0.5, refine=False)
                if r0.ok and r0.alternative is not None:
                    good = rotation_angle(r0.T_C_G[:3, :3], R_true) <= rotation_angle(
                        r0.alternative.T_C_G[:3, :3], R_true
                    )
                    if use_R:
                        chosen_all += 1
                        chosen_ok += good
                        ambiguous += r0.ambiguity_ratio < 1.5
                    else:
                        chosen_ok_free += good
            # Refined against plain IPPE at 1 px, attitude used for the choice in both.
            uv1 = v.keypoints_px + rng.normal(0.0, 1.0, (4, 2))
            a = solve_gate(uv1, cam, R_W_C=v.R_W_C)
            b = solve_gate(uv1, cam, R_W_C=v.R_W_C, refine=False)
            if a.ok and b.ok:
                for key, r in (("lm", a), ("ippe", b)):
                    cmp[f"{key}_pos"].append(float(np.linalg.norm(r.T_C_G[:3, 3] - v.T_C_G[:3, 3])))
                    cmp[f"{key}_yaw"].append(
                        math.degrees(gate_yaw_error(v.R_W_C, r.T_C_G[:3, :3], v.T_C_G[:3, :3]))
                    )
                    cmp[f"{key}_rep"].append(r.reprojection_error)
            # Cylinder at 0.5 px, with and without attitude.
            cv = random_cylinder_view(rng, cam, distance=(lo, hi))
            kp = cv.keypoints_px + rng.normal(0.0, 0.5, (3, 2))
            rc = solve_cylinder(kp, cam, R_W_C=cv.R_W_C, sigma_px=0.5)
            e3 = rc.p_C_base - cv.p_C_base
            cyl["pos_vertical"].append(float(np.linalg.norm(e3)))
            nees_cyl.append(float(e3 @ np.linalg.solve(rc.covariance, e3)))
            rf = solve_cylinder(kp, cam, sigma_px=0.5)
            if rf.ok:
                ef = rf.p_C_base - cv.p_C_base
                cyl["pos_collinear"].append(float(np.linalg.norm(ef)))
                nees_cyl_free.append(float(ef @ np.linalg.solve(rf.covariance, ef)))
            else:
                cyl["pos_collinear"].append(math.inf)
        out["bands"][band] = {
            name: {
                "pos_median_m": float(np.median(e["pos"])),
                "pos_p95_m": float(np.percentile(e["pos"], 95)),
                "yaw_median_deg": float(np.median(e["yaw"])),
                "yaw_p95_deg": float(np.percentile(e["yaw"], 95)),
                "failed": int(np.sum(np.isinf(e["pos"]))),
            }
            for name, e in err.items()
        }
        out["bands"][band]["cylinder"] = {
            k: {"median_m": float(np.median(x)), "p95_m": float(np.percentile(x, 95))} for k, x in cyl.items()
        }
        out["bands"][band]["cylinder"]["nees_collinear_per_dim"] = float(np.mean(nees_cyl_free[n_free0:]) / 3)
        out["refine_vs_ippe"][band] = {k: float(np.mean(x)) for k, x in cmp.items()}
        out["refine_vs_ippe"][band]["n"] = len(cmp["lm_pos"])
        out["refine_vs_ippe"][band]["lm_better_pos_fraction"] = float(
            np.mean(np.array(cmp["lm_pos"]) < np.array(cmp["ippe_pos"]))
        )
    out["choice"] = {
        "attitude_true_chosen_pct": 100.0 * chosen_ok / max(chosen_all, 1),
        "no_attitude_true_chosen_pct": 100.0 * chosen_ok_free / max(chosen_all, 1),
        "ambiguous_pct": 100.0 * ambiguous / max(chosen_all, 1),
        "n": chosen_all,
    }
    out["nees"] = {
        "gate_camera_6dof": {"dim": 6, "mean": float(np.mean(nees6)), "median": float(np.median(nees6))},
        "gate_world_xyz_yaw": {"dim": 4, "mean": float(np.mean(nees4)), "median": float(np.median(nees4))},
        "gate_world_upright": {
            "dim": 4,
            "mean": float(np.mean(nees4_up)),
            "median": float(np.median(nees4_up)),
        },
        "cylinder_vertical": {
            "dim": 3,
            "mean": float(np.mean(nees_cyl)),
            "median": float(np.median(nees_cyl)),
        },
        "cylinder_collinear": {
            "dim": 3,
            "mean": float(np.mean(nees_cyl_free)),
            "median": float(np.median(nees_cyl_free)),
        },
    }
    return out


def _T(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


def timing(cam: FisheyeCamera, rng: np.random.Generator, n_views: int = 100, passes: int = 40) -> dict:
    """CPU µs per call, averaged over ``n_views`` random views (1–8 m, 0.5 px noise): bare IPPE
    anchor (on the same views' exact normalised corners), solve_gate and solve_cylinder variants."""
    gates = [random_gate_view(rng, cam) for _ in range(n_views)]
    g_uv = [v.keypoints_px + rng.normal(0.0, 0.5, (4, 2)) for v in gates]
    nrm = []
    for uv in g_uv:
        r = cam.unproject(uv)
        nrm.append(np.ascontiguousarray(r[:, :2] / r[:, 2:]))
    cyls = [random_cylinder_view(rng, cam) for _ in range(n_views)]
    c_uv = [v.keypoints_px + rng.normal(0.0, 0.5, (3, 2)) for v in cyls]
    h = 0.75
    obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    eye = np.eye(3)
    flag = cv2.SOLVEPNP_IPPE_SQUARE

    calls = {
        "ippe_anchor_us": lambda i: cv2.solvePnPGeneric(obj, nrm[i], eye, None, flags=flag),
        "gate_us": lambda i: solve_gate(g_uv[i], cam, sigma_px=0.5),
        "gate_attitude_us": lambda i: solve_gate(g_uv[i], cam, R_W_C=gates[i].R_W_C, sigma_px=0.5),
        "gate_upright_us": lambda i: solve_gate(
            g_uv[i], cam, R_W_C=gates[i].R_W_C, upright=True, sigma_px=0.5
        ),
        "gate_noise_free_us": lambda i: solve_gate(gates[i].keypoints_px, cam),
        "cylinder_vertical_us": lambda i: solve_cylinder(c_uv[i], cam, R_W_C=cyls[i].R_W_C, sigma_px=0.5),
        "cylinder_collinear_us": lambda i: solve_cylinder(c_uv[i], cam, sigma_px=0.5),
    }
    # Interleaved passes (each item once per pass, best pass kept): on a shared machine a burst of
    # load then hits the anchor and the solvers alike instead of whichever was being timed.
    best = dict.fromkeys(calls, math.inf)
    for f in calls.values():  # warm-up
        for i in range(n_views):
            f(i)
    for _ in range(passes):
        for k, f in calls.items():
            t0 = time.process_time()
            for _ in range(3):
                for i in range(n_views):
                    f(i)
            best[k] = min(best[k], (time.process_time() - t0) / (3 * n_views))
    out = {k: v * 1e6 for k, v in best.items()}
    out["gate_over_ippe"] = out["gate_attitude_us"] / out["ippe_anchor_us"]
    out["cylinder_over_ippe"] = out["cylinder_vertical_us"] / out["ippe_anchor_us"]
    out["passes"] = passes
    out["load_average_1min"] = os.getloadavg()[0]
    out["cpus"] = os.cpu_count()
    out["views"] = n_views
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--draws", type=int, default=1000, help="draws per distance band (default 1000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    ap.add_argument("--no-accuracy", action="store_true", help="timing only")
    args = ap.parse_args()
    cam = FisheyeCamera.t265()
    rng = np.random.default_rng(args.seed)
    res: dict = {"camera": "T265 half resolution 424x400", "draws_per_band": args.draws}
    res["timing"] = timing(cam, rng)
    if not args.no_accuracy:
        res.update(accuracy(cam, rng, args.draws))
        print(f"Gate pose error at 0.5 px noise, {args.draws} draws per band (facing ±60°, ≤60° off axis)")
        print(
            f"{'band':>8} {'config':>9} {'pos med':>9} {'pos p95':>9} {'yaw med':>9} {'yaw p95':>9}"
            f" {'fail':>5}"
        )
        for band, rows in res["bands"].items():
            for name in ("free", "attitude", "upright"):
                s = rows[name]
                print(
                    f"{band:>8} {name:>9} {100 * s['pos_median_m']:8.2f}cm {100 * s['pos_p95_m']:8.2f}cm "
                    f"{s['yaw_median_deg']:8.2f}° {s['yaw_p95_deg']:8.2f}° {s['failed']:5d}"
                )
        print("  free: no attitude (reprojection choice); attitude: R_W_C given (upright choice), 6-DoF LM;")
        print("  upright: R_W_C given and 4-DoF (x, y, z, yaw) LM")
        print()
        print("Cylinder base position error at 0.5 px")
        print(f"{'band':>8} {'vertical med':>13} {'p95':>8} {'collinear med':>14} {'p95':>8} {'NEES/dim':>9}")
        for band, rows in res["bands"].items():
            c = rows["cylinder"]
            print(
                f"{band:>8} {100 * c['pos_vertical']['median_m']:11.2f}cm"
                f" {100 * c['pos_vertical']['p95_m']:6.2f}cm"
                f" {100 * c['pos_collinear']['median_m']:12.2f}cm {100 * c['pos_collinear']['p95_m']:6.2f}cm"
                f" {c['nees_collinear_per_dim']:9.2f}"
            )
        print("  NEES/dim: collinear (no attitude) base covariance, per band")
        ch = res["choice"]
        print()
        print(
            f"True IPPE solution chosen: {ch['attitude_true_chosen_pct']:.2f} % with attitude "
            "(goal >= 99 %), "
            f"{ch['no_attitude_true_chosen_pct']:.2f} % without; {ch['ambiguous_pct']:.1f} % of draws had an "
            f"error ratio < 1.5 (n = {ch['n']})"
        )
        print("Mean NEES vs dimension (goal within 20 %):")
        for k, s in res["nees"].items():
            print(
                f"  {k:>20}: mean {s['mean']:.2f} (dim {s['dim']}, ratio {s['mean'] / s['dim']:.2f}), "
                f"median {s['median']:.2f}"
            )
        print("Refined (LM) vs plain IPPE at 1 px, same draws, attitude known — mean errors:")
        print(
            f"{'band':>8} {'IPPE pos':>9} {'LM pos':>9} {'IPPE yaw':>9} {'LM yaw':>9} {'IPPE rep':>9}"
            f" {'LM rep':>9}"
            f" {'LM better':>9}"
        )
        for band, s in res["refine_vs_ippe"].items():
            print(
                f"{band:>8} {100 * s['ippe_pos']:7.2f}cm {100 * s['lm_pos']:7.2f}cm {s['ippe_yaw']:8.2f}° "
                f"{s['lm_yaw']:8.2f}° {s['ippe_rep']:7.3f}px {s['lm_rep']:7.3f}px"
                f" {100 * s['lm_better_pos_fraction']:8.1f}%"
            )
    t = res["timing"]
    print()
    print(
        f"Timing (CPU time per call, mean over {t['views']} random views at 0.5 px, best of {t['passes']}"
        " interleaved passes;"
        f" load average {t['load_average_1min']:.1f} on {t['cpus']} CPUs):"
    )
    print(f"  bare cv2.solvePnPGeneric IPPE_SQUARE (anchor): {t['ippe_anchor_us']:7.1f} µs")
    for k in ("gate_us", "gate_attitude_us", "gate_upright_us", "gate_noise_free_us"):
        print(
            f"  solve_gate {k[5:-3] or 'plain':>14}: {t[k]:7.1f} µs"
            f"  ({t[k] / t['ippe_anchor_us']:.1f}× anchor)"
        )
    for k in ("cylinder_vertical_us", "cylinder_collinear_us"):
        print(f"  solve_cylinder {k[9:-3]:>10}: {t[k]:7.1f} µs  ({t[k] / t['ippe_anchor_us']:.1f}× anchor)")
    print("  goals: gate < 100 µs, cylinder < 50 µs, covariance included")
    if args.json:
        atomic_write_text(args.json, json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
