"""The simulated iCub: joint groups and limits, the generated URDF (pybullet + pytorch-kinematics), frames.

References: ``../shared/icub-facts.md`` (iKin eye chain, limits, coupling law) and ``docs/conventions.md``.
"""

import numpy as np
import pybullet as p
import pytest
import torch

from vmtorch.sim import joints as J
from vmtorch.sim.urdf import build_icub_urdf, ikin_eye_frames


# ------------------------------------------------------------------------------------------------ joints
def test_groups_follow_conventions():
    assert len(J.GROUPS["torso"]) == 3 and len(J.GROUPS["head"]) == 6
    assert len(J.GROUPS["arm"]) == 7 and len(J.GROUPS["hand"]) == 9
    assert J.GROUPS["proj"] == J.GROUPS["torso"] + J.GROUPS["head"]
    assert J.GROUPS["head"][3:] == ("eyes_tilt", "eyes_version", "eyes_vergence")
    for g in J.GROUPS:
        lo, hi = J.limits(g)
        assert lo.shape == hi.shape == (len(J.GROUPS[g]),) and np.all(lo < hi)


def test_limits_are_real_robot_radians():
    lo, hi = J.limits("head")
    np.testing.assert_allclose(np.degrees(lo), [-30, -20, -45, -30, -30, 0])
    np.testing.assert_allclose(np.degrees(hi), [22, 20, 45, 30, 30, 45])
    lo, hi = J.limits("arm")
    np.testing.assert_allclose(np.degrees(lo), [-95.5, 0, -32, 15, -60, -70, -15])
    np.testing.assert_allclose(np.degrees(hi), [8, 160, 80, 106, 60, 25, 35])
    lo, hi = J.limits("hand")
    np.testing.assert_allclose(np.degrees(hi)[-1], 270)


def test_check_in_limits_names_joint_and_range():
    q = np.radians([0, 30, 0, 50, 0, 0, 0])  # elbow 50 deg ok, shoulder_roll 30 ok
    np.testing.assert_allclose(J.check_in_limits("arm", q), q)
    q_bad = q.copy()
    q_bad[3] = np.radians(120)
    with pytest.raises(ValueError, match=r"elbow.*outside its range.*\[15, 106\] deg"):
        J.check_in_limits("arm", q_bad)
    with pytest.raises(ValueError, match="shape"):
        J.check_in_limits("arm", q[:6])
    q_nan = q.copy()
    q_nan[5] = np.nan
    with pytest.raises(ValueError, match="wrist_pitch is not finite"):
        J.check_in_limits("arm", q_nan)
    with pytest.raises(ValueError, match="unknown joint group"):
        J.limits("legs")


def test_eye_pans_and_inverse():
    lp, rp = J.eye_pans(0.1, 0.3)
    assert lp == pytest.approx(0.25) and rp == pytest.approx(-0.05)
    v, g = J.eye_motors(lp, rp)
    assert v == pytest.approx(0.1) and g == pytest.approx(0.3)


def test_hand_coupling_law_numpy_and_torch():
    m = np.radians([10, 45, 30, 100, 20, 80, 40, 60, 210])
    f = dict(zip(J.FINGER_JOINTS, np.degrees(J.hand_coupling(m))))
    assert f["r_thumb_0"] == pytest.approx(45) and f["r_thumb_1"] == pytest.approx(30)
    assert f["r_thumb_2"] == f["r_thumb_3"] == pytest.approx(50)
    assert f["r_index_0"] == pytest.approx(-(20 - 10 / 3)) and f["r_ring_0"] == f["r_little_0"] == pytest.approx(20 - 10 / 3)
    assert f["r_index_1"] == pytest.approx(20) and f["r_index_3"] == pytest.approx(40)
    assert f["r_middle_1"] == pytest.approx(40) and f["r_middle_2"] == pytest.approx(30)
    assert f["r_ring_1"] == f["r_little_3"] == pytest.approx(70)
    mt = torch.tensor(np.stack([m, m * 0.5]), requires_grad=True)  # (2, 9)
    ft = J.hand_coupling(mt)  # (2, 19)
    assert ft.shape == (2, 19)
    np.testing.assert_allclose(ft[0].detach().numpy(), J.hand_coupling(m))
    ft.sum().backward()
    assert torch.isfinite(mt.grad).all()
    # every motor configuration within the motor limits maps inside the finger joint limits
    lo, hi = J.limits("hand")
    flo, fhi = J.finger_limits()
    M = np.random.default_rng(0).uniform(lo, hi, size=(500, 9))
    F = J.hand_coupling(M)
    assert np.all(F >= flo - 1e-12) and np.all(F <= fhi + 1e-12)


