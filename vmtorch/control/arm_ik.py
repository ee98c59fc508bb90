"""Arm inverse kinematics with a rest-posture secondary task (the arm command of the CDS controller).

The arm DS gives the next Cartesian palm position (Algorithm 1); this solver finds the 7 right-arm joints that
put the ``r_palm`` frame there with the grasp orientation, while staying near a rest posture::

    dq = J^+ e + (I - J^+ J) k_rest (q_rest - q)         J^+ = J^T (J J^T + lambda^2 I)^-1   (damped pseudo-inverse)

``e`` stacks the position error [m] and the orientation error (rotation vector of ``R* R^T``, weighted by
``rot_weight`` metres per radian); ``J`` (6, 7) is the palm Jacobian of the differentiable kinematics
(``ICubKinematics.palm_jacobian``, pytorch-kinematics), arm columns only (the torso stays where it is). The
null-space term is the secondary task: among the joint vectors that reach the palm target it prefers those
close to ``q_rest`` (no drift of the redundant joint, no thrashing). Iterates are clipped to the joint limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from vmtorch.sim.joints import limits

__all__ = ["ArmIK", "ArmIKResult"]


@dataclass
class ArmIKResult:
    q_arm: np.ndarray  # (7,) radians, inside the limits
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    success: bool


class ArmIK:
    """Damped least squares + null-space rest posture (see the module docstring).

    Args:
        kinematics: ``ICubKinematics`` (default: new float64 one).
        q_rest: (7,) rest posture of the secondary task [rad].
        k_rest: gain of the secondary task per iteration (0 disables it).
        rot_weight: metres per radian of orientation error.
        damping: DLS damping lambda.
        pos_tol_m, rot_tol_rad: success thresholds.
        max_iter: iterations per call (warm-started from the current joints, a control cycle needs few).
    """

    def __init__(self, kinematics=None, q_rest=None, k_rest: float = 0.05, rot_weight: float = 0.3,
                 damping: float = 0.02, pos_tol_m: float = 1e-3, rot_tol_rad: float = 2e-2, max_iter: int = 30):
        if kinematics is None:
            from vmtorch.sim.kinematics import ICubKinematics

            kinematics = ICubKinematics(dtype=torch.float64)
        self.kin = kinematics
        self.lo, self.hi = limits("arm")
        self.q_rest = np.radians([-30.0, 30.0, 0.0, 60.0, 0.0, 0.0, 0.0]) if q_rest is None else np.asarray(q_rest, float)
        if self.q_rest.shape != (7,):
            raise ValueError(f"q_rest must be (7,), got {self.q_rest.shape}")
        self.k_rest, self.rot_weight, self.damping = float(k_rest), float(rot_weight), float(damping)
        self.pos_tol_m, self.rot_tol_rad, self.max_iter = float(pos_tol_m), float(rot_tol_rad), int(max_iter)

    def fk(self, q_torso, q_arm) -> np.ndarray:
        """(4, 4) palm pose."""
        dt = self.kin.dtype
        with torch.no_grad():
            return self.kin.palm(torch.as_tensor(q_torso, dtype=dt).reshape(1, 3),
                                 torch.as_tensor(q_arm, dtype=dt).reshape(1, 7))[0].numpy()

    def solve(self, position, rotation, q_torso, q0, max_iter: int | None = None, q_rest=None) -> ArmIKResult:
        """Arm joints for palm ``position`` (3,) and ``rotation`` (3, 3) (None: position only), from ``q0`` (7,);
        ``q_rest`` (7,) overrides the rest posture of the secondary task for this call."""
        position = np.asarray(position, dtype=np.float64)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ValueError(f"position must be a finite (3,) vector, got {position}")
        q = np.clip(np.asarray(q0, dtype=np.float64), self.lo, self.hi)
        if q.shape != (7,):
            raise ValueError(f"q0 must be (7,), got {q.shape}")
        if q_rest is None:
            q_rest = self.q_rest
        else:
            q_rest = np.asarray(q_rest, dtype=np.float64)
            if q_rest.shape != (7,) or not np.all(np.isfinite(q_rest)):
                raise ValueError(f"q_rest must be a finite (7,) vector, got {q_rest}")
        dt = self.kin.dtype
        Qt = torch.as_tensor(q_torso, dtype=dt).reshape(1, 3)
        e_p = e_r = np.inf
        it = 0
        for it in range(1, (max_iter or self.max_iter) + 1):
            Qa = torch.as_tensor(q, dtype=dt).reshape(1, 7)
            with torch.no_grad():
                T = self.kin.palm(Qt, Qa)[0].numpy()
                Jac = self.kin.palm_jacobian(Qt, Qa)[0].numpy()[:, 3:]  # (6, 7) arm columns
            err_p = position - T[:3, 3]
            err_r = Rotation.from_matrix(rotation @ T[:3, :3].T).as_rotvec() if rotation is not None else np.zeros(3)
            e_p, e_r = float(np.linalg.norm(err_p)), float(np.linalg.norm(err_r))
            if e_p < self.pos_tol_m and e_r < self.rot_tol_rad:
                break
            if rotation is not None:
                A, e = np.vstack([Jac[:3], self.rot_weight * Jac[3:]]), np.concatenate([err_p, self.rot_weight * err_r])
            else:
                A, e = Jac[:3], err_p
            Jp = A.T @ np.linalg.inv(A @ A.T + self.damping**2 * np.eye(len(e)))  # (7, m)
            dq = Jp @ e + (np.eye(7) - Jp @ A) @ (self.k_rest * (q_rest - q))
            step = np.abs(dq).max()
            if step > 0.2:
                dq *= 0.2 / step
            q = np.clip(q + dq, self.lo, self.hi)
        ok = e_p < self.pos_tol_m and (rotation is None or e_r < self.rot_tol_rad)
        return ArmIKResult(q_arm=q, position_error_m=e_p, rotation_error_rad=e_r, iterations=it, success=bool(ok))
