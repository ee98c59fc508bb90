"""Stereo triangulation of object positions from the two eye cameras (thesis Sec. 3.2.4).

"The position estimation of the objects in the workspace is done by triangulating the centroids of the
blobs for the left and right camera." Given the blob centroids ``(u, v)`` in both images, the camera
poses ``T_root_cam`` (4x4, camera -> root, ``docs/conventions.md``) and the intrinsics ``K``, the point
is the linear (DLT) triangulation with the projection matrices (world = root frame)::

    P = K [R^T | -R^T t]          (root -> camera -> pixels; R, t from T_root_cam)

:func:`triangulate` uses OpenCV's ``cv2.triangulatePoints`` (one camera pair, any number of points);
:func:`triangulate_torch` is the same homogeneous DLT solved batched in torch by SVD, for batches where
each sample has its own camera poses (e.g. babbling data), and differentiable.

Degenerate geometry is an error, never a silently wrong point: parallel (or nearly parallel) viewing
rays, coincident camera centres, or an intersection behind either camera raise
:class:`DegenerateStereoError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

__all__ = [
    "DegenerateStereoError",
    "StereoEstimate",
    "camera_matrix",
    "projection_matrix_cv",
    "triangulate",
    "triangulate_torch",
    "ray_angle",
    "pixel_rays",
]

DEFAULT_MIN_RAY_ANGLE_RAD = 1e-3  # ~0.06 deg: with the 0.068 m iCub baseline, a point ~70 m away


class DegenerateStereoError(ValueError):
    """The two viewing rays do not define a point (parallel rays, same camera centre, point behind a camera)."""


@dataclass(frozen=True)
class StereoEstimate:
    """Triangulated point(s).

    Attributes:
        point_root: ``(3,)`` or ``(N, 3)`` position in the root frame (metres).
        reprojection_error_px: ``()`` or ``(N,)`` mean over the two cameras of the distance between the
            observed pixel and the reprojected point.
        reprojection_px: ``(2,)`` or ``(N, 2)`` that distance in the (left, right) camera.
        ray_angle_rad: ``()`` or ``(N,)`` angle between the two viewing rays (small = ill-conditioned depth).
        depth_m: ``(2,)`` or ``(N, 2)`` depth of the point along each optical axis (left, right).
    """

    point_root: np.ndarray
    reprojection_error_px: np.ndarray
    reprojection_px: np.ndarray
    ray_angle_rad: np.ndarray
    depth_m: np.ndarray


def camera_matrix(intr: Any) -> np.ndarray:
    """``(3, 3)`` K from a :class:`vmtorch.sim.camera.CameraIntrinsics` (anything with ``.K``) or a 3x3 array."""
    K = np.asarray(intr.K if hasattr(intr, "K") else intr, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"intrinsics must be a CameraIntrinsics or a (3, 3) matrix, got shape {K.shape}")
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise ValueError(f"invalid camera matrix K:\n{K}")
    return K


def _pose(T: Any, name: str) -> np.ndarray:
    T = T.detach().cpu().numpy() if isinstance(T, torch.Tensor) else np.asarray(T)
    T = T.astype(np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {T.shape}")
    if not np.isfinite(T).all():
        raise ValueError(f"{name} contains non-finite values")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{name} rotation is not orthonormal with det +1")
    return T


def projection_matrix_cv(T_root_cam: Any, intr: Any) -> np.ndarray:
    """``(3, 4)`` projection matrix ``P = K [R^T | -R^T t]`` mapping homogeneous root points to pixels."""
    T = _pose(T_root_cam, "T_root_cam")
    K = camera_matrix(intr)
    R, t = T[:3, :3], T[:3, 3]
    return K @ np.hstack([R.T, (-R.T @ t)[:, None]])


def _pixels(uv: Any, name: str) -> np.ndarray:
    uv = uv.detach().cpu().numpy() if isinstance(uv, torch.Tensor) else np.asarray(uv)
    uv = uv.astype(np.float64)
    if uv.shape[-1:] != (2,) or uv.ndim not in (1, 2):
        raise ValueError(f"{name} must have shape (2,) or (N, 2), got {uv.shape}")
    if not np.isfinite(uv).all():
        raise ValueError(f"{name} contains non-finite pixels (a blob that was not found?)")
    return uv


def pixel_rays(uv: np.ndarray, T: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit viewing rays in the root frame ``(N, 3)`` of pixels ``(N, 2)`` (camera pose ``T`` (4, 4), ``K`` (3, 3))."""
    d_cam = np.linalg.solve(K, np.vstack([uv.T, np.ones(len(uv))])).T  # (N, 3)
    d = d_cam @ T[:3, :3].T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def ray_angle(
    uv_left: Any, uv_right: Any, T_left: Any, T_right: Any, K_left: Any, K_right: Any | None = None
) -> np.ndarray:
    """Angle ``(N,)`` (radians) between the viewing rays of corresponding pixels ``(N, 2)``."""
    K_l = camera_matrix(K_left)
    K_r = K_l if K_right is None else camera_matrix(K_right)
    ul, ur = np.atleast_2d(_pixels(uv_left, "uv_left")), np.atleast_2d(_pixels(uv_right, "uv_right"))
    dl = pixel_rays(ul, _pose(T_left, "T_left"), K_l)
    dr = pixel_rays(ur, _pose(T_right, "T_right"), K_r)
    return np.arccos(np.clip((dl * dr).sum(1), -1.0, 1.0))