# ------------------------------------------------------------------------------------------------ URDF
@pytest.fixture(scope="module")
def urdf_path():
    return build_icub_urdf()


@pytest.fixture(scope="module")
def bullet(urdf_path):
    cid = p.connect(p.DIRECT)
    rid = p.loadURDF(str(urdf_path), useFixedBase=True, physicsClientId=cid)
    joints = {p.getJointInfo(rid, i, physicsClientId=cid)[1].decode(): i for i in range(p.getNumJoints(rid, physicsClientId=cid))}
    links = {p.getJointInfo(rid, i, physicsClientId=cid)[12].decode(): i for i in range(p.getNumJoints(rid, physicsClientId=cid))}
    yield cid, rid, joints, links
    p.disconnect(cid)


def _pose(bullet, link):
    cid, rid, _, links = bullet
    s = p.getLinkState(rid, links[link], computeForwardKinematics=True, physicsClientId=cid)
    T = np.eye(4)
    T[:3, :3] = np.array(p.getMatrixFromQuaternion(s[5])).reshape(3, 3)
    T[:3, 3] = s[4]
    return T


def _set(bullet, values: dict):
    cid, rid, joints, _ = bullet
    for name in joints:
        p.resetJointState(rid, joints[name], values.get(name, 0.0), physicsClientId=cid)


def test_urdf_cached_and_has_added_parts(urdf_path):
    assert build_icub_urdf() == urdf_path  # same inputs -> same cached file
    text = urdf_path.read_text()
    assert "package://" not in text
    for name in ("eyes_tilt", "l_eye_pan", "r_eye_pan", "l_eye_camera", "r_eye_camera", "r_palm", *J.FINGER_JOINTS):
        assert f'name="{name}"' in text
    for gone in ("l_shoulder_pitch", "r_hip_pitch", "l_knee", "skin", "<gazebo", "<sensor"):
        assert gone not in text


def test_urdf_loads_in_pybullet_and_pytorch_kinematics(urdf_path, bullet):
    import pytorch_kinematics as pk

    chain = pk.build_chain_from_urdf(urdf_path.read_text())
    names = set(chain.get_joint_parameter_names())
    movable = {n for n in J.URDF_JOINTS["torso"] + J.URDF_JOINTS["arm"] + J.URDF_JOINTS["head"] if n}
    assert movable | set(J.EYE_PAN_JOINTS) | set(J.FINGER_JOINTS) == names
    _, _, joints, _ = bullet
    assert names <= set(joints)


