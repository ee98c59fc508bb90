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
    q_torso: np.ndarray | None = None  # (3,) torso joints (changed only in the torso_dofs of the solver)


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
        torso_dofs: torso joints (indices into torso_pitch, torso_roll, torso_yaw) the solver may move too
            (default none: the torso stays where it is). Their rest posture is the ``q_torso`` of each call's
            ``q_torso_rest`` (default: the torso given to ``solve``); their motion costs ``torso_cost`` times
            more than an arm joint's (weighted minimum-norm step), so the torso helps only where the arm alone
            cannot reach (a lean towards a near or far target). ``torso_range`` (n_dofs, 2) [rad]: tighter limits
            for them (e.g. a torso pitch that keeps the table in the head's field of view).
    """

    def __init__(self, kinematics=None, q_rest=None, k_rest: float = 0.05, rot_weight: float = 0.3,
                 damping: float = 0.02, pos_tol_m: float = 1e-3, rot_tol_rad: float = 2e-2, max_iter: int = 30,
                 torso_dofs=(), torso_cost: float = 4.0, torso_range=None):
        if kinematics is None:
            from vmtorch.sim.kinematics import ICubKinematics

            kinematics = ICubKinematics(dtype=torch.float64)
        self.kin = kinematics
        self.lo, self.hi = limits("arm")
        self.q_rest = np.radians([-30.0, 30.0, 0.0, 60.0, 0.0, 0.0, 0.0]) if q_rest is None else np.asarray(q_rest, float)
        if self.q_rest.shape != (7,):
            raise ValueError(f"q_rest must be (7,), got {self.q_rest.shape}")
        self.torso_dofs = tuple(int(i) for i in torso_dofs)
        if any(i not in (0, 1, 2) for i in self.torso_dofs) or len(set(self.torso_dofs)) != len(self.torso_dofs):
            raise ValueError(f"torso_dofs must be distinct indices in 0..2, got {torso_dofs}")
        if not torso_cost > 0:
            raise ValueError(f"torso_cost must be > 0, got {torso_cost}")
        self.torso_cost = float(torso_cost)
        t_lo, t_hi = limits("torso")
        if torso_range is not None:  # (n_dofs, 2) tighter limits of the torso dofs [rad]
            rng = np.asarray(torso_range, dtype=np.float64).reshape(len(self.torso_dofs), 2)
            t_lo, t_hi = t_lo.copy(), t_hi.copy()
            for j, (a, b) in zip(self.torso_dofs, rng):
                if not (t_lo[j] <= a < b <= t_hi[j]):
                    raise ValueError(f"torso_range {np.degrees(rng).tolist()} deg must lie inside the torso limits")
                t_lo[j], t_hi[j] = a, b
        self.t_lo, self.t_hi = t_lo, t_hi
        self.k_rest, self.rot_weight, self.damping = float(k_rest), float(rot_weight), float(damping)
        self.pos_tol_m, self.rot_tol_rad, self.max_iter = float(pos_tol_m), float(rot_tol_rad), int(max_iter)

    def fk(self, q_torso, q_arm) -> np.ndarray:
        """(4, 4) palm pose."""
        dt = self.kin.dtype
        with torch.no_grad():
            return self.kin.palm(torch.as_tensor(q_torso, dtype=dt).reshape(1, 3),
                                 torch.as_tensor(q_arm, dtype=dt).reshape(1, 7))[0].numpy()

    def solve(self, position, rotation, q_torso, q0, max_iter: int | None = None, q_rest=None,
              q_torso_rest=None) -> ArmIKResult:
        """Arm joints for palm ``position`` (3,) and ``rotation`` (3, 3) (None: position only), from ``q0`` (7,)
        and ``q_torso`` (3,); ``q_rest`` (7,) overrides the arm rest posture for this call, ``q_torso_rest`` (3,)
        the rest posture of the ``torso_dofs`` (default ``q_torso``)."""
        position = np.asarray(position, dtype=np.float64)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ValueError(f"position must be a finite (3,) vector, got {position}")
        q = np.clip(np.asarray(q0, dtype=np.float64), self.lo, self.hi)
        if q.shape != (7,):
            raise ValueError(f"q0 must be (7,), got {q.shape}")
        q_rest = self.q_rest if q_rest is None else _vec7("q_rest", q_rest, 7)
        qt = _vec7("q_torso", q_torso, 3).copy()
        td = list(self.torso_dofs)
        t_lo, t_hi = self.t_lo, self.t_hi
        qt = np.where(np.isin(np.arange(3), td), np.clip(qt, t_lo, t_hi), qt)
        qt_rest = qt.copy() if q_torso_rest is None else _vec7("q_torso_rest", q_torso_rest, 3)
        # variables x = [torso_dofs, arm (7)], weighted minimum-norm steps: dx = W^-1/2 (A W^-1/2)^+ e
        nv = len(td) + 7
        w_sqrt = np.r_[np.full(len(td), 1.0 / np.sqrt(self.torso_cost)), np.ones(7)]
        lo, hi = np.r_[t_lo[td], self.lo], np.r_[t_hi[td], self.hi]
        x_rest = np.r_[qt_rest[td], q_rest]
        cols = td + list(range(3, 10))
        dt = self.kin.dtype
        e_p = e_r = np.inf
        it = 0
        for it in range(1, (max_iter or self.max_iter) + 1):
            with torch.no_grad():
                Qt = torch.as_tensor(qt, dtype=dt).reshape(1, 3)
                Qa = torch.as_tensor(q, dtype=dt).reshape(1, 7)
                T = self.kin.palm(Qt, Qa)[0].numpy()
                Jac = self.kin.palm_jacobian(Qt, Qa)[0].numpy()[:, cols]  # (6, nv) torso dofs + arm columns
            err_p = position - T[:3, 3]
            err_r = Rotation.from_matrix(rotation @ T[:3, :3].T).as_rotvec() if rotation is not None else np.zeros(3)
            e_p, e_r = float(np.linalg.norm(err_p)), float(np.linalg.norm(err_r))
            if e_p < self.pos_tol_m and e_r < self.rot_tol_rad:
                break
            if rotation is not None:
                A, e = np.vstack([Jac[:3], self.rot_weight * Jac[3:]]), np.concatenate([err_p, self.rot_weight * err_r])
            else:
                A, e = Jac[:3], err_p
            Aw = A * w_sqrt  # (m, nv)
            Jp = Aw.T @ np.linalg.inv(Aw @ Aw.T + self.damping**2 * np.eye(len(e)))  # (nv, m)
            x = np.r_[qt[td], q]
            dz = Jp @ e + (np.eye(nv) - Jp @ Aw) @ (self.k_rest * (x_rest - x) / w_sqrt)
            dx = w_sqrt * dz
            step = np.abs(dx).max()
            if step > 0.2:
                dx *= 0.2 / step
            x = np.clip(x + dx, lo, hi)
            qt[td], q = x[: len(td)], x[len(td):]
        ok = e_p < self.pos_tol_m and (rotation is None or e_r < self.rot_tol_rad)
        return ArmIKResult(q_arm=q, position_error_m=e_p, rotation_error_rad=e_r, iterations=it, success=bool(ok),
                           q_torso=qt)


def _vec7(name: str, v, n: int) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite ({n},) vector, got {v}")
    return a
