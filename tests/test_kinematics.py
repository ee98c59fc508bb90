"""Differentiable FK (pytorch-kinematics) against pybullet on the same URDF; conventions; projection vs. rendering."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
import torch
from scipy.spatial.transform import Rotation

from vmtorch.sim import joints
from vmtorch.sim.camera import CameraIntrinsics, render
from vmtorch.sim.kinematics import ARM_JOINTS, EYE_JOINTS, LINKS, NECK_JOINTS, TORSO_JOINTS, ICubKinematics
from vmtorch.sim.urdf import build_icub_urdf

INTR = CameraIntrinsics()
DEG = np.pi / 180.0


@pytest.fixture(scope="module")
def urdf():
    return build_icub_urdf()


@pytest.fixture(scope="module")
def kin(urdf):
    return ICubKinematics(urdf, dtype=torch.float64)


@pytest.fixture(scope="module")
def bullet(urdf):
    """Independent reference: pybullet's own FK of the same URDF (LINK frames, not the inertial/COM frames)."""
    client = p.connect(p.DIRECT)
    body = p.loadURDF(str(urdf), useFixedBase=True, physicsClientId=client)
    joint_index, link_index = {}, {}
    for j in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, j, physicsClientId=client)
        joint_index[info[1].decode()] = j
        link_index[info[12].decode()] = j
    # pybullet reports the base's inertial frame; the root_link frame is that pose times inv(local inertial frame)
    com_pos, com_orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
    local_pos, local_orn = p.getDynamicsInfo(body, -1, physicsClientId=client)[3:5]
    pos, orn = p.multiplyTransforms(com_pos, com_orn, *p.invertTransform(local_pos, local_orn))
    assert np.allclose(pos, 0, atol=1e-9) and np.allclose(orn, [0, 0, 0, 1], atol=1e-9), "root_link not at origin"
    yield client, body, joint_index, link_index
    p.disconnect(client)


def bullet_pose(bullet, q_torso, q_head, q_arm, link: str) -> np.ndarray:
    client, body, joint_index, link_index = bullet
    left_pan, right_pan = joints.eye_pans(q_head[4], q_head[5])
    values = dict(zip(TORSO_JOINTS, q_torso)) | dict(zip(NECK_JOINTS, q_head[:3])) | dict(zip(ARM_JOINTS, q_arm))
    values |= {EYE_JOINTS["left"][0]: q_head[3], EYE_JOINTS["left"][1]: left_pan, EYE_JOINTS["right"][1]: right_pan}
    for name, value in values.items():
        p.resetJointState(body, joint_index[name], float(value), physicsClientId=client)
    state = p.getLinkState(body, link_index[link], computeForwardKinematics=True, physicsClientId=client)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(state[5]).as_matrix()  # worldLinkFrameOrientation (x, y, z, w)
    T[:3, 3] = state[4]  # worldLinkFramePosition
    return T


def random_joints(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for group in ("torso", "head", "arm"):
        lo, hi = joints.limits(group)
        out.append(rng.uniform(lo, hi, (n, len(lo))))
    return tuple(out)


def t64(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def rotation_error_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(Ra.T @ Rb).as_rotvec())))


# --------------------------------------------------------------------------------------------- FK vs pybullet


def test_fk_matches_pybullet(kin, bullet):
    qt, qh, qa = random_joints(25, seed=0)
    poses = kin(t64(qt), t64(qh), t64(qa))  # batched, (B, 4, 4) each
    worst = {"palm": [0.0, 0.0], "left": [0.0, 0.0], "right": [0.0, 0.0]}
    for i in range(len(qt)):
        for key in worst:
            T_ref = bullet_pose(bullet, qt[i], qh[i], qa[i], LINKS[key])
            T = poses[key][i].numpy()
            worst[key][0] = max(worst[key][0], float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3])))
            worst[key][1] = max(worst[key][1], rotation_error_deg(T[:3, :3], T_ref[:3, :3]))
    for key, (pos_err, rot_err) in worst.items():
        assert pos_err < 1e-3, f"{key}: {pos_err * 1000:.4f} mm"
        assert rot_err < 0.1, f"{key}: {rot_err:.4f} deg"


