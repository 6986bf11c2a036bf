"""solve_cylinder against exact synthetic projections through the T265 fisheye model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agilesight.geometry import R_B_C_FORWARD
from agilesight.objects import cylinder_keypoints
from agilesight.vision.pose import CylinderResult, solve_cylinder
from agilesight.vision.pose.synthetic import random_cylinder_view


def test_noise_free_positions_are_exact(cam, rng):
    for _ in range(200):
        v = random_cylinder_view(rng, cam)
        for kw in ({"R_W_C": v.R_W_C}, {}):
            r = solve_cylinder(v.keypoints_px, cam, **kw)
            assert r.ok, r.reason
            assert np.linalg.norm(r.p_C_base - v.p_C_base) < 1e-6
            np.testing.assert_allclose(r.axis_C, v.R_W_C[2], atol=1e-6)
            np.testing.assert_allclose(r.p_C_top, v.p_C_base + v.R_W_C[2], atol=1e-6)
            assert r.reprojection_error < 1e-6
        assert r.method == "collinear" and r.dof == 5


def test_result_fields(cam, rng):
    v = random_cylinder_view(rng, cam)
    r = solve_cylinder(np.column_stack([v.keypoints_px, [2, 2, 2]]), cam, R_W_C=v.R_W_C, sigma_px=0.7)
    assert isinstance(r, CylinderResult) and r.ok and r.method == "vertical" and r.dof == 3
    assert r.covariance.shape == (3, 3) and np.all(np.linalg.eigvalsh(r.covariance) > 0)
    assert r.residuals_px.shape == (3, 2) and r.visible == (True, True, True) and r.sigma_px == 0.7
    # A padded 4th keypoint (the dataset's kpt_shape is 4×3) is ignored.
    r4 = solve_cylinder(np.vstack([v.keypoints_px, [0.0, 0.0]]), cam, R_W_C=v.R_W_C)
    np.testing.assert_allclose(r4.p_C_base, r.p_C_base)


def test_two_keypoints_with_attitude(cam, rng):
    v = random_cylinder_view(rng, cam)
    for missing in range(3):
        uv = v.keypoints_px.copy()
        uv[missing] = np.nan
        r = solve_cylinder(uv, cam, R_W_C=v.R_W_C)
        assert r.ok and sum(r.visible) == 2
        assert np.linalg.norm(r.p_C_base - v.p_C_base) < 1e-6
        assert not solve_cylinder(uv, cam).ok


@pytest.mark.parametrize("attitude", [True, False])
def test_covariance_is_consistent(cam, rng, attitude):
    """Mean NEES of the base position within 20 % of 3 (0.5 px noise; 1–5 m with attitude, 2–6 m
    without: there the linearised σ²(JᵀJ)⁻¹ alone gives 1.15–1.65 × 3 over seeds, the tilt-marginal
    covariance 0.94–1.12 × 3)."""
    nees = []
    sigma = 0.5
    for _ in range(400):
        v = random_cylinder_view(rng, cam, distance=(1.0, 5.0) if attitude else (2.0, 6.0))
        r = solve_cylinder(
            v.keypoints_px + rng.normal(0, sigma, (3, 2)),
            cam,
            R_W_C=v.R_W_C if attitude else None,
            sigma_px=sigma,
        )
        if not r.ok:
            assert not attitude
            continue
        e = r.p_C_base - v.p_C_base
        nees.append(e @ np.linalg.solve(r.covariance, e))
    assert len(nees) > 390
    assert abs(np.mean(nees) / 3 - 1) < 0.2, np.mean(nees)


def test_collinear_covariance_tends_to_the_linear_propagation(cam, rng):
    """At small noise the tilt-marginal covariance is σ² G Gᵀ, with G the numerical Jacobian of
    the solver's base position w.r.t. the six keypoint coordinates."""
    sigma, h = 0.01, 1e-2
    for _ in range(5):
        v = random_cylinder_view(rng, cam, distance=(2.0, 4.0))
        kp = v.keypoints_px
        G = np.zeros((3, 6))
        for j in range(6):
            d = np.zeros(6)
            d[j] = h
            plus = solve_cylinder(kp + d.reshape(3, 2), cam, sigma_px=1e-5)
            minus = solve_cylinder(kp - d.reshape(3, 2), cam, sigma_px=1e-5)
            G[:, j] = (plus.p_C_base - minus.p_C_base) / (2 * h)
        r = solve_cylinder(kp, cam, sigma_px=sigma)
        C_ref = sigma**2 * G @ G.T
        np.testing.assert_allclose(r.covariance, C_ref, rtol=0.02, atol=1e-3 * np.abs(C_ref).max())


