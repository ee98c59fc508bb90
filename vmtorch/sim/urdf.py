"""Build the vmtorch iCub URDF from the official ``icub-models`` model (XML surgery, cached on disk).

The ``icub-models`` wheel gives torso, neck, arms and legs but no eyes, no cameras and no fingers
(``../shared/icub-facts.md``). ``build_icub_urdf`` takes ``iCubGazeboV2_5`` and

1. rewrites the ``package://iCub/...`` mesh paths to the installed ``share/iCub`` folder;
2. **removes** the legs and the left arm (they never move in the thesis experiments; removing them halves
   loading and rendering time) and every leaf link that has neither visual nor collision geometry and hangs on a
   fixed joint (skin patches, force-torque, IMU and gyro dummies), except ``r_forearm_dh_frame`` and
   ``r_hand_dh_frame`` (the iKin end-effector frames, useful references);
3. overwrites the limits of the torso, neck and right-arm joints with the real-robot limits of
   ``vmtorch.sim.joints``;
4. **adds the eyes** from the iKin ``iCubEye`` chain (version 2.x): a revolute ``eyes_tilt`` joint on the
   ``head`` link whose axis is the iKin tilt axis (positive tilt looks up), then ``l_eye_pan`` / ``r_eye_pan``
   revolute joints 0.068 m apart (positive pan turns an eye towards the robot's right, +y), small eyeball
   visuals (radius 9 mm, inside the 1 cm near plane of the cameras so an eye never sees its own eyeball), and
   fixed camera links ``l_eye_camera`` / ``r_eye_camera`` whose frame is the optical frame: z along the optical
   axis (forward, i.e. -x of the root frame at zero joints), x image right, y image down.
   The tilt axis is anchored to the ``head`` link so that at zero joints the camera frames coincide with iKin's
   eye frames: origins (-0.0564, +-0.034, 0.3468) in the root frame. (The v2.5 neck of the URDF and iKin's v2 DH
   neck differ by a few millimetres away from zero; the URDF is the simulated robot.)
5. **replaces the right hand** (the wheel's hand is one rigid mitten mesh) by simple boxes: a palm and 19 finger
   joints, the full iCub set: thumb 0-3 (0 = opposition), index 0-3, middle 1-3, ring 0-3, little 0-3
   (joint 0 of index/ring/little is ab/adduction, the others flexion), driven from the 9 motors by
   ``vmtorch.sim.joints.hand_coupling``. Positive flexion curls a finger towards the palm side.
6. desaturates the robot's colours (the icub-models covers are red, which HSV segmentation of a red target
   would pick up): every robot material has HSV saturation <= 0.15;
7. adds a fixed ``r_palm`` frame at the centre of the palm surface: **x towards the finger tips, y towards the
   little finger (the thumb sits on -y), z out of the palm** (the palm normal, pointing at a grasped object).
   Its axes are those of the iKin hand frame ``r_hand_dh_frame``, moved to the palm centre.

The result is written to a cache folder keyed by a hash of the inputs (source URDF, generator version, config)
and loads both in pybullet and in ``pytorch_kinematics.build_chain_from_urdf`` (``tests/test_sim_robot.py``).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from vmtorch.sim import joints as J

__all__ = [
    "build_icub_urdf",
    "icub_share_dir",
    "ikin_eye_frames",
    "EYE_BASELINE_M",
    "GENERATOR_VERSION",
    "DEFAULT_URDF_CFG",
]

GENERATOR_VERSION = "1"
EYE_BASELINE_M = 0.068
EYEBALL_RADIUS_M = 0.009

DEFAULT_URDF_CFG: dict[str, Any] = {
    "model": "iCubGazeboV2_5",
    "cache_dir": None,  # default: $VMTORCH_CACHE_DIR/urdf or ~/.cache/vmtorch/urdf
    "left_arm": False,  # True: add a left arm and hand, the mirror image of the right ones (_add_mirrored_left_arm)
}

# Subtrees removed from the full-body model (the joint that attaches each subtree).
_REMOVED_SUBTREES = ("r_hip_pitch", "l_hip_pitch", "l_shoulder_pitch")
_KEEP_DUMMY_LINKS = {"r_hand_dh_frame", "r_forearm_dh_frame"}


# ------------------------------------------------------------------------------------------------------------
# small transform helpers (4x4 homogeneous matrices)
# ------------------------------------------------------------------------------------------------------------


def _T(xyz=(0.0, 0.0, 0.0), R: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = xyz
    return T


def _rot(axis: str, angle: float) -> np.ndarray:
    return Rotation.from_euler(axis, angle).as_matrix()


def _dh(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """Standard Denavit-Hartenberg transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` (iKin convention)."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]]
    )


# iKin iCubEye v2.x, right eye (icub-facts.md): (a, d, alpha, offset) per link; left eye: link 6 has d = -0.034.
_H0_EYE = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
_EYE_DH = (
    (0.032, 0.0, np.pi / 2, 0.0),  # torso pitch
    (0.0, -0.0055, np.pi / 2, -np.pi / 2),  # torso roll
    (0.0, -0.2233, -np.pi / 2, -np.pi / 2),  # torso yaw
    (0.0095, 0.0, np.pi / 2, np.pi / 2),  # neck pitch
    (0.0, 0.0, -np.pi / 2, -np.pi / 2),  # neck roll
    (-0.0509, 0.08205, -np.pi / 2, np.pi / 2),  # neck yaw
    (0.0, 0.034, -np.pi / 2, 0.0),  # eyes tilt (d = +-0.034: right / left eye)
    (0.0, 0.0, np.pi / 2, -np.pi / 2),  # eye pan
)


def ikin_eye_frames(q: np.ndarray, side: str) -> list[np.ndarray]:
    """Frames of the iKin ``iCubEye`` chain (v2.x) in the root frame.

    Args:
        q: (8,) torso pitch, roll, yaw, neck pitch, roll, yaw, eyes tilt, eye pan (radians; iKin joint order).
        side: ``"left"`` or ``"right"``.
    Returns:
        9 frames (4, 4): ``H0`` then the frame after each joint; the last is the eye (camera) frame.
    """
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (8,):
        raise ValueError(f"q must have shape (8,), got {q.shape}")
    T = _H0_EYE.copy()
    frames = [T]
    for i, ((a, d, alpha, off), qi) in enumerate(zip(_EYE_DH, q)):
        if i == 6 and side == "left":
            d = -d
        T = T @ _dh(a, d, alpha, qi + off)
        frames.append(T)
    return frames


def _origin_T(el: ET.Element | None) -> np.ndarray:
    if el is None:
        return np.eye(4)
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in el.get("rpy", "0 0 0").split()]
    # URDF rpy: fixed-axis roll about x, then pitch about y, then yaw about z: R = Rz Ry Rx.
    return _T(xyz, Rotation.from_euler("xyz", rpy).as_matrix())


def _fmt(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in v)


def _origin_el(T: np.ndarray) -> ET.Element:
    with warnings.catch_warnings():
        # at pitch = +-90 deg scipy warns of gimbal lock and sets yaw to 0; the rotation it returns is still exact
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz")
    if not np.allclose(Rotation.from_euler("xyz", rpy).as_matrix(), T[:3, :3], atol=1e-9):  # pragma: no cover
        raise RuntimeError("rpy conversion failed")
    return ET.Element("origin", xyz=_fmt(T[:3, 3]), rpy=_fmt(rpy))


# ------------------------------------------------------------------------------------------------------------
# XML building blocks
# ------------------------------------------------------------------------------------------------------------


def _inertial(mass: float, inertia: float, com: np.ndarray | None = None) -> ET.Element:
    el = ET.Element("inertial")
    el.append(_origin_el(_T(com if com is not None else (0.0, 0.0, 0.0))))
    ET.SubElement(el, "mass", value=f"{mass:.9g}")
    ET.SubElement(el, "inertia", ixx=f"{inertia:.9g}", ixy="0", ixz="0", iyy=f"{inertia:.9g}", iyz="0",
                  izz=f"{inertia:.9g}")  # fmt: skip
    return el


def _geometry(kind: str, size) -> ET.Element:
    g = ET.Element("geometry")
    if kind == "box":
        ET.SubElement(g, "box", size=_fmt(size))
    elif kind == "sphere":
        ET.SubElement(g, "sphere", radius=f"{size:.9g}")
    else:  # pragma: no cover - internal use only
        raise ValueError(kind)
    return g


def _shape(tag: str, kind: str, size, T: np.ndarray, rgba=None, material: str | None = None) -> ET.Element:
    el = ET.Element(tag)
    el.append(_origin_el(T))
    el.append(_geometry(kind, size))
    if tag == "visual" and rgba is not None:
        m = ET.SubElement(el, "material", name=material or "vmtorch_grey")
        ET.SubElement(m, "color", rgba=_fmt(rgba))
    return el


def _link(name: str, mass: float = 1e-3, inertia: float = 1e-7, com=None) -> ET.Element:
    el = ET.Element("link", name=name)
    el.append(_inertial(mass, inertia, com))
    return el


def _joint(name: str, jtype: str, parent: str, child: str, T: np.ndarray, axis=None, lo=None, hi=None,
           effort: float = 50.0, velocity: float = 10.0, damping: float = 0.05) -> ET.Element:  # fmt: skip
    el = ET.Element("joint", name=name, type=jtype)
    el.append(_origin_el(T))
    ET.SubElement(el, "parent", link=parent)
    ET.SubElement(el, "child", link=child)
    if jtype == "revolute":
        ET.SubElement(el, "axis", xyz=_fmt(axis))
        ET.SubElement(el, "limit", effort=f"{effort:.9g}", lower=f"{lo:.12g}", upper=f"{hi:.12g}",
                      velocity=f"{velocity:.9g}")  # fmt: skip
        ET.SubElement(el, "dynamics", damping=f"{damping:.9g}", friction="0")
    return el


class _Tree:
    """Index of a URDF ``<robot>`` element: joints by name, parent joint and child joints of each link."""

    def __init__(self, robot: ET.Element):
        self.robot = robot
        self.refresh()

    def refresh(self) -> None:
        self.links = {l.get("name"): l for l in self.robot.findall("link")}
        self.joints = {j.get("name"): j for j in self.robot.findall("joint")}
        self.parent_joint = {j.find("child").get("link"): j for j in self.joints.values()}
        self.children: dict[str, list[ET.Element]] = {}
        for j in self.joints.values():
            self.children.setdefault(j.find("parent").get("link"), []).append(j)

    def remove_subtree(self, joint_name: str) -> None:
        j = self.joints[joint_name]
        stack = [j.find("child").get("link")]
        self.robot.remove(j)
        while stack:
            link = stack.pop()
            for jj in self.children.get(link, []):
                stack.append(jj.find("child").get("link"))
                self.robot.remove(jj)
            self.robot.remove(self.links[link])
        self.refresh()

    def prune_dummy_leaves(self, keep: set[str]) -> list[str]:
        removed = []
        while True:
            n = 0
            for name, link in list(self.links.items()):
                if name in keep or name in self.children or name not in self.parent_joint:
                    continue
                pj = self.parent_joint[name]
                if pj.get("type") == "fixed" and link.find("visual") is None and link.find("collision") is None:
                    self.robot.remove(pj)
                    self.robot.remove(link)
                    removed.append(name)
                    n += 1
            self.refresh()
            if n == 0:
                return removed

    def pose_at_zero(self, link: str) -> np.ndarray:
        """Pose of ``link`` in the root link's frame with every joint at zero (product of joint origins)."""
        T = np.eye(4)
        while link in self.parent_joint:
            j = self.parent_joint[link]
            T = _origin_T(j.find("origin")) @ T
            link = j.find("parent").get("link")
        return T


# ------------------------------------------------------------------------------------------------------------
# the additions
# ------------------------------------------------------------------------------------------------------------


def _add_eyes(tree: _Tree) -> None:
    robot = tree.robot
    T_root_head = tree.pose_at_zero("head")
    frames_r = ikin_eye_frames(np.zeros(8), "right")
    T_root_tiltaxis = frames_r[6]  # iKin frame 5: its z axis is the eyes-tilt axis
    lo, hi = J.limits("head")
    robot.append(_link("eyes_tilt_link"))
    robot.append(
        _joint("eyes_tilt", "revolute", "head", "eyes_tilt_link", np.linalg.inv(T_root_head) @ T_root_tiltaxis,
               axis=(0, 0, 1), lo=lo[3], hi=hi[3], effort=5.0, velocity=10.0)  # fmt: skip
    )
    # pan range covering every (version, vergence) in their limits
    pan_hi = hi[4] + hi[5] / 2
    for side, s in (("l", -1.0), ("r", 1.0)):
        eye = f"{side}_eye"
        link = _link(eye)
        link.append(_shape("visual", "sphere", EYEBALL_RADIUS_M, np.eye(4), (0.95, 0.95, 0.95, 1), "vmtorch_eye"))
        robot.append(link)
        robot.append(
            _joint(f"{side}_eye_pan", "revolute", "eyes_tilt_link", eye, _dh(0.0, s * 0.034, -np.pi / 2, 0.0),
                   axis=(0, 0, 1), lo=-pan_hi, hi=pan_hi, effort=5.0, velocity=10.0)  # fmt: skip
        )
        cam = _link(f"{eye}_camera")
        # pupil: a dark disk on the eyeball surface, in the optical frame (z forward)
        cam.append(_shape("visual", "box", (0.008, 0.008, 0.002), _T((0, 0, EYEBALL_RADIUS_M - 0.001)),
                          (0.05, 0.05, 0.05, 1), "vmtorch_pupil"))  # fmt: skip
        robot.append(cam)
        robot.append(_joint(f"{eye}_camera_fixed_joint", "fixed", eye, f"{eye}_camera",
                            _dh(0.0, 0.0, np.pi / 2, -np.pi / 2)))  # fmt: skip


# Hand geometry in the iKin hand frame H = r_hand_dh_frame: x to the finger tips, y to the little finger,
# z out of the palm. Lengths in metres (iCub-sized: about half an adult hand).
_PALM_X = (-0.055, 0.030)
_PALM_HALF_WIDTH = 0.030
_PALM_THICKNESS = 0.022
_FINGER_W = 0.011
_FINGER_BASE_Z = -_FINGER_W / 2  # finger palm side flush with the palm surface (z = 0)
_FINGERS = {  # name: (y of the base, has ab/adduction joint, segment lengths)
    "index": (-0.0195, True, (0.025, 0.018, 0.016)),
    "middle": (-0.0065, False, (0.026, 0.019, 0.016)),
    "ring": (0.0065, True, (0.024, 0.018, 0.015)),
    "little": (0.0195, True, (0.020, 0.015, 0.014)),
}
_THUMB_BASE = (-0.042, -_PALM_HALF_WIDTH, _FINGER_BASE_Z)
_THUMB_LENGTHS = (0.008, 0.018, 0.015, 0.013)  # metacarpal stub (joint 0 -> 1), then the three phalanges
PALM_OFFSET_H = np.array([0.5 * (_PALM_X[0] + _PALM_X[1]), 0.0, 0.0])  # r_palm origin in H
_HAND_RGBA = (0.85, 0.85, 0.85, 1)
_FINGER_RGBA = (0.75, 0.75, 0.78, 1)


def _finger_link(name: str, length: float, direction: np.ndarray) -> ET.Element:
    """A finger segment: box of ``length`` along ``direction`` (unit x or -y) from the link origin."""
    link = _link(name, mass=0.01, inertia=1e-6, com=direction * length / 2)
    size = np.abs(direction) * length + (1 - np.abs(direction)) * _FINGER_W
    T = _T(direction * length / 2)
    link.append(_shape("visual", "box", size, T, _FINGER_RGBA, "vmtorch_finger"))
    link.append(_shape("collision", "box", size, T))
    return link


def _add_hand(tree: _Tree) -> None:
    robot = tree.robot
    hand = tree.links["r_hand"]
    T_hand_H = _origin_T(tree.joints["r_hand_dh_frame_fixed_joint"].find("origin"))
    for tag in ("visual", "collision"):
        for el in hand.findall(tag):
            hand.remove(el)
    palm_c = _T(((_PALM_X[0] + _PALM_X[1]) / 2, 0.0, -_PALM_THICKNESS / 2))
    palm_size = (_PALM_X[1] - _PALM_X[0], 2 * _PALM_HALF_WIDTH, _PALM_THICKNESS)
    hand.append(_shape("visual", "box", palm_size, T_hand_H @ palm_c, _HAND_RGBA, "vmtorch_hand"))
    hand.append(_shape("collision", "box", palm_size, T_hand_H @ palm_c))
    flo, fhi = J.finger_limits()
    lim = dict(zip(J.FINGER_JOINTS, zip(flo, fhi)))
    x_dir = np.array([1.0, 0.0, 0.0])
    flex_axis = (0, -1, 0)  # rotates +x (finger direction) towards +z (palm side)
    for fname, (y0, has_abd, lengths) in _FINGERS.items():
        parent = "r_hand"
        T_parent_joint = T_hand_H @ _T((_PALM_X[1], y0, _FINGER_BASE_Z))
        if has_abd:
            jn = f"r_{fname}_0"
            robot.append(_link(jn))
            robot.append(_joint(jn, "revolute", parent, jn, T_parent_joint, axis=(0, 0, 1), lo=lim[jn][0],
                                hi=lim[jn][1], effort=2.0))  # fmt: skip
            parent, T_parent_joint = jn, np.eye(4)
        for k, L in zip((1, 2, 3), lengths):
            jn = f"r_{fname}_{k}"
            robot.append(_finger_link(jn, L, x_dir))
            robot.append(_joint(jn, "revolute", parent, jn, T_parent_joint, axis=flex_axis, lo=lim[jn][0],
                                hi=lim[jn][1], effort=2.0))  # fmt: skip
            parent, T_parent_joint = jn, _T(x_dir * L)
    # thumb: joint 0 (opposition) about -x swings the thumb from the palm plane (pointing -y) to +z (opposed);
    # joints 1-3 flex about the thumb's local +z, curling its tip towards the fingers (+x).
    minus_y = np.array([0.0, -1.0, 0.0])
    parent, T_parent_joint = "r_hand", T_hand_H @ _T(_THUMB_BASE)
    for k, (L, axis) in enumerate(zip(_THUMB_LENGTHS, ((-1, 0, 0), (0, 0, 1), (0, 0, 1), (0, 0, 1)))):
        jn = f"r_thumb_{k}"
        robot.append(_finger_link(jn, L, minus_y))
        robot.append(_joint(jn, "revolute", parent, jn, T_parent_joint, axis=axis, lo=lim[jn][0], hi=lim[jn][1],
                            effort=2.0))  # fmt: skip
        parent, T_parent_joint = jn, _T(minus_y * L)
    robot.append(_link("r_palm"))
    robot.append(_joint("r_palm_fixed_joint", "fixed", "r_hand", "r_palm", T_hand_H @ _T(PALM_OFFSET_H)))


# The sagittal reflection of the root frame (y -> -y): the left arm is built as the mirror image of the right.
MIRROR = np.diag([1.0, -1.0, 1.0])
_MIRROR4 = np.diag([1.0, -1.0, 1.0, 1.0])


def left_name(name: str) -> str:
    """The left-side URDF name of a right-side one (``r_elbow`` -> ``l_elbow``)."""
    if not name.startswith("r_"):
        raise ValueError(f"{name!r} is not a right-side URDF name")
    return "l_" + name[2:]


def _add_mirrored_left_arm(tree: _Tree, root_joint: str = "r_shoulder_pitch") -> None:
    """Add ``l_*`` links and joints: the mirror image (root-frame y -> -y) of the right arm subtree, hand included.

    Deliberately not ``icub-models``' own left arm: the mirrored controller (``vmtorch.sim.mirror``) drives the
    left arm with the right arm's models (kinematics, arm IK, clearance copy, rest posture) in the mirrored world,
    which is exact only for an exact mirror image; the official left arm is the same design mirrored. Each left
    link frame is ``M W M`` for the right link's root-frame pose ``W`` (``M`` = diag(1, -1, 1)), so the same joint
    angles give mirrored postures: joint origins ``T -> M T M`` (the subtree's first origin ``M_c T M`` with
    ``M_c`` the reflection in the parent link's frame), axes ``a -> -M a``, geometry origins ``M T M`` with the
    meshes' y scale negated, inertia ``M I M``. The torso mirrors as (pitch, -roll, -yaw).
    """
    robot = tree.robot
    j0 = tree.joints[root_joint]
    parent0 = j0.find("parent").get("link")
    C0 = tree.pose_at_zero(parent0)
    M_c = np.linalg.inv(C0) @ _MIRROR4 @ C0
    # the subtree's joints in parent-first order
    order, stack = [], [j0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(tree.children.get(j.find("child").get("link"), []))
    for j in order:
        child = tree.links[j.find("child").get("link")]
        T = _origin_T(j.find("origin"))
        T_new = (M_c if j is j0 else _MIRROR4) @ T @ _MIRROR4
        nj = ET.fromstring(ET.tostring(j))
        nj.set("name", left_name(j.get("name")))
        nj.find("parent").set("link", parent0 if j is j0 else left_name(j.find("parent").get("link")))
        nj.find("child").set("link", left_name(child.get("name")))
        nj.remove(nj.find("origin"))
        nj.insert(0, _origin_el(T_new))
        ax = nj.find("axis")
        if ax is not None:
            a = np.array([float(v) for v in ax.get("xyz").split()])
            ax.set("xyz", _fmt(-MIRROR @ a))
        nl = ET.fromstring(ET.tostring(child))
        nl.set("name", left_name(child.get("name")))
        for el in list(nl):
            o = el.find("origin")
            if o is not None:
                To = _MIRROR4 @ _origin_T(o) @ _MIRROR4
                el.remove(o)
                el.insert(0, _origin_el(To))
            if el.tag == "inertial":
                inn = el.find("inertia")
                if inn is not None:
                    for k in ("ixy", "iyz"):
                        inn.set(k, f"{-float(inn.get(k, '0')):.12g}")
            for mesh in el.iter("mesh"):
                sc = [float(v) for v in mesh.get("scale", "1 1 1").split()]
                mesh.set("scale", _fmt([sc[0], -sc[1], sc[2]]))
        robot.append(nl)
        robot.append(nj)
    tree.refresh()


MAX_ROBOT_SATURATION = 0.15


def _desaturate(robot: ET.Element) -> None:
    """Make every robot colour nearly grey (HSV saturation <= MAX_ROBOT_SATURATION, same value).

    The icub-models covers are red (0.635, 0.137, 0.114): an HSV segmentation of the red target would fire on the
    robot's own arm. Scene objects use saturated colours, so the robot must not.
    """
    for color in robot.iter("color"):
        rgba = np.array([float(v) for v in color.get("rgba").split()])
        rgb = rgba[:3]
        mx, mn = rgb.max(), rgb.min()
        if mx > 0 and (mx - mn) / mx > MAX_ROBOT_SATURATION:
            grey = np.full(3, 0.55 * mx)  # darker neutral grey keeps the covers distinct from the white shells
            rgba[:3] = grey + (rgb - grey) * 0.1
            color.set("rgba", _fmt(rgba))


def _set_real_limits(tree: _Tree) -> None:
    for group in ("torso", "arm"):
        lo, hi = J.limits(group)
        for name, l, h in zip(J.URDF_JOINTS[group], lo, hi):
            tree.joints[name].find("limit").set("lower", f"{l:.12g}")
            tree.joints[name].find("limit").set("upper", f"{h:.12g}")
    lo, hi = J.limits("head")
    for name, l, h in zip(J.URDF_JOINTS["head"][:3], lo[:3], hi[:3]):
        tree.joints[name].find("limit").set("lower", f"{l:.12g}")
        tree.joints[name].find("limit").set("upper", f"{h:.12g}")


# ------------------------------------------------------------------------------------------------------------
# public API
# ------------------------------------------------------------------------------------------------------------


def icub_share_dir() -> Path:
    """The installed ``share/iCub`` folder of the ``icub-models`` wheel (holds ``meshes/`` and ``robots/``)."""
    import icub_models

    model = Path(icub_models.get_model_file("iCubGazeboV2_5"))
    share = model.parents[2]
    if not (share / "meshes").is_dir():
        raise FileNotFoundError(f"icub-models meshes not found under {share} (model file {model})")
    return share


def _resolve_cfg(cfg: Mapping[str, Any] | None) -> dict[str, Any]:
    out = dict(DEFAULT_URDF_CFG)
    if cfg is not None:
        try:
            from omegaconf import DictConfig, OmegaConf

            if isinstance(cfg, DictConfig):
                cfg = OmegaConf.to_container(cfg, resolve=True)
        except ImportError:  # pragma: no cover
            pass
        unknown = set(cfg) - set(DEFAULT_URDF_CFG)
        if unknown:
            raise ValueError(f"unknown URDF config keys {sorted(unknown)}; expected a subset of {sorted(out)}")
        out.update(cfg)
    return out


def _cache_dir(cfg: dict[str, Any]) -> Path:
    if cfg["cache_dir"]:
        return Path(cfg["cache_dir"]).expanduser()
    root = os.environ.get("VMTORCH_CACHE_DIR")
    return (Path(root) if root else Path.home() / ".cache" / "vmtorch") / "urdf"


def _generate(src: Path, share: Path, left_arm: bool = False) -> str:
    tree_xml = ET.parse(src)
    robot = tree_xml.getroot()
    for el in list(robot):  # gazebo plugins and sensors: not used by pybullet, unknown to pytorch-kinematics
        if el.tag in ("gazebo", "sensor"):
            robot.remove(el)
    tree = _Tree(robot)
    for jn in _REMOVED_SUBTREES:
        tree.remove_subtree(jn)
    tree.prune_dummy_leaves(_KEEP_DUMMY_LINKS)
    for name in _KEEP_DUMMY_LINKS:  # pybullet gives inertia-less links a mass of 1 kg: make them negligible
        if tree.links[name].find("inertial") is None:
            tree.links[name].append(_inertial(1e-4, 1e-8))
    for mesh in robot.iter("mesh"):
        fn = mesh.get("filename")
        if fn.startswith("package://iCub/"):
            path = share / fn[len("package://iCub/"):]
            if not path.is_file():
                raise FileNotFoundError(f"mesh {fn} not found at {path}")
            mesh.set("filename", str(path))
    _set_real_limits(tree)
    _desaturate(robot)
    _add_eyes(tree)
    _add_hand(tree)
    tree.refresh()
    if left_arm:
        _add_mirrored_left_arm(tree)
    robot.set("name", "iCub_vmtorch")
    robot.insert(0, ET.Comment(
        f" Generated by vmtorch.sim.urdf (generator {GENERATOR_VERSION}) from {src.name} of icub-models "
        "(CC BY-SA 4.0): legs and left arm removed, eyes, cameras, right hand and r_palm added"
        + ("; a left arm added as the mirror image of the right. " if left_arm else ". ")
    ))  # fmt: skip
    ET.indent(tree_xml, space="  ")
    return ET.tostring(robot, encoding="unicode")


def build_icub_urdf(cfg: Mapping[str, Any] | None = None) -> Path:
    """Build (or fetch from the cache) the vmtorch iCub URDF and return its path.

    Args:
        cfg: optional mapping (dict or ``DictConfig``) with keys ``model`` (icub-models model name, default
            ``"iCubGazeboV2_5"``) and ``cache_dir`` (default ``$VMTORCH_CACHE_DIR/urdf`` or
            ``~/.cache/vmtorch/urdf``).
    Returns:
        Path of the URDF file (absolute mesh paths). The file name carries a hash of the source URDF, the
        generator version and the config, so a changed input never returns a stale file. Safe to call from
        parallel workers (atomic write).
    """
    import icub_models

    c = _resolve_cfg(cfg)
    try:
        src = Path(icub_models.get_model_file(c["model"]))
    except Exception as e:  # icub_models raises various errors for unknown names
        raise ValueError(f"icub-models has no model {c['model']!r}: {e}") from None
    if not src.is_file():
        raise FileNotFoundError(f"icub-models model file {src} does not exist")
    share = icub_share_dir()
    h = hashlib.sha256()
    h.update(src.read_bytes())
    key = {"gen": GENERATOR_VERSION, "model": c["model"], "share": str(share)}
    if c["left_arm"]:
        key["left_arm"] = True
    h.update(json.dumps(key).encode())
    h.update(Path(__file__).read_bytes())  # any change of this generator invalidates the cache
    h.update(Path(J.__file__).read_bytes())
    out_dir = _cache_dir(c)
    out = out_dir / f"icub_vmtorch_{h.hexdigest()[:16]}.urdf"
    fallback = Path(tempfile.gettempdir()) / "vmtorch" / "urdf" / out.name
    for candidate in (out, fallback):
        if candidate.is_file():
            return candidate
    text = _generate(src, share, left_arm=bool(c["left_arm"]))
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError:  # read-only home (some CI runners): fall back to the temp folder
        out_dir = Path(tempfile.gettempdir()) / "vmtorch" / "urdf"
        out_dir.mkdir(parents=True, exist_ok=True)
        out = out_dir / out.name
    fd, tmp = tempfile.mkstemp(dir=out_dir, suffix=".urdf.tmp")
    with os.fdopen(fd, "w") as f:
        f.write('<?xml version="1.0"?>\n')
        f.write(text)
    os.replace(tmp, out)
    return out
