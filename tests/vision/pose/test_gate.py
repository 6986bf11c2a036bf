"""solve_gate against exact synthetic projections through the T265 fisheye model."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agilesight.calib.camera import PinholeCamera
from agilesight.geometry import make_T, rot_z
from agilesight.objects import FLIP_IDX, gate_corners
from agilesight.vision.pose import GateResult, solve_gate
from agilesight.vision.pose.synthetic import pose_error, random_gate_view, rotation_angle


def test_noise_free_poses_are_exact(cam, rng):
    for _ in range(200):
        v = random_gate_view(rng, cam)
        for kw in ({}, {"R_W_C": v.R_W_C}, {"R_W_C": v.R_W_C, "upright": True}):
            r = solve_gate(v.keypoints_px, cam, **kw)
            assert r.ok, r.reason
            assert np.linalg.norm(r.T_C_G[:3, 3] - v.T_C_G[:3, 3]) < 1e-3
            assert math.degrees(rotation_angle(r.T_C_G[:3, :3], v.T_C_G[:3, :3])) < 0.01
            assert r.reprojection_error < 1e-6
            assert r.covariance.shape == (6, 6)
            assert np.allclose(r.covariance, r.covariance.T)


def test_result_fields_are_documented_shapes(cam, rng):
    v = random_gate_view(rng, cam)
    r = solve_gate(v.keypoints_px + 0.3, cam, sigma_px=0.5)
    assert isinstance(r, GateResult) and r.ok and r.reason == ""
    assert r.T_C_G.shape == (4, 4) and np.allclose(r.T_C_G[3], [0, 0, 0, 1])
    assert r.residuals_px.shape == (4, 2) and r.visible == (True,) * 4
    assert r.dof == 6 and r.criterion == "reprojection" and r.sigma_px == 0.5
    assert r.alternative is not None and r.alternative.T_C_G.shape == (4, 4)
    assert r.alternative.reprojection_error >= 0 and r.ambiguity_ratio > 0
    assert np.all(np.linalg.eigvalsh(r.covariance) > 0)
    # Gate +x faces the camera.
    assert r.T_C_G[:3, 0] @ -r.T_C_G[:3, 3] > 0
    np.testing.assert_allclose(r.position_C, r.T_C_G[:3, 3])
    # The fast constructors set every field, and the results stay frozen.
    assert set(vars(r)) == {f.name for f in dataclasses.fields(GateResult)} and r.meta == {}
    assert set(vars(r.alternative)) == {f.name for f in dataclasses.fields(type(r.alternative))}
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.ok = False  # type: ignore[misc]


def test_attitude_chooses_the_true_solution(cam, rng):
    """With R_W_C known, the upright criterion picks the solution nearer the truth (0.5 px noise)."""
    right = 0
    n = 300
    for _ in range(n):
        v = random_gate_view(rng, cam)
        r = solve_gate(
            v.keypoints_px + rng.normal(0, 0.5, (4, 2)), cam, R_W_C=v.R_W_C, sigma_px=0.5, refine=False
        )
        assert r.ok and r.criterion == "upright"
        R = v.T_C_G[:3, :3]
        right += rotation_angle(r.T_C_G[:3, :3], R) <= rotation_angle(r.alternative.T_C_G[:3, :3], R)
    assert right / n >= 0.97


def test_prior_chooses_the_closer_solution(cam, rng):
    v = random_gate_view(rng, cam, distance=(6.0, 8.0), max_facing=math.radians(10))
    uv = v.keypoints_px + rng.normal(0, 1.0, (4, 2))
    free = solve_gate(uv, cam)
    alt = free.alternative.T_C_G
    # A prior at the rejected solution makes it the chosen one; a prior at the truth picks the truth side.
    r = solve_gate(uv, cam, prior_T_C_G=alt, refine=False)
    assert r.criterion == "prior"
    assert rotation_angle(r.T_C_G[:3, :3], alt[:3, :3]) < 1e-9
    # A prior with its yaw turned by π (the same gate seen from its back) is equivalent.
    flipped = alt.copy()
    flipped[:3, :3] = alt[:3, :3] @ rot_z(math.pi)
    r2 = solve_gate(uv, cam, prior_T_C_G=flipped, refine=False)
    assert rotation_angle(r2.T_C_G[:3, :3], alt[:3, :3]) < 1e-9


def test_three_corners_with_attitude(cam, rng):
    for _ in range(50):
        v = random_gate_view(rng, cam)
        for missing in range(4):
            uv = v.keypoints_px.copy()
            uv[missing] = np.nan
            r = solve_gate(uv, cam, R_W_C=v.R_W_C)
            assert r.ok, r.reason
            assert r.criterion == "three-corner" and r.dof == 4 and r.alternative is None
            assert sum(r.visible) == 3 and not r.visible[missing]
            assert np.linalg.norm(r.T_C_G[:3, 3] - v.T_C_G[:3, 3]) < 1e-6
            assert rotation_angle(r.T_C_G[:3, :3], v.T_C_G[:3, :3]) < 1e-6
            assert np.linalg.matrix_rank(r.covariance, tol=1e-12) == 4


def test_three_corners_with_prior_and_noise(cam, rng):
    v = random_gate_view(rng, cam, distance=(2.0, 4.0))
    prior = v.T_C_G @ make_T(rot_z(0.1), [0.1, -0.1, 0.05])
    kp = np.column_stack([v.keypoints_px + rng.normal(0, 0.5, (4, 2)), [2, 2, 0, 2]])  # BR not visible
    r = solve_gate(kp, cam, prior_T_C_G=prior, sigma_px=0.5)
    assert r.ok and r.criterion == "three-corner" and r.visible == (True, True, False, True)
    assert np.linalg.norm(r.T_C_G[:3, 3] - v.T_C_G[:3, 3]) < 0.1


def test_upright_refinement_keeps_the_gate_upright(cam, rng):
    v = random_gate_view(rng, cam)
    r = solve_gate(v.keypoints_px + rng.normal(0, 1.0, (4, 2)), cam, R_W_C=v.R_W_C, upright=True)
    assert r.ok and r.dof == 4
    z_W = v.R_W_C @ r.T_C_G[:3, 2]
    np.testing.assert_allclose(z_W, [0, 0, 1], atol=1e-12)


def test_refinement_beats_plain_ippe(cam, rng):
    """At 1 px noise the pixel-space LM has a lower mean position error than IPPE alone."""
    e_ref, e_ippe, r_ref, r_ippe = [], [], [], []
    for _ in range(300):
        v = random_gate_view(rng, cam)
        uv = v.keypoints_px + rng.normal(0, 1.0, (4, 2))
        a = solve_gate(uv, cam, R_W_C=v.R_W_C)
        b = solve_gate(uv, cam, R_W_C=v.R_W_C, refine=False)
        e_ref.append(np.linalg.norm(a.T_C_G[:3, 3] - v.T_C_G[:3, 3]))
        e_ippe.append(np.linalg.norm(b.T_C_G[:3, 3] - v.T_C_G[:3, 3]))
        r_ref.append(a.reprojection_error)
        r_ippe.append(b.reprojection_error)
    assert np.mean(e_ref) < np.mean(e_ippe)
    assert np.mean(r_ref) < np.mean(r_ippe)


def test_covariance_is_consistent(cam, rng):
    """Mean NEES over noisy draws is within 20 % of the dimension (6 DoF, attitude used for the choice)."""
    nees = []
    for _ in range(400):
        v = random_gate_view(rng, cam, distance=(1.0, 5.0))
        sigma = 0.5
        r = solve_gate(v.keypoints_px + rng.normal(0, sigma, (4, 2)), cam, R_W_C=v.R_W_C, sigma_px=sigma)
        e = pose_error(r.T_C_G, v.T_C_G)
        nees.append(e @ np.linalg.solve(r.covariance, e))
    assert abs(np.mean(nees) / 6 - 1) < 0.2, np.mean(nees)


def test_covariance_matches_monte_carlo(cam, rng):
    v = random_gate_view(rng, cam, distance=(3.0, 3.5))
    sigma = 0.5
    est = []
    for _ in range(600):
        r = solve_gate(v.keypoints_px + rng.normal(0, sigma, (4, 2)), cam, R_W_C=v.R_W_C, sigma_px=sigma)
        est.append(pose_error(r.T_C_G, v.T_C_G))
    S = np.cov(np.array(est).T)
    P = solve_gate(v.keypoints_px, cam, sigma_px=sigma).covariance
    for k in range(6):
        assert 0.75 < S[k, k] / P[k, k] < 1.33, (k, S[k, k], P[k, k])


def test_gate_seen_from_behind_is_the_flipped_frame(cam):
    # Camera on the gate's −x side: the corners as seen from the camera are FLIP_IDX of gate_corners.
    T_C_G = make_T(np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), [0.2, 0.1, 4.0])
    assert T_C_G[:3, 0] @ -T_C_G[:3, 3] < 0
    P = gate_corners() @ T_C_G[:3, :3].T + T_C_G[:3, 3]
    uv = cam.project(P)[list(FLIP_IDX)]
    r = solve_gate(uv, cam)
    assert r.ok
    np.testing.assert_allclose(r.T_C_G[:3, 3], T_C_G[:3, 3], atol=1e-9)
    np.testing.assert_allclose(r.T_C_G[:3, :3], T_C_G[:3, :3] @ rot_z(math.pi), atol=1e-9)


def test_gate_far_off_axis(cam):
    # 70° off the optical axis, where normalised pinhole coordinates are badly stretched.
    d = np.array([math.sin(math.radians(70)), 0.0, math.cos(math.radians(70))])
    R = np.column_stack([-d, np.cross([0.0, -1.0, 0.0], -d), [0.0, -1.0, 0.0]])
    T = make_T(R, 4.0 * d)
    P = gate_corners() @ R.T + T[:3, 3]
    assert cam.visible(P).all()
    for sigma in (0.0, 0.5):
        r = solve_gate(cam.project(P) + sigma, cam, sigma_px=max(sigma, 0.1))
        assert r.ok
        assert np.linalg.norm(r.T_C_G[:3, 3] - T[:3, 3]) < (1e-6 if sigma == 0 else 0.2)


def test_pinhole_camera(rng):
    cam = PinholeCamera.from_fov(640, 480, math.radians(90))
    T = make_T(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]) @ rot_z(0.3), [0.3, -0.2, 5.0])
    uv = cam.project(gate_corners() @ T[:3, :3].T + T[:3, 3])
    r = solve_gate(uv, cam)
    assert r.ok and np.linalg.norm(r.T_C_G[:3, 3] - T[:3, 3]) < 1e-6


def _good(cam):
    T = make_T(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]), [0.1, 0.0, 4.0])
    return cam.project(gate_corners() @ T[:3, :3].T + T[:3, 3])


@pytest.mark.parametrize(
    "mutate, kwargs, match",
    [
        (lambda k: k[:2], {}, "must be 4×2"),
        (lambda k: np.full((4, 2), np.nan), {}, "only 0 gate corners"),
        (lambda k: np.where(np.arange(4)[:, None] < 2, k, np.nan), {}, "only 2 gate corners"),
        (lambda k: np.vstack([k[:3], [[np.nan, np.nan]]]), {}, "need R_W_C or prior"),
        (lambda k: np.vstack([k[:3], k[2:3] + 0.1]), {}, "coincide"),
        (lambda k: np.array([[100.0, 100], [150, 150], [200, 200], [250, 250]]), {}, "collinear"),
        (lambda k: k[[1, 0, 3, 2]], {}, "order"),
        (lambda k: np.vstack([[[0.0, 0.0]], k[1:]]), {}, "outside the image circle"),
        (lambda k: k, {"sigma_px": 0.0}, "sigma_px"),
        (lambda k: k, {"size": -1.0}, "size"),
        (lambda k: k, {"R_W_C": np.ones((3, 3))}, "R_W_C"),
        (lambda k: k, {"R_W_C": np.eye(2)}, "R_W_C"),
        (lambda k: k, {"prior_T_C_G": np.full((4, 4), np.nan)}, "prior_T_C_G"),
        (lambda k: k, {"upright": True}, "upright=True needs R_W_C"),
        (lambda k: "abc", {}, "not a numeric array"),
        (
            lambda k: k + np.array([[0, 0], [0, 0], [0, 0], [0, 40.0]]),
            {"max_reprojection_error": 2.0},
            "reprojection",
        ),
    ],
)
def test_bad_input_fails_with_reason(cam, mutate, kwargs, match):
    r = solve_gate(mutate(_good(cam)), cam, **kwargs)
    assert not r.ok
    assert match in r.reason
    assert r.T_C_G is None and r.covariance is None


def test_visibility_mask_and_column(cam):
    kp = _good(cam)
    r = solve_gate(kp, cam, visible=[True, True, True, False])
    assert not r.ok and "BL missing" in r.reason
    r = solve_gate(np.column_stack([kp, [2, 1, 0, 2]]), cam)
    assert not r.ok and "BR missing" in r.reason
    r = solve_gate(np.column_stack([kp, [2, 1, 1, 2]]), cam)
    assert r.ok


def test_random_garbage_never_raises_or_returns_nan(cam, rng):
    for _ in range(300):
        kp = rng.uniform(-50, 450, (4, 2))
        kp[rng.random((4, 2)) < 0.05] = np.nan
        r = solve_gate(kp, cam, R_W_C=np.eye(3) if rng.random() < 0.5 else None)
        if r.ok:
            assert np.isfinite(r.T_C_G).all() and np.isfinite(r.covariance).all()
        else:
            assert r.reason and r.T_C_G is None


class _DuckCamera:
    """A camera type the kernels do not know: only the model's methods are used."""

    def __init__(self, cam):
        self.cam = cam

    def unproject(self, uv):
        return self.cam.unproject(uv)

    def project(self, P):
        return self.cam.project(P)

    def project_jacobian(self, P):
        return self.cam.project_jacobian(P)


