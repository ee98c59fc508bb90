"""Cameras: intrinsics, exact projection (vs. OpenCV) and rendering (vs. projection, 1 px)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import pytest
import torch
from omegaconf import OmegaConf
from scipy.spatial.transform import Rotation

from vmtorch.sim.camera import CameraIntrinsics, is_visible, project, project_np, render

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "camera"
ICUB_SIM = CameraIntrinsics()
# Off-centre principal point and fx != fy, so a wrong sign/offset in the projection matrix cannot hide.
REAL_LEFT = CameraIntrinsics(fx=219.1, fy=225.0, cx=174.7, cy=102.9)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    return T


def backproject(T: np.ndarray, intr: CameraIntrinsics, uv: np.ndarray, z: float) -> np.ndarray:
    """Root-frame point seen at pixel uv at depth z (inverse pinhole, independent of project())."""
    p_cam = np.linalg.solve(intr.K, np.array([uv[0], uv[1], 1.0])) * z
    return T[:3, :3] @ p_cam + T[:3, 3]


# --------------------------------------------------------------------------------------------- intrinsics


def test_default_intrinsics_are_the_icub_simulator():
    assert (ICUB_SIM.fx, ICUB_SIM.fy, ICUB_SIM.cx, ICUB_SIM.cy) == (257.34, 257.34, 160.0, 120.0)
    assert (ICUB_SIM.width, ICUB_SIM.height) == (320, 240)
    np.testing.assert_allclose(ICUB_SIM.K, [[257.34, 0, 160], [0, 257.34, 120], [0, 0, 1]])
    assert abs(ICUB_SIM.vertical_fov_deg - 50.0) < 0.1  # "50 degree vertical field of view"


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.yaml")))
def test_camera_configs_load(name):
    cfg = OmegaConf.load(CONFIGS / f"{name}.yaml")
    for side in ("left", "right"):
        intr = CameraIntrinsics.from_config(cfg[side])
        assert intr.width == 320 and intr.height == 240
    assert CameraIntrinsics.from_config(OmegaConf.load(CONFIGS / "icub_sim.yaml").left) == ICUB_SIM


def test_intrinsics_bad_input():
    with pytest.raises(ValueError, match="unknown camera intrinsics keys"):
        CameraIntrinsics.from_config({"fx": 200.0, "focal": 3})
    with pytest.raises(ValueError, match="positive"):
        CameraIntrinsics(fx=-1.0)
    with pytest.raises(ValueError, match="finite"):
        CameraIntrinsics(cx=float("nan"))
    with pytest.raises(ValueError, match="near < far"):
        CameraIntrinsics(near=1.0, far=0.5)


# --------------------------------------------------------------------------------------------- projection


def test_optical_axis_projects_to_principal_point():
    rng = np.random.default_rng(0)
    T = random_pose(rng)
    for intr in (ICUB_SIM, REAL_LEFT):
        pts = T[:3, :3] @ np.array([[0, 0, 0.3], [0, 0, 2.0]]).T + T[:3, 3:4]
        uv, depth, vis = project_np(pts.T, T, intr)
        np.testing.assert_allclose(uv, [[intr.cx, intr.cy]] * 2, atol=1e-9)
        np.testing.assert_allclose(depth, [0.3, 2.0], atol=1e-12)
        assert vis.all()


def test_camera_frame_axes():
    """+x of the camera frame is image right (+u), +y is image down (+v)."""
    T = np.eye(4)
    uv, _, _ = project_np(np.array([[0.1, 0, 1.0], [0, 0.1, 1.0]]), T, ICUB_SIM)
    assert uv[0, 0] > ICUB_SIM.cx and abs(uv[0, 1] - ICUB_SIM.cy) < 1e-9
    assert uv[1, 1] > ICUB_SIM.cy and abs(uv[1, 0] - ICUB_SIM.cx) < 1e-9


def test_project_matches_opencv():
    rng = np.random.default_rng(1)
    T = random_pose(rng)
    uv = rng.uniform([-50, -50], [370, 290], (50, 2))  # also outside the image
    pts = np.stack([backproject(T, REAL_LEFT, uv_i, rng.uniform(0.1, 3)) for uv_i in uv])
    T_cam_root = np.linalg.inv(T)
    rvec, _ = cv2.Rodrigues(T_cam_root[:3, :3])
    ref, _ = cv2.projectPoints(pts, rvec, T_cam_root[:3, 3], REAL_LEFT.K, None)
    uv, _, _ = project_np(pts, T, REAL_LEFT)
    np.testing.assert_allclose(uv, ref[:, 0, :], atol=1e-8)


def test_project_batched_matches_loop_and_broadcasts():
    rng = np.random.default_rng(2)
    B, N = 4, 7
    T = torch.as_tensor(np.stack([random_pose(rng) for _ in range(B)]))  # (B, 4, 4)
    pts = torch.as_tensor(rng.uniform(-1, 1, (B, N, 3)))  # (B, N, 3)
    uv, z = project(pts, T[:, None], ICUB_SIM)  # (B, N, 2), (B, N)
    assert uv.shape == (B, N, 2) and z.shape == (B, N)
    for b in range(B):
        for n in range(N):
            uv1, z1 = project(pts[b, n], T[b], ICUB_SIM)
            torch.testing.assert_close(uv[b, n], uv1)
            torch.testing.assert_close(z[b, n], z1)
    uv_shared, _ = project(pts, T[0], ICUB_SIM)  # one pose for all points
    torch.testing.assert_close(uv_shared[0], uv[0])


def test_project_gradients():
    rng = np.random.default_rng(3)
    T = torch.tensor(random_pose(rng), requires_grad=True)
    pts = torch.tensor(
        np.stack([backproject(T.detach().numpy(), ICUB_SIM, rng.uniform(0, 320, 2), 0.5) for _ in range(5)]),
        requires_grad=True,
    )
    assert torch.autograd.gradcheck(lambda x, t: project(x, t, ICUB_SIM)[0], (pts, T))


def test_visibility():
    T = np.eye(4)
    pts = np.array(
        [
            [0.0, 0.0, 1.0],  # centre: visible
            [0.0, 0.0, -1.0],  # behind the camera
            [0.0, 0.0, 0.005],  # in front but closer than near
            [1.0, 0.0, 1.0],  # u = 417 > 319.5
            [0.0, -0.5, 1.0],  # v = -8.7 < -0.5
            [(319.4 - 160) / 257.34, 0.0, 1.0],  # last column: visible
        ]
    )
    _, _, vis = project_np(pts, T, ICUB_SIM)
    assert vis.tolist() == [True, False, False, False, False, True]
    uv, z = project(torch.as_tensor(pts), torch.eye(4, dtype=torch.float64), ICUB_SIM)
    assert is_visible(uv, z, ICUB_SIM, margin=5.0).tolist() == [True, False, False, False, False, False]


def test_project_bad_input():
    T = torch.eye(4)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        project(torch.zeros(5, 2), T)
    with pytest.raises(ValueError, match=r"\(\.\.\., 4, 4\)"):
        project(torch.zeros(5, 3), torch.eye(3))
    with pytest.raises(ValueError, match="non-finite"):
        project(torch.tensor([[0.0, float("nan"), 1.0]]), T)
    with pytest.raises(ValueError, match="non-finite"):
        project(torch.zeros(1, 3), torch.full((4, 4), float("inf")))


# --------------------------------------------------------------------------------------------- rendering


@pytest.fixture(scope="module")
def sphere_world():
    client = p.connect(p.DIRECT)
    radius = 0.008
    vis = p.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=[1, 0, 0, 1], physicsClientId=client)
    body = p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=client)
    yield client, body, radius
    p.disconnect(client)


def red_centroid(rgb: np.ndarray) -> tuple[np.ndarray, int]:
    """Simple colour threshold (red, shaded by the renderer's light) -> (u, v) centroid of the mask and its area."""
    c = rgb.astype(np.int32)
    mask = (c[..., 0] > 60) & (c[..., 0] > 2 * c[..., 1] + 20) & (c[..., 0] > 2 * c[..., 2] + 20)
    v, u = np.nonzero(mask)
    return np.array([u.mean(), v.mean()]) if len(u) else np.array([np.nan, np.nan]), int(mask.sum())


@pytest.mark.parametrize("intr", [ICUB_SIM, REAL_LEFT], ids=["icub_sim", "off_centre"])
def test_rendered_sphere_centroid_matches_projection(sphere_world, intr):
    client, body, radius = sphere_world
    rng = np.random.default_rng(4)
    errors = []
    for _ in range(3):  # camera poses
        T = random_pose(rng)
        for _ in range(8):  # sphere positions all over the image, 0.15 .. 0.8 m away
            z = rng.uniform(0.15, 0.8)
            m = intr.fx * radius / z + 3  # keep the whole blob inside the image (a clipped blob biases its centroid)
            target_uv = rng.uniform([m, m], [intr.width - m, intr.height - m])
            pos = backproject(T, intr, target_uv, z)
            p.resetBasePositionAndOrientation(body, pos, [0, 0, 0, 1], physicsClientId=client)
            out = render(client, T, intr, with_depth=True, with_seg=True)
            assert out.rgb.shape == (intr.height, intr.width, 3) and out.rgb.dtype == np.uint8
            centroid, area = red_centroid(out.rgb)
            assert area >= 10
            # the colour mask is the object's segmentation mask
            assert abs(area - int((out.seg == body).sum())) <= 2
            uv, depth, vis = project_np(pos, T, intr)
            assert vis
            errors.append(centroid - uv)
            # metric depth at the sphere centre is its front surface: z - r, a little deeper on the tessellation
            iu, iv = np.round(uv).astype(int)
            assert depth - radius - 1e-4 < out.depth[iv, iu] < depth - radius / 2
    errors = np.asarray(errors)
    assert np.abs(errors).max() < 1.0, errors
    assert np.abs(errors.mean(0)).max() < 0.1, errors.mean(0)  # no systematic half-pixel shift


EGL_SCRIPT = r"""
import json, sys
import numpy as np, pybullet as p
from vmtorch.sim.camera import CameraIntrinsics, enable_egl, disable_egl, project_np, render
client = p.connect(p.DIRECT)
if not enable_egl(client):
    print("EGL_UNAVAILABLE"); sys.exit(0)
intr = CameraIntrinsics(fx=219.1, fy=225.0, cx=174.7, cy=102.9)
vis = p.createVisualShape(p.GEOM_SPHERE, radius=0.008, rgbaColor=[1, 0, 0, 1], physicsClientId=client)
body = p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=client)
rng = np.random.default_rng(0)
errors = []
for _ in range(12):
    z = rng.uniform(0.15, 0.8); m = intr.fx * 0.008 / z + 3  # whole blob inside the image
    uv = rng.uniform([m, m], [320 - m, 240 - m])
    pos = np.linalg.solve(intr.K, [uv[0], uv[1], 1.0]) * z  # camera at the origin
    p.resetBasePositionAndOrientation(body, pos, [0, 0, 0, 1], physicsClientId=client)
    out = render(client, np.eye(4), intr, with_seg=True)  # asks for TinyRenderer: OpenGL is used
    v, u = np.nonzero(out.seg == body)
    uv_proj = project_np(pos, np.eye(4), intr)[0]
    errors.append([u.mean() - uv_proj[0], v.mean() - uv_proj[1]])
disable_egl(client)
print(json.dumps(errors))
"""


def test_egl_opengl_renderer_matches_projection():
    """The OpenGL path (pybullet's eglRenderer plugin, Mesa llvmpipe without a GPU) has its own pixel-centre
    convention; run in a subprocess so a broken EGL stack cannot take the test session down."""
    import json
    import subprocess
    import sys

    try:
        res = subprocess.run([sys.executable, "-c", EGL_SCRIPT], capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        pytest.skip("EGL rendering timed out")
    if res.returncode != 0:
        pytest.skip(f"EGL plugin crashed or is unusable here (rc={res.returncode}): {res.stderr[-300:]}")
    if "EGL_UNAVAILABLE" in res.stdout:
        pytest.skip("pybullet eglRenderer plugin not available")
    errors = np.asarray(json.loads(res.stdout.strip().splitlines()[-1]))
    assert errors.shape == (12, 2)
    assert np.abs(errors).max() < 1.0, errors
    assert np.abs(errors.mean(0)).max() < 0.15, errors.mean(0)


def test_render_rgb_only_and_bad_pose(sphere_world):
    client, _, _ = sphere_world
    rgb = render(client, np.eye(4), ICUB_SIM)
    assert isinstance(rgb, np.ndarray) and rgb.shape == (240, 320, 3)
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        render(client, np.eye(3), ICUB_SIM)
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="orthonormal"):
        render(client, bad, ICUB_SIM)