def triangulate(
    uv_left: Any,
    uv_right: Any,
    T_root_cam_left: Any,
    T_root_cam_right: Any,
    K_left: Any,
    K_right: Any | None = None,
    min_ray_angle_rad: float = DEFAULT_MIN_RAY_ANGLE_RAD,
) -> StereoEstimate:
    """Triangulate point(s) seen by a camera pair with ``cv2.triangulatePoints`` (linear DLT).

    Args:
        uv_left, uv_right: ``(2,)`` or ``(N, 2)`` pixels (u, v) of the same point(s) in each image.
        T_root_cam_left, T_root_cam_right: ``(4, 4)`` camera poses in the root frame.
        K_left: intrinsics of the left camera (``CameraIntrinsics`` or ``(3, 3)``); ``K_right`` defaults to it.
        min_ray_angle_rad: reject pairs whose viewing rays are closer to parallel than this.
    Returns:
        :class:`StereoEstimate` with ``point_root`` ``(3,)`` (or ``(N, 3)`` for batched pixels).
    Raises:
        ValueError: bad shapes or non-finite input.
        DegenerateStereoError: near-parallel rays, coincident camera centres, or a point behind a camera.
    """
    single = np.asarray(uv_left).ndim == 1
    ul = np.atleast_2d(_pixels(uv_left, "uv_left"))  # (N, 2)
    ur = np.atleast_2d(_pixels(uv_right, "uv_right"))
    if ul.shape != ur.shape:
        raise ValueError(f"uv_left {ul.shape} and uv_right {ur.shape} differ")
    T_l, T_r = _pose(T_root_cam_left, "T_root_cam_left"), _pose(T_root_cam_right, "T_root_cam_right")
    K_l = camera_matrix(K_left)
    K_r = K_l if K_right is None else camera_matrix(K_right)
    baseline = np.linalg.norm(T_l[:3, 3] - T_r[:3, 3])
    if baseline < 1e-6:
        raise DegenerateStereoError(f"camera centres coincide (baseline {baseline:.2e} m): depth is undefined")
    angle = np.arccos(np.clip((pixel_rays(ul, T_l, K_l) * pixel_rays(ur, T_r, K_r)).sum(1), -1.0, 1.0))  # (N,)
    if (angle < min_ray_angle_rad).any():
        bad = np.flatnonzero(angle < min_ray_angle_rad)
        raise DegenerateStereoError(
            f"viewing rays (nearly) parallel for {len(bad)} point(s), smallest angle {angle.min():.2e} rad "
            f"< min_ray_angle_rad={min_ray_angle_rad:.1e}: the depth is not determined"
        )
    P_l, P_r = projection_matrix_cv(T_l, K_l), projection_matrix_cv(T_r, K_r)  # (3, 4) each
    X_h = cv2.triangulatePoints(P_l, P_r, ul.T.copy(), ur.T.copy())  # (4, N) homogeneous
    if (np.abs(X_h[3]) < 1e-12).any():
        raise DegenerateStereoError("triangulated point at infinity (parallel rays)")
    X = (X_h[:3] / X_h[3]).T  # (N, 3)
    reproj, depth = [], []
    for P, uv in ((P_l, ul), (P_r, ur)):
        x = np.hstack([X, np.ones((len(X), 1))]) @ P.T  # (N, 3); x[:, 2] = depth (K row 3 = [0, 0, 1])
        depth.append(x[:, 2])
        reproj.append(np.linalg.norm(x[:, :2] / x[:, 2:3] - uv, axis=1))
    depth_m = np.stack(depth, 1)  # (N, 2)
    if (depth_m <= 0).any():
        raise DegenerateStereoError(
            f"the rays meet behind a camera (depths {depth_m[(depth_m <= 0).any(1)][0]} m): inconsistent matches"
        )
    reprojection_px = np.stack(reproj, 1)  # (N, 2)
    out = StereoEstimate(
        point_root=X,
        reprojection_error_px=reprojection_px.mean(1),
        reprojection_px=reprojection_px,
        ray_angle_rad=angle,
        depth_m=depth_m,
    )
    if single:
        out = StereoEstimate(*(np.asarray(getattr(out, f)[0]) for f in out.__dataclass_fields__))
    return out


