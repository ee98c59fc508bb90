"""Stereo triangulation with synthetic iCub-like cameras (0.068 m baseline, fx = 257.34)."""

import numpy as np
import pytest
import torch

from vmtorch.sim.camera import CameraIntrinsics, project_np
from vmtorch.vision.stereo import DegenerateStereoError, projection_matrix_cv, triangulate, triangulate_torch

INTR = CameraIntrinsics()
BASELINE = 0.068


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """T_root_cam of a camera at ``eye`` looking at ``target``: z forward, x image right, y image down."""
    eye, target, up = (np.asarray(a, float) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = eye
    return T


def eyes(fixation, rng=None):
    """Left/right eye poses of a head near the iCub's, verged on ``fixation`` (root frame: x back, y right)."""
    centre = np.array([-0.056, 0.0, 0.347]) + (0 if rng is None else rng.normal(0, 0.02, 3))
    left, right = centre + [0, -BASELINE / 2, 0], centre + [0, BASELINE / 2, 0]
    return look_at(left, fixation), look_at(right, fixation)


def random_scene(rng):
    """A fixation point and an object point 0.2-0.5 m in front of the eyes, both visible."""
    while True:
        fix = np.array([-0.056, 0, 0.347]) + rng.uniform(0.2, 0.5) * np.array([-1, 0, 0]) + rng.normal(0, 0.08, 3)
        T_l, T_r = eyes(fix, rng)
        X = fix + rng.normal(0, 0.05, 3)
        d = np.linalg.norm(X - (T_l[:3, 3] + T_r[:3, 3]) / 2)
        uv_l, _, vis_l = project_np(X, T_l, INTR)
        uv_r, _, vis_r = project_np(X, T_r, INTR)
        if vis_l and vis_r and 0.2 <= d <= 0.5:
            return X, T_l, T_r, uv_l, uv_r, d


def midpoint(uv_l, uv_r, T_l, T_r):
    """Independent reference: midpoint of the shortest segment between the two viewing rays."""
    K_inv = np.linalg.inv(INTR.K)
    c, d = [], []
    for uv, T in ((uv_l, T_l), (uv_r, T_r)):
        c.append(T[:3, 3])
        d.append(T[:3, :3] @ K_inv @ np.array([uv[0], uv[1], 1.0]))
    A = np.stack([d[0], -d[1]], 1)
    s, t = np.linalg.lstsq(A, c[1] - c[0], rcond=None)[0]
    return (c[0] + s * d[0] + c[1] + t * d[1]) / 2


def test_projection_matrix_matches_sim_projection():
    rng = np.random.default_rng(0)
    X, T_l, _, uv_l, _, _ = random_scene(rng)
    x = projection_matrix_cv(T_l, INTR) @ np.append(X, 1.0)
    np.testing.assert_allclose(x[:2] / x[2], uv_l, atol=1e-9)


def test_exact_pixels_give_exact_point():
    rng = np.random.default_rng(1)
    for _ in range(20):
        X, T_l, T_r, uv_l, uv_r, _ = random_scene(rng)
        est = triangulate(uv_l, uv_r, T_l, T_r, INTR)
        np.testing.assert_allclose(est.point_root, X, atol=1e-9)
        np.testing.assert_allclose(est.point_root, midpoint(uv_l, uv_r, T_l, T_r), atol=1e-9)
        assert est.reprojection_error_px < 1e-6
        assert est.point_root.shape == (3,) and est.depth_m.shape == (2,) and (est.depth_m > 0).all()


def test_noisy_pixels_bounded_error():
    """Uniform pixel noise of +-0.5 px: the error stays below the first-order stereo bound Z^2 / (f b) per px
    of disparity error (at most 1 px here) plus the lateral term Z / f per px."""
    rng = np.random.default_rng(2)
    errs, bounds = [], []
    for _ in range(200):
        X, T_l, T_r, uv_l, uv_r, d = random_scene(rng)
        est = triangulate(uv_l + rng.uniform(-0.5, 0.5, 2), uv_r + rng.uniform(-0.5, 0.5, 2), T_l, T_r, INTR)
        errs.append(np.linalg.norm(est.point_root - X))
        bounds.append(1.2 * (d**2 / (INTR.fx * BASELINE) + d / INTR.fx))
        assert est.reprojection_error_px < 0.75
    errs, bounds = np.asarray(errs), np.asarray(bounds)
    assert (errs < bounds).all(), f"worst excess {np.max(errs / bounds):.2f}"
    assert np.median(errs) < 0.01  # the 1 cm target holds even with +-0.5 px segmentation noise


def test_batched_points_and_torch_match_cv2():
    rng = np.random.default_rng(3)
    scenes = [random_scene(rng) for _ in range(16)]
    uv_l = np.stack([s[3] for s in scenes]) + rng.normal(0, 0.7, (16, 2))
    uv_r = np.stack([s[4] for s in scenes]) + rng.normal(0, 0.7, (16, 2))
    T_l, T_r = np.stack([s[1] for s in scenes]), np.stack([s[2] for s in scenes])
    loop = np.stack([triangulate(uv_l[i], uv_r[i], T_l[i], T_r[i], INTR).point_root for i in range(16)])
    X_t = triangulate_torch(*(torch.tensor(a) for a in (uv_l, uv_r, T_l, T_r)), INTR.K_torch())
    np.testing.assert_allclose(X_t.numpy(), loop, atol=1e-8)
    # Many points with one camera pair (cv2 batch) equals the per-point calls.
    batch = triangulate(uv_l, uv_r, T_l[0], T_r[0], INTR)
    per = np.stack([triangulate(uv_l[i], uv_r[i], T_l[0], T_r[0], INTR).point_root for i in range(16)])
    np.testing.assert_allclose(batch.point_root, per, atol=1e-10)
    assert batch.point_root.shape == (16, 3) and batch.reprojection_error_px.shape == (16,)


def test_torch_is_differentiable():
    rng = np.random.default_rng(4)
    X, T_l, T_r, uv_l, uv_r, _ = random_scene(rng)
    ul = torch.tensor(uv_l[None], requires_grad=True)
    X_t = triangulate_torch(ul, torch.tensor(uv_r[None]), torch.tensor(T_l), torch.tensor(T_r), INTR.K_torch())
    X_t.sum().backward()
    assert torch.isfinite(ul.grad).all() and ul.grad.abs().sum() > 0


def test_parallel_rays_raise():
    T_l = look_at([0, -0.034, 0.35], [-1.0, -0.034, 0.35])
    T_r = look_at([0, 0.034, 0.35], [-1.0, 0.034, 0.35])
    same = np.array([160.0, 120.0])  # both optical axes: parallel, meet at infinity
    with pytest.raises(DegenerateStereoError, match="parallel"):
        triangulate(same, same, T_l, T_r, INTR)
    with pytest.raises(DegenerateStereoError, match="parallel"):
        triangulate_torch(*(torch.tensor(a) for a in (same[None], same[None], T_l, T_r)), INTR.K_torch())
    with pytest.raises(DegenerateStereoError, match="coincide"):
        triangulate(same, same + 5, T_l, T_l, INTR)


def test_rays_meeting_behind_the_cameras_raise():
    T_l = look_at([0, -0.034, 0.35], [-1.0, -0.034, 0.35])
    T_r = look_at([0, 0.034, 0.35], [-1.0, 0.034, 0.35])
    # Left sees the point to its left and right to its right: diverging rays that meet behind the head.
    with pytest.raises(DegenerateStereoError, match="behind"):
        triangulate([120.0, 120.0], [200.0, 120.0], T_l, T_r, INTR)


@pytest.mark.parametrize(
    "uv_l, T_l",
    [
        (np.array([1.0, 2.0, 3.0]), np.eye(4)),
        (np.array([np.nan, 2.0]), np.eye(4)),
        (np.array([1.0, 2.0]), np.eye(3)),
        (np.array([1.0, 2.0]), np.diag([1.0, 1.0, -1.0, 1.0])),
    ],
    ids=["uv_shape", "uv_nan", "pose_shape", "pose_reflection"],
)
def test_bad_input_raises(uv_l, T_l):
    T_r = np.eye(4)
    T_r[1, 3] = 0.068
    with pytest.raises(ValueError):
        triangulate(uv_l, np.array([150.0, 120.0]), T_l, T_r, INTR)
