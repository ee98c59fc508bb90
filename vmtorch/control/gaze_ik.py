"""Gaze inverse kinematics: head joints that put a 3D point at desired pixels of both eye cameras.

Used by the CDS controller (Algorithm 1: the eye DS gives the next retinal error ``xi_e``; this solver turns it
into neck and eye joints) and by the demonstration generator (saccade end postures).

Problem. For a point ``p`` (root frame, e.g. the triangulated target), torso joints and the current head joints,
find head joints ``q`` (6) such that the projections ``u_r(q), u_l(q)`` of ``p`` reach desired pixels::

    r(q) = [ (u_r(q) - u_r*) / f ; (u_l(q) - u_l*) / f ]            (4,)  normalised image coordinates

Solved by damped, weighted least squares (Gauss-Newton / Levenberg-Marquardt steps) on the five free joints
``(neck_pitch, neck_yaw, eyes_tilt, eyes_version, eyes_vergence)`` (neck roll is kept at its current value, the
iCub gaze controller also keeps the head upright). The Jacobian ``dr/dq`` comes from autograd through the
differentiable kinematics (``ICubKinematics.camera``) and the pinhole model (``vmtorch.sim.camera.project``).
The redundancy (4 residuals of rank ~3, 5 joints) is resolved by the weighted minimum-norm step: moving the neck
costs ``neck_cost`` times more than moving the eyes, so the eyes do most of a small gaze shift and the neck
takes over when the eyes reach their limits. Joints at a limit whose step points outwards are frozen (active set)
and every iterate is clipped to the limits, never beyond.

Optional secondary task (``center_eyes`` > 0, off by default): in the null space of the image residuals, the eye
tilt and version are pulled towards the centre of their range by ``center_eyes`` (fraction per iteration), the
neck taking over the rotation, as the iCub gaze controller and humans do (the eyes lead a gaze shift, the head
follows and re-centres them). Without it the minimum-norm steps can leave the eyes at their version limit with the
neck turned the other way: a fixation that is kept only until the torso moves (a branch near the limits).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from vmtorch.sim.camera import CameraIntrinsics, project
from vmtorch.sim.joints import limits

__all__ = ["GazeIK", "GazeIKResult"]

_FREE = (0, 2, 3, 4, 5)  # neck_pitch, neck_yaw, eyes_tilt, eyes_version, eyes_vergence in the head group
_AT_LIMIT = 1e-4  # [rad] a joint this close to a limit is at it (joints read back from pybullet sit up to ~2e-6 off
# a limit they were reset to: with 1e-9 such a joint was not frozen, its outward step was clipped to nothing and the
# head stayed at its limits, perturb_obstacle trial 37's left-arm gaze)


@dataclass
class GazeIKResult:
    q_head: np.ndarray  # (6,) radians, inside the limits
    error_px: float  # largest distance of the two projections from their desired pixels
    iterations: int
    success: bool  # error_px <= tol_px and the point is in front of both cameras


class GazeIK:
    """Damped least-squares gaze solver (see the module docstring).

    Args:
        kinematics: an ``ICubKinematics`` (float64 recommended; default: a new float64 one).
        intrinsics: (left, right) intrinsics; default the iCub simulator cameras.
        neck_cost: weight of neck motion relative to eye motion in the minimum-norm step (> 0).
        damping: Levenberg-Marquardt damping (normalised image units).
        tol_px: success threshold.
        max_iter: Gauss-Newton iterations per call.
        center_eyes: gain in [0, 1] of the null-space re-centring of the eye tilt and version (0: off).
    """

    def __init__(self, kinematics=None, intrinsics=None, neck_cost: float = 3.0, damping: float = 1e-3,
                 tol_px: float = 0.5, max_iter: int = 8, center_eyes: float = 0.0):
        if kinematics is None:
            from vmtorch.sim.kinematics import ICubKinematics

            kinematics = ICubKinematics(dtype=torch.float64)
        if not neck_cost > 0:
            raise ValueError(f"neck_cost must be > 0, got {neck_cost}")
        self.kin = kinematics
        self.intr = tuple(intrinsics) if intrinsics is not None else (CameraIntrinsics(), CameraIntrinsics())
        lo, hi = limits("head")
        self.lo, self.hi = lo, hi
        w = np.ones(5)
        w[:2] = float(neck_cost)
        self.w_inv = 1.0 / w  # inverse joint weights (5,)
        self.damping, self.tol_px, self.max_iter = float(damping), float(tol_px), int(max_iter)
        if not 0.0 <= center_eyes <= 1.0:
            raise ValueError(f"center_eyes must be in [0, 1], got {center_eyes}")
        self.center_eyes = float(center_eyes)
        self._eyes = np.array([0.0, 0.0, 1.0, 1.0, 0.0])  # of the free joints: eye tilt and version
        self._eye_centre = 0.5 * (lo + hi)[list(_FREE)] * self._eyes

    def at_limit(self, q_head, tol: float = _AT_LIMIT) -> bool:
        """Is any joint the solver moves (neck pitch / yaw, eye tilt / version / vergence) at a joint limit?"""
        q = np.asarray(q_head, dtype=np.float64)[list(_FREE)]
        return bool(np.any(q <= self.lo[list(_FREE)] + tol) or np.any(q >= self.hi[list(_FREE)] - tol))

    def pixels(self, point: np.ndarray, q_torso: np.ndarray, q_head: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Projections (2, 2) = [right, left] of ``point`` (3,) and their depths (2,)."""
        with torch.no_grad():
            uv, z = self._project(torch.as_tensor(q_head, dtype=self.kin.dtype), point, q_torso)
        return uv.numpy(), z.numpy()

    def _project(self, q_head: torch.Tensor, point, q_torso) -> tuple[torch.Tensor, torch.Tensor]:
        dt = self.kin.dtype
        P = torch.as_tensor(point, dtype=dt).reshape(1, 3)
        Qt = torch.as_tensor(q_torso, dtype=dt).reshape(1, 3)
        out_uv, out_z = [], []
        for side, intr in (("right", self.intr[1]), ("left", self.intr[0])):
            T = self.kin.camera(Qt, q_head.reshape(1, 6), side)  # (1, 4, 4)
            uv, z = project(P, T, intr)  # (1, 2), (1,)
            out_uv.append(uv[0])
            out_z.append(z[0])
        return torch.stack(out_uv), torch.stack(out_z)  # (2, 2), (2,)

    def solve(self, point, q_torso, q_head0, uv_right=None, uv_left=None, max_iter: int | None = None) -> GazeIKResult:
        """Head joints that bring ``point`` (3,) to ``uv_right`` / ``uv_left`` (default: the principal points).

        Args:
            point: (3,) root frame [m]; q_torso: (3,); q_head0: (6,) start (current) head joints [rad].
            uv_right, uv_left: (2,) desired pixels.
        """
        point = np.asarray(point, dtype=np.float64)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(f"point must be a finite (3,) vector, got {point}")
        q = np.asarray(q_head0, dtype=np.float64).copy()
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q_head0 must be a finite (6,) vector, got {q_head0}")
        q = np.clip(q, self.lo, self.hi)  # joints read back from the simulator may sit a rounding error outside
        ir, il = self.intr[1], self.intr[0]
        target = np.stack([np.array([ir.cx, ir.cy]) if uv_right is None else np.asarray(uv_right, float),
                           np.array([il.cx, il.cy]) if uv_left is None else np.asarray(uv_left, float)])  # (2, 2)
        f = np.array([[ir.fx, ir.fy], [il.fx, il.fy]])
        free = list(_FREE)
        err_px, it, z = np.inf, 0, np.ones(2)
        n_iter = max_iter or self.max_iter
        for it in range(1, n_iter + 1):
            qt = torch.as_tensor(q, dtype=self.kin.dtype)
            Jfull = torch.autograd.functional.jacobian(lambda x: self._project(x, point, q_torso)[0], qt)  # (2, 2, 6)
            with torch.no_grad():
                uv, zt = self._project(qt, point, q_torso)
            uv, z = uv.numpy(), zt.numpy()
            err_px = float(np.linalg.norm(uv - target, axis=1).max())
            if (err_px <= self.tol_px and (self.center_eyes == 0.0 or it == n_iter)) or np.any(z <= 0):
                break
            r = ((uv - target) / f).reshape(4)  # (4,) normalised image error
            Jn = (Jfull.numpy() / f[:, :, None]).reshape(4, 6)[:, free]  # (4, 5)
            wi = self.w_inv.copy()
            qf, lo, hi = q[free], self.lo[free], self.hi[free]
            for _ in range(len(free)):  # active set: freeze joints at a limit whose step points outwards
                JW = Jn * wi
                Jsharp = wi[:, None] * (Jn.T @ np.linalg.inv(JW @ Jn.T + self.damping**2 * np.eye(4)))  # (5, 4)
                dq = -Jsharp @ r
                if self.center_eyes > 0.0:  # secondary task in the null space of the image residuals
                    sec = -self.center_eyes * (qf - self._eye_centre) * self._eyes
                    dq = dq + (np.eye(5) - Jsharp @ Jn) @ (wi * sec) / wi.max()
                out = ((qf <= lo + _AT_LIMIT) & (dq < 0)) | ((qf >= hi - _AT_LIMIT) & (dq > 0))
                if not out.any():
                    break
                # freeze the joint of the largest outward step only: a joint that points outwards while the others
                # are free may point inwards once it is the others that are frozen (all at once froze the whole
                # head of perturb_obstacle trial 37's left-arm gaze at its limits)
                wi[int(np.argmax(np.where(out, np.abs(dq), -1.0)))] = 0.0
            step = np.abs(dq).max()
            if step > 0.3:  # trust region [rad]
                dq *= 0.3 / step
            q[free] = np.clip(qf + dq, lo, hi)
        return GazeIKResult(q_head=q, error_px=err_px, iterations=it,
                            success=bool(err_px <= self.tol_px and np.all(z > 0)))
