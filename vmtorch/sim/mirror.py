"""The left arm as the right arm of a mirrored world: controllers written for the right arm drive the left one.

The iCub is built mirror-symmetric about its sagittal plane (root frame y -> -y, ``M = diag(1, -1, 1)``); the left
arm of a URDF built with ``urdf_cfg left_arm: true`` is the exact mirror image of the right one
(``vmtorch.sim.urdf._add_mirrored_left_arm``). So a grasp with the left arm in the world is a grasp with the right
arm in the mirrored world, and every model of the right arm (kinematics, arm IK, the clearance checker's copy,
the CDS in its target frame, the rest posture) holds there unchanged. :class:`MirroredRobot` and
:class:`MirroredScene` present the robot and the scene as they look in that mirrored world:

* positions ``x -> M x``, poses ``T -> M T M`` (proper rotations);
* torso (pitch, roll, yaw) -> (pitch, -roll, -yaw); head (neck pitch, roll, yaw, tilt, version, vergence) ->
  (pitch, -roll, -yaw, tilt, -version, vergence) (``mirror_torso``, ``mirror_head``);
* group ``arm`` / ``hand``: the left arm / hand (the same joint values give mirrored postures);
* the mirrored left camera is the real right camera and vice versa; its images are flipped left-right, its
  frame is ``M T F`` (``F`` flips the camera x axis) and its principal point ``cx -> W - 1 - cx`` (pixel centres
  at integers, ``vmtorch.sim.camera``);
* link names swap their side prefix (``r_hand`` <-> ``l_hand``): contacts, link poses.

The physics is the real one: ``step`` steps the real scene (its perturbations fire as they would).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from vmtorch.sim import joints as J
from vmtorch.sim.urdf import MIRROR  # the reflection the left arm is built with

__all__ = ["MIRROR", "mirror_point", "mirror_pose", "mirror_rotation", "mirror_torso", "mirror_head",
           "swap_side_name", "MirroredRobot", "MirroredScene"]

_M4 = np.diag([*np.diag(MIRROR), 1.0])
_FLIP_X4 = np.diag([-1.0, 1.0, 1.0, 1.0])
_TORSO_SIGNS = np.array([1.0, -1.0, -1.0])
_HEAD_SIGNS = np.array([1.0, -1.0, -1.0, 1.0, -1.0, 1.0])
_OTHER_CAMERA = {"left": "right", "right": "left"}


def mirror_point(x: Any) -> np.ndarray:
    """``M x`` for a point or vector (..., 3) in the root frame."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1] != 3:
        raise ValueError(f"a point must have 3 coordinates in its last axis, got shape {x.shape}")
    return x * np.array([1.0, -1.0, 1.0])


def mirror_rotation(R: Any) -> np.ndarray:
    """``M R M`` for a (3, 3) rotation: the mirrored frame (still a proper rotation)."""
    return MIRROR @ np.asarray(R, dtype=np.float64) @ MIRROR


def mirror_pose(T: Any) -> np.ndarray:
    """``M T M`` for a (4, 4) homogeneous pose."""
    return _M4 @ np.asarray(T, dtype=np.float64) @ _M4


def mirror_torso(q: Any) -> np.ndarray:
    """Torso (pitch, roll, yaw) of the mirrored posture: (pitch, -roll, -yaw). Its own inverse."""
    return J.check_vector("torso", q) * _TORSO_SIGNS


def mirror_head(q: Any) -> np.ndarray:
    """Head joints of the mirrored posture: neck roll and yaw and the eyes' version change sign. Its own inverse."""
    return J.check_vector("head", q) * _HEAD_SIGNS


def swap_side_name(name: str) -> str:
    """``r_x`` <-> ``l_x``; other names unchanged."""
    if name.startswith("r_"):
        return "l_" + name[2:]
    if name.startswith("l_"):
        return "r_" + name[2:]
    return name


def _mirror_group(group: str, q: Any) -> np.ndarray:
    if group == "torso":
        return mirror_torso(q)
    if group == "head":
        return mirror_head(q)
    if group == "proj":
        q = J.check_vector("proj", q)
        return np.concatenate([mirror_torso(q[:3]), mirror_head(q[3:])])
    return J.check_vector(group, q)  # arm, hand: the same values on the left side