def test_collinear_covariance_widens_along_the_line_of_sight_at_range(cam, rng):
    """Far away the distance of a pole seen without attitude is uncertain mostly along the line of
    sight (the tilt, hence the distance, is set by the midpoint's position alone)."""
    v = random_cylinder_view(rng, cam, distance=(6.0, 7.0))
    r = solve_cylinder(v.keypoints_px, cam, sigma_px=0.5)
    w, V = np.linalg.eigh(r.covariance)
    los = r.p_C_base / np.linalg.norm(r.p_C_base)
    assert abs(V[:, -1] @ los) > 0.9
    assert w[-1] > 25 * w[-2]


def test_refinement_improves_on_linear_solution(cam, rng):
    e_ref, e_lin = [], []
    for _ in range(200):
        v = random_cylinder_view(rng, cam)
        uv = v.keypoints_px + rng.normal(0, 1.0, (3, 2))
        e_ref.append(np.linalg.norm(solve_cylinder(uv, cam, R_W_C=v.R_W_C).p_C_base - v.p_C_base))
        e_lin.append(
            np.linalg.norm(solve_cylinder(uv, cam, R_W_C=v.R_W_C, refine=False).p_C_base - v.p_C_base)
        )
    assert np.mean(e_ref) < np.mean(e_lin)


def _good(cam):
    base = np.array([0.2, 0.3, 3.0])
    P = base + cylinder_keypoints()[:, 2:3] * np.array([0.0, -1.0, 0.0])
    return cam.project(P)


@pytest.mark.parametrize(
    "mutate, kwargs, match",
    [
        (lambda k: k[:2], {}, "must be 3×2"),
        (lambda k: np.full((3, 2), np.nan), {"R_W_C": R_B_C_FORWARD}, "only 0 cylinder keypoints"),
        (lambda k: np.vstack([k[:2], [[np.nan, np.nan]]]), {}, "only 2 cylinder keypoints"),
        (lambda k: np.vstack([k[:2], k[1:2] + 0.2]), {}, "coincide"),
        (lambda k: np.vstack([k[:2], [[0.0, 0.0]]]), {}, "outside the image circle"),
        (lambda k: k[[1, 0, 2]], {}, "collinear solution"),
        (lambda k: k + np.array([[30.0, 0], [0, 0], [0, 0]]), {"R_W_C": R_B_C_FORWARD}, "reprojection"),
        (lambda k: k, {"sigma_px": -1.0}, "sigma_px"),
        (lambda k: k, {"length": 0.0}, "length"),
        (lambda k: k, {"R_W_C": np.zeros((3, 3))}, "R_W_C"),
        (lambda k: None, {}, "must be 3×2"),
    ],
)
def test_bad_input_fails_with_reason(cam, mutate, kwargs, match):
    r = solve_cylinder(mutate(_good(cam)), cam, **kwargs)
    assert not r.ok
    assert match in r.reason, r.reason
    assert r.p_C_base is None and r.covariance is None


def test_good_input_of_the_bad_input_table_is_good(cam):
    assert solve_cylinder(_good(cam), cam).ok
    r = solve_cylinder(_good(cam), cam, R_W_C=R_B_C_FORWARD)
    assert r.ok and np.allclose(r.p_C_base, [0.2, 0.3, 3.0])


