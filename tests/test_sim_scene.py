"""Scene API: configs, iCub-sized coloured objects, validated placement, perturbation hook."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from hydra.utils import instantiate
from omegaconf import OmegaConf

from vmtorch.sim.hand import palm_ik
from vmtorch.sim.robot import ICub
from vmtorch.sim.scene import Scene, external_view

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture(scope="module")
def robot():
    r = ICub()
    yield r
    r.close()


@pytest.fixture()
def scene(robot):
    robot.reset_home()
    s = instantiate(OmegaConf.load(CONFIGS / "scene" / "obstacle.yaml"), robot=robot)
    yield s
    import pybullet as p

    for o in list(s.objects):
        s.remove_object(o)
    p.removeBody(s.table_id, physicsClientId=robot.client)
    p.removeBody(s.floor_id, physicsClientId=robot.client)


def _hsv(rgb):
    return cv2.cvtColor(np.uint8([[np.round(np.asarray(rgb[:3]) * 255)]]), cv2.COLOR_RGB2HSV)[0, 0].astype(float)


@pytest.mark.parametrize("name", ["reach", "obstacle", "babbling"])
def test_scene_configs_build_and_objects_rest(name):
    with ICub() as r:
        s = instantiate(OmegaConf.load(CONFIGS / "scene" / f"{name}.yaml"), robot=r)
        assert s.objects
        start = {k: s.object_position(k) for k in s.objects}
        for k, o in s.objects.items():
            if o.mass_kg > 0:  # stands on the table top
                assert start[k][2] - o.half_height == pytest.approx(s.table_top_z, abs=1e-9)
            assert start[k][0] < -0.1  # in front of the robot (x < 0)
        s.step(120)
        for k in s.objects:
            np.testing.assert_allclose(s.object_position(k), start[k], atol=2e-3)


def test_object_colours_are_segmentable(robot, scene):
    """Saturated, distinct hues for the objects; robot and table are not saturated; an HSV threshold on the left
    eye's image finds exactly the target's pixels (checked against pybullet's segmentation mask)."""
    hues = {}
    for k, o in scene.objects.items():
        h, s_, v = _hsv(o.rgba)
        assert s_ > 200 and v > 150, k
        hues[k] = 2 * h  # degrees
    assert abs(hues["target"] - hues["obstacle"]) > 60
    assert _hsv(scene.table_rgba)[1] < 0.3 * 255
    import re

    for rgba in re.findall(r'<color rgba="([^"]+)"', robot.urdf_path.read_text()):
        assert _hsv([float(x) for x in rgba.split()])[1] <= 0.16 * 255 + 1
    # look at the target with the arm in view
    robot.reset_joints("head", np.radians([-25, 0, 10, -10, 0, 10]))
    robot.reset_joints("arm", np.radians([-40, 30, 20, 70, 0, 0, 0]))
    out = robot.render("left", with_seg=True)
    hsv = cv2.cvtColor(out.rgb, cv2.COLOR_RGB2HSV)
    red = ((hsv[..., 0] < 8) | (hsv[..., 0] > 172)) & (hsv[..., 1] > 150) & (hsv[..., 2] > 60)
    target = (out.seg & ((1 << 24) - 1)) == scene.objects["target"].body_id
    assert target.sum() > 50, "the target is not in view"
    assert (red & ~target).sum() == 0  # nothing but the target is red
    assert (red & target).sum() > 0.9 * target.sum()


def test_placement_is_validated(robot, scene):
    with pytest.raises(ValueError, match="outside the table"):
        scene.add_object("cup", "cylinder", [0.02, 0.08], [-0.7, 0.0], [1, 1, 0])
    with pytest.raises(ValueError, match="outside the table"):
        scene.add_object("cup", "cylinder", [0.02, 0.08], [-0.2, 0.39], [1, 1, 0])  # footprint over the edge
    with pytest.raises(ValueError, match="inside the robot"):
        scene.add_object("ball2", "sphere", [0.03], [-0.03, 0.0, 0.2], [1, 1, 0], mass_kg=0.0)  # in the chest
    with pytest.raises(ValueError, match="intersects or is under the table"):
        scene.add_object("cup", "cylinder", [0.02, 0.08], [-0.3, 0.0, -0.05], [1, 1, 0])
    with pytest.raises(ValueError, match="already exists"):
        scene.add_object("target", "sphere", [0.02], [-0.3, 0.0], [1, 1, 0])
    with pytest.raises(ValueError, match="unknown shape"):
        scene.add_object("cup", "cone", [0.02, 0.08], [-0.3, 0.0], [1, 1, 0])
    with pytest.raises(ValueError, match="finite"):
        scene.add_object("cup", "sphere", [0.02], [-0.3, np.nan], [1, 1, 0])
    assert "cup" not in scene.objects and "ball2" not in scene.objects
    before = scene.object_position("target")
    with pytest.raises(ValueError, match="outside the table"):
        scene.move_object("target", [-0.9, 0.0])
    np.testing.assert_allclose(scene.object_position("target"), before)  # a failed move leaves it in place
    new = scene.move_object("target", [-0.35, -0.1])
    np.testing.assert_allclose(scene.object_position("target"), new)
    assert new[2] == pytest.approx(scene.table_top_z + 0.05)
    # a static (mass 0) ball may float anywhere outside the robot and the table
    scene.add_object("ball", "sphere", [0.02], [-0.25, 0.3, 0.15], [0, 0, 1], mass_kg=0.0)
    scene.step(10)
    np.testing.assert_allclose(scene.object_position("ball"), [-0.25, 0.3, 0.15], atol=1e-9)
    with pytest.raises(ValueError, match="unknown object"):
        scene.object_position("cup")


def test_table_overlapping_robot_raises(robot):
    with pytest.raises(ValueError, match="overlaps the robot"):
        Scene(robot, table={"center_xy": [-0.1, 0.0], "top_z": 0.0})


def test_an_object_knocked_off_the_table_lands_on_the_floor(robot, scene):
    import pybullet as p

    c = robot.client
    body = scene.objects["target"].body_id
    p.resetBasePositionAndOrientation(body, [-0.9, 0.1, 0.2], [0, 0, 0, 1], physicsClientId=c)  # beyond the table
    for _ in range(1500):  # 6.25 s at 240 Hz
        p.stepSimulation(physicsClientId=c)
    z = p.getBasePositionAndOrientation(body, physicsClientId=c)[0][2]
    assert scene.floor_z == -0.6 and scene.floor_z - 0.01 < z < scene.floor_z + 0.11  # resting on it, any pose
    with pytest.raises(ValueError, match="below the table"):
        Scene(robot, floor_z=-0.06)
    with pytest.raises(ValueError, match="sink to the floor"):
        scene.set_table_height(-0.58)


def test_perturbation_moves_object_when_palm_is_near(robot, scene):
    target = scene.object_position("target")
    new = np.array([-0.38, -0.05])
    scene.add_perturbation("target", 0.08, new)
    with pytest.raises(ValueError, match="outside the table"):
        scene.add_perturbation("target", 0.08, [-0.9, 0.0])
    robot.reset_joints("arm", np.radians([0, 20, 0, 30, 0, 0, 0]))  # palm far away
    assert scene.step(5) == []
    np.testing.assert_allclose(scene.object_position("target"), target, atol=1e-3)
    # bring the palm 12 cm, then 6 cm, from the target (kinematically) and step
    for d, fires in ((0.12, False), (0.06, True)):
        ik = palm_ik(robot, target + np.array([0.0, d, 0.03]), q0=np.radians([-30, 30, 0, 60, 0, 0, 0]))
        assert ik.success
        robot.reset_joints("arm", ik.q_arm)
        assert scene.step(1) == (["target"] if fires else [])
    np.testing.assert_allclose(scene.object_position("target")[:2], new, atol=1e-6)
    assert scene.perturbations[0].fired and scene.step(1) == []  # fires once


def test_a_jump_towards_the_hand_falls_back_to_an_alternative(robot, scene):
    target = scene.object_position("target")
    ik = palm_ik(robot, target + np.array([0.0, 0.10, 0.03]), q0=np.radians([-30, 30, 0, 60, 0, 0, 0]))
    assert ik.success
    robot.reset_joints("arm", ik.q_arm)  # palm 10 cm to the side of the glass, fingers towards it
    before = scene.robot_distance("target")
    towards, away = target[:2] + [0.0, 0.04], target[:2] + [-0.03, -0.09]
    with pytest.raises(ValueError, match="clearance_m"):
        scene.add_perturbation("target", 0.2, towards, clearance_m=-1.0)
    pert = scene.add_perturbation("target", 0.2, towards, alternatives=[towards, away], clearance_m="pre_jump")
    assert scene.step(1) == ["target"]
    assert pert.alternative_used == 2 and pert.clear  # the first two would bring the glass closer to the fingers
    np.testing.assert_allclose(scene.object_position("target")[:2], away, atol=1e-6)
    np.testing.assert_allclose(pert.new_position[:2], away, atol=1e-6)
    assert scene.robot_distance("target") >= before
    scene.move_object("target", target[:2])
    scene.perturbations.clear()
    pert = scene.add_perturbation("target", 0.2, towards, clearance_m=1.0)  # nothing keeps 1 m: the jump as drawn
    scene.step(1)
    assert pert.alternative_used == 0 and not pert.clear
    np.testing.assert_allclose(scene.object_position("target")[:2], towards, atol=1e-6)


def test_external_view_shows_scene(robot, scene):
    img = external_view(robot.client, 160, 120)
    assert img.shape == (120, 160, 3)
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    assert ((hsv[..., 1] > 200) & ((hsv[..., 0] < 8) | (hsv[..., 0] > 172))).sum() > 5  # the red glass is in it


def test_palm_ik_restores_an_arm_held_past_its_limit_by_position_control(robot):
    """Position control under gravity holds a joint at its limit a few mrad past it (measured: shoulder pitch
    +4e-3 rad); palm_ik's restore of those measured joints used to raise in reset_joints. Now it solves, and the
    arm is put back at the nearest posture inside the limits."""
    import pybullet as p

    from vmtorch.sim import joints as J

    lo, hi = J.limits("arm")
    q = np.radians([-30.0, 30.0, 0.0, 60.0, 0.0, 0.0, 0.0])
    q[3] = hi[3]  # elbow at its limit
    robot.reset_joints("arm", q)
    i = robot.joint_index(J.URDF_JOINTS["arm"][3])
    p.resetJointState(robot.id, i, hi[3] + 4e-3, 0.0, physicsClientId=robot.client)  # past it, as measured
    assert robot.joints("arm")[3] > hi[3] + 3e-3
    ik = palm_ik(robot, robot.palm_pose()[0] + np.array([0.0, 0.02, 0.0]), q0=q)
    assert ik.success
    np.testing.assert_allclose(robot.joints("arm"), q, atol=1e-9)
