"""The mirrored left arm (vmtorch.sim.urdf left_arm) and the mirrored world (vmtorch.sim.mirror).

The independent reference is the right arm itself: pybullet's forward kinematics of the right arm, mirrored by
hand (``M T M``), and a robot built without the left arm, whose right arm the mirrored world must reproduce.
"""

import numpy as np
import pytest

from vmtorch.sim import joints as J

M4 = np.diag([1.0, -1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def robots():
    from vmtorch.sim.robot import ICub

    both, right = ICub(urdf_cfg={"left_arm": True}), ICub()
    yield both, right
    both.close()
    right.close()


def _random(rng, group, scale=1.0):
    lo, hi = J.limits(group)
    mid = 0.5 * (lo + hi)
    return mid + scale * (rng.uniform(lo, hi) - mid)


def test_left_arm_is_the_mirror_image_of_the_right(robots):
    """Same arm joints, torso (pitch, -roll, -yaw): every left link is M T M of its right link (1e-6)."""
    both, _ = robots
    rng = np.random.default_rng(0)
    names = ["r_upper_arm", "r_forearm", "r_hand", "r_palm", "r_index_3", "r_thumb_3"]
    for _ in range(8):
        q, t, h = _random(rng, "arm"), _random(rng, "torso", 0.5), _random(rng, "hand")
        both.reset_joints("torso", t)
        both.reset_joints("arm", q)
        both.reset_joints("hand", h)
        right = {n: both.link_pose(n) for n in names}
        both.reset_joints("torso", t * np.array([1.0, -1.0, -1.0]))
        both.reset_joints("arm", q, side="left")
        both.reset_joints("hand", h, side="left")
        for n in names:
            np.testing.assert_allclose(both.link_pose("l_" + n[2:]), M4 @ right[n] @ M4, atol=1e-6, err_msg=n)
        np.testing.assert_allclose(both.joints("arm", side="left"), q, atol=1e-9)
        np.testing.assert_allclose(both.joints("hand", side="left"), h, atol=1e-6)


def test_mirrored_robot_reproduces_the_right_arm_robot(robots):
    """The mirrored world's palm and cameras equal those of a robot without a left arm at the same joints."""
    from vmtorch.sim.mirror import MirroredRobot

    both, right = robots
    m = MirroredRobot(both)
    rng = np.random.default_rng(1)
    for _ in range(8):
        t, h, q = _random(rng, "torso", 0.5), _random(rng, "head", 0.5), _random(rng, "arm")
        for r in (m, right):
            r.reset_joints("torso", t)
            r.reset_joints("head", h)
            r.reset_joints("arm", q)
        np.testing.assert_allclose(m.joints("torso"), t, atol=1e-9)
        np.testing.assert_allclose(m.joints("head"), h, atol=1e-9)
        np.testing.assert_allclose(m.palm_pose()[0], right.palm_pose()[0], atol=1e-6)
        R_m = m.link_pose("r_palm")[:3, :3]
        np.testing.assert_allclose(R_m, right.link_pose("r_palm")[:3, :3], atol=1e-6)
        for s in ("left", "right"):
            np.testing.assert_allclose(m.camera_pose(s), right.camera_pose(s), atol=1e-6)
    assert m.intrinsics["right"].cx == both.intrinsics["left"].width - 1 - both.intrinsics["left"].cx


def test_mirrored_images_are_the_other_eye_flipped_and_project_consistently(robots):
    """A red sphere: the mirrored right image is the real left image flipped, and its centroid lies where the
    mirrored camera projects the mirrored sphere (within 0.5 px, as for the real camera)."""
    import pybullet as p

    from vmtorch.sim.camera import project_np
    from vmtorch.sim.mirror import MirroredRobot, mirror_point

    both, _ = robots
    both.reset_joints("torso", np.radians([15.0, 0.0, 0.0]))
    both.reset_joints("head", np.radians([-25.0, 0.0, 0.0, -15.0, 5.0, 12.0]))
    both.reset_joints("arm", np.radians([-10.0, 20.0, 0.0, 20.0, 0.0, 0.0, 0.0]))
    c = np.array([-0.35, 0.09, 0.02])
    vis = p.createVisualShape(p.GEOM_SPHERE, radius=0.015, rgbaColor=[1, 0, 0, 1], physicsClientId=both.client)
    body = p.createMultiBody(0, -1, vis, basePosition=c.tolist(), physicsClientId=both.client)
    try:
        m = MirroredRobot(both)
        for s, other in (("right", "left"), ("left", "right")):
            img, real = m.render(s), both.render(other)
            np.testing.assert_array_equal(img, real[:, ::-1])
            red = (img[..., 0] > 150) & (img[..., 1] < 60) & (img[..., 2] < 60)
            assert red.sum() > 20
            v, u = np.nonzero(red)
            uv = project_np(mirror_point(c)[None], m.camera_pose(s), m.intrinsics[s])[0][0]
            np.testing.assert_allclose([u.mean(), v.mean()], uv, atol=0.5)
    finally:
        p.removeBody(body, physicsClientId=both.client)


def test_mirror_maps_and_clear_errors(robots):
    from vmtorch.sim.mirror import MirroredRobot, mirror_head, mirror_torso, swap_side_name

    both, right = robots
    q = np.radians([10.0, -5.0, 20.0])
    np.testing.assert_allclose(mirror_torso(mirror_torso(q)), q)
    np.testing.assert_allclose(mirror_torso(q), np.radians([10.0, 5.0, -20.0]))
    h = np.radians([-20.0, 3.0, 10.0, -5.0, 7.0, 12.0])
    np.testing.assert_allclose(mirror_head(h), np.radians([-20.0, -3.0, -10.0, -5.0, -7.0, 12.0]))
    assert swap_side_name("r_hand") == "l_hand" and swap_side_name("l_palm") == "r_palm"
    assert swap_side_name("chest") == "chest"
    with pytest.raises(ValueError, match="left arm"):
        MirroredRobot(right)
    with pytest.raises(ValueError, match="no left arm"):
        right.joints("arm", side="left")
    with pytest.raises(ValueError, match="has no side"):
        both.joints("torso", side="left")
    with pytest.raises(ValueError, match="side must be"):
        both.set_targets("arm", np.zeros(7), side="middle")
    with pytest.raises(ValueError, match="torso joints"):
        mirror_torso([1.0, 2.0])


def test_perturbation_follows_the_configured_palm(robots):
    """Scene.palm_side: a trigger measured from the left palm fires when the LEFT palm comes close."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from vmtorch.utils.paths import CONFIGS

    both, _ = robots
    both.reset_home()
    both.reset_joints("torso", np.radians([15.0, 0.0, 0.0]))
    scene = instantiate(OmegaConf.load(CONFIGS / "scene" / "obstacle.yaml"), robot=both)  # the last test
    lp = both.palm_pose(side="left")[0]
    scene.move_object("obstacle", [-0.30, 0.20])  # far from the left palm (home, beside the body)
    d_left = float(np.hypot(*(lp[:2] - scene.object_position("obstacle")[:2])))
    d_right = float(np.hypot(*(both.palm_pose()[0][:2] - scene.object_position("obstacle")[:2])))
    assert d_right < d_left
    trig = 0.5 * (d_left + d_right)  # the right palm is within it, the left palm is not
    scene.add_perturbation("obstacle", trig, [-0.36, 0.22], trigger="horizontal")
    scene.palm_side = "left"
    scene.step(2)
    assert not scene.perturbations[0].fired
    scene.palm_side = "right"
    scene.step(1)
    assert scene.perturbations[0].fired
