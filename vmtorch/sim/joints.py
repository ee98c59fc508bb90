"""Joint groups of the simulated iCub: names, URDF joint names, limits (radians) and the hand coupling law.

The group order is fixed by ``docs/conventions.md``:

* ``torso`` (3): torso_pitch, torso_roll, torso_yaw
* ``head`` (6): neck_pitch, neck_roll, neck_yaw, eyes_tilt, eyes_version, eyes_vergence
* ``arm`` (7, right): shoulder_pitch, shoulder_roll, shoulder_yaw, elbow, wrist_prosup, wrist_pitch, wrist_yaw
* ``hand`` (9, right): the nine hand motors of the iCub
* ``proj`` (9): torso (3) + head (6), the inputs of projection learning (thesis chapter 5).

Limits are those configured on the real robot (``../shared/icub-facts.md``: "Head joint limits", "Limits
configured on a real robot", hand motor ranges), converted from degrees to radians.

The two eye motors are virtual: the physical joints are the two eye pans,
``left_pan = version + vergence / 2`` and ``right_pan = version - vergence / 2`` (``eye_pans``). Positive pan
turns an eye towards the robot's right (+y of the root frame), so positive vergence converges the eyes.

The nine hand motors drive 19 physical finger joints through the robot's coupling law (``hand_coupling``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "GROUPS",
    "URDF_JOINTS",
    "EYE_PAN_JOINTS",
    "FINGER_JOINTS",
    "FINGER_LIMITS_DEG",
    "LIMITS_DEG",
    "limits",
    "check_in_limits",
    "check_vector",
    "eye_pans",
    "eye_motors",
    "hand_coupling",
    "finger_limits",
]

GROUPS: dict[str, tuple[str, ...]] = {
    "torso": ("torso_pitch", "torso_roll", "torso_yaw"),
    "head": ("neck_pitch", "neck_roll", "neck_yaw", "eyes_tilt", "eyes_version", "eyes_vergence"),
    "arm": (
        "shoulder_pitch",
        "shoulder_roll",
        "shoulder_yaw",
        "elbow",
        "wrist_prosup",
        "wrist_pitch",
        "wrist_yaw",
    ),
    "hand": (
        "hand_finger",
        "thumb_oppose",
        "thumb_proximal",
        "thumb_distal",
        "index_proximal",
        "index_distal",
        "middle_proximal",
        "middle_distal",
        "pinky",
    ),
}
GROUPS["proj"] = GROUPS["torso"] + GROUPS["head"]

# URDF joint driven by each group joint; ``None`` marks a virtual motor (eye version / vergence, which act on the
# two eye pans ``EYE_PAN_JOINTS``; hand motors act on ``FINGER_JOINTS`` through ``hand_coupling``).
URDF_JOINTS: dict[str, tuple[str | None, ...]] = {
    "torso": ("torso_pitch", "torso_roll", "torso_yaw"),
    "head": ("neck_pitch", "neck_roll", "neck_yaw", "eyes_tilt", None, None),
    "arm": (
        "r_shoulder_pitch",
        "r_shoulder_roll",
        "r_shoulder_yaw",
        "r_elbow",
        "r_wrist_prosup",
        "r_wrist_pitch",
        "r_wrist_yaw",
    ),
    "hand": (None,) * 9,
}
URDF_JOINTS["proj"] = URDF_JOINTS["torso"] + URDF_JOINTS["head"]

EYE_PAN_JOINTS: tuple[str, str] = ("l_eye_pan", "r_eye_pan")

# Physical finger joints of the right hand (all in the URDF built by ``vmtorch.sim.urdf``), in the order
# returned by ``hand_coupling``. Joint 0 of index/ring/little is ab/adduction, the others flexion.
FINGER_JOINTS: tuple[str, ...] = (
    "r_thumb_0", "r_thumb_1", "r_thumb_2", "r_thumb_3",
    "r_index_0", "r_index_1", "r_index_2", "r_index_3",
    "r_middle_1", "r_middle_2", "r_middle_3",
    "r_ring_0", "r_ring_1", "r_ring_2", "r_ring_3",
    "r_little_0", "r_little_1", "r_little_2", "r_little_3",
)  # fmt: skip

# Real-robot limits in degrees (icub-facts.md), (lo, hi) per joint in group order.
LIMITS_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    "torso": ((-20.0, 70.0), (-30.0, 30.0), (-50.0, 50.0)),
    "head": ((-30.0, 22.0), (-20.0, 20.0), (-45.0, 45.0), (-30.0, 30.0), (-30.0, 30.0), (0.0, 45.0)),
    "arm": ((-95.5, 8.0), (0.0, 160.0), (-32.0, 80.0), (15.0, 106.0), (-60.0, 60.0), (-70.0, 25.0), (-15.0, 35.0)),
    "hand": (
        (10.0, 60.0),
        (10.0, 90.0),
        (0.0, 90.0),
        (0.0, 180.0),
        (0.0, 90.0),
        (0.0, 180.0),
        (0.0, 90.0),
        (0.0, 180.0),
        (0.0, 270.0),
    ),
}
LIMITS_DEG["proj"] = LIMITS_DEG["torso"] + LIMITS_DEG["head"]


def _check_group(group: str) -> None:
    if group not in GROUPS:
        raise ValueError(f"unknown joint group {group!r}; expected one of {sorted(GROUPS)}")


def limits(group: str) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper limits of a group in radians, each ``(n_joints,)``, in group order."""
    _check_group(group)
    lim = np.radians(np.asarray(LIMITS_DEG[group], dtype=np.float64))  # (n, 2)
    return lim[:, 0].copy(), lim[:, 1].copy()


