"""Fixation helper for babbling: head joints that put a 3D point on both optical axes.

A data-generation tool (thesis 4.3.2: "by randomly moving the fixation target and by using the fixation behavior
provided by another gaze module (Pattacini, 2011), we obtain training data points"), *not* the gaze controller.

Problem. For a point ``p`` (root frame) and torso joints ``q_torso``, find head joints ``q_head`` (6: neck pitch,
roll, yaw, eyes tilt, version, vergence) within the joint limits such that ``p`` projects onto the principal point
of both cameras (Eq. 4.3 with ``xi_g = 0``)::

    r(q) = [ (u_l - cx_l) / fx_l, (v_l - cy_l) / fy_l, (u_r - cx_r) / fx_r, (v_r - cy_r) / fy_r ] = 0     (4,)

Redundancy. The four residuals have rank 3 (with a common tilt both eyes see the point at v = 0 together) and
the head has 6 joints, so 3 degrees of freedom are left. They are resolved as follows (documented choice):

* neck roll is kept at 0 (the iCub gaze controller also keeps the head upright);
* the eyes take a share ``eye_share`` of the gaze rotation and the neck the rest:
  ``eyes_tilt = k * neck_pitch`` and ``eyes_version = k * neck_yaw`` with ``k = eye_share / (1 - eye_share)``
  (gaze elevation ~ neck pitch + tilt, gaze azimuth ~ neck yaw + version, so the eyes do ``eye_share`` of each).

When a joint would leave its range (e.g. neck pitch for a low target), it stays at its limit and the split is
relaxed: the other joints do the rest.

Solver. Two stages of bounded Levenberg-Marquardt (batched in torch, Jacobians by autograd through the
differentiable kinematics ``ICubKinematics.camera`` and the pinhole ``camera.project``) over the 5 free joints
``x = (neck_pitch, neck_yaw, eyes_tilt, eyes_version, eyes_vergence)``:

1. residual ``[r(q); w * (tilt - k pitch); w * (version - k yaw)]`` (weight ``w`` = ``split_weight``): finds
   the split solution, or the compromise when limits bite;
2. ``r(q)`` alone, starting from stage 1: the damped (minimum-norm) steps drive the pixel error to ~0 while
   moving the split as little as possible.

Bounds: a variable at a limit whose descent direction points outwards is frozen for that step (active set) and
every step is clipped to the box. Failure is explicit: ``FixationResult.success`` is False and ``reason`` says
``behind_camera``, ``at_joint_limit`` (the point is out of reach of the head within its limits, e.g. too close
for the maximal vergence) or ``not_converged``. Unsuccessful draws are restarted once from a geometric
initial guess.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from vmtorch.sim.camera import CameraIntrinsics, project
from vmtorch.sim.joints import GROUPS, limits

__all__ = ["FixationResult", "Fixator", "fixate"]

_FREE = (0, 2, 3, 4, 5)  # indices of (neck_pitch, neck_yaw, eyes_tilt, eyes_version, eyes_vergence) in head (6)


@dataclass
class FixationResult:
    """Result of :func:`fixate` (batched, or unbatched when the point was (3,)).

    Attributes:
        q_head: (B, 6) head joints (radians, ``GROUPS["head"]`` order), inside the joint limits.
        success: (B,) bool, both projections within ``tol_px`` of the principal points.
        error_px: (B,) largest distance of the two projections from their principal points (pixels).
        reason: B strings (one string for an unbatched point): ``"ok"``, ``"behind_camera"``,
            ``"at_joint_limit"`` or ``"not_converged"``.
        iterations: total LM iterations used.
    """

    q_head: torch.Tensor
    success: torch.Tensor
    error_px: torch.Tensor
    reason: list[str] | str
    iterations: int


def _as_batch(x, n: int, name: str, dtype=torch.float64) -> tuple[torch.Tensor, bool]:
    t = torch.as_tensor(x, dtype=dtype)
    if t.ndim == 1:
        t, single = t[None], True
    else:
        single = False
    if t.ndim != 2 or t.shape[-1] != n:
        raise ValueError(f"{name} must have shape ({n},) or (B, {n}), got {tuple(torch.as_tensor(x).shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} contains non-finite values")
    return t, single


class Fixator:
    """Reusable fixation solver (holds the kinematics and the intrinsics); see the module docstring.

    Args:
        kinematics: an ``ICubKinematics`` (default: a new one).
        intrinsics: ``(left, right)`` camera intrinsics (default: iCub simulator cameras).
        eye_share: fraction of gaze rotation done by the eyes (0 <= eye_share < 1).
        split_weight: weight of the split residuals in stage 1 (dimensionless, residuals are in radians).
        tol_px: success threshold on the pixel error.
        max_iter: LM iterations per stage.
        version_sign: the split's azimuth part is ``version = version_sign * k * yaw``. In this kinematics a positive
            neck yaw and a positive version turn the gaze to opposite sides, so ``-1`` is the rule of the module
            docstring (the eyes take ``eye_share`` of the rotation) and ``+1`` (the default, kept for the data sets
            babbled with it) makes the eyes counter-rotate against the neck.
        exact_split: False (default): the two stages of the module docstring (the split is a soft preference).
            True: the split rule holds exactly (the rule of the gaze map's saccade targets,
            ``vmtorch.models.imle_training.sample_gaze_kinematic``): stage 2 keeps the split residuals with weight
            ``exact_weight``, then tilt and version are set on the rule; a point whose split-rule fixation leaves
            the joint limits fails (``at_joint_limit``) instead of relaxing the split.
        exact_weight: weight of the split residuals in the exact mode's stage 2.
    """

    def __init__(
        self,
        kinematics=None,
        intrinsics: Sequence[CameraIntrinsics] | None = None,
        eye_share: float = 0.3,
        split_weight: float = 0.1,
        tol_px: float = 0.05,
        max_iter: int = 40,
        version_sign: float = 1.0,
        exact_split: bool = False,
        exact_weight: float = 100.0,
    ):
        if kinematics is None:
            from vmtorch.sim.kinematics import ICubKinematics

            # The solver works in float64 (inputs are converted by _as_batch), so the default chain is float64 too.
            kinematics = ICubKinematics(dtype=torch.float64)
        if not 0.0 <= eye_share < 1.0:
            raise ValueError(f"eye_share must be in [0, 1), got {eye_share}")
        self.kin = kinematics
        self.intr = tuple(intrinsics) if intrinsics is not None else (CameraIntrinsics(), CameraIntrinsics())
        if len(self.intr) != 2:
            raise ValueError("intrinsics must be a (left, right) pair")
        self.k = eye_share / (1.0 - eye_share)
        self.w = float(split_weight)
        self.tol_px = float(tol_px)
        self.max_iter = int(max_iter)
        if float(version_sign) not in (1.0, -1.0):
            raise ValueError(f"version_sign must be 1 or -1, got {version_sign}")
        self.kv = float(version_sign) * self.k  # version = kv * yaw on the split
        self.exact_split = bool(exact_split)
        self.exact_weight = float(exact_weight)
        lo, hi = limits("head")
        self.head_lo = torch.as_tensor(lo)
        self.head_hi = torch.as_tensor(hi)
        self.lo = self.head_lo[list(_FREE)]  # (5,)
        self.hi = self.head_hi[list(_FREE)]
        tlo, thi = limits("torso")
        self.torso_lo, self.torso_hi = torch.as_tensor(tlo), torch.as_tensor(thi)

    # --- pieces -------------------------------------------------------------------------------------------------

    @staticmethod
    def to_head(x: torch.Tensor) -> torch.Tensor:
        """(B, 5) free joints -> (B, 6) head joints with neck roll = 0."""
        zero = torch.zeros_like(x[:, :1])
        return torch.cat([x[:, :1], zero, x[:, 1:]], dim=1)

    def pixels(self, point: torch.Tensor, q_torso: torch.Tensor, q_head: torch.Tensor):
        """Pixels (B, 2, 2) [left, right] x (u, v) and depths (B, 2) of ``point`` (B, 3)."""
        uv, z = [], []
        for side, intr in zip(("left", "right"), self.intr):
            T = self.kin.camera(q_torso, q_head, side)  # (B, 4, 4)
            px, d = project(point, T, intr)  # (B, 2), (B,)
            uv.append(px)
            z.append(d)
        return torch.stack(uv, 1), torch.stack(z, 1)

    def _proj_residual(self, point, q_torso, x):
        uv, z = self.pixels(point, q_torso, self.to_head(x))  # (B, 2, 2), (B, 2)
        c = torch.tensor([[i.cx, i.cy] for i in self.intr], dtype=x.dtype)  # (2, 2)
        f = torch.tensor([[i.fx, i.fy] for i in self.intr], dtype=x.dtype)
        return ((uv - c) / f).reshape(-1, 4), uv, z  # (B, 4) normalised image error ~ radians

    def _split_residual(self, x, w: float):
        pitch, yaw, tilt, version = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
        return w * torch.stack([tilt - self.k * pitch, version - self.kv * yaw], 1)  # (B, 2)

    def _residual_and_jacobian(self, point, q_torso, x, with_split: bool, w: float | None = None):
        """Residual (B, R) and its Jacobian (B, R, 5) w.r.t. the free joints, by autograd.

        One backward pass gives all 4 rows: the batch is replicated 4 times and copy ``k`` contributes only its
        residual ``k`` to the summed objective (samples are independent, so d(sum_b r_bk)/dx_b = dr_bk/dx_b).
        """
        B = x.shape[0]
        xr = x.detach().repeat(4, 1).requires_grad_(True)  # (4B, 5)
        r4, _, _ = self._proj_residual(point.repeat(4, 1), q_torso.repeat(4, 1), xr)  # (4B, 4)
        r4 = r4.view(4, B, 4)
        sel = torch.stack([r4[k, :, k] for k in range(4)])  # (4, B)
        (g,) = torch.autograd.grad(sel.sum(), xr)
        J = g.view(4, B, 5).transpose(0, 1)  # (B, 4, 5)
        r = r4[0].detach()  # (B, 4)
        if with_split:
            w = self.w if w is None else w
            rs = self._split_residual(x.detach(), w)  # (B, 2)
            Js = torch.zeros(B, 2, 5, dtype=x.dtype)
            Js[:, 0, 2], Js[:, 0, 0] = w, -w * self.k
            Js[:, 1, 3], Js[:, 1, 1] = w, -w * self.kv
            r, J = torch.cat([r, rs], 1), torch.cat([J, Js], 1)
        return r, J

    def _lm(self, point, q_torso, x, with_split: bool, w: float | None = None) -> tuple[torch.Tensor, int]:
        """Bounded Levenberg-Marquardt on (B, 5) free joints; returns the solution and the iterations used.

        Each sample leaves the batch when it is done: pixel error below 1e-4 px (projection stage), or no
        progress for 3 iterations in a row (steps below 1e-9 rad, accepted steps gaining less than
        1e-14 + 1e-6 cost, or rejected steps with a damping already >= 1), or a saturated damping.
        """
        B = x.shape[0]
        x = x.clone()
        mu = torch.full((B,), 1e-4, dtype=x.dtype)
        r, J = self._residual_and_jacobian(point, q_torso, x, with_split, w)  # (B, R), (B, R, 5)
        cost = 0.5 * (r**2).sum(1)  # (B,)
        stall = torch.zeros(B, dtype=torch.long)
        active = torch.ones(B, dtype=torch.bool)
        f_min = min(min(i.fx, i.fy) for i in self.intr)
        it = 0
        for it in range(1, self.max_iter + 1):
            idx = torch.nonzero(active).squeeze(1)
            xa, ra, Ja = x[idx], r[idx], J[idx]
            g = torch.einsum("brn,br->bn", Ja, ra)  # (b, 5) gradient of the cost
            # Active set: a variable at a bound whose descent direction (-g) points outwards is frozen.
            at_lo = (xa <= self.lo + 1e-10) & (g > 0)
            at_hi = (xa >= self.hi - 1e-10) & (g < 0)
            free = (~(at_lo | at_hi)).to(x.dtype)  # (b, 5)
            Jf = Ja * free[:, None, :]
            g = g * free
            H = Jf.transpose(1, 2) @ Jf  # (b, 5, 5) Gauss-Newton Hessian
            # Marquardt damping (scaled by the Hessian diagonal) plus a small absolute floor; frozen variables get a
            # unit diagonal so that their step is exactly 0 and the system stays well posed. The damping also
            # regularises the rank-3 projection Jacobian (both v rows coincide), giving minimum-norm-like steps.
            diag = torch.diagonal(H, dim1=1, dim2=2)
            A = H + mu[idx, None, None] * torch.diag_embed(diag + 1e-9) + torch.diag_embed(1.0 - free)
            step = -torch.linalg.solve(A, g)  # (b, 5)
            x_new = torch.minimum(torch.maximum(xa + step, self.lo), self.hi)
            r_new, J_new = self._residual_and_jacobian(point[idx], q_torso[idx], x_new, with_split, w)
            cost_new = 0.5 * (r_new**2).sum(1)
            better = cost_new < cost[idx]
            gain = torch.where(better, cost[idx] - cost_new, torch.zeros_like(cost_new))
            x[idx] = torch.where(better[:, None], x_new, xa)
            r[idx] = torch.where(better[:, None], r_new, ra)
            J[idx] = torch.where(better[:, None, None], J_new, Ja)
            cost[idx] = torch.where(better, cost_new, cost[idx])
            mu[idx] = torch.where(better, (mu[idx] / 3.0).clamp_min(1e-9), (mu[idx] * 4.0).clamp_max(1e9))
            # no progress: an accepted step that gains (almost) nothing, or a rejected one once the damping is large
            # (a rejected step with a small damping neither counts nor resets: LM often alternates them)
            tiny = (gain < 1e-14 + 1e-6 * cost[idx]) | (step.abs().max(1).values < 1e-9)
            progress = better & ~tiny
            no_progress = (better & tiny) | (~better & (mu[idx] >= 1.0))
            stall[idx] = torch.where(progress, torch.zeros_like(stall[idx]), stall[idx] + no_progress.long())
            done = (stall[idx] >= 3) | (mu[idx] >= 1e9)
            if not with_split:
                done |= r[idx, :4].abs().max(1).values * f_min < 1e-4
            active[idx] = ~done
            if not bool(active.any()):
                break
        return x.detach(), it

    def initial_guess(self, point: torch.Tensor, q_torso: torch.Tensor) -> torch.Tensor:
        """(B, 5) geometric guess: eyes (version, tilt) point at the target seen from the head at rest, vergence
        from its distance; the neck starts at 0."""
        q0 = torch.zeros(point.shape[0], 6, dtype=point.dtype)
        with torch.no_grad():
            T_l = self.kin.camera(q_torso, q0, "left")
            T_r = self.kin.camera(q_torso, q0, "right")
            mid = 0.5 * (T_l[:, :3, 3] + T_r[:, :3, 3])  # (B, 3) cyclopean eye
            R = T_l[:, :3, :3]  # both cameras share the orientation at zero vergence
            d = torch.einsum("bji,bj->bi", R, point - mid)  # (B, 3) in the camera frame
            baseline = (T_l[:, :3, 3] - T_r[:, :3, 3]).norm(dim=1)
            az = torch.atan2(d[:, 0], d[:, 2])
            el = torch.atan2(-d[:, 1], d[:, 2])
            verg = 2.0 * torch.atan2(0.5 * baseline, d.norm(dim=1))
        x = torch.stack([torch.zeros_like(az), torch.zeros_like(az), el, az, verg], 1)
        return torch.minimum(torch.maximum(x, self.lo), self.hi)

    def solve(self, point, q_torso, q_head0=None) -> FixationResult:
        """See :func:`fixate`."""
        P, single = _as_batch(point, 3, "point_root")
        B = P.shape[0]
        Qt, _ = _as_batch(q_torso, 3, "q_torso")
        if Qt.shape[0] == 1 and B > 1:
            Qt = Qt.expand(B, 3)
        if Qt.shape[0] != B:
            raise ValueError(f"q_torso batch {Qt.shape[0]} does not match point batch {B}")
        bad = (Qt < self.torso_lo - 1e-9) | (Qt > self.torso_hi + 1e-9)
        if bad.any():
            b, j = map(int, torch.nonzero(bad)[0])
            raise ValueError(f"q_torso[{b}] joint {GROUPS['torso'][j]} = {Qt[b, j]:.4g} rad is outside its limits")
        if q_head0 is None:
            x0 = self.initial_guess(P, Qt)
        else:
            Q0, _ = _as_batch(q_head0, 6, "q_head0")
            if Q0.shape[0] == 1 and B > 1:
                Q0 = Q0.expand(B, 6)
            if Q0.shape[0] != B:
                raise ValueError(f"q_head0 batch {Q0.shape[0]} does not match point batch {B}")
            bad = (Q0 < self.head_lo - 1e-9) | (Q0 > self.head_hi + 1e-9)
            if bad.any():
                b, j = map(int, torch.nonzero(bad)[0])
                raise ValueError(f"q_head0[{b}] joint {GROUPS['head'][j]} = {Q0[b, j]:.4g} rad is outside its limits")
            x0 = Q0[:, list(_FREE)].clone()
        x, err, ok, z, iters = self._run(P, Qt, x0)
        if q_head0 is not None and not bool(ok.all()):  # restart the failures from the geometric guess
            idx = torch.nonzero(~ok).squeeze(1)
            x2, err2, ok2, z2, it2 = self._run(P[idx], Qt[idx], self.initial_guess(P[idx], Qt[idx]))
            iters += it2
            use = err2 < err[idx]
            x[idx[use]], err[idx[use]], ok[idx[use]], z[idx[use]] = x2[use], err2[use], ok2[use], z2[use]
        reason = []
        for b in range(B):
            if bool(ok[b]):
                reason.append("ok")
            elif bool((z[b] <= 0).any()):
                reason.append("behind_camera")
            elif bool(((x[b] <= self.lo + 1e-8) | (x[b] >= self.hi - 1e-8)).any()):
                reason.append("at_joint_limit")
            else:
                reason.append("not_converged")
        q = self.to_head(x)
        if single:
            return FixationResult(q[0], ok[0], err[0], reason[0], iters)
        return FixationResult(q, ok, err, reason, iters)

    def _run(self, P, Qt, x0):
        x, it1 = self._lm(P, Qt, x0, with_split=True)
        if self.exact_split:  # keep the split (strong weight), then put tilt and version exactly on the rule
            x, it2 = self._lm(P, Qt, x, with_split=True, w=self.exact_weight)
            x = x.clone()
            x[:, 2], x[:, 3] = self.k * x[:, 0], self.kv * x[:, 1]
            x = torch.minimum(torch.maximum(x, self.lo), self.hi)
        else:
            x, it2 = self._lm(P, Qt, x, with_split=False)
        with torch.no_grad():
            _, uv, z = self._proj_residual(P, Qt, x)
            c = torch.tensor([[i.cx, i.cy] for i in self.intr], dtype=x.dtype)
            err = (uv - c).norm(dim=2).max(dim=1).values  # (B,) px
            ok = (err <= self.tol_px) & (z > 0).all(dim=1)
        return x, err, ok, z, it1 + it2


def fixate(point_root, q_torso, q_head0=None, fixator: Fixator | None = None) -> FixationResult:
    """Head joints that put ``point_root`` on both optical axes (see the module docstring for the method).

    Args:
        point_root: (3,) or (B, 3) point(s) in the root frame (m).
        q_torso: (3,) or (B, 3) torso joints (rad), within limits.
        q_head0: optional (6,) or (B, 6) starting head joints (e.g. the current configuration), within limits.
        fixator: a configured :class:`Fixator` (reuse it: it holds the kinematics); default settings otherwise.
    Returns:
        :class:`FixationResult`; ``q_head`` is (6,) for a (3,) point. Never raises for an unreachable point: check
        ``success`` and ``reason``. Raises ``ValueError`` for bad shapes, non-finite values or joints out of range.
    """
    return (fixator or Fixator()).solve(point_root, q_torso, q_head0)
