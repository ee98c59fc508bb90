"""Differentiable forward kinematics of the simulated iCub (pytorch-kinematics on the same URDF pybullet loads).

Three serial chains from ``root_link`` (conventions in ``docs/conventions.md``):

* ``palm``:  torso (3) + right arm (7)                        -> ``r_palm``
* ``left``:  torso (3) + neck (3) + eyes_tilt + ``l_eye_pan`` -> ``l_eye_camera`` (optical frame)
* ``right``: torso (3) + neck (3) + eyes_tilt + ``r_eye_pan`` -> ``r_eye_camera`` (optical frame)

The head joint group is ``(neck_pitch, neck_roll, neck_yaw, eyes_tilt, eyes_version, eyes_vergence)``; the two
physical pan joints follow the iCub coupling (thesis 3.2.4, iKin ``iCubEye``)::

    left_pan = version + vergence / 2,    right_pan = version - vergence / 2

Everything is batched (batch first), differentiable, and follows ``.to(device/dtype)`` of the module.
Joint values are not range-checked here (FK is also useful outside the limits, e.g. for optimisation);
``vmtorch.sim.joints`` holds the limits and the robot enforces them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import pytorch_kinematics as pk
import torch
from torch import nn

from vmtorch.sim.camera import CameraIntrinsics
from vmtorch.sim.camera import project as project_pinhole
from vmtorch.sim.joints import EYE_PAN_JOINTS, URDF_JOINTS, eye_pans

__all__ = [
    "ICubKinematics",
    "fk_throughput",
    "TORSO_JOINTS",
    "NECK_JOINTS",
    "ARM_JOINTS",
    "EYE_JOINTS",
    "LINKS",
    "SIDES",
]

# URDF joint names, in the order of the joint groups of docs/conventions.md (from vmtorch.sim.joints).
TORSO_JOINTS: tuple[str, ...] = tuple(URDF_JOINTS["torso"])
NECK_JOINTS: tuple[str, ...] = tuple(URDF_JOINTS["head"][:3])
ARM_JOINTS: tuple[str, ...] = tuple(URDF_JOINTS["arm"])
EYE_JOINTS = {
    "left": (URDF_JOINTS["head"][3], EYE_PAN_JOINTS[0]),  # eyes_tilt, l_eye_pan
    "right": (URDF_JOINTS["head"][3], EYE_PAN_JOINTS[1]),  # eyes_tilt, r_eye_pan
}
LINKS = {"root": "root_link", "palm": "r_palm", "left": "l_eye_camera", "right": "r_eye_camera"}
SIDES = ("left", "right")

Side = Literal["left", "right"]


def _check_group(name: str, q: torch.Tensor, dim: int, batch: int | None = None) -> None:
    if not isinstance(q, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape (B, {dim}), got {type(q).__name__}")
    if q.ndim != 2 or q.shape[1] != dim:
        raise ValueError(f"{name} must have shape (B, {dim}), got {tuple(q.shape)}")
    if batch is not None and q.shape[0] != batch:
        raise ValueError(f"{name} has batch size {q.shape[0]}, expected {batch} (same as the other joint groups)")
    if not torch.isfinite(q).all():
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")


def _check_side(side: str) -> None:
    if side not in SIDES:
        raise ValueError(f"unknown camera side {side!r}; expected 'left' or 'right'")


class ICubKinematics(nn.Module):
    """Forward kinematics of the iCub palm and eye cameras, built from ``build_icub_urdf()``.

    Args:
        urdf_path: the URDF to use; default ``vmtorch.sim.urdf.build_icub_urdf()`` (the file pybullet loads, so
            the two cannot drift apart).
        dtype: floating type of the chains (``.to()`` / ``.double()`` change it later, like any module).
    """

    def __init__(self, urdf_path: str | Path | None = None, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        if urdf_path is None:
            from vmtorch.sim.urdf import build_icub_urdf

            urdf_path = build_icub_urdf()
        urdf_path = Path(urdf_path)
        if not urdf_path.is_file():
            raise FileNotFoundError(f"URDF not found: {urdf_path}")
        self.urdf_path = urdf_path
        tree = pk.build_chain_from_urdf(urdf_path.read_bytes())
        links = set(tree.get_link_names())
        for key, link in LINKS.items():
            if link not in links:
                raise ValueError(f"URDF {urdf_path} has no link {link!r} (needed for the {key} chain)")

        wanted = {
            "palm": TORSO_JOINTS + ARM_JOINTS,
            "left": TORSO_JOINTS + NECK_JOINTS + EYE_JOINTS["left"],
            "right": TORSO_JOINTS + NECK_JOINTS + EYE_JOINTS["right"],
        }
        self._chains: dict[str, pk.SerialChain] = {}
        self._eef_index: dict[str, int] = {}
        for key, names in wanted.items():
            chain = pk.SerialChain(tree, LINKS[key], LINKS["root"])
            chain_names = list(chain.get_joint_parameter_names())
            if sorted(chain_names) != sorted(names):
                raise ValueError(
                    f"URDF chain {LINKS['root']} -> {LINKS[key]} has joints {chain_names}, "
                    f"expected exactly {list(names)}"
                )
            # Our input vector is ordered as `names`; the chain wants `chain_names`: gather with this permutation.
            self.register_buffer(
                f"_perm_{key}", torch.tensor([names.index(n) for n in chain_names], dtype=torch.long), persistent=False
            )
            self._chains[key] = chain.to(dtype=dtype)
            self._eef_index[key] = chain.frame_to_idx[LINKS[key]]
        # Empty buffer that tells us the module's dtype/device after .to()/.double()/.cuda().
        self.register_buffer("_probe", torch.empty(0, dtype=dtype), persistent=False)

    # ---------------------------------------------------------------------------------------------- plumbing

    def _apply(self, fn, recurse: bool = True):  # keeps the (non-Module) pytorch-kinematics chains in sync
        super()._apply(fn, recurse)
        for key in self._chains:
            self._chains[key] = self._chains[key].to(dtype=self._probe.dtype, device=self._probe.device)
        return self

    @property
    def dtype(self) -> torch.dtype:
        return self._probe.dtype

    @property
    def device(self) -> torch.device:
        return self._probe.device

    def _fk(self, key: str, q: torch.Tensor) -> torch.Tensor:
        """(B, n) joints in our order -> (B, 4, 4) pose of the chain's end link in the root frame."""
        q = q.to(dtype=self.dtype, device=self.device)
        th = q[:, getattr(self, f"_perm_{key}")]  # (B, n) in chain order
        return self._chains[key].forward_kinematics_tensor(th)[self._eef_index[key]]  # (B, 4, 4)

    @staticmethod
    def eye_pans(q_head: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 6) head joints -> left and right pan (B,), ``version +- vergence / 2`` (``joints.eye_pans``)."""
        return eye_pans(q_head[:, 4], q_head[:, 5])

    def camera_joints(self, q_torso: torch.Tensor, q_head: torch.Tensor, side: Side) -> torch.Tensor:
        """(B, 3), (B, 6) -> (B, 8) chain joints ``torso, neck, eyes_tilt, pan(side)``."""
        _check_side(side)
        _check_group("q_torso", q_torso, 3)
        _check_group("q_head", q_head, 6, q_torso.shape[0])
        left, right = self.eye_pans(q_head)
        pan = left if side == "left" else right
        return torch.cat([q_torso, q_head[:, :4], pan[:, None]], dim=1)  # (B, 8)

    # ---------------------------------------------------------------------------------------------- API

    def palm(self, q_torso: torch.Tensor, q_arm: torch.Tensor) -> torch.Tensor:
        """Pose of the right palm ``T_root_palm`` (B, 4, 4) from torso (B, 3) and arm (B, 7) joints [rad]."""
        _check_group("q_torso", q_torso, 3)
        _check_group("q_arm", q_arm, 7, q_torso.shape[0])
        return self._fk("palm", torch.cat([q_torso, q_arm], dim=1))

    def palm_jacobian(self, q_torso: torch.Tensor, q_arm: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian of the palm in the root frame, (B, 6, 10): rows (v, omega), columns torso (3) then
        arm (7). Computed by pytorch-kinematics (``SerialChain.jacobian_tensor``)."""
        _check_group("q_torso", q_torso, 3)
        _check_group("q_arm", q_arm, 7, q_torso.shape[0])
        q = torch.cat([q_torso, q_arm], dim=1).to(dtype=self.dtype, device=self.device)  # (B, 10)
        perm = self._perm_palm
        J_chain = self._chains["palm"].jacobian_tensor(q[:, perm])  # (B, 6, 10) columns in chain order
        J = torch.empty_like(J_chain)
        J[:, :, perm] = J_chain  # back to our order
        return J

    def camera(self, q_torso: torch.Tensor, q_head: torch.Tensor, side: Side) -> torch.Tensor:
        """Pose ``T_root_cam`` (B, 4, 4) of the ``side`` eye camera (optical frame: z forward, x right, y down)
        from torso (B, 3) and head (B, 6) joints [rad]."""
        return self._fk(side, self.camera_joints(q_torso, q_head, side))

    def cameras(self, q_torso: torch.Tensor, q_head: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both camera poses, (left, right), each (B, 4, 4)."""
        return self.camera(q_torso, q_head, "left"), self.camera(q_torso, q_head, "right")

    def fixation_point(
        self,
        q_torso: torch.Tensor,
        q_head: torch.Tensor,
        on_parallel: Literal["raise", "nan"] = "raise",
        eps: float = 1e-10,
        return_valid: bool = False,
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Fixation point (B, 3) in the root frame: the midpoint of the shortest segment between the two optical
        axes ``c_l + s d_l`` and ``c_r + t d_r`` (they rarely intersect exactly once neck roll or numerics tilt them).

        With ``w = c_l - c_r``, ``a = d_l.d_l``, ``b = d_l.d_r``, ``c = d_r.d_r``, ``d = d_l.w``, ``e = d_r.w``:
        ``s = (b e - c d) / (a c - b^2)``, ``t = (a e - b d) / (a c - b^2)``.

        Degenerate case: with zero vergence the axes are parallel (``a c - b^2 = |d_l x d_r|^2 ~ 0``) and the
        fixation point is at infinity. Rows with ``a c - b^2 < eps`` (about 1e-5 rad of vergence for the default)
        raise ``ValueError`` (``on_parallel="raise"``) or come back as NaN (``on_parallel="nan"``; gradients of
        the other rows stay finite). Axes that meet behind the eyes (``s <= 0`` or ``t <= 0``, divergent eyes) are
        reported as not valid too. ``return_valid=True`` also returns the (B,) bool mask of valid rows.
        """
        if on_parallel not in ("raise", "nan"):
            raise ValueError(f"on_parallel must be 'raise' or 'nan', got {on_parallel!r}")
        T_l, T_r = self.cameras(q_torso, q_head)  # (B, 4, 4) each
        c_l, c_r = T_l[:, :3, 3], T_r[:, :3, 3]  # (B, 3) optical centres
        d_l, d_r = T_l[:, :3, 2], T_r[:, :3, 2]  # (B, 3) optical axes (camera z), unit length
        w = c_l - c_r
        a = (d_l * d_l).sum(-1)
        b = (d_l * d_r).sum(-1)
        c = (d_r * d_r).sum(-1)
        d = (d_l * w).sum(-1)
        e = (d_r * w).sum(-1)
        den = a * c - b * b  # (B,) = |d_l x d_r|^2 for unit axes
        parallel = den < eps
        if parallel.any() and on_parallel == "raise":
            rows = torch.nonzero(parallel).flatten().tolist()
            raise ValueError(
                f"optical axes are (nearly) parallel in rows {rows[:10]}{'...' if len(rows) > 10 else ''} "
                "(vergence ~ 0: the fixation point is at infinity); pass on_parallel='nan' to get NaN rows instead"
            )
        den_safe = torch.where(parallel, torch.ones_like(den), den)  # keeps gradients of the other rows finite
        s = (b * e - c * d) / den_safe
        t = (a * e - b * d) / den_safe
        point = 0.5 * ((c_l + s[:, None] * d_l) + (c_r + t[:, None] * d_r))  # (B, 3)
        valid = ~parallel & (s > 0) & (t > 0)
        point = torch.where(parallel[:, None], torch.full_like(point, float("nan")), point)
        return (point, valid) if return_valid else point

    def project(
        self,
        points: torch.Tensor,
        q_torso: torch.Tensor,
        q_head: torch.Tensor,
        side: Side,
        intr: CameraIntrinsics = CameraIntrinsics(),
        return_depth: bool = False,
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Pixels (B, N, 2) of root-frame points (B, N, 3) in the ``side`` camera: ``camera()`` composed with
        :func:`vmtorch.sim.camera.project` -- the "classical" kinematic + pinhole form of the projection map
        ``p_i = f_i(c)`` (thesis Eq. 5.1). ``return_depth=True`` also returns the depth (B, N) along the axis
        (use :func:`vmtorch.sim.camera.is_visible` for the visibility mask)."""
        if not isinstance(points, torch.Tensor) or points.ndim != 3 or points.shape[-1] != 3:
            shape = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
            raise ValueError(f"points must be a tensor of shape (B, N, 3), got {shape}")
        T = self.camera(q_torso, q_head, side)  # (B, 4, 4)
        if points.shape[0] != T.shape[0]:
            raise ValueError(f"points have batch size {points.shape[0]}, joints have {T.shape[0]}")
        uv, z = project_pinhole(points.to(dtype=T.dtype, device=T.device), T[:, None], intr)  # (B, N, 2), (B, N)
        return (uv, z) if return_depth else uv

    def projection_map(
        self, c: torch.Tensor, side: Side, intr: CameraIntrinsics = CameraIntrinsics()
    ) -> torch.Tensor:
        """Thesis Eq. 5.1, ``p_i = f_i(c)`` with ``c = [x; q]`` (B, 12): point x (3, root frame) then the "proj"
        joints q (9: torso 3, head 6). Returns the pixel p_i (B, 2) in camera ``side``; the exact reference that
        the learned projection network approximates."""
        if not isinstance(c, torch.Tensor) or c.ndim != 2 or c.shape[1] != 12:
            shape = tuple(c.shape) if isinstance(c, torch.Tensor) else type(c).__name__
            raise ValueError(f"c must be a tensor of shape (B, 12) = [x (3), q_torso (3), q_head (6)], got {shape}")
        return self.project(c[:, None, :3], c[:, 3:6], c[:, 6:12], side, intr)[:, 0]

    def forward(self, q_torso: torch.Tensor, q_head: torch.Tensor, q_arm: torch.Tensor) -> dict[str, torch.Tensor]:
        """All poses at once: ``{"palm", "left", "right"}`` -> (B, 4, 4)."""
        return {
            "palm": self.palm(q_torso, q_arm),
            "left": self.camera(q_torso, q_head, "left"),
            "right": self.camera(q_torso, q_head, "right"),
        }


def fk_throughput(kin: ICubKinematics, batch: int = 1000, repeats: int = 20, seed: int = 0) -> dict[str, float]:
    """Time batched FK (palm + both cameras) at random joints within the limits.

    Returns ``{"fk_batch_ms_median", "fk_configs_per_s_rate"}`` (configurations per second, all three chains).
    """
    import time

    import numpy as np

    from vmtorch.sim.joints import limits

    if batch < 1 or repeats < 1:
        raise ValueError(f"batch and repeats must be >= 1, got {batch}, {repeats}")
    rng = np.random.default_rng(seed)
    q = []  # torso (B, 3), head (B, 6), arm (B, 7)
    for group in ("torso", "head", "arm"):
        lo, hi = limits(group)
        q.append(torch.as_tensor(rng.uniform(lo, hi, (batch, len(lo))), dtype=kin.dtype))
    with torch.no_grad():
        kin(*q)  # warm-up
        dt = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            kin(*q)
            dt.append(time.perf_counter() - t0)
    med = float(np.median(dt))
    return {"fk_batch_ms_median": 1000.0 * med, "fk_configs_per_s_rate": batch / med}