def triangulate_torch(
    uv_left: torch.Tensor,
    uv_right: torch.Tensor,
    T_root_cam_left: torch.Tensor,
    T_root_cam_right: torch.Tensor,
    K_left: torch.Tensor,
    K_right: torch.Tensor | None = None,
    min_ray_angle_rad: float = DEFAULT_MIN_RAY_ANGLE_RAD,
) -> torch.Tensor:
    """Batched homogeneous DLT triangulation (the method of ``cv2.triangulatePoints``) in torch.

    For each sample, with ``P_l``, ``P_r`` ``(3, 4)`` and pixels ``(u, v)``, ``X`` (4,) is the right
    singular vector of the smallest singular value of ``A = [u_l P_l3 - P_l1; v_l P_l3 - P_l2;
    u_r P_r3 - P_r1; v_r P_r3 - P_r2]`` ``(4, 4)``, exactly as OpenCV builds it (no row scaling), so
    the two agree to rounding also for noisy pixels (pinned in ``tests/test_stereo.py``).

    Args:
        uv_left, uv_right: ``(B, 2)`` pixels.
        T_root_cam_left, T_root_cam_right: ``(B, 4, 4)`` (or ``(4, 4)``, broadcast) camera poses.
        K_left, K_right: ``(3, 3)`` or ``(B, 3, 3)``; ``K_right`` defaults to ``K_left``.
        min_ray_angle_rad: samples with more nearly parallel rays raise :class:`DegenerateStereoError`.
    Returns:
        ``(B, 3)`` points in the root frame (differentiable w.r.t. the pixels and poses).
    """
    if uv_left.ndim != 2 or uv_left.shape[-1] != 2 or uv_right.shape != uv_left.shape:
        raise ValueError(f"uv_left/uv_right must both be (B, 2), got {tuple(uv_left.shape)}, {tuple(uv_right.shape)}")
    named = (("uv_left", uv_left), ("uv_right", uv_right), ("T_left", T_root_cam_left), ("T_right", T_root_cam_right))
    for name, t in named:
        if not torch.isfinite(t).all():
            raise ValueError(f"{name} contains non-finite values")
    B = uv_left.shape[0]
    K_r = K_left if K_right is None else K_right
    Ts, Ks = [], []
    for T, K, name in ((T_root_cam_left, K_left, "T_left"), (T_root_cam_right, K_r, "T_right")):
        if T.shape[-2:] != (4, 4):
            raise ValueError(f"{name} must be (B, 4, 4) or (4, 4), got {tuple(T.shape)}")
        if K.shape[-2:] != (3, 3):
            raise ValueError(f"K must be (B, 3, 3) or (3, 3), got {tuple(K.shape)}")
        Ts.append(T.to(uv_left.dtype).expand(B, 4, 4))
        Ks.append(K.to(uv_left.dtype).expand(B, 3, 3))
    rows, rays, centres, Ps = [], [], [], []
    for uv, T, K in ((uv_left, Ts[0], Ks[0]), (uv_right, Ts[1], Ks[1])):
        R, t = T[:, :3, :3], T[:, :3, 3]  # (B, 3, 3), (B, 3)
        Rt = R.transpose(1, 2)
        P = K @ torch.cat([Rt, -(Rt @ t.unsqueeze(-1))], dim=2)  # (B, 3, 4)
        Ps.append(P)
        rows.append(uv[:, 0:1] * P[:, 2] - P[:, 0])  # (B, 4)
        rows.append(uv[:, 1:2] * P[:, 2] - P[:, 1])
        d_cam = torch.linalg.solve(K, torch.cat([uv, torch.ones_like(uv[:, :1])], 1).unsqueeze(-1))  # (B, 3, 1)
        d = (R @ d_cam).squeeze(-1)
        rays.append(d / d.norm(dim=1, keepdim=True))
        centres.append(t)
    if ((centres[0] - centres[1]).norm(dim=1) < 1e-6).any():
        raise DegenerateStereoError("camera centres coincide for some samples: depth is undefined")
    angle = torch.arccos((rays[0] * rays[1]).sum(1).clamp(-1.0, 1.0))  # (B,)
    if (angle < min_ray_angle_rad).any():
        raise DegenerateStereoError(
            f"viewing rays (nearly) parallel for {int((angle < min_ray_angle_rad).sum())} sample(s), "
            f"smallest angle {float(angle.min()):.2e} rad < {min_ray_angle_rad:.1e}"
        )
    A = torch.stack(rows, dim=1)  # (B, 4, 4)
    X_h = torch.linalg.svd(A).Vh[:, -1]  # (B, 4)
    if (X_h[:, 3].abs() < 1e-12).any():
        raise DegenerateStereoError("triangulated point at infinity for some samples (parallel rays)")
    X = X_h[:, :3] / X_h[:, 3:4]  # (B, 3)
    X1 = torch.cat([X, torch.ones_like(X[:, :1])], 1).unsqueeze(-1)  # (B, 4, 1)
    depth = torch.stack([(P @ X1)[:, 2, 0] for P in Ps], 1)  # (B, 2); K row 3 = [0, 0, 1]
    if (depth <= 0).any():
        raise DegenerateStereoError(f"the rays meet behind a camera for {int((depth <= 0).any(1).sum())} sample(s)")
    return X
