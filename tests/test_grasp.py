"""The right hand grasps and lifts a glass-sized cylinder in pybullet physics (issue 2: "the hand lifts a glass").

Sequence: the glass of ``configs/scene/reach.yaml`` (iCub-sized wine glass: 4 cm diameter, 10 cm tall, 50 g)
stands on the table; the open hand approaches it from 4 cm to the robot's right along a straight line (palm IK
waypoints, position control), the thumb opposes, the 9 motors close to the power-grasp posture (coupling law),
the arm lifts the palm by 7 cm. The glass must rise by > 3 cm and stay in the hand during a 1 s hold.
"""

import numpy as np
import pybullet as p
import pytest
from hydra.utils import instantiate
from omegaconf import OmegaConf
from pathlib import Path

from vmtorch.sim.hand import hand_posture, palm_ik, side_grasp_rotation
from vmtorch.sim.robot import ICub

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
GLASS_IN_PALM = np.array([0.005, 0.0, 0.025])  # glass axis in the r_palm frame: 5 mm in front of the palm surface


def _linear_move(robot, start, end, R, q, n=6):
    """Palm along a straight line start -> end in ``n`` IK waypoints under position control."""
    for a in np.linspace(0.0, 1.0, n + 1)[1:]:
        ik = palm_ik(robot, start + (end - start) * a, R, q0=q)
        assert ik.success, f"IK failed at waypoint {a:.2f}: {ik.position_error_m:.4f} m"
        q = ik.q_arm
        robot.move_to("arm", q, tol=2e-3, max_steps=200)
    return q


def test_hand_grasps_and_lifts_glass():
    with ICub() as robot:
        scene = instantiate(OmegaConf.load(CONFIGS / "scene" / "reach.yaml"), robot=robot)
        glass = scene.objects["target"]
        c0 = scene.object_position("target")
        assert glass.shape == "cylinder" and glass.size == (0.02, 0.10) and glass.mass_kg > 0
        R = side_grasp_rotation()
        grasp = c0 - R @ GLASS_IN_PALM
        pre = grasp + np.array([0.0, 0.04, 0.0])  # 4 cm to the robot's right of the grasp pose

        ik = palm_ik(robot, pre, R, q0=np.radians([-30, 30, 0, 60, 0, 0, 0]), max_iter=600)
        assert ik.success
        robot.reset_joints("arm", ik.q_arm)
        robot.reset_joints("hand", hand_posture("open"))
        q = _linear_move(robot, robot.palm_pose()[0], grasp, R, ik.q_arm)
        np.testing.assert_allclose(scene.object_position("target"), c0, atol=2e-3)  # approach did not push it

        robot.move_to("hand", hand_posture("pre_grasp"), max_steps=240)  # thumb opposition
        robot.set_targets("hand", hand_posture("power_grasp"))
        scene.step(240)
        names = {i: n for n, i in robot._link_index.items()}
        touching = {names[pt[3]] for pt in p.getContactPoints(robot.id, glass.body_id, physicsClientId=robot.client)}
        digits = {n.split("_")[1] for n in touching if n != "r_hand"}  # thumb, index, middle, ring, little
        assert "r_hand" in touching and len(digits) >= 3, f"grasp contacts: {sorted(touching)}"
        # blocked by the glass, the fingers stop short of the commanded flexion (index distal motor)
        assert robot.joints("hand")[5] < hand_posture("power_grasp")[5] - 0.2

        _linear_move(robot, grasp, grasp + np.array([0.0, 0.0, 0.07]), R, q, n=5)
        scene.step(240)  # hold 1 s
        c1 = scene.object_position("target")
        palm = robot.palm_pose()[0]
        assert c1[2] - c0[2] > 0.03, f"glass rose only {c1[2] - c0[2]:.3f} m"
        assert np.linalg.norm(palm + R @ GLASS_IN_PALM - c1) < 0.03  # still where the hand holds it
        assert np.min([pt[8] for pt in p.getClosestPoints(glass.body_id, scene.table_id, 1.0,
                                                          physicsClientId=robot.client)]) > 0.02  # fmt: skip
        # still upright-ish (the glass did not slip to hang from the fingertips)
        _, quat = scene.object_pose("target")
        axis = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]
        assert abs(axis[2]) > np.cos(np.radians(30))


def test_open_hand_drops_nothing_and_fingers_follow_coupling():
    """Without an object the 9 motors reach their targets and the fingers follow the coupling law."""
    from vmtorch.sim import joints as J

    with ICub() as robot:
        m = hand_posture("power_grasp")
        steps = robot.move_to("hand", m, tol=2e-3, max_steps=600)
        assert steps < 600
        np.testing.assert_allclose(robot.finger_joints(), J.hand_coupling(m), atol=5e-3)
        with pytest.raises(ValueError, match="unknown hand posture"):
            hand_posture("fist")