class MirroredRobot:
    """The :class:`vmtorch.sim.robot.ICub` ``robot`` seen in the mirrored world: its left arm and hand are the
    groups ``arm`` / ``hand`` (see the module doc). Offers the methods the controllers use (joints, targets,
    poses, cameras, rendering, stepping); the pybullet body is the real one (``client``, ``id``)."""

    side = "left"

    def __init__(self, robot) -> None:
        if not getattr(robot, "left_arm", False):
            raise ValueError("MirroredRobot needs a robot with a left arm (robot urdf_cfg left_arm: true)")
        self.real = robot
        self.client, self.id, self.urdf_path = robot.client, robot.id, robot.urdf_path
        self.timestep_s = robot.timestep_s
        self.max_velocity, self.max_force = robot.max_velocity, robot.max_force
        self.home_posture = {g: _mirror_group(g, q) for g, q in robot.home_posture.items()}
        self.intrinsics = {}
        for side, other in _OTHER_CAMERA.items():  # the other eye, its principal point flipped with the image
            intr = robot.intrinsics[other]
            self.intrinsics[side] = dataclasses.replace(intr, cx=float(intr.width - 1 - intr.cx))

    # joints
    def joints(self, group: str) -> np.ndarray:
        if group in ("arm", "hand"):
            return self.real.joints(group, side="left")
        return _mirror_group(group, self.real.joints(group))

    def reset_joints(self, group: str, q: Any) -> None:
        if group in ("arm", "hand"):
            self.real.reset_joints(group, q, side="left")
        else:
            self.real.reset_joints(group, _mirror_group(group, q))

    def set_targets(self, group: str, q: Any) -> None:
        if group in ("arm", "hand"):
            self.real.set_targets(group, q, side="left")
        else:
            self.real.set_targets(group, _mirror_group(group, q))

    def move_to(self, group: str, q: Any, tol: float = 1e-3, max_steps: int = 2000) -> int:
        if group in ("arm", "hand"):
            return self.real.move_to(group, q, tol=tol, max_steps=max_steps, side="left")
        return self.real.move_to(group, _mirror_group(group, q), tol=tol, max_steps=max_steps)

    def finger_joints(self) -> np.ndarray:
        return self.real.finger_joints(side="left")

    def step(self, n: int = 1) -> None:
        self.real.step(n)

    def reset_home(self) -> None:
        self.real.reset_home()

    # poses
    def link_index(self, name: str) -> int:
        return self.real.link_index(swap_side_name(name))

    def link_pose(self, name: str) -> np.ndarray:
        return mirror_pose(self.real.link_pose(swap_side_name(name)))

    def palm_pose(self) -> tuple[np.ndarray, np.ndarray]:
        pos, quat = self.real.palm_pose(side="left")
        R = mirror_rotation(Rotation.from_quat(quat).as_matrix())
        return mirror_point(pos), Rotation.from_matrix(R).as_quat()

    def camera_pose(self, side: str) -> np.ndarray:
        if side not in _OTHER_CAMERA:
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        return _M4 @ self.real.camera_pose(_OTHER_CAMERA[side]) @ _FLIP_X4

    def render(self, side: str, **kwargs: Any):
        """The other eye's image, flipped left-right (rgb, and depth / segmentation when asked for)."""
        from vmtorch.sim.camera import render

        if side not in _OTHER_CAMERA:
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        other = _OTHER_CAMERA[side]
        out = render(self.client, self.real.camera_pose(other), self.real.intrinsics[other], **kwargs)
        if isinstance(out, np.ndarray):
            return np.ascontiguousarray(out[:, ::-1])
        for f in dataclasses.fields(out):
            v = getattr(out, f.name)
            if isinstance(v, np.ndarray) and v.ndim >= 2:
                setattr(out, f.name, np.ascontiguousarray(v[:, ::-1]))
        return out

    def close(self) -> None:  # the real robot is closed by its owner
        pass

    def __repr__(self) -> str:
        return f"MirroredRobot({self.real!r})"


class MirroredScene:
    """The :class:`vmtorch.sim.scene.Scene` ``scene`` seen in the mirrored world of ``robot``
    (a :class:`MirroredRobot` of the scene's robot): object positions mirrored, contact link names swapped,
    the real physics stepped."""

    def __init__(self, scene, robot: MirroredRobot) -> None:
        if robot.real is not scene.robot:
            raise ValueError("the MirroredRobot must mirror the scene's own robot")
        self.real, self.robot, self.client = scene, robot, scene.client

    @property
    def perturbations(self):
        return self.real.perturbations

    @property
    def n_steps(self) -> int:
        return self.real.n_steps

    @property
    def table_top_z(self) -> float:
        return self.real.table_top_z

    @property
    def table_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = (np.asarray(v, dtype=np.float64).copy() for v in self.real.table_bounds)
        lo[1], hi[1] = -hi[1], -lo[1]
        return lo, hi

    @property
    def objects(self) -> Mapping[str, Any]:
        return self.real.objects

    def _get(self, name: str):  # the object's size and colour (not its position: use object_position)
        return self.real._get(name)

    def object_position(self, name: str) -> np.ndarray:
        return mirror_point(self.real.object_position(name))

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        pos, quat = self.real.object_pose(name)
        R = mirror_rotation(Rotation.from_quat(quat).as_matrix())
        return mirror_point(pos), Rotation.from_matrix(R).as_quat()

    def object_color(self, name: str):
        return self.real.object_color(name)

    def robot_contacts(self, what: str, distance: float = 0.0) -> dict[str, float]:
        return {swap_side_name(k): v for k, v in self.real.robot_contacts(what, distance).items()}

    def robot_distance(self, name: str, max_m: float = 1.0) -> float:
        return self.real.robot_distance(name, max_m)

    def step(self, n: int = 1) -> list[str]:
        return self.real.step(n)

    def __repr__(self) -> str:
        return f"MirroredScene({self.real!r})"