def test_fk_matches_icub_robot_api(urdf, kin):
    """The poses the rest of vmtorch renders from (``ICub.camera_pose``, ``ICub.link_pose``) are our FK's."""
    from vmtorch.sim.robot import ICub

    qt, qh, qa = random_joints(5, seed=9)
    with ICub(urdf=urdf) as robot:
        for i in range(5):
            robot.reset_joints("torso", qt[i])
            robot.reset_joints("head", qh[i])
            robot.reset_joints("arm", qa[i])
            for side in ("left", "right"):
                T = kin.camera(t64(qt[i : i + 1]), t64(qh[i : i + 1]), side)[0].numpy()
                np.testing.assert_allclose(robot.camera_pose(side), T, atol=1e-6)
            T_palm = kin.palm(t64(qt[i : i + 1]), t64(qa[i : i + 1]))[0].numpy()
            np.testing.assert_allclose(robot.link_pose("r_palm"), T_palm, atol=1e-6)


def test_float32_module_agrees_with_float64(urdf, kin):
    qt, qh, qa = random_joints(8, seed=1)
    k32 = ICubKinematics(urdf)  # default float32
    T32 = k32.palm(torch.as_tensor(qt, dtype=torch.float32), torch.as_tensor(qa, dtype=torch.float32))
    assert T32.dtype == torch.float32
    T64 = kin.palm(t64(qt), t64(qa))
    assert (T32.double() - T64).abs().max() < 1e-5
    k32.to(torch.float64)  # .to() moves the pytorch-kinematics chains too
    assert k32.palm(t64(qt), t64(qa)).dtype == torch.float64
    torch.testing.assert_close(k32.palm(t64(qt), t64(qa)), T64)


def test_batched_matches_loop(kin):
    qt, qh, _ = random_joints(5, seed=2)
    T = kin.camera(t64(qt), t64(qh), "left")
    for i in range(5):
        torch.testing.assert_close(T[i], kin.camera(t64(qt[i : i + 1]), t64(qh[i : i + 1]), "left")[0])


# --------------------------------------------------------------------------------------------- conventions


def test_camera_convention_at_zero_joints(kin):
    """At zero joints both optical axes look forward (-x of root), image right is +y (the robot's right), image
    down is -z; the eyes sit 0.068 m apart around (-0.056, +-0.034, 0.347) (iKin; icub-facts.md), left at -y."""
    z3, z6 = torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1, 6, dtype=torch.float64)
    T_l, T_r = (T[0].numpy() for T in kin.cameras(z3, z6))
    for T in (T_l, T_r):
        np.testing.assert_allclose(T[:3, 2], [-1, 0, 0], atol=1e-6)  # optical axis
        np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-6)  # image right
        np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-6)  # image down
    assert abs(np.linalg.norm(T_l[:3, 3] - T_r[:3, 3]) - 0.068) < 1e-4
    assert T_l[1, 3] < 0 < T_r[1, 3]
    np.testing.assert_allclose(T_l[:3, 3], [-0.056, -0.034, 0.347], atol=0.01)
    np.testing.assert_allclose(T_r[:3, 3], [-0.056, 0.034, 0.347], atol=0.01)


def _axes(kin, q_head):
    T_l, T_r = kin.cameras(torch.zeros(1, 3, dtype=torch.float64), t64([q_head]))
    return T_l[0, :3, 2].numpy(), T_r[0, :3, 2].numpy()


def test_head_joint_signs(kin):
    """Signs pinned as the URDF gives them: positive eyes tilt and neck pitch look up (+z); positive version looks
    to the robot's right (+y) and positive vergence converges (left = version + vergence/2, docs/conventions.md);
    positive neck yaw turns the head to the robot's LEFT (-y, stock icub-models joint), positive torso yaw to its
    right (+y), positive torso pitch bends forward (the gaze goes down)."""
    d_l, d_r = _axes(kin, [0, 0, 0, 10 * DEG, 0, 0])
    assert d_l[2] > 0.1 and d_r[2] > 0.1
    d_l, d_r = _axes(kin, [0, 0, 0, 0, 10 * DEG, 0])
    assert d_l[1] > 0.1 and d_r[1] > 0.1
    d_l, d_r = _axes(kin, [0, 0, 0, 0, 0, 10 * DEG])
    assert d_l[1] > 0.05 and d_r[1] < -0.05  # left eye turns right, right eye turns left
    d_l, _ = _axes(kin, [10 * DEG, 0, 0, 0, 0, 0])
    assert d_l[2] > 0.1  # positive neck pitch looks up
    d_l, _ = _axes(kin, [0, 0, 10 * DEG, 0, 0, 0])
    assert d_l[1] < -0.1  # positive neck yaw looks to the robot's left
    T_l = kin.camera(t64([[10 * DEG, 0, 0]]), torch.zeros(1, 6, dtype=torch.float64), "left")[0].numpy()
    assert T_l[2, 2] < -0.1  # positive torso pitch: forward, gaze down
    T_l = kin.camera(t64([[0, 0, 10 * DEG]]), torch.zeros(1, 6, dtype=torch.float64), "left")[0].numpy()
    assert T_l[1, 2] > 0.1  # positive torso yaw: towards the robot's right


