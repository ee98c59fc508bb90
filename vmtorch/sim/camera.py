"""Pinhole cameras of the simulated iCub: intrinsics, exact projection, pybullet rendering.

Conventions (``docs/conventions.md``):

* camera frame: z along the optical axis, x to image right, y to image down (OpenCV);
* ``T_root_cam`` (4, 4) maps camera coordinates to root coordinates;
* pixel ``(u, v)``: u = column, v = row, pixel centres at integer coordinates, so a point on the optical axis
  projects to ``(cx, cy)``.

The thesis (Lukic 2015, section 3.2.4) uses the iCub simulator cameras: 320x240, fx = fy = 257.34, cx = 160,
cy = 120, no distortion. ``project`` is the pinhole model ``u = fx x / z + cx``, ``v = fy y / z + cy``;
``render`` builds pybullet's OpenGL view and projection matrices from the same pose and intrinsics so that the
rendered image agrees with ``project`` (pinned to 1 px by ``tests/test_camera.py``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any, Mapping

import numpy as np
import pybullet as p
import torch

__all__ = [
    "CameraIntrinsics",
    "project",
    "project_np",
    "is_visible",
    "view_matrix",
    "projection_matrix",
    "render",
    "RenderResult",
    "renders_per_second",
    "enable_egl",
    "disable_egl",
    "effective_renderer",
    "T_GL_FROM_CV",
    "PIXEL_SAMPLING_OFFSET",
    "to_camera_frame",
    "linearize_depth",
]

# Camera frame (x right, y down, z forward) -> OpenGL eye frame (x right, y up, z backward).
T_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of one camera (pixels) plus the clipping range used for rendering (metres).

    Defaults are the iCub simulator cameras used in the thesis (section 3.2.4).
    """

    fx: float = 257.34
    fy: float = 257.34
    cx: float = 160.0
    cy: float = 120.0
    width: int = 320
    height: int = 240
    near: float = 0.01
    far: float = 10.0

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy", "near", "far"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise ValueError(f"CameraIntrinsics.{name} must be finite, got {v}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if int(self.width) != self.width or int(self.height) != self.height or self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive integers, got {self.width}x{self.height}")
        if not 0 < self.near < self.far:
            raise ValueError(f"need 0 < near < far, got near={self.near}, far={self.far}")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> "CameraIntrinsics":
        """Build from a mapping (plain dict or OmegaConf ``DictConfig``, e.g. ``configs/camera/icub_sim.yaml``).

        Unknown keys raise ``ValueError`` (a typo must not silently fall back to a default);
        a ``_target_`` key is ignored so the same file can be used with ``hydra.utils.instantiate``.
        """
        if cfg is None:
            return cls()
        try:
            from omegaconf import DictConfig, OmegaConf

            if isinstance(cfg, DictConfig):
                cfg = OmegaConf.to_container(cfg, resolve=True)
        except ImportError:  # pragma: no cover - omegaconf ships with hydra-core
            pass
        cfg = {k: v for k, v in dict(cfg).items() if k != "_target_"}
        known = set(cls.__dataclass_fields__)
        unknown = set(cfg) - known
        if unknown:
            raise ValueError(f"unknown camera intrinsics keys {sorted(unknown)}; expected a subset of {sorted(known)}")
        kw = {k: (int(v) if k in ("width", "height") else float(v)) for k, v in cfg.items()}
        return cls(**kw)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def K_torch(self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> torch.Tensor:
        return torch.as_tensor(self.K, dtype=dtype, device=device)

    @property
    def vertical_fov_deg(self) -> float:
        """Vertical field of view, ``2 atan(H / (2 fy))`` (about 50 degrees for the iCub simulator)."""
        return float(np.degrees(2.0 * np.arctan(self.height / (2.0 * self.fy))))


# ---------------------------------------------------------------------------------------------------------------
# Projection (torch, differentiable, batched)
# ---------------------------------------------------------------------------------------------------------------


def _check_points_pose(points_root: torch.Tensor, T_root_cam: torch.Tensor) -> None:
    if points_root.ndim < 1 or points_root.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {tuple(points_root.shape)}")
    if T_root_cam.ndim < 2 or T_root_cam.shape[-2:] != (4, 4):
        raise ValueError(f"T_root_cam must have shape (..., 4, 4), got {tuple(T_root_cam.shape)}")
    if not torch.isfinite(points_root).all():
        raise ValueError("points contain non-finite values (NaN or inf)")
    if not torch.isfinite(T_root_cam).all():
        raise ValueError("T_root_cam contains non-finite values (NaN or inf)")


def to_camera_frame(points_root: torch.Tensor, T_root_cam: torch.Tensor) -> torch.Tensor:
    """Points in the camera frame, ``p_cam = R^T (p_root - t)``.

    Args:
        points_root: (..., 3) points in the root frame.
        T_root_cam: (..., 4, 4) camera pose; leading dims broadcast against the points' leading dims
            (e.g. points (B, N, 3) with poses (B, 1, 4, 4), or points (N, 3) with one pose (4, 4)).
    Returns:
        (..., 3) points in the camera frame.
    """
    _check_points_pose(points_root, T_root_cam)
    R = T_root_cam[..., :3, :3]  # (..., 3, 3)
    t = T_root_cam[..., :3, 3]  # (..., 3)
    # p_cam_i = sum_j R_ji (p_j - t_j)
    return ((points_root - t).unsqueeze(-1) * R).sum(-2)  # (..., 3)


def project(
    points_root: torch.Tensor, T_root_cam: torch.Tensor, intr: CameraIntrinsics = CameraIntrinsics()
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact pinhole projection of root-frame points into pixels.

    ``u = fx x_c / z_c + cx``, ``v = fy y_c / z_c + cy`` with ``(x_c, y_c, z_c)`` the point in the camera frame.

    Args:
        points_root: (..., 3) points in the root frame.
        T_root_cam: (..., 4, 4) camera pose in the root frame (broadcasts against the points' leading dims;
            points (B, N, 3) need poses (B, 1, 4, 4) or a single (4, 4)).
        intr: camera intrinsics.
    Returns:
        pixels (..., 2) as (u, v) and depth (...) = z_c (metres along the optical axis). Points behind the camera
        (depth <= 0) get meaningless pixels; use :func:`is_visible`. Differentiable w.r.t. both inputs.
    """
    p_cam = to_camera_frame(points_root, T_root_cam)  # (..., 3)
    z = p_cam[..., 2]  # (...)
    # Guard the division only where z ~ 0 (behind/at the camera centre): those pixels are flagged not visible.
    z_safe = torch.where(z.abs() < 1e-12, torch.full_like(z, 1e-12), z)
    u = intr.fx * p_cam[..., 0] / z_safe + intr.cx
    v = intr.fy * p_cam[..., 1] / z_safe + intr.cy
    return torch.stack([u, v], dim=-1), z


def is_visible(
    pixels: torch.Tensor, depth: torch.Tensor, intr: CameraIntrinsics = CameraIntrinsics(), margin: float = 0.0
) -> torch.Tensor:
    """Boolean mask (...): in front of the camera (``near <= depth <= far``) and inside the image.

    Inside the image means ``-0.5 + margin <= u <= W - 0.5 - margin`` (pixel edges, since pixel centres are at
    integers), and the same for v; ``margin`` (pixels) shrinks the accepted region, e.g. to keep a whole blob in view.
    """
    if pixels.shape[-1] != 2 or pixels.shape[:-1] != depth.shape:
        raise ValueError(f"pixels (..., 2) and depth (...) mismatch: {tuple(pixels.shape)} vs {tuple(depth.shape)}")
    u, v = pixels[..., 0], pixels[..., 1]
    lo = -0.5 + margin
    return (
        (depth >= intr.near)
        & (depth <= intr.far)
        & (u >= lo)
        & (u <= intr.width - 0.5 - margin)
        & (v >= lo)
        & (v <= intr.height - 0.5 - margin)
    )


def project_np(
    points_root: np.ndarray, T_root_cam: np.ndarray, intr: CameraIntrinsics = CameraIntrinsics()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NumPy wrapper of :func:`project`: returns pixels (..., 2), depth (...) and visibility (...) (bool)."""
    pts = torch.as_tensor(np.asarray(points_root, dtype=np.float64))
    T = torch.as_tensor(np.asarray(T_root_cam, dtype=np.float64))
    uv, z = project(pts, T, intr)
    vis = is_visible(uv, z, intr)
    return uv.numpy(), z.numpy(), vis.numpy()


# ---------------------------------------------------------------------------------------------------------------
# Rendering with pybullet
# ---------------------------------------------------------------------------------------------------------------


def _as_pose_np(T_root_cam: Any) -> np.ndarray:
    T = T_root_cam.detach().cpu().numpy() if isinstance(T_root_cam, torch.Tensor) else np.asarray(T_root_cam)
    T = T.astype(np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"render needs one camera pose of shape (4, 4), got {T.shape}")
    if not np.isfinite(T).all():
        raise ValueError("T_root_cam contains non-finite values (NaN or inf)")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError("T_root_cam rotation is not orthonormal with det +1")
    return T


def view_matrix(T_root_cam: Any) -> list[float]:
    """pybullet view matrix (16 floats, column-major) of a camera at ``T_root_cam``.

    OpenGL looks along -z with y up, our camera frame looks along +z with y down, so the OpenGL eye pose is
    ``T_root_cam @ diag(1, -1, -1, 1)`` and the view matrix is its inverse (root -> eye).
    """
    T = _as_pose_np(T_root_cam)
    V = np.linalg.inv(T @ T_GL_FROM_CV)  # (4, 4) root -> GL eye
    return V.flatten(order="F").tolist()  # column-major, as OpenGL / pybullet expect


# Where each renderer samples pixels, as (a_x, a_y) in  x_ndc = 2 (u + a_x) / W - 1,  y_ndc = 1 - 2 (v + a_y) / H.
# OpenGL rasterises at pixel centres (i + 0.5 in window coordinates, rows counted from the bottom):
# (0.5, 0.5). pybullet's TinyRenderer samples at integer window coordinates and flips rows as
# row = H - 1 - y_window: (0, 1). Both are measured, not assumed: tests/test_camera.py renders spheres with each
# renderer (OpenGL through the EGL plugin) and checks the segmented centroid against :func:`project`
# (mean offset < 0.1 px, each < 1 px; with the wrong offsets the mean is off by 0.5 px per axis).
PIXEL_SAMPLING_OFFSET = {p.ER_TINY_RENDERER: (0.0, 1.0), p.ER_BULLET_HARDWARE_OPENGL: (0.5, 0.5)}


def projection_matrix(intr: CameraIntrinsics, renderer: int = p.ER_TINY_RENDERER) -> list[float]:
    """pybullet/OpenGL projection matrix (16 floats, column-major) from pinhole intrinsics and near/far.

    We want pixel ``(u, v)`` (centres at integers, row 0 at the top) to land where ``renderer`` samples it,
    ``x_ndc = 2 (u + a_x) / W - 1`` and ``y_ndc = 1 - 2 (v + a_y) / H`` (``PIXEL_SAMPLING_OFFSET``). With
    ``u = fx x / z + cx``, ``v = fy y / z + cy`` and OpenGL eye coordinates ``(x, -y, -z)`` (w = z) this is::

        P = [[2 fx / W, 0,        1 - 2 (cx + a_x) / W,   0               ],
             [0,        2 fy / H, 2 (cy + a_y) / H - 1,   0               ],
             [0,        0,        -(f + n) / (f - n),     -2 f n / (f - n)],
             [0,        0,        -1,                     0               ]]

    (the usual OpenGL frustum built from pinhole intrinsics, with an explicit pixel-centre convention).
    """
    if renderer not in PIXEL_SAMPLING_OFFSET:
        raise ValueError(f"unknown pybullet renderer {renderer}; expected one of {sorted(PIXEL_SAMPLING_OFFSET)}")
    ax, ay = PIXEL_SAMPLING_OFFSET[renderer]
    W, H = float(intr.width), float(intr.height)
    n, f = intr.near, intr.far
    P = np.array(
        [
            [2 * intr.fx / W, 0.0, 1.0 - 2.0 * (intr.cx + ax) / W, 0.0],
            [0.0, 2 * intr.fy / H, 2.0 * (intr.cy + ay) / H - 1.0, 0.0],
            [0.0, 0.0, -(f + n) / (f - n), -2.0 * f * n / (f - n)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )
    return P.flatten(order="F").tolist()


_EGL_CLIENTS: dict[int, int] = {}  # physics client id -> plugin id


def enable_egl(client: int) -> bool:
    """Load pybullet's ``eglRenderer`` plugin (headless OpenGL) into ``client``; True if it loaded.

    Once the plugin is loaded, pybullet serves EVERY ``getCameraImage`` of that client with OpenGL, whatever
    ``renderer`` asks for (measured: TinyRenderer requests came back with OpenGL's half-pixel sampling). So
    :func:`render` uses the OpenGL pixel convention for such clients (see :func:`effective_renderer`). On a
    machine without a GPU the plugin falls back to Mesa's llvmpipe, which is much slower than TinyRenderer.
    """
    if client in _EGL_CLIENTS:
        return True
    import importlib.util

    spec = importlib.util.find_spec("eglRenderer")  # shipped with the pybullet wheel
    if spec is None or spec.origin is None:
        return False
    plugin = p.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=client)
    if plugin < 0:
        return False
    _EGL_CLIENTS[client] = plugin
    return True


def disable_egl(client: int) -> None:
    """Unload the ``eglRenderer`` plugin of ``client`` (if :func:`enable_egl` loaded one). Call it before
    disconnecting an EGL client: pybullet reuses client ids."""
    plugin = _EGL_CLIENTS.pop(client, None)
    if plugin is not None:
        p.unloadPlugin(plugin, physicsClientId=client)


def effective_renderer(client: int, renderer: int) -> int:
    """The renderer pybullet will really use: OpenGL on clients with the EGL plugin, else ``renderer``."""
    return p.ER_BULLET_HARDWARE_OPENGL if client in _EGL_CLIENTS else renderer


@dataclass
class RenderResult:
    """Output of :func:`render`: rgb (H, W, 3) uint8; depth (H, W) metres along the optical axis; seg (H, W) int."""

    rgb: np.ndarray
    depth: np.ndarray | None = None
    seg: np.ndarray | None = None


def linearize_depth(zbuffer: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """OpenGL depth buffer in [0, 1] -> metric depth along the optical axis (metres)."""
    n, f = intr.near, intr.far
    return f * n / (f - (f - n) * zbuffer)


def render(
    client: int,
    T_root_cam: Any,
    intr: CameraIntrinsics = CameraIntrinsics(),
    renderer: int = p.ER_TINY_RENDERER,
    with_depth: bool = False,
    with_seg: bool = False,
    shadow: bool = False,
    light_direction: tuple[float, float, float] | None = None,
) -> np.ndarray | RenderResult:
    """Render the pybullet world seen by a camera at ``T_root_cam`` (world == root frame in vmtorch).

    Args:
        client: pybullet physics client id.
        T_root_cam: (4, 4) camera pose (numpy or torch), camera frame as in the module docstring.
        intr: intrinsics (image size, focal lengths, principal point, clipping planes).
        renderer: ``p.ER_TINY_RENDERER`` (CPU, default) or ``p.ER_BULLET_HARDWARE_OPENGL`` (needs a GUI client or
            :func:`enable_egl`; on an EGL client OpenGL is used whatever is asked, see :func:`enable_egl`).
        with_depth, with_seg: also return metric depth (H, W) float32 and the segmentation mask (H, W) int32
            (``objectUniqueId + (linkIndex + 1) << 24`` as pybullet encodes it; -1 is background).
        shadow, light_direction: passed to pybullet.
    Returns:
        rgb (H, W, 3) uint8 if neither depth nor seg is requested, else a :class:`RenderResult`.
    """
    renderer = effective_renderer(client, renderer)
    kwargs: dict[str, Any] = dict(
        width=intr.width,
        height=intr.height,
        viewMatrix=view_matrix(T_root_cam),
        projectionMatrix=projection_matrix(intr, renderer),
        renderer=renderer,
        shadow=int(shadow),
        physicsClientId=client,
    )
    if light_direction is not None:
        kwargs["lightDirection"] = list(light_direction)
    if not with_seg:
        kwargs["flags"] = p.ER_NO_SEGMENTATION_MASK
    w, h, rgba, zbuf, seg = p.getCameraImage(**kwargs)
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
    if not (with_depth or with_seg):
        return rgb
    out = RenderResult(rgb=rgb)
    if with_depth:
        out.depth = linearize_depth(np.asarray(zbuf, dtype=np.float64).reshape(h, w), intr).astype(np.float32)
    if with_seg:
        out.seg = np.asarray(seg, dtype=np.int32).reshape(h, w)
    return out


def renders_per_second(
    client: int,
    T_root_cam: Any,
    intr: CameraIntrinsics = CameraIntrinsics(),
    n: int = 30,
    renderer: int = p.ER_TINY_RENDERER,
) -> dict[str, float]:
    """Time ``n`` rgb renders of one camera; returns ``{"render_ms_median", "render_ms_p90", "renders_per_s_rate"}``
    (rate = 1000 / median)."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    render(client, T_root_cam, intr, renderer=renderer)  # warm-up (texture/mesh caches)
    dt = []
    for _ in range(n):
        t0 = time.perf_counter()
        render(client, T_root_cam, intr, renderer=renderer)
        dt.append(time.perf_counter() - t0)
    ms = 1000.0 * np.asarray(dt)
    med = float(np.median(ms))
    return {"render_ms_median": med, "render_ms_p90": float(np.percentile(ms, 90)), "renders_per_s_rate": 1000.0 / med}