def check_vector(group: str, q: Any) -> np.ndarray:
    """Validate length and finiteness of a joint vector of ``group``; return it as float64 ``(n,)``.

    Raises ``ValueError`` for a wrong shape or a non-finite entry (naming the joint).
    """
    _check_group(group)
    names = GROUPS[group]
    try:
        arr = np.asarray(q.detach().cpu().numpy() if hasattr(q, "detach") else q, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{group} joints must be a numeric vector of length {len(names)}: {e}") from None
    if arr.shape != (len(names),):
        raise ValueError(f"{group} joints must have shape ({len(names)},) {names}, got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{group} joint {names[i]} is not finite ({arr[i]})")
    return arr


def check_in_limits(group: str, q: Any, tol: float = 1e-6) -> np.ndarray:
    """Validate a joint vector of ``group`` (shape, finiteness, limits); return it as float64 ``(n,)``.

    Never clamps: a joint outside ``[lo - tol, hi + tol]`` raises ``ValueError`` naming the joint, its value and
    its range (in radians and degrees). The small default ``tol`` (1e-6 rad) lets joint vectors read back from the
    simulator at a limit be sent again; they are passed on unchanged.
    """
    arr = check_vector(group, q)
    lo, hi = limits(group)
    out = (arr < lo - tol) | (arr > hi + tol)
    if out.any():
        i = int(np.flatnonzero(out)[0])
        name = GROUPS[group][i]
        raise ValueError(
            f"{group} joint {name} = {arr[i]:.6g} rad ({np.degrees(arr[i]):.4g} deg) is outside its range "
            f"[{lo[i]:.6g}, {hi[i]:.6g}] rad ([{np.degrees(lo[i]):.4g}, {np.degrees(hi[i]):.4g}] deg)"
        )
    return arr


def eye_pans(version: Any, vergence: Any) -> tuple[Any, Any]:
    """Pan angles of the two eyes from the eye motors: ``left = version + vergence/2``, ``right = version -
    vergence/2`` (radians; numpy arrays, torch tensors or floats, broadcast elementwise).

    Returns ``(left_pan, right_pan)``.
    """
    return version + 0.5 * vergence, version - 0.5 * vergence


def eye_motors(left_pan: Any, right_pan: Any) -> tuple[Any, Any]:
    """Inverse of ``eye_pans``: ``version = (left + right)/2``, ``vergence = left - right``."""
    return 0.5 * (left_pan + right_pan), left_pan - right_pan


# Finger joint limits implied by the coupling law and the motor ranges (degrees), in FINGER_JOINTS order.
FINGER_LIMITS_DEG: tuple[tuple[float, float], ...] = (
    (10.0, 90.0), (0.0, 90.0), (0.0, 90.0), (0.0, 90.0),            # thumb 0..3
    (-20.0 + 10.0 / 3.0, 0.0), (0.0, 90.0), (0.0, 90.0), (0.0, 90.0),  # index 0..3
    (0.0, 90.0), (0.0, 90.0), (0.0, 90.0),                          # middle 1..3
    (0.0, 20.0 - 10.0 / 3.0), (0.0, 90.0), (0.0, 90.0), (0.0, 90.0),  # ring 0..3
    (0.0, 20.0 - 10.0 / 3.0), (0.0, 90.0), (0.0, 90.0), (0.0, 90.0),  # little 0..3
)  # fmt: skip


def finger_limits() -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper limits of the 19 physical finger joints (radians), ``FINGER_JOINTS`` order."""
    lim = np.radians(np.asarray(FINGER_LIMITS_DEG, dtype=np.float64))
    return lim[:, 0].copy(), lim[:, 1].copy()


def hand_coupling(m: Any) -> Any:
    """Physical finger joint angles from the 9 hand motors (the iCub coupling law, icub-facts.md).

    ``thumb_0 = oppose``, ``thumb_1 = proximal``, ``thumb_2 = thumb_3 = distal/2``;
    ``index_0 = -(20 deg - finger/3)``, ``index_1 = index_proximal``, ``index_2 = index_3 = index_distal/2``;
    ``middle_1 = middle_proximal``, ``middle_2 = middle_3 = middle_distal/2``;
    ``ring_0 = little_0 = 20 deg - finger/3``; ``ring_1..3 = little_1..3 = pinky/3``.

    Args:
        m: (..., 9) motor angles in radians (numpy array or torch tensor), ``GROUPS["hand"]`` order.
    Returns:
        (..., 19) finger joint angles in radians, ``FINGER_JOINTS`` order, same array type as ``m``.
        Linear in ``m``, so differentiable through torch.
    """
    is_torch = hasattr(m, "detach")
    if not is_torch:
        m = np.asarray(m, dtype=np.float64)
    if m.shape[-1:] != (9,):
        raise ValueError(f"hand motors must have shape (..., 9), got {tuple(m.shape)}")
    fin, opp, tprox, tdist, iprox, idist, mprox, mdist, pinky = (m[..., i] for i in range(9))
    abd = np.radians(20.0) - fin / 3.0  # ab/adduction of index (negative side), ring and little
    cols = [
        opp, tprox, tdist / 2, tdist / 2,
        -abd, iprox, idist / 2, idist / 2,
        mprox, mdist / 2, mdist / 2,
        abd, pinky / 3, pinky / 3, pinky / 3,
        abd, pinky / 3, pinky / 3, pinky / 3,
    ]  # fmt: skip
    if is_torch:
        import torch

        return torch.stack(cols, dim=-1)
    return np.stack(cols, axis=-1)