def _dh(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1.0]])


def ikin_eye(q8: np.ndarray, side: str) -> np.ndarray:
    """iKin iCubEye v2.x end frame (icub-facts.md table, standard DH, base H0), written here independently."""
    h = np.pi / 2
    table = [(0.032, 0, h, 0), (0, -0.0055, h, -h), (0, -0.2233, -h, -h), (0.0095, 0, h, h), (0, 0, -h, -h),
             (-0.0509, 0.08205, -h, h), (0, 0.034, -h, 0), (0, 0, h, -h)]  # fmt: skip
    T = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
    for i, ((a, d, alpha, offset), qi) in enumerate(zip(table, q8)):
        T = T @ _dh(a, -d if (i == 6 and side == "left") else d, alpha, qi + offset)
    return T


def test_cameras_match_ikin_eye_chain(kin):
    """Independent reference for the eye geometry and joint signs: the iKin eye chain. With the neck at zero the
    URDF eyes are iKin's to numerical precision; with the neck moving they differ by a few mm in position because
    the URDF neck is the v2.5 mechanics and iKin's table is v2 (orientation still agrees)."""
    qt, qh, _ = random_joints(30, seed=6)
    for neck_moves, pos_tol in ((False, 1e-5), (True, 1e-2)):
        qh_ = qh.copy()
        if not neck_moves:
            qh_[:, :3] = 0.0
        for side in ("left", "right"):
            T = kin.camera(t64(qt), t64(qh_), side).numpy()
            for i in range(len(qt)):
                pan = joints.eye_pans(qh_[i, 4], qh_[i, 5])[0 if side == "left" else 1]
                T_ref = ikin_eye(np.r_[qt[i], qh_[i, :4], pan], side)
                assert np.linalg.norm(T[i, :3, 3] - T_ref[:3, 3]) < pos_tol
                assert rotation_error_deg(T[i, :3, :3], T_ref[:3, :3]) < 1e-3


def ikin_right_arm(q10: np.ndarray) -> np.ndarray:
    """iKin iCubArm right v2.x end frame (torso 3 + arm 7; icub-facts.md table), written here independently."""
    h, d105 = np.pi / 2, np.radians(105.0)
    table = [(0.032, 0, h, 0), (0, -0.0055, h, -h), (-0.0233647, -0.1433, h, -d105), (0, -0.10774, h, -h),
             (0, 0, -h, -h), (-0.015, -0.15228, -h, -d105), (0.015, 0, h, 0), (0, -0.1413, h, -h), (0, 0, h, h),
             (0.0625, 0.02598, 0, np.pi)]  # fmt: skip
    T = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
    for (a, d, alpha, offset), qi in zip(table, q10):
        T = T @ _dh(a, d, alpha, qi + offset)
    return T


def test_palm_orientation_matches_ikin_arm_chain(kin):
    """The palm frame has the axes of iKin's hand frame (urdf.py) and sits a few cm from its origin: orientation
    agrees with the independent iKin arm chain at every configuration (pins all 10 joint axes and signs); the
    position only to a few cm (palm-centre offset plus v2.5 URDF vs. v2 iKin mechanics, about 1 cm)."""
    qt, _, qa = random_joints(30, seed=7)
    T = kin.palm(t64(qt), t64(qa)).numpy()
    for i in range(len(qt)):
        T_ref = ikin_right_arm(np.r_[qt[i], qa[i]])
        assert rotation_error_deg(T[i, :3, :3], T_ref[:3, :3]) < 0.01
        assert np.linalg.norm(T[i, :3, 3] - T_ref[:3, 3]) < 0.05


# --------------------------------------------------------------------------------------------- fixation point