def test_any_camera_with_the_model_methods_works(cam, rng):
    v = random_gate_view(rng, cam)
    uv = v.keypoints_px + rng.normal(0, 0.5, (4, 2))
    a = solve_gate(uv, cam, R_W_C=v.R_W_C, sigma_px=0.5)
    b = solve_gate(uv, _DuckCamera(cam), R_W_C=v.R_W_C, sigma_px=0.5)
    assert a.ok and b.ok
    np.testing.assert_allclose(b.T_C_G, a.T_C_G, atol=1e-6)
    np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-4, atol=1e-12)


def test_covariance_is_the_inverse_normal_matrix_of_the_camera_model(cam, rng):
    """σ²(JᵀJ)⁻¹ with J the finite-difference Jacobian of ``cam.project`` of the corners w.r.t. the
    pose (order x, y, z, θx, θy, θz; left rotation about camera axes), near the returned pose: the
    covariance the LM's single Cholesky solve returns is that of the camera model."""
    from scipy.spatial.transform import Rotation

    sigma, h = 0.5, 1e-6
    corners = gate_corners(1.5)
    for _ in range(10):
        v = random_gate_view(rng, cam, distance=(1.0, 6.0))
        r = solve_gate(v.keypoints_px + rng.normal(0, sigma, (4, 2)), cam, R_W_C=v.R_W_C, sigma_px=sigma)
        assert r.ok and r.dof == 6
        R, t = r.T_C_G[:3, :3], r.T_C_G[:3, 3]
        J = np.zeros((8, 6))
        for j in range(6):
            uv = []
            for sgn in (1.0, -1.0):
                d = np.zeros(6)
                d[j] = sgn * h
                Rp = Rotation.from_rotvec(d[3:]).as_matrix() @ R
                uv.append(cam.project(corners @ Rp.T + t + d[:3]).reshape(8))
            J[:, j] = (uv[0] - uv[1]) / (2 * h)
        C_ref = sigma**2 * np.linalg.inv(J.T @ J)
        # JᵀJ is taken one sub-σ Gauss–Newton step before the returned pose: a few % apart.
        s_ref = np.sqrt(np.diag(C_ref))
        np.testing.assert_allclose(np.sqrt(np.diag(r.covariance)), s_ref, rtol=0.1)
        np.testing.assert_allclose(
            r.covariance / np.outer(s_ref, s_ref), C_ref / np.outer(s_ref, s_ref), atol=0.05
        )