def test_root_frame_convention_front_is_minus_x(bullet):
    """iKin/URDF root frame: x backward, y to the robot's right, z up (docs/conventions.md)."""
    _set(bullet, {})
    eyes = {s: _pose(bullet, f"{s}_eye_camera") for s in "lr"}
    # eyes at the iKin positions (icub-facts.md): (-0.056, +-0.034, 0.347); left eye on -y
    np.testing.assert_allclose(eyes["l"][:3, 3], [-0.0564, -0.034, 0.3468], atol=1e-3)
    np.testing.assert_allclose(eyes["r"][:3, 3], [-0.0564, 0.034, 0.3468], atol=1e-3)
    assert np.linalg.norm(eyes["l"][:3, 3] - eyes["r"][:3, 3]) == pytest.approx(0.068, abs=1e-6)
    # optical frame: z forward (-x), x image right (+y, the robot's right), y image down (-z)
    for T in eyes.values():
        np.testing.assert_allclose(T[:3, :3], [[0, 0, -1], [1, 0, 0], [0, -1, 0]], atol=1e-6)
    # the right arm raised forward (shoulder pitch -90 deg) puts the palm in front (x < 0), on the right (y > 0)
    # of the shoulder line, and at about shoulder height
    _set(bullet, {"r_shoulder_pitch": -np.pi / 2, "r_shoulder_roll": np.radians(20), "r_elbow": np.radians(15)})
    palm = _pose(bullet, "r_palm")[:3, 3]
    assert palm[0] < -0.25 and palm[1] > 0.0 and 0.1 < palm[2] < 0.3


def test_eye_chain_matches_ikin(bullet):
    """Camera frames vs. the iKin iCubEye chain over random torso/neck/eye joints (within the limits).

    Orientation agrees exactly (same joint axes); positions within 6 mm because the v2.5 neck of the
    icub-models URDF differs from iKin's v2 DH neck by a few millimetres (measured max 4.9 mm).
    """
    _, _, joints, _ = bullet
    lo, hi = J.limits("proj")
    rng = np.random.default_rng(0)
    for _ in range(40):
        q = rng.uniform(lo, hi)  # (9,) torso 3, neck 3, tilt, version, vergence
        lpan, rpan = J.eye_pans(q[7], q[8])
        values = dict(zip(J.URDF_JOINTS["proj"][:7], q[:7]))
        values.update(l_eye_pan=lpan, r_eye_pan=rpan)
        _set(bullet, values)
        for side, pan in (("left", lpan), ("right", rpan)):
            T_ref = ikin_eye_frames(np.r_[q[:7], pan], side)[-1]
            T = _pose(bullet, f"{side[0]}_eye_camera")
            assert np.linalg.norm(T[:3, 3] - T_ref[:3, 3]) < 6e-3
            np.testing.assert_allclose(T[:3, :3], T_ref[:3, :3], atol=1e-5)


def test_tilt_up_and_vergence_converges(bullet):
    _set(bullet, {"eyes_tilt": np.radians(20)})
    z = _pose(bullet, "r_eye_camera")[:3, 2]
    assert z[2] == pytest.approx(np.sin(np.radians(20)), abs=1e-6)  # positive tilt looks up
    lpan, rpan = J.eye_pans(0.0, np.radians(20))
    _set(bullet, {"l_eye_pan": lpan, "r_eye_pan": rpan})
    Tl, Tr = _pose(bullet, "l_eye_camera"), _pose(bullet, "r_eye_camera")
    # the optical axes meet in front of the robot on the mid-plane y = 0
    A = np.stack([Tl[:3, 2], -Tr[:3, 2]], 1)
    s, t = np.linalg.lstsq(A, Tr[:3, 3] - Tl[:3, 3], rcond=None)[0]
    meet = Tl[:3, 3] + s * Tl[:3, 2]
    assert s > 0 and t > 0 and meet[0] < -0.1 and abs(meet[1]) < 1e-6
    np.testing.assert_allclose(meet, Tr[:3, 3] + t * Tr[:3, 2], atol=1e-9)


# ------------------------------------------------------------------------------------------------ ICub
from pathlib import Path  # noqa: E402

from vmtorch.sim.robot import ICub  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture(scope="module")
def robot():
    r = ICub()
    yield r
    r.close()


def test_robot_config_instantiates():
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(CONFIGS / "robot" / "icub.yaml")
    with instantiate(cfg) as r:
        assert r.timestep_s == pytest.approx(1 / 240)
        assert r.max_velocity["arm"] == cfg.max_velocity_rad_s.arm