def test_fixation_point_lies_on_both_optical_axes(kin):
    qt, qh, _ = random_joints(20, seed=3)
    qh[:, 5] = np.random.default_rng(3).uniform(5 * DEG, 45 * DEG, 20)  # clearly non-parallel
    qt_, qh_ = t64(qt), t64(qh)
    F, valid = kin.fixation_point(qt_, qh_, return_valid=True)  # (B, 3)
    assert valid.all()
    for side in ("left", "right"):
        T = kin.camera(qt_, qh_, side)
        c, d = T[:, :3, 3], T[:, :3, 2]
        dist_to_axis = torch.linalg.norm(torch.cross(F - c, d, dim=-1), dim=-1)  # (B,)
        # the two axes need not intersect (neck roll / eye offsets): the midpoint is within half their distance
        assert dist_to_axis.max() < 5e-3
        uv = kin.project(F[:, None], qt_, qh_, side)[:, 0]
        assert ((uv - t64([INTR.cx, INTR.cy])).abs() < 5.0).all()  # close to the image centre
    # vergence 45 deg fixates closer than 10 deg, both in front of the robot (-x)
    z3 = torch.zeros(2, 3, dtype=torch.float64)
    F2 = kin.fixation_point(z3, t64([[0, 0, 0, 0, 0, 10 * DEG], [0, 0, 0, 0, 0, 45 * DEG]]))
    assert (F2[:, 0] < 0).all() and F2[1, 0] > F2[0, 0]
    # symmetric geometry: with zero version the fixation point is on the mid-sagittal plane at eye height
    assert F2[:, 1].abs().max() < 1e-6


def test_fixation_point_parallel_axes(kin):
    z3 = torch.zeros(2, 3, dtype=torch.float64)
    qh = t64([[0, 0, 0, 0, 0.1, 0.0], [0, 0, 0, 0, 0.0, 0.3]])  # row 0: zero vergence -> parallel axes
    with pytest.raises(ValueError, match="parallel"):
        kin.fixation_point(z3, qh)
    F, valid = kin.fixation_point(z3, qh, on_parallel="nan", return_valid=True)
    assert torch.isnan(F[0]).all() and torch.isfinite(F[1]).all()
    assert valid.tolist() == [False, True]


def test_fixation_point_gradient_matches_finite_differences(kin):
    qt = t64([[5 * DEG, -3 * DEG, 10 * DEG]])
    qh = t64([[-10 * DEG, 5 * DEG, 8 * DEG, 4 * DEG, -6 * DEG, 20 * DEG]])
    J = torch.autograd.functional.jacobian(lambda h: kin.fixation_point(qt, h)[0], qh)[:, 0]  # (3, 6)
    h = 1e-6
    J_fd = torch.zeros(3, 6, dtype=torch.float64)
    for k in range(6):
        dq = torch.zeros_like(qh)
        dq[0, k] = h
        J_fd[:, k] = (kin.fixation_point(qt, qh + dq)[0] - kin.fixation_point(qt, qh - dq)[0]) / (2 * h)
    torch.testing.assert_close(J, J_fd, atol=1e-6, rtol=1e-5)
    assert J.abs().sum() > 0.1  # not trivially zero


def test_palm_jacobian_matches_autograd(kin):
    qt, _, qa = random_joints(3, seed=4)
    qt_, qa_ = t64(qt), t64(qa)
    J = kin.palm_jacobian(qt_, qa_)  # (B, 6, 10)
    for b in range(3):
        q = torch.cat([qt_[b], qa_[b]])
        J_pos = torch.autograd.functional.jacobian(lambda x: kin.palm(x[None, :3], x[None, 3:])[0, :3, 3], q)
        torch.testing.assert_close(J[b, :3], J_pos, atol=1e-6, rtol=1e-6)
        # angular part: dR/dq_k R^T = [omega_k]_x
        J_R = torch.autograd.functional.jacobian(lambda x: kin.palm(x[None, :3], x[None, 3:])[0, :3, :3], q)
        R = kin.palm(q[None, :3], q[None, 3:])[0, :3, :3]
        for k in range(10):
            W = J_R[:, :, k] @ R.T
            omega = torch.stack([W[2, 1], W[0, 2], W[1, 0]])
            torch.testing.assert_close(J[b, 3:, k], omega, atol=1e-6, rtol=1e-6)


# --------------------------------------------------------------------------------------------- projection on the robot


