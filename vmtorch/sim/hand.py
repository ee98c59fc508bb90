"""Hand and arm utilities for the simulated iCub: hand postures (9 motors) and a palm-pose IK.

The IK is a tool (for tests, demos and scene set-up), not a controller of the thesis: damped least squares on
pybullet's geometric Jacobian of the ``r_palm`` frame, restricted to the 7 right-arm joints (torso, head and
fingers stay where they are), iterated with kinematic resets and kept inside the real-robot limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
from scipy.spatial.transform import Rotation

from vmtorch.sim import joints as J

__all__ = ["HAND_OPEN", "HAND_PRE_GRASP", "HAND_POWER_GRASP", "hand_posture", "PalmIKResult", "palm_ik", "side_grasp_rotation"]

# 9 motor postures in degrees (GROUPS["hand"] order: hand_finger, thumb_oppose, thumb_proximal, thumb_distal,
# index_proximal, index_distal, middle_proximal, middle_distal, pinky).
HAND_OPEN = (60.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # flat hand, fingers parallel, thumb in the palm plane
HAND_PRE_GRASP = (60.0, 90.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # thumb opposed (out of the palm), fingers open
HAND_POWER_GRASP = (60.0, 90.0, 50.0, 120.0, 90.0, 180.0, 90.0, 180.0, 270.0)  # every flexion at its limit


def hand_posture(name_or_deg) -> np.ndarray:
    """A hand posture as 9 motor angles in radians: ``"open"``, ``"pre_grasp"``, ``"power_grasp"`` or 9 degrees."""
    presets = {"open": HAND_OPEN, "pre_grasp": HAND_PRE_GRASP, "power_grasp": HAND_POWER_GRASP}
    if isinstance(name_or_deg, str):
        if name_or_deg not in presets:
            raise ValueError(f"unknown hand posture {name_or_deg!r}; expected one of {sorted(presets)}")
        name_or_deg = presets[name_or_deg]
    return J.check_in_limits("hand", np.radians(np.asarray(name_or_deg, dtype=np.float64)))


def side_grasp_rotation(approach_yaw_rad: float = 0.0) -> np.ndarray:
    """Palm orientation (3, 3) for a side grasp of an upright cylinder with the right hand.

    With ``approach_yaw_rad = 0`` the fingers point forward (-x of the root frame), the hand's y axis points
    down (index finger and thumb on top, little finger at the bottom) and the palm normal faces the robot's
    left (-y), so the object stands on the palm's +z side. ``approach_yaw_rad`` rotates this about the vertical.
    """
    R0 = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])  # columns: x_p, y_p, z_p in root
    return Rotation.from_euler("z", approach_yaw_rad).as_matrix() @ R0


@dataclass
class PalmIKResult:
    q_arm: np.ndarray  # (7,) radians, inside the limits
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    success: bool


def palm_ik(
    robot,
    position,
    rotation: np.ndarray | None = None,
    q0=None,
    pos_tol_m: float = 1e-3,
    rot_tol_rad: float = 1e-2,
    max_iter: int = 300,
    damping: float = 0.02,
    rot_weight: float = 0.3,
    restore: bool = True,
) -> PalmIKResult:
    """Right-arm joints that put ``r_palm`` at ``position`` (3,) [m] and, optionally, ``rotation`` (3, 3).

    Damped least squares ``dq = J^T (J J^T + lambda^2 I)^-1 e`` on the arm columns of pybullet's Jacobian,
    orientation error as the rotation vector of ``R_target R^T`` (weighted by ``rot_weight`` metres per radian),
    each iterate clipped to the joint limits. The robot's joints are restored afterwards (a measured joint a few
    mrad past its limit, as position control leaves one under load, at the limit) unless ``restore=False`` (then
    the arm is left at the solution).
    """
    position = np.asarray(position, dtype=np.float64)
    if position.shape != (3,) or not np.all(np.isfinite(position)):
        raise ValueError(f"position must be a finite (3,) vector, got {position}")
    if rotation is not None:
        rotation = np.asarray(rotation, dtype=np.float64)
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6):
            raise ValueError("rotation must be a (3, 3) rotation matrix")
    lo, hi = J.limits("arm")
    q_saved = robot.joints("arm")
    q = J.check_in_limits("arm", q0) if q0 is not None else q_saved.copy()
    c, rid = robot.client, robot.id
    movable = [i for i in range(p.getNumJoints(rid, physicsClientId=c))
               if p.getJointInfo(rid, i, physicsClientId=c)[2] != p.JOINT_FIXED]  # fmt: skip
    arm_cols = [movable.index(robot.joint_index(n)) for n in J.URDF_JOINTS["arm"]]
    link = robot.link_index("r_palm")
    R_com = np.array(p.getMatrixFromQuaternion(p.getBasePositionAndOrientation(rid, physicsClientId=c)[1])).reshape(3, 3)
    e_pos, e_rot, it = np.inf, np.inf, 0
    for it in range(1, max_iter + 1):
        robot.reset_joints("arm", q)
        T = robot.link_pose("r_palm")
        err_p = position - T[:3, 3]
        err_r = Rotation.from_matrix(rotation @ T[:3, :3].T).as_rotvec() if rotation is not None else np.zeros(3)
        e_pos, e_rot = float(np.linalg.norm(err_p)), float(np.linalg.norm(err_r))
        if e_pos < pos_tol_m and (rotation is None or e_rot < rot_tol_rad):
            break
        qs = [s[0] for s in p.getJointStates(rid, movable, physicsClientId=c)]
        zeros = [0.0] * len(movable)
        Jp, Jr = p.calculateJacobian(rid, link, [0.0, 0.0, 0.0], qs, zeros, zeros, physicsClientId=c)
        # pybullet expresses the Jacobian of a fixed-base body in the base's centre-of-mass frame, which for the
        # iCub root_link is rotated w.r.t. the root frame: rotate it back to the root (= world) frame.
        Jp, Jr = R_com @ np.asarray(Jp)[:, arm_cols], R_com @ np.asarray(Jr)[:, arm_cols]  # (3, 7) each
        if rotation is not None:
            Jac = np.vstack([Jp, rot_weight * Jr])  # (6, 7)
            e = np.concatenate([err_p, rot_weight * err_r])
        else:
            Jac, e = Jp, err_p
        dq = Jac.T @ np.linalg.solve(Jac @ Jac.T + damping**2 * np.eye(len(e)), e)
        step = np.max(np.abs(dq))
        if step > 0.2:  # trust region: at most 0.2 rad per iteration
            dq *= 0.2 / step
        q = np.clip(q + dq, lo, hi)
    success = e_pos < pos_tol_m and (rotation is None or e_rot < rot_tol_rad)
    if restore:
        # the measured joints, put back at the nearest posture inside the limits: pybullet's position control
        # lets a joint held at its limit under gravity sit a few mrad past it (elbow at 106 deg +1e-4, shoulder
        # pitch at 8 deg +4e-3 rad), which reset_joints would refuse
        robot.reset_joints("arm", np.clip(q_saved, lo, hi))
    return PalmIKResult(q_arm=q, position_error_m=e_pos, rotation_error_rad=e_rot, iterations=it, success=success)