def test_reset_and_read_back_every_group(robot):
    rng = np.random.default_rng(1)
    for g in ("torso", "head", "arm", "hand", "proj"):
        lo, hi = J.limits(g)
        q = rng.uniform(lo, hi)
        robot.reset_joints(g, q)
        np.testing.assert_allclose(robot.joints(g), q, atol=1e-9)
    # the eye motors act on the physical pans
    robot.reset_joints("head", np.radians([0, 0, 0, 0, 10, 20]))
    lp, rp = robot.urdf_joint_positions(J.EYE_PAN_JOINTS)
    assert np.degrees(lp) == pytest.approx(20) and np.degrees(rp) == pytest.approx(0)
    # the hand motors act through the coupling law
    m = np.radians([40, 50, 20, 120, 30, 90, 45, 60, 150])
    robot.reset_joints("hand", m)
    np.testing.assert_allclose(robot.finger_joints(), J.hand_coupling(m), atol=1e-9)


def test_link_pose_is_link_frame_and_matches_pytorch_kinematics(robot):
    import pytorch_kinematics as pk

    chain = pk.build_chain_from_urdf(robot.urdf_path.read_text()).to(dtype=torch.float64)
    names = chain.get_joint_parameter_names()
    rng = np.random.default_rng(2)
    for _ in range(3):
        for g in ("torso", "head", "arm", "hand"):
            robot.reset_joints(g, rng.uniform(*J.limits(g)))
        q = torch.tensor([v for v in robot.urdf_joint_positions(names)], dtype=torch.float64)
        fk = chain.forward_kinematics(q[None])
        for link in ("r_palm", "l_eye_camera", "r_eye_camera", "r_little_3", "r_hand"):
            T = fk[link].get_matrix()[0].numpy()
            np.testing.assert_allclose(robot.link_pose(link), T, atol=1e-5)
    pos, quat = robot.palm_pose()
    np.testing.assert_allclose(pos, robot.link_pose("r_palm")[:3, 3])
    R = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    np.testing.assert_allclose(R, robot.link_pose("r_palm")[:3, :3], atol=1e-6)
    # the base: link frame at the world origin (pybullet's base pose is the root_link's centre-of-mass frame)
    np.testing.assert_allclose(robot.link_pose("root_link"), np.eye(4), atol=1e-12)
    # the r_hand link's centre of mass is offset from its frame: link_pose must not return the COM frame
    com = p.getLinkState(robot.id, robot.link_index("r_hand"), computeForwardKinematics=True, physicsClientId=robot.client)[0]
    assert np.linalg.norm(np.asarray(com) - robot.link_pose("r_hand")[:3, 3]) > 0.01


def test_position_control_reaches_targets_within_speed_limit(robot):
    robot.reset_joints("arm", np.radians([-20, 20, 0, 40, 0, 0, 0]))
    q = np.radians([-60, 40, 20, 80, 10, -20, 10])
    robot.set_targets("arm", q)
    prev, vmax = robot.joints("arm"), 0.0
    for _ in range(600):
        robot.step()
        cur = robot.joints("arm")
        vmax = max(vmax, np.max(np.abs(cur - prev)) / robot.timestep_s)
        prev = cur
    np.testing.assert_allclose(robot.joints("arm"), q, atol=2e-3)
    assert vmax <= robot.max_velocity["arm"] * 1.05
    assert vmax > robot.max_velocity["arm"] * 0.5  # the limit is what shaped the motion
    robot.step(120)  # holds its posture against gravity
    np.testing.assert_allclose(robot.joints("arm"), q, atol=2e-3)


