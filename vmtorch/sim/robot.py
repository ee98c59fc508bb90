"""The simulated iCub in pybullet: joint groups, position control with speed limits, poses, cameras.

One :class:`ICub` wraps one pybullet physics client (``client=None`` connects a new ``p.DIRECT`` client; several
robots in separate clients run independently, e.g. one per babbling worker). The robot's ``root_link`` is fixed
at the world origin with identity orientation, so world frame == root frame (``docs/conventions.md``).

Joint groups (``vmtorch.sim.joints``): ``torso`` (3), ``head`` (6: neck pitch/roll/yaw, eyes tilt, version,
vergence), ``arm`` (7, right), ``hand`` (9 motors, right), ``proj`` (torso + head). The eye motors drive the two
physical eye pans (``left = version + vergence/2``, ``right = version - vergence/2``); the 9 hand motors drive
the 19 finger joints through the iCub coupling law (``joints.hand_coupling``). Every joint vector given to the
robot is checked (shape, finite, real-robot limits) and never clamped.

Two ways to move:

* ``reset_joints(group, q)``: instant, kinematic (no physics), also resets the controller targets so the next
  ``step`` holds the new posture;
* ``set_targets(group, q)`` + ``step(n)``: pybullet ``POSITION_CONTROL`` with per-group speed limits and motor
  forces from the config (``configs/robot/icub.yaml``); ``move_to`` steps until the targets are reached.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pybullet as p

from vmtorch.sim import joints as J
from vmtorch.sim.urdf import build_icub_urdf, left_name
from vmtorch.utils.config import to_container

__all__ = ["ICub", "SIDES", "robot_from_config"]

SIDES = ("left", "right")
_CAMERA_LINKS = {"left": "l_eye_camera", "right": "r_eye_camera"}
_MOTOR_GROUPS = ("torso", "head", "arm", "hand")  # groups that own speed limits / forces
_HAND_LINK_PREFIXES = ("r_hand", "r_thumb_", "r_index_", "r_middle_", "r_ring_", "r_little_",
                       "l_hand", "l_thumb_", "l_index_", "l_middle_", "l_ring_", "l_little_")  # fmt: skip
ARM_SIDES = ("right", "left")
_SIDED_GROUPS = ("arm", "hand")




def _group_values(name: str, values: Mapping[str, float] | None, default: Mapping[str, float]) -> dict[str, float]:
    out = dict(default)
    values = to_container(values) or {}
    unknown = set(values) - set(_MOTOR_GROUPS)
    if unknown:
        raise ValueError(f"{name}: unknown joint groups {sorted(unknown)}; expected {list(_MOTOR_GROUPS)}")
    for g, v in values.items():
        v = float(v)
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name}.{g} must be a positive finite number, got {v}")
        out[g] = v
    return out


def _coupling_matrix() -> tuple[np.ndarray, np.ndarray]:
    """Affine form of the hand coupling law: ``fingers = A @ motors + b`` with A (19, 9), b (19,)."""
    b = J.hand_coupling(np.zeros(9))
    A = np.stack([J.hand_coupling(np.eye(9)[i]) - b for i in range(9)], axis=1)
    return A, b


class ICub:
    """The simulated iCub (torso, neck + eyes, right arm, right hand) in one pybullet client.

    Args:
        client: pybullet client id to use; ``None`` connects a new ``p.DIRECT`` client (closed by ``close``).
        urdf: URDF path; default ``vmtorch.sim.urdf.build_icub_urdf(urdf_cfg)``.
        urdf_cfg: passed to ``build_icub_urdf`` when ``urdf`` is None.
        timestep_s: physics time step (seconds).
        gravity_m_s2: gravity along -z (positive number, m/s^2).
        max_velocity_rad_s: per-group speed limit of position control ``{torso, head, arm, hand}`` (rad/s, applied
            to every physical joint of the group; for the hand the limit applies to the finger joints).
        max_force: per-group motor force limit (N m) ``{torso, head, arm, hand}``.
        position_gain: pybullet position gain of the joint controllers.
        hand_friction: lateral friction of the palm and finger links.
        hand_spinning_friction, hand_rolling_friction: the other pybullet friction coefficients of the hand.
        intrinsics: camera intrinsics, either one mapping for both eyes or ``{left: {...}, right: {...}}``
            (keys of ``vmtorch.sim.camera.CameraIntrinsics``, e.g. ``configs/camera/icub_sim.yaml``);
            ``None``: iCub simulator intrinsics for both.
        initial: optional ``{group: q}`` posture (radians) applied with ``reset_joints`` at construction;
            groups not given start at zero where zero is within the limits, else at the nearest limit
            (e.g. elbow 15 deg, hand_finger and thumb_oppose 10 deg).
    """

    def __init__(
        self,
        client: int | None = None,
        urdf: str | Path | None = None,
        urdf_cfg: Mapping[str, Any] | None = None,
        timestep_s: float = 1.0 / 240.0,
        gravity_m_s2: float = 9.81,
        max_velocity_rad_s: Mapping[str, float] | None = None,
        max_force: Mapping[str, float] | None = None,
        position_gain: float = 0.3,
        hand_friction: float = 1.5,
        hand_spinning_friction: float = 0.002,
        hand_rolling_friction: float = 0.0,
        intrinsics: Mapping[str, Any] | None = None,
        initial: Mapping[str, Any] | None = None,
    ) -> None:
        for name, v in (("timestep_s", timestep_s), ("gravity_m_s2", gravity_m_s2), ("position_gain", position_gain),
                        ("hand_friction", hand_friction)):  # fmt: skip
            if not np.isfinite(v) or v < 0 or (name == "timestep_s" and v == 0):
                raise ValueError(f"{name} must be a finite non-negative number (timestep > 0), got {v}")
        self.timestep_s = float(timestep_s)
        self.max_velocity = _group_values(
            "max_velocity_rad_s", max_velocity_rad_s, {"torso": 0.35, "head": 1.5, "arm": 0.8, "hand": 2.0}
        )
        self.max_force = _group_values("max_force", max_force, {"torso": 200.0, "head": 20.0, "arm": 40.0, "hand": 0.5})
        self.position_gain = float(position_gain)
        self._own_client = client is None
        self.client = p.connect(p.DIRECT) if client is None else int(client)
        if not p.isConnected(self.client):
            raise ValueError(f"pybullet client {self.client} is not connected")
        self.urdf_path = Path(urdf) if urdf is not None else build_icub_urdf(urdf_cfg)
        if not self.urdf_path.is_file():
            raise FileNotFoundError(f"URDF not found: {self.urdf_path}")
        c = self.client
        p.setTimeStep(self.timestep_s, physicsClientId=c)
        p.setGravity(0.0, 0.0, -float(gravity_m_s2), physicsClientId=c)
        self.id = p.loadURDF(
            str(self.urdf_path), basePosition=[0, 0, 0], baseOrientation=[0, 0, 0, 1], useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c,
        )  # fmt: skip
        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {"root_link": -1}
        for i in range(p.getNumJoints(self.id, physicsClientId=c)):
            info = p.getJointInfo(self.id, i, physicsClientId=c)
            self._joint_index[info[1].decode()] = i
            self._link_index[info[12].decode()] = i
        needed = [n for g in ("torso", "head", "arm") for n in J.URDF_JOINTS[g] if n]
        needed += list(J.EYE_PAN_JOINTS) + list(J.FINGER_JOINTS)
        missing = [n for n in needed + list(_CAMERA_LINKS.values()) + ["r_palm"]
                   if n not in self._joint_index and n not in self._link_index]  # fmt: skip
        if missing:
            raise ValueError(f"URDF {self.urdf_path} lacks joints/links {missing}")
        self._A, self._b = _coupling_matrix()
        # the optional left arm (urdf_cfg left_arm: true, the mirror image of the right): groups arm / hand with
        # side="left"; vmtorch.sim.mirror.MirroredRobot presents it as the right arm of a mirrored robot
        self.left_arm = "l_palm" in self._link_index
        self.hand_links = tuple(i for n, i in self._link_index.items() if n.startswith(_HAND_LINK_PREFIXES))
        for i in self.hand_links:
            p.changeDynamics(self.id, i, lateralFriction=float(hand_friction),
                             spinningFriction=float(hand_spinning_friction),
                             rollingFriction=float(hand_rolling_friction), physicsClientId=c)  # fmt: skip
        from vmtorch.sim.camera import CameraIntrinsics  # local: camera.py is another module of this package

        intr = to_container(intrinsics)
        if intr is None:
            self.intrinsics = {s: CameraIntrinsics() for s in SIDES}
        elif set(intr) == set(SIDES):
            self.intrinsics = {s: CameraIntrinsics.from_config(intr[s]) for s in SIDES}
        else:
            one = CameraIntrinsics.from_config(intr)
            self.intrinsics = {s: one for s in SIDES}
        # home posture: zero where allowed, else the nearest limit; overridden by the optional user posture
        self.home_posture = {g: np.clip(0.0, *J.limits(g)) for g in _MOTOR_GROUPS}
        for g, q in (to_container(initial) or {}).items():
            if g not in _MOTOR_GROUPS:
                raise ValueError(f"initial: unknown joint group {g!r}; expected a subset of {list(_MOTOR_GROUPS)}")
            self.home_posture[g] = J.check_in_limits(g, q)
        self.reset_home()

    def reset_home(self) -> None:
        """Kinematic reset of every group to the home posture (``initial`` or zero/nearest limit); a left arm
        and hand to the right ones' home posture (a mirrored posture)."""
        for g, q in self.home_posture.items():
            self.reset_joints(g, q)
        if self.left_arm:
            for g in _SIDED_GROUPS:
                self.reset_joints(g, self.home_posture[g], side="left")

    def _check_side(self, group: str, side: str) -> None:
        if side == "right":
            return
        if side != "left":
            raise ValueError(f"side must be one of {ARM_SIDES}, got {side!r}")
        if group not in _SIDED_GROUPS:
            raise ValueError(f"group {group!r} has no side; side='left' applies to {_SIDED_GROUPS}")
        if not self.left_arm:
            raise ValueError(f"URDF {self.urdf_path.name} has no left arm (build it with urdf_cfg left_arm: true)")

    # ------------------------------------------------------------------------------------------ internals
    def _physical(self, group: str, q: np.ndarray, side: str = "right") -> list[tuple[int, float, str]]:
        """(joint index, value, motor group) of the physical joints that realise group vector ``q``."""
        if group == "proj":
            return self._physical("torso", q[:3]) + self._physical("head", q[3:])
        if group == "hand":
            f = J.hand_coupling(q)  # (19,)
            return [(self._joint_index[self._sided(n, side)], float(v), "hand") for n, v in zip(J.FINGER_JOINTS, f)]
        out = [(self._joint_index[self._sided(n, side)], float(v), group)
               for n, v in zip(J.URDF_JOINTS[group], q) if n is not None]
        if group == "head":
            lpan, rpan = J.eye_pans(q[4], q[5])
            out += [(self._joint_index[J.EYE_PAN_JOINTS[0]], float(lpan), "head"),
                    (self._joint_index[J.EYE_PAN_JOINTS[1]], float(rpan), "head")]  # fmt: skip
        return out

    @staticmethod
    def _sided(name: str, side: str) -> str:
        return name if side == "right" else left_name(name)

    def urdf_joint_positions(self, names) -> np.ndarray:
        """Positions (radians) of physical URDF joints by name, e.g. ``("l_eye_pan", "r_eye_pan")``."""
        idx = [self.joint_index(n) for n in names]
        return np.array([s[0] for s in p.getJointStates(self.id, idx, physicsClientId=self.client)])

    # ------------------------------------------------------------------------------------------ joints
    def joint_index(self, name: str) -> int:
        """pybullet joint index of a URDF joint name."""
        if name not in self._joint_index:
            raise ValueError(f"unknown URDF joint {name!r}")
        return self._joint_index[name]

    def link_index(self, name: str) -> int:
        """pybullet link index of a URDF link name (``root_link`` is -1, the base)."""
        if name not in self._link_index:
            raise ValueError(f"unknown URDF link {name!r}; e.g. {sorted(self._link_index)[:8]}...")
        return self._link_index[name]

    def reset_joints(self, group: str, q: Any, side: str = "right") -> None:
        """Set a joint group instantly (kinematic reset, zero velocity); the controllers then hold it.

        Args:
            group: ``torso``, ``head``, ``arm``, ``hand`` or ``proj``.
            q: (n,) joint vector in radians, group order (``vmtorch.sim.joints.GROUPS``); checked, never clamped.
            side: ``"left"``: the left arm / hand (a URDF built with ``left_arm``; same limits as the right).
        """
        self._check_side(group, side)
        q = J.check_in_limits(group, q)
        for i, v, mg in self._physical(group, q, side):
            p.resetJointState(self.id, i, v, 0.0, physicsClientId=self.client)
            self._control(i, v, mg)

    def _control(self, i: int, target: float, motor_group: str) -> None:
        p.setJointMotorControl2(
            self.id, i, p.POSITION_CONTROL, targetPosition=target, force=self.max_force[motor_group],
            maxVelocity=self.max_velocity[motor_group], positionGain=self.position_gain, physicsClientId=self.client,
        )  # fmt: skip

    def set_targets(self, group: str, q: Any, side: str = "right") -> None:
        """Position-control targets of a group (radians, group order); reached by ``step`` at the group's speed
        limit (``max_velocity_rad_s``) and force limit. Checked like ``reset_joints``."""
        self._check_side(group, side)
        q = J.check_in_limits(group, q)
        for i, v, mg in self._physical(group, q, side):
            self._control(i, v, mg)

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` time steps of ``timestep_s``."""
        if int(n) != n or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n}")
        for _ in range(int(n)):
            p.stepSimulation(physicsClientId=self.client)

    def joints(self, group: str, side: str = "right") -> np.ndarray:
        """Current joint vector of a group, (n,) radians in group order.

        ``head`` reads version/vergence back from the two pans (``joints.eye_motors``); ``hand`` reads the 9
        motors back from the 19 finger joints by least squares on the (linear) coupling law, exact when the
        fingers are unobstructed.
        """
        if group not in J.GROUPS:
            raise ValueError(f"unknown joint group {group!r}; expected one of {sorted(J.GROUPS)}")
        self._check_side(group, side)
        if group == "proj":
            return np.concatenate([self.joints("torso"), self.joints("head")])
        if group == "hand":
            f = self.urdf_joint_positions([self._sided(n, side) for n in J.FINGER_JOINTS])
            return np.linalg.lstsq(self._A, f - self._b, rcond=None)[0]
        q = self.urdf_joint_positions([self._sided(n, side) for n in J.URDF_JOINTS[group] if n is not None])
        if group == "head":
            lpan, rpan = self.urdf_joint_positions(J.EYE_PAN_JOINTS)
            version, vergence = J.eye_motors(lpan, rpan)
            q = np.concatenate([q, [version, vergence]])
        return q

    def finger_joints(self, side: str = "right") -> np.ndarray:
        """The 19 physical finger joint angles (radians), ``joints.FINGER_JOINTS`` order."""
        self._check_side("hand", side)
        return self.urdf_joint_positions([self._sided(n, side) for n in J.FINGER_JOINTS])

    def move_to(self, group: str, q: Any, tol: float = 1e-3, max_steps: int = 2000, side: str = "right") -> int:
        """``set_targets`` then ``step`` until every joint of the group is within ``tol`` (rad) of its target or
        ``max_steps`` elapse. Returns the number of steps taken (``max_steps`` if not reached, e.g. when the
        hand is blocked by a grasped object)."""
        q = J.check_in_limits(group, q)
        sided = {} if side == "right" else {"side": side}  # (wrappers of set_targets / joints without a side)
        self.set_targets(group, q, **sided)
        for k in range(int(max_steps)):
            if np.max(np.abs(self.joints(group, **sided) - q)) < tol:
                return k
            self.step()
        return int(max_steps)

    # ------------------------------------------------------------------------------------------ poses
    def link_pose(self, name: str) -> np.ndarray:
        """(4, 4) pose of a URDF link frame in the root (= world) frame (not the centre-of-mass frame)."""
        i = self.link_index(name)
        if i == -1:  # pybullet's base pose is its centre-of-mass frame: remove the local inertial offset
            com_pos, com_quat = p.getBasePositionAndOrientation(self.id, physicsClientId=self.client)
            loc_pos, loc_quat = p.getDynamicsInfo(self.id, -1, physicsClientId=self.client)[3:5]
            inv_pos, inv_quat = p.invertTransform(loc_pos, loc_quat)
            pos, quat = p.multiplyTransforms(com_pos, com_quat, inv_pos, inv_quat)
        else:
            s = p.getLinkState(self.id, i, computeForwardKinematics=True, physicsClientId=self.client)
            pos, quat = s[4], s[5]
        T = np.eye(4)
        T[:3, :3] = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        T[:3, 3] = pos
        return T

    def palm_pose(self, side: str = "right") -> tuple[np.ndarray, np.ndarray]:
        """Pose of the ``r_palm`` frame: position (3,) [m] and quaternion (4,) xyzw.

        ``r_palm`` sits at the centre of the palm surface; x towards the finger tips, y towards the little
        finger, z out of the palm (``vmtorch.sim.urdf``). ``side="left"``: ``l_palm``, the mirror image of
        ``r_palm`` (its frame is ``M T M`` of the mirrored right pose, ``M`` = diag(1, -1, 1))."""
        self._check_side("arm", side)
        s = p.getLinkState(self.id, self._link_index["r_palm" if side == "right" else "l_palm"],
                           computeForwardKinematics=True,
                           physicsClientId=self.client)  # fmt: skip
        return np.array(s[4]), np.array(s[5])

    def camera_pose(self, side: str) -> np.ndarray:
        """(4, 4) ``T_root_cam`` of the left or right eye camera (optical frame: z forward, x right, y down)."""
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        return self.link_pose(_CAMERA_LINKS[side])

    def render(self, side: str, **kwargs: Any):
        """Render the view of one eye with ``vmtorch.sim.camera.render`` (TinyRenderer by default).

        Returns rgb (240, 320, 3) uint8 with the default intrinsics (or a ``RenderResult`` when ``with_depth`` /
        ``with_seg`` are passed; see ``vmtorch.sim.camera.render``)."""
        from vmtorch.sim.camera import render

        return render(self.client, self.camera_pose(side), self.intrinsics[side], **kwargs)

    # ------------------------------------------------------------------------------------------ life cycle
    def close(self) -> None:
        """Disconnect the pybullet client if this robot created it."""
        if self._own_client and p.isConnected(self.client):
            p.disconnect(self.client)

    def __enter__(self) -> "ICub":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"ICub(client={self.client}, urdf={self.urdf_path.name})"


def robot_from_config(name: str | Path = "icub", left_arm: bool | None = None, **kwargs: Any) -> "ICub":
    """A fresh :class:`ICub` built from a robot config: a name in ``configs/robot/`` (default ``icub``) or a path
    to a YAML file with ``_target_: vmtorch.sim.robot.ICub``, instantiated by Hydra (``kwargs`` override its keys,
    e.g. ``intrinsics``). Used by the trial suites and the demonstration generators, so that the robot's physics
    (forces, speeds, hand friction) comes from the config, not from the constructor's defaults. ``left_arm``: build
    the URDF with (True) or without (False) the mirrored left arm whatever the config says (None: as configured)."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from vmtorch.utils.paths import CONFIGS

    name = str(name or "icub")
    path = Path(name) if name.endswith((".yaml", ".yml")) else CONFIGS / "robot" / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"robot config {name!r}: no file {path} (a name in {CONFIGS / 'robot'} or a .yaml path)")
    cfg = OmegaConf.load(path)
    if cfg.get("_target_") != "vmtorch.sim.robot.ICub":
        raise ValueError(f"robot config {path} must have _target_: vmtorch.sim.robot.ICub, got {cfg.get('_target_')!r}")
    if left_arm is not None:  # the config's URDF with (or without) the mirrored left arm
        cfg.urdf_cfg = {**(OmegaConf.to_container(cfg.urdf_cfg) if cfg.get("urdf_cfg") else {}), "left_arm": bool(left_arm)}
    return instantiate(cfg, **kwargs)