def test_random_garbage_never_raises_or_returns_nan(cam, rng):
    for _ in range(300):
        kp = rng.uniform(-50, 450, (3, 2))
        kp[rng.random((3, 2)) < 0.05] = np.nan
        r = solve_cylinder(kp, cam, R_W_C=R_B_C_FORWARD if rng.random() < 0.5 else None)
        if r.ok:
            assert np.isfinite(r.p_C_base).all() and np.isfinite(r.covariance).all()
            assert math.isfinite(r.reprojection_error)
        else:
            assert r.reason and r.p_C_base is None


def test_collinear_normal_equations_match_finite_differences(cam, rng):
    # JᵀJ and Jᵀr of the 5 collinear parameters (δbase, δaxis in the tangent basis) against a
    # central-difference Jacobian of the camera's own projection; then the plain-float Cholesky
    # solve / inverse against numpy.
    from agilesight.vision.pose import cylinder as cyl

    s = np.array([1.0, 0.5, 0.0])
    for _ in range(30):
        v = random_cylinder_view(rng, cam)
        obs = v.keypoints_px + rng.normal(0.0, 1.0, (3, 2))
        base = v.p_C_base + rng.normal(0.0, 0.05, 3)
        axis = v.R_W_C[2] + rng.normal(0.0, 0.05, 3)
        axis /= np.linalg.norm(axis)
        N_upper, g, res, cost, (e1, e2) = cyl._collinear_eval(cam, base.tolist(), axis.tolist(), s, obs)

        def residuals(p, base=base, axis=axis, obs=obs, e1=e1, e2=e2):
            x = axis + p[3] * np.asarray(e1) + p[4] * np.asarray(e2)
            return (cam.project(base + p[:3] + s[:, None] * x) - obs).ravel()

        r0 = residuals(np.zeros(5))
        J = np.empty((6, 5))
        for k in range(5):
            d = np.zeros(5)
            d[k] = 1e-6
            J[:, k] = (residuals(d) - residuals(-d)) / 2e-6
        np.testing.assert_allclose(res, r0, atol=1e-9)
        assert cost == pytest.approx(float(r0 @ r0), rel=1e-12)
        JtJ = J.T @ J
        np.testing.assert_allclose(N_upper, JtJ[np.triu_indices(5)], rtol=1e-5, atol=1e-6 * np.abs(JtJ).max())
        np.testing.assert_allclose(g, J.T @ r0, rtol=1e-5, atol=1e-6 * np.abs(J.T @ r0).max())
        N = np.zeros((5, 5))
        N[np.triu_indices(5)] = N_upper
        N = N + np.triu(N, 1).T
        L, d, dec = cyl._chol5_step(N_upper, 0.0, g)
        np.testing.assert_allclose(d, np.linalg.solve(N, g), rtol=1e-8)
        assert dec == pytest.approx(float(np.dot(g, d)), rel=1e-8)
        Ci = 2.0 * np.linalg.inv(N)
        np.testing.assert_allclose(cyl._chol5_inverse(L, 2.0), Ci[np.triu_indices(5)], rtol=1e-7, atol=0)
    assert cyl._chol5_step([1.0, 2.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0, 0, 0, 1.0, 0, 1.0], 0.0, cyl._ZERO5) is None


def test_collinear_solution_through_a_pinhole_camera(rng):
    # Any camera other than the fisheye takes the generic Jacobian path.
    from agilesight.calib.camera import PinholeCamera

    cam = PinholeCamera.from_fov(640, 480, 90.0)
    n = 0
    for _ in range(100):
        p = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), rng.uniform(2, 6)])
        axis = np.array([0.0, -1.0, 0.0]) + rng.normal(0.0, 0.2, 3)
        axis /= np.linalg.norm(axis)
        P = np.array([p + axis, p + 0.5 * axis, p])
        uv = cam.project(P)
        if not cam.in_image(uv).all():
            continue
        n += 1
        r = solve_cylinder(uv + rng.normal(0.0, 1e-9, (3, 2)), cam)
        assert r.ok, r.reason
        assert r.method == "collinear"
        np.testing.assert_allclose(r.p_C_base, p, atol=1e-5)
        np.testing.assert_allclose(r.axis_C, axis, atol=1e-5)
        assert np.all(np.linalg.eigvalsh(r.covariance) > 0)
    assert n > 50