def test_bad_inputs_raise_naming_the_joint(robot):
    with pytest.raises(ValueError, match="shape"):
        robot.set_targets("arm", np.zeros(6))
    with pytest.raises(ValueError, match="eyes_vergence"):
        robot.reset_joints("head", np.radians([0, 0, 0, 0, 0, -5]))
    with pytest.raises(ValueError, match="thumb_distal is not finite"):
        robot.set_targets("hand", [0.3, 0.3, 0, np.nan, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="unknown joint group"):
        robot.joints("legs")
    with pytest.raises(ValueError, match="side"):
        robot.camera_pose("center")
    with pytest.raises(ValueError, match="unknown URDF link"):
        robot.link_pose("l_hand")
    with pytest.raises(ValueError, match="max_velocity_rad_s.arm"):
        ICub(max_velocity_rad_s={"arm": -1.0})


def test_independent_robots_in_separate_clients(robot):
    with ICub() as other:
        assert other.client != robot.client
        robot.reset_joints("torso", np.radians([10, 0, 0]))
        other.reset_joints("torso", np.radians([-10, 5, 0]))
        other.step(10)
        np.testing.assert_allclose(np.degrees(robot.joints("torso")), [10, 0, 0], atol=1e-6)
        np.testing.assert_allclose(np.degrees(other.joints("torso")), [-10, 5, 0], atol=0.05)


def test_render_and_camera_pose(robot):
    for g in ("torso", "head"):
        robot.reset_joints(g, np.clip(0.0, *J.limits(g)))
    T = robot.camera_pose("left")
    np.testing.assert_allclose(T[:3, 3], [-0.0564, -0.034, 0.3468], atol=1e-3)
    img = robot.render("left")
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8


def test_eyes_do_not_see_their_own_eyeball_or_head(robot):
    """At zero joints each camera sees no robot pixel (eyeball inside the 1 cm near plane, head shell culled)."""
    robot.reset_home()
    for side in ("left", "right"):
        out = robot.render(side, with_seg=True)
        own = (out.seg >= 0) & ((out.seg & ((1 << 24) - 1)) == robot.id)
        assert own.sum() == 0, f"{side} eye sees {own.sum()} robot pixels"


def test_per_eye_intrinsics_from_camera_config():
    from omegaconf import OmegaConf

    cam = OmegaConf.load(CONFIGS / "camera" / "icub_real.yaml")
    with ICub(intrinsics=cam) as r:
        assert r.intrinsics["left"].fx == pytest.approx(219.1) and r.intrinsics["right"].cx == pytest.approx(157.9)
    with ICub(intrinsics={"fx": 300.0, "fy": 300.0}) as r:  # one mapping: both eyes
        assert r.intrinsics["left"].fx == r.intrinsics["right"].fx == 300.0


def test_suite_robot_takes_the_physics_from_the_suites_robot_config(tmp_path):
    """The trial suites build the robot from ``suite.robot`` (configs/robot/<name>.yaml or a path): a changed hand
    friction reaches the finger links of the suite's world; bad names and files give clear errors."""
    from omegaconf import OmegaConf

    from vmtorch.experiments.evaluate import suite_robot
    from vmtorch.experiments.reach_eval import _world
    from vmtorch.utils.paths import CONFIGS

    cfg = OmegaConf.load(CONFIGS / "robot" / "icub.yaml")
    cfg.hand_friction = 2.75
    path = tmp_path / "rubber.yaml"
    OmegaConf.save(cfg, path)
    suite = {**OmegaConf.to_container(OmegaConf.load(CONFIGS / "suite" / "reach.yaml")), "robot": str(path)}
    robot, scene, _ = _world(suite)
    try:
        link = robot._link_index["r_index_3"]
        assert p.getDynamicsInfo(robot.id, link, physicsClientId=robot.client)[1] == pytest.approx(2.75)
    finally:
        robot.close()
    with suite_robot({}) as default:  # no key: configs/robot/icub.yaml
        link = default._link_index["r_index_3"]
        shipped = float(OmegaConf.load(CONFIGS / "robot" / "icub.yaml").hand_friction)
        assert p.getDynamicsInfo(default.id, link, physicsClientId=default.client)[1] == pytest.approx(shipped)
    with pytest.raises(FileNotFoundError, match="robot config 'nao'"):
        suite_robot({"robot": "nao"})
    bad = tmp_path / "bad.yaml"
    bad.write_text("_target_: vmtorch.sim.scene.Scene\n")
    with pytest.raises(ValueError, match="_target_"):
        suite_robot({"robot": str(bad)})
