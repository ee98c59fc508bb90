"""The CDS controller (vmtorch.control): gaze/arm IK against pybullet, one closed-loop physics grasp-and-lift,
vision drop-outs, and the 'unreachable' / 'not visible' outcomes (the robot does not move)."""

from pathlib import Path

import numpy as np
import pytest
from hydra.utils import instantiate
from omegaconf import OmegaConf

from vmtorch.control import CDSController
from vmtorch.data.demos import HAND_REST, grasp_frame
from vmtorch.models.cds import load_cds
from vmtorch.sim.hand import side_grasp_rotation
from vmtorch.sim.robot import ICub

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
CKPT = Path(__file__).resolve().parents[1] / "checkpoints" / "cds.pt"


@pytest.fixture(scope="module")
def world():
    robot = ICub()
    robot.reset_joints("torso", np.radians([15.0, 0.0, 0.0]))
    scene = instantiate(OmegaConf.load(CONFIGS / "scene" / "reach.yaml"), robot=robot)
    vision = OmegaConf.to_container(OmegaConf.load(CONFIGS / "vision" / "full_image.yaml"))
    ctl = CDSController(robot, scene, load_cds(CKPT), vision)
    yield robot, scene, ctl
    robot.close()


def _start(robot, scene, ctl, xy, gaze_offset=(0.06, -0.05, 0.0)):
    robot.reset_home()
    robot.reset_joints("torso", ctl.q_torso)
    scene.perturbations.clear()
    c = scene.move_object("target", xy)
    g, R = grasp_frame(c, 0.0)
    ik = ctl.arm.solve(g + np.array([0.04, 0.09, 0.035]), R, ctl.q_torso, ctl.arm.q_rest, max_iter=200)
    robot.reset_joints("arm", ik.q_arm)
    robot.reset_joints("hand", HAND_REST)
    gz = ctl.gaze.solve(c + np.asarray(gaze_offset), ctl.q_torso, np.radians([-25.0, 0, 0, -15.0, 0, 12.0]), max_iter=30)
    robot.reset_joints("head", gz.q_head)
    return c


def test_ik_solvers_agree_with_pybullet(world):
    robot, _, ctl = world
    R = side_grasp_rotation()
    target = np.array([-0.29, 0.11, 0.02])
    res = ctl.arm.solve(target, R, ctl.q_torso, ctl.arm.q_rest, max_iter=200)
    assert res.success
    robot.reset_joints("arm", res.q_arm)
    np.testing.assert_allclose(robot.palm_pose()[0], target, atol=1.5e-3)
    point = np.array([-0.3, 0.08, 0.0])
    g = ctl.gaze.solve(point, ctl.q_torso, robot.joints("head"), max_iter=30)
    assert g.success
    robot.reset_joints("head", g.q_head)
    from vmtorch.sim.camera import project_np

    for side in ("left", "right"):
        uv, _, _ = project_np(point[None], robot.camera_pose(side), robot.intrinsics[side])
        np.testing.assert_allclose(uv[0], [160.0, 120.0], atol=0.6)


def test_closed_loop_grasps_and_lifts_the_glass(world):
    robot, scene, ctl = world
    c = _start(robot, scene, ctl, (-0.285, 0.095))
    r = ctl.run_trial()
    assert r.outcome == "success", r.outcome
    assert r.lift_m >= 0.05 and r.time_to_grasp_s < 4.0
    e, a = np.linalg.norm(r.log["xi_e"], axis=1), np.linalg.norm(r.log["xi_a"], axis=1)
    # the gaze leads: the retinal error is down to 10 % of its start before the palm distance is
    assert np.argmax(e <= 0.1 * e[0]) < np.argmax(a <= 0.1 * a[0])
    # the stereo estimate of the target is within 2 cm of the truth (the centroid of the visible blob is biased up)
    assert np.linalg.norm(r.log["target_est"][-1] - c) < 0.02


@pytest.mark.slow
def test_vision_dropouts_keep_the_last_estimate(world):
    robot, scene, ctl = world
    _start(robot, scene, ctl, (-0.30, 0.07))
    drop = list(range(3, 12))
    r = ctl.run_trial(dropout_cycles=drop)
    assert not r.log["vision_ok"][drop].any()
    np.testing.assert_array_equal(r.log["target_est"][3], r.log["target_est"][11])
    assert r.outcome == "success", r.outcome


def test_unreachable_and_not_visible_targets_do_not_move_the_robot(world):
    robot, scene, ctl = world
    _start(robot, scene, ctl, (-0.285, 0.095))
    c = scene.move_object("target", (-0.5, 0.32))  # on the far right of the table: beyond the arm
    gz = ctl.gaze.solve(c, ctl.q_torso, robot.joints("head"), max_iter=30)
    robot.reset_joints("head", gz.q_head)
    q0 = robot.joints("arm")
    r = ctl.run_trial()
    assert r.outcome == "unreachable" and not r.success
    np.testing.assert_allclose(robot.joints("arm"), q0, atol=1e-6)
    _start(robot, scene, ctl, (-0.285, 0.095))
    robot.reset_joints("head", np.radians([10.0, 0.0, 40.0, 20.0, 25.0, 5.0]))  # looking up and away
    q0 = robot.joints("arm")
    r = ctl.run_trial()
    assert r.outcome == "not_visible"
    np.testing.assert_allclose(robot.joints("arm"), q0, atol=1e-6)