def test_rendered_sphere_matches_kinematic_projection(urdf, kin, bullet):
    """A small red sphere in front of the robot, rendered from each eye camera of the loaded robot (pose from
    pybullet, not from our FK), segmented by colour: centroid within 1 px of ``ICubKinematics.project``."""
    client, body, _, _ = bullet
    vis = p.createVisualShape(p.GEOM_SPHERE, radius=0.008, rgbaColor=[1, 0, 0, 1], physicsClientId=client)
    ball = p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=client)
    rng = np.random.default_rng(5)
    qt, qh, qa = random_joints(4, seed=5)
    qa[:] = np.radians([-30, 30, 0, 45, 0, 0, 0])  # arm out of the way
    qh[:, 5] = rng.uniform(10 * DEG, 30 * DEG, 4)
    errors = []
    for i in range(4):
        cams = {s: kin.camera(t64(qt[i : i + 1]), t64(qh[i : i + 1]), s)[0].numpy() for s in ("left", "right")}
        for _ in range(3):
            # a point ~0.3 m ahead of the left eye, somewhere in its image
            T = cams["left"]
            pos = T[:3, 3] + T[:3, :3] @ (np.array([*rng.uniform(-0.25, 0.25, 2), 1.0]) * 0.3)
            p.resetBasePositionAndOrientation(ball, pos, [0, 0, 0, 1], physicsClientId=client)
            for side in ("left", "right"):
                T_ref = bullet_pose(bullet, qt[i], qh[i], qa[i], LINKS[side])
                rgb = render(client, T_ref, INTR)
                c = rgb.astype(np.int32)
                mask = (c[..., 0] > 60) & (c[..., 0] > 2 * c[..., 1] + 20) & (c[..., 0] > 2 * c[..., 2] + 20)
                q_i = (t64(qt[i : i + 1]), t64(qh[i : i + 1]))
                uv, z = kin.project(t64(pos[None, None]), *q_i, side, return_depth=True)
                uv, z = uv[0, 0].numpy(), float(z[0, 0])
                m = INTR.fx * 0.008 / z + 3  # blob radius in pixels + margin: only whole blobs have unbiased centroids
                if not (m <= uv[0] <= INTR.width - 1 - m and m <= uv[1] <= INTR.height - 1 - m):
                    if not (-m <= uv[0] <= INTR.width - 1 + m and -m <= uv[1] <= INTR.height - 1 + m):
                        assert mask.sum() == 0  # well outside the image: nothing seen
                    continue
                assert mask.sum() > 10, f"sphere not seen by the {side} eye at {pos}"
                v, u = np.nonzero(mask)
                errors.append([u.mean() - uv[0], v.mean() - uv[1]])
    errors = np.asarray(errors)
    assert len(errors) >= 12
    assert np.abs(errors).max() < 1.0, errors
    p.removeBody(ball, physicsClientId=client)


def test_projection_map_eq_5_1(kin):
    qt, qh, _ = random_joints(6, seed=8)
    x = np.random.default_rng(8).uniform([-0.4, -0.2, 0.0], [-0.1, 0.3, 0.3], (6, 3))
    c = t64(np.concatenate([x, qt, qh], axis=1))  # (B, 12)
    p_left = kin.projection_map(c, "left")  # (B, 2)
    torch.testing.assert_close(p_left, kin.project(t64(x[:, None]), t64(qt), t64(qh), "left")[:, 0])
    with pytest.raises(ValueError, match=r"\(B, 12\)"):
        kin.projection_map(c[:, :9], "right")


# --------------------------------------------------------------------------------------------- bad input


def test_bad_input(kin):
    z3, z6, z7 = (torch.zeros(2, n, dtype=torch.float64) for n in (3, 6, 7))
    with pytest.raises(ValueError, match=r"q_head must have shape \(B, 6\)"):
        kin.camera(z3, torch.zeros(2, 5, dtype=torch.float64), "left")
    with pytest.raises(ValueError, match="batch size"):
        kin.palm(z3, torch.zeros(3, 7, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        kin.palm(torch.zeros(3, dtype=torch.float64), z7)
    bad = z7.clone()
    bad[1, 2] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        kin.palm(z3, bad)
    with pytest.raises(ValueError, match="unknown camera side"):
        kin.camera(z3, z6, "center")
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        kin.project(torch.zeros(2, 3, dtype=torch.float64), z3, z6, "left")
    with pytest.raises(ValueError, match="non-finite"):
        kin.project(torch.full((2, 1, 3), float("nan"), dtype=torch.float64), z3, z6, "right")
    with pytest.raises(FileNotFoundError):
        ICubKinematics("/nonexistent/icub.urdf")
