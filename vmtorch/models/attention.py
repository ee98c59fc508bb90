"""Motor-primed attentional landscapes (thesis 5.2.2 peripersonal space, 5.2.3 motor plans).

Peripersonal space-primed attention (Eqs. 5.2-5.5, 5.10)
    :class:`PeripersonalAttentionNet` ``g_i: q_proj (9, rad) -> lambda_i = [mu_u, mu_v, L11, L21, L22]`` for both
    cameras (Eq. 5.3): the mean ``mu_i`` (2, px) and the lower Cholesky factor ``L_i`` of the covariance of the
    projected peripersonal cloud, ``Sigma_i = L_i L_i^T``. The thesis' Eq. 5.3 takes the neck-head-eye joints; ours
    takes the torso too (the 9 joints of the projection network, torso 3 + head 6): the reach controller leans the
    torso, which moves the cameras against the reachable space (``configs/dataset/attention_reach.yaml``). The
    diagonal of ``L`` goes through a softplus plus a floor (``min_diag_px``), so ``Sigma`` is symmetric positive
    definite *by construction* for every input -- no projection onto the PD cone at run time (the thesis' reason for
    the Cholesky form).
    :func:`gaussian_landscape` evaluates Eq. 5.4 only on the pixels inside the ``sigma``-ellipse of Eq. 5.5 (zero
    elsewhere), optionally as the balanced mixture with a uniform of Eq. 5.10.

Motor plans-primed attention (Eqs. 5.6-5.9)
    :func:`kernel_landscape` smooths projected path points with a separable product kernel (triangular by default,
    Gaussian as option); :func:`motor_plan_landscapes` projects a planned palm path (B, T, 3) through a
    :class:`~vmtorch.models.projection.StereoProjectionNet` first (Eq. 5.6).

All landscapes are (H, W) tensors indexed ``[v, u]`` (row = v, column = u; pixel centres at integer coordinates,
``docs/conventions.md``), in units of a density per px^2 (Eq. 5.4 with ``C = 2 pi |L|``, Eq. 5.7 with its
``1 / (N h^h h^v)``), so a landscape whose support lies inside the image sums to about 1.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from vmtorch.models.projection import StereoProjectionNet, make_mlp
from vmtorch.utils import CheckpointError, load_checkpoint, save_checkpoint

__all__ = [
    "PeripersonalAttentionNet",
    "gaussian_landscape",
    "kernel_landscape",
    "motor_plan_landscapes",
    "save_attention",
    "load_attention",
    "ATTENTION_KIND",
    "ATTENTION_VERSION",
    "HEAD_JOINTS",
    "INPUT_JOINTS",
]

ATTENTION_KIND = "attention"
ATTENTION_VERSION = 2  # 2: input torso + head (9); 1: head only (6), refused with an explicit error
HEAD_JOINTS = ("neck_pitch", "neck_roll", "neck_yaw", "eyes_tilt", "eyes_version", "eyes_vergence")
INPUT_JOINTS = ("torso_pitch", "torso_roll", "torso_yaw") + HEAD_JOINTS  # = the projection network's q_proj
_LN2 = math.log(2.0)


class PeripersonalAttentionNet(nn.Module):
    """Peripersonal attention parameters of both cameras from the torso + head joints (``INPUT_JOINTS``), Eq. 5.3.

    Args:
        hidden: hidden layer sizes; activation: hidden transfer function (linear output).
        min_diag_px: floor added to the diagonal of ``L`` [px] (keeps ``Sigma`` well conditioned).
    Buffers (set by :meth:`fit_normalization` from the training split):
        q_mean, q_std, q_min, q_max (9,) (a joint held constant in the training data, e.g. the torso roll, gets
        std 1: its tiny deviations must not be amplified; the range check flags larger ones); mu_mean, mu_std (2, 2)
        [camera, (u, v)]; diag_scale (2, 2) [camera, (L11, L22)]: the median training diagonal (a zero network output
        gives it); l21_mean, l21_std (2,).
    """

    n_in = len(INPUT_JOINTS)

    def __init__(self, hidden: Sequence[int] = (25, 25), activation: str = "tanh", min_diag_px: float = 0.5):
        super().__init__()
        if not min_diag_px > 0:
            raise ValueError(f"min_diag_px must be > 0 (positive diagonal of L), got {min_diag_px}")
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = str(activation)
        self.min_diag_px = float(min_diag_px)
        self.net = make_mlp(self.n_in, 10, self.hidden, self.activation)
        n = self.n_in
        self.register_buffer("q_mean", torch.zeros(n))
        self.register_buffer("q_std", torch.ones(n))
        self.register_buffer("q_min", torch.full((n,), -float("inf")))
        self.register_buffer("q_max", torch.full((n,), float("inf")))
        self.register_buffer("mu_mean", torch.zeros(2, 2))
        self.register_buffer("mu_std", torch.ones(2, 2))
        self.register_buffer("diag_scale", torch.ones(2, 2))
        self.register_buffer("l21_mean", torch.zeros(2))
        self.register_buffer("l21_std", torch.ones(2))

    # ------------------------------------------------------------------ parameter layout
    @staticmethod
    def unpack(lam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``lambda`` (B, 10) = [left (mu_u, mu_v, L11, L21, L22), right (...)] -> mu (B, 2, 2), L (B, 2, 2, 2)."""
        if lam.ndim != 2 or lam.shape[1] != 10:
            raise ValueError(f"lambda must have shape (B, 10) (left, right x [mu_u, mu_v, L11, L21, L22]), "
                             f"got {tuple(lam.shape)}")  # fmt: skip
        lam = lam.view(-1, 2, 5)
        zero = torch.zeros_like(lam[..., 2])
        L = torch.stack([torch.stack([lam[..., 2], zero], -1), torch.stack([lam[..., 3], lam[..., 4]], -1)], -2)
        return lam[..., :2], L  # (B, 2, 2), (B, 2, 2, 2)

    @torch.no_grad()
    def fit_normalization(self, Q: torch.Tensor, lam: torch.Tensor, min_std: float = 1e-6,
                          const_rad: float = 1e-3) -> None:  # fmt: skip
        """Set the buffers from training joints ``Q`` (N, 9) (``INPUT_JOINTS``) and targets ``lam`` (N, 10).
        A joint whose training std is below ``const_rad`` counts as constant (std 1)."""
        n = self.n_in
        if Q.ndim != 2 or Q.shape[1] != n or lam.shape != (Q.shape[0], 10) or Q.shape[0] < 2:
            raise ValueError(f"need Q (N, {n}) (torso + head joints) and lambda (N, 10), N >= 2; got "
                             f"{tuple(Q.shape)}, {tuple(lam.shape)}")  # fmt: skip
        if not (torch.isfinite(Q).all() and torch.isfinite(lam).all()):
            raise ValueError("training data hold NaN or inf")
        mu, L = self.unpack(lam.to(self.q_mean))
        diag = L.diagonal(dim1=-2, dim2=-1)  # (N, 2, 2)
        if (diag <= 0).any():
            raise ValueError("target Cholesky factors must have a positive diagonal (Eq. 5.3)")
        Q = Q.to(self.q_mean)
        self.q_mean.copy_(Q.mean(0))
        sd = Q.std(0)
        self.q_std.copy_(torch.where(sd < const_rad, torch.ones_like(sd), sd))
        self.q_min.copy_(Q.min(0).values)
        self.q_max.copy_(Q.max(0).values)
        self.mu_mean.copy_(mu.mean(0))
        self.mu_std.copy_(mu.std(0).clamp_min(min_std))
        self.diag_scale.copy_(diag.median(0).values)
        self.l21_mean.copy_(L[..., 1, 0].mean(0))
        self.l21_std.copy_(L[..., 1, 0].std(0).clamp_min(min_std))

    # ------------------------------------------------------------------ inference
    def forward(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 5.3: joints ``q`` (B, 9) [rad] (torso 3 + head 6, ``INPUT_JOINTS``) -> ``mu`` (B, 2, 2) [camera,
        (u, v)] and ``L`` (B, 2, 2, 2) [px].

        ``L`` is lower triangular with ``L11, L22 >= min_diag_px > 0``: ``L L^T`` is positive definite for any q.
        """
        if not isinstance(q, torch.Tensor) or q.ndim != 2 or q.shape[1] != self.n_in:
            shape = tuple(q.shape) if isinstance(q, torch.Tensor) else type(q).__name__
            raise ValueError(f"q must be a tensor (B, {self.n_in}) of the joints {INPUT_JOINTS} (torso + head, like "
                             f"the projection network's q_proj), got {shape}")  # fmt: skip
        if not torch.isfinite(q).all():
            raise ValueError("torso / head joints hold NaN or inf")
        raw = self.net((q.to(self.q_mean) - self.q_mean) / self.q_std).view(-1, 2, 5)  # (B, 2, 5)
        mu = raw[..., :2] * self.mu_std + self.mu_mean  # (B, 2, 2)
        # softplus(0) = ln 2, so a zero output gives the median training diagonal; the floor keeps it > 0 even
        # where softplus underflows to 0 in float32.
        d = self.diag_scale * F.softplus(raw[..., [2, 4]]) / _LN2 + self.min_diag_px  # (B, 2, 2)
        l21 = raw[..., 3] * self.l21_std + self.l21_mean  # (B, 2)
        zero = torch.zeros_like(l21)
        L = torch.stack([torch.stack([d[..., 0], zero], -1), torch.stack([l21, d[..., 1]], -1)], -2)  # (B, 2, 2, 2)
        return mu, L

    def loss(self, q: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
        """MSE between predicted and target ``lambda`` (B, 10), each entry in its normalised units."""
        mu, L = self(q)
        tmu, tL = self.unpack(lam)
        e_mu = (mu - tmu) / self.mu_std  # (B, 2, 2)
        e_d = (L.diagonal(dim1=-2, dim2=-1) - tL.diagonal(dim1=-2, dim2=-1)) / self.diag_scale  # (B, 2, 2)
        e_21 = (L[..., 1, 0] - tL[..., 1, 0]) / self.l21_std  # (B, 2)
        return (e_mu.pow(2).sum((-2, -1)) + e_d.pow(2).sum((-2, -1)) + e_21.pow(2).sum(-1)).mean() / 10.0

    def out_of_range(self, q: torch.Tensor, tol: float = 0.0) -> torch.Tensor:
        """(B,) bool: torso + head configurations ``q`` (B, 9) outside the training range by more than ``tol``
        [rad] in any joint (the network extrapolates there)."""
        return ((q < self.q_min - tol) | (q > self.q_max + tol)).any(-1)

    def check_range(self, q: torch.Tensor, tol: float = 1e-6) -> None:
        """Raise ``ValueError`` naming the first joint of ``q`` (B, 9) outside the training range."""
        bad = (q < self.q_min - tol) | (q > self.q_max + tol)  # (B, 9)
        if bad.any():
            b, j = (int(i) for i in bad.nonzero()[0])
            raise ValueError(
                f"configuration {b}: {INPUT_JOINTS[j]} = {float(q[b, j]):.4f} rad is outside the attention "
                f"network's training range [{float(self.q_min[j]):.4f}, {float(self.q_max[j]):.4f}] rad"
            )

    @torch.no_grad()
    def landscapes(self, q: torch.Tensor, shape: tuple[int, int] = (240, 320), sigma: float = 3.0,
                   mix: float | None = None, strict: bool = True) -> torch.Tensor:  # fmt: skip
        """Landscapes of both cameras for one configuration ``q`` (9,) (torso + head): (2, H, W), Eqs. 5.4-5.5
        (5.10 with ``mix``). ``strict``: raise for a configuration outside the training range."""
        q = q.reshape(1, -1)
        if strict:
            self.check_range(q)
        mu, L = self(q)
        return torch.stack([gaussian_landscape(mu[0, j], L[0, j], shape, sigma, mix) for j in range(2)])


def _check_shape(shape: Sequence[int]) -> tuple[int, int]:
    if len(shape) != 2 or int(shape[0]) < 1 or int(shape[1]) < 1:
        raise ValueError(f"image shape must be (H, W) with positive sizes, got {tuple(shape)}")
    return int(shape[0]), int(shape[1])


def gaussian_landscape(mu: torch.Tensor, L: torch.Tensor, shape: tuple[int, int] = (240, 320), sigma: float = 3.0,
                       mix: float | None = None) -> torch.Tensor:  # fmt: skip
    """Peripersonal attentional landscape of one camera, thesis Eqs. 5.4, 5.5 and 5.10.

    ``Lambda(p) = exp(-1/2 (p - mu)^T (L L^T)^-1 (p - mu)) / C`` with ``C = 2 pi L11 L22`` (the Gaussian density
    per px^2), computed only for the pixels inside the ``sigma``-ellipse ``E = sigma L D + mu`` (Eq. 5.5) and
    zero outside. Only the bounding box of the ellipse (half widths ``sigma sqrt(Sigma_uu)``, ``sigma
    sqrt(Sigma_vv)``), clipped to the image, is touched. The Mahalanobis distance uses the triangular solve
    ``z = L^-1 (p - mu)`` written out for 2x2: ``z1 = du / L11``, ``z2 = (dv - L21 z1) / L22``.

    With ``mix = pi`` in [0, 1] the balanced landscape of Eq. 5.10: ``pi * Lambda + (1 - pi) U`` where ``U`` is
    uniform on the domain, here the pixels of the ellipse inside the image ("we constrain computations within the
    3 sigma ellipsoid", 5.3.1), so the landscape still sums to about 1 and stays zero outside the ellipse.

    Args:
        mu: (2,) mean (u, v) [px]; L: (2, 2) lower Cholesky factor [px] with positive diagonal.
        shape: (H, W) image size; sigma: cut-off in standard deviations (thesis: 3).
    Returns:
        (H, W) landscape, indexed ``[v, u]``; all zero if the ellipse misses the image.
    """
    H, W = _check_shape(shape)
    mu, L = torch.as_tensor(mu), torch.as_tensor(L)
    dtype = torch.promote_types(torch.promote_types(mu.dtype, L.dtype), torch.float32)
    mu, L = mu.to(dtype), L.to(dtype)
    if mu.shape != (2,) or L.shape != (2, 2):
        raise ValueError(f"mu must be (2,) and L (2, 2), got {tuple(mu.shape)} and {tuple(L.shape)}")
    if not (torch.isfinite(mu).all() and torch.isfinite(L).all()):
        raise ValueError("mu or L holds NaN or inf")
    l11, l21, l22 = (float(v) for v in (L[0, 0], L[1, 0], L[1, 1]))
    if not (l11 > 0 and l22 > 0) or float(L[0, 1]) != 0.0:
        raise ValueError(f"L must be lower triangular with a positive diagonal (Eq. 5.3), got {L.tolist()}")
    if not sigma > 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    if mix is not None and not 0.0 <= float(mix) <= 1.0:
        raise ValueError(f"mix (pi of Eq. 5.10) must be in [0, 1], got {mix}")
    # numpy inside (deliberately, not torch): the landscape is not differentiated (its parameters enter as floats),
    # and for these ~200x300 boxes numpy's per-call overhead is about half torch's (0.17 vs 0.35 ms per image)
    npd = np.float64 if dtype == torch.float64 else np.float32
    out = np.zeros((H, W), dtype=npd)
    mu_u, mu_v = float(mu[0]), float(mu[1])
    a_u, a_v = sigma * l11, sigma * math.hypot(l21, l22)  # half extents of the ellipse along u and v
    u0, u1 = max(0, math.ceil(mu_u - a_u)), min(W - 1, math.floor(mu_u + a_u))
    v0, v1 = max(0, math.ceil(mu_v - a_v)), min(H - 1, math.floor(mu_v + a_v))
    if u0 > u1 or v0 > v1:
        return torch.from_numpy(out)
    z1 = (np.arange(u0, u1 + 1, dtype=npd) - npd(mu_u)) / npd(l11)  # (w,)
    dv = np.arange(v0, v1 + 1, dtype=npd) - npd(mu_v)  # (h,)
    # in-place chain on one (h, w) buffer: z2 = (dv - L21 z1) / L22, m = z1^2 + z2^2 (squared Mahalanobis distance)
    m = dv[:, None] - npd(l21) * z1[None, :]  # (h, w)
    m /= npd(l22)
    np.square(m, out=m)
    m += np.square(z1)[None, :]
    outside = m > sigma**2
    m *= npd(-0.5)
    np.exp(m, out=m)
    m *= npd(1.0 / (2.0 * math.pi * l11 * l22))  # Eq. 5.4, C = 2 pi |L|
    if mix is not None:
        n = int(outside.size - np.count_nonzero(outside))
        if n:
            m *= npd(mix)
            m += npd((1.0 - float(mix)) / n)  # Eq. 5.10, uniform on the ellipse
    m[outside] = 0.0  # Eq. 5.5 cut-off
    out[v0 : v1 + 1, u0 : u1 + 1] = m
    return torch.from_numpy(out)


def kernel_landscape(points: torch.Tensor, shape: tuple[int, int] = (240, 320),
                     bandwidth: Sequence[float] = (20.0, 20.0), kernel: str = "triangular") -> torch.Tensor:  # fmt: skip
    """Motor plans-primed landscape of one camera from projected path points, thesis Eqs. 5.7-5.9.

    ``Lambda(p) = 1 / (N h^h h^v) sum_n k((u - u_n) / h^h) k((v - v_n) / h^v)``, with the triangular kernel
    ``k(z) = max(0, 1 - |z|)`` (Eq. 5.9) or the Gaussian ``k(z) = exp(-z^2 / 2) / sqrt(2 pi)``. The product kernel
    is separable, so the whole image is one matrix product ``K_v^T K_u`` of (N, H) and (N, W) kernel tables
    (exact, no per-pixel loop over points).

    Args:
        points: (N, 2) pixel positions (u, v) of the projected path (points outside the image are allowed: their
            kernels contribute where they overlap the image).
        shape: (H, W); bandwidth: (h^h, h^v) kernel widths [px]; kernel: ``triangular`` | ``gaussian``.
    Returns:
        (H, W) landscape indexed ``[v, u]``.
    """
    H, W = _check_shape(shape)
    if not isinstance(points, torch.Tensor) or points.ndim != 2 or points.shape[1] != 2 or points.shape[0] < 1:
        shape_p = tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__
        raise ValueError(f"points must be a tensor (N, 2) of pixels (u, v) with N >= 1, got {shape_p}")
    if not torch.isfinite(points).all():
        raise ValueError("projected path points hold NaN or inf")
    hh, hv = (float(b) for b in bandwidth)
    if not (hh > 0 and hv > 0):
        raise ValueError(f"kernel widths must be > 0, got {tuple(bandwidth)}")
    dtype = points.dtype if points.is_floating_point() else torch.float32
    pts = points.to(dtype)
    zu = (torch.arange(W, dtype=dtype)[None, :] - pts[:, :1]) / hh  # (N, W)
    zv = (torch.arange(H, dtype=dtype)[None, :] - pts[:, 1:]) / hv  # (N, H)
    if kernel == "triangular":
        ku, kv = (1.0 - zu.abs()).clamp_min(0.0), (1.0 - zv.abs()).clamp_min(0.0)  # Eq. 5.9 (compact support)
    elif kernel == "gaussian":
        c = 1.0 / math.sqrt(2.0 * math.pi)
        ku, kv = c * torch.exp(-0.5 * zu**2), c * torch.exp(-0.5 * zv**2)
    else:
        raise ValueError(f"kernel must be 'triangular' or 'gaussian', got {kernel!r}")
    return (kv.T @ ku) / (pts.shape[0] * hh * hv)  # (H, W), Eq. 5.7


@torch.no_grad()
def motor_plan_landscapes(projection: StereoProjectionNet, path: torch.Tensor, q: torch.Tensor,
                          shape: tuple[int, int] = (240, 320), bandwidth: Sequence[float] = (20.0, 20.0),
                          kernel: str = "triangular", check_range: bool = False) -> torch.Tensor:  # fmt: skip
    """Motor plans-primed landscapes of both cameras from a mentally simulated palm path, Eqs. 5.6-5.9.

    Args:
        projection: the learned projection networks (Eq. 5.1).
        path: (T, 3) or (B, T, 3) planned palm positions in the root frame [m] (from the CDS controller's forward
            simulation).
        q: (9,) or (B, 9) "proj" joints [rad] (torso 3 + head 6) at the current time.
    Returns:
        (2, H, W) or (B, 2, H, W): [camera (left, right), v, u].
    """
    uv = projection.project(path, q, check_range=check_range)  # (T, 2, 2) or (B, T, 2, 2)
    single = uv.ndim == 3
    uv = uv[None] if single else uv
    out = torch.stack([torch.stack([kernel_landscape(uv[b, :, j], shape, bandwidth, kernel) for j in range(2)])
                       for b in range(uv.shape[0])])  # fmt: skip
    return out[0] if single else out


def save_attention(path: str | Path, model: PeripersonalAttentionNet, config: Mapping[str, Any] | None = None,
                   extra: Mapping[str, Any] | None = None) -> Path:  # fmt: skip
    """Checkpoint of kind ``attention``; the architecture goes into the config."""
    cfg = dict(config or {})
    cfg["architecture"] = {"hidden": list(model.hidden), "activation": model.activation,
                           "min_diag_px": model.min_diag_px}  # fmt: skip
    return save_checkpoint(path, ATTENTION_KIND, model.state_dict(), cfg, ATTENTION_VERSION, extra)


def load_attention(path: str | Path, map_location: str = "cpu") -> PeripersonalAttentionNet:
    """Load an ``attention`` checkpoint written by :func:`save_attention` (raises ``CheckpointError``; a version-1
    checkpoint, whose network takes the 6 head joints only, is refused with an input-dimension error)."""
    payload = load_checkpoint(path, kind=ATTENTION_KIND, map_location=map_location)
    n_in = tuple(payload["state_dict"].get("q_mean", torch.zeros(0)).shape)
    if payload["version"] != ATTENTION_VERSION or n_in != (PeripersonalAttentionNet.n_in,):
        raise CheckpointError(
            f"{path}: attention checkpoint version {payload['version']} takes {n_in[0] if n_in else '?'} input "
            "joints; "
            f"this code needs version {ATTENTION_VERSION} with {PeripersonalAttentionNet.n_in} inputs {INPUT_JOINTS} "
            "(input dimension mismatch: the network takes the torso too). Retrain: python scripts/train.py "
            "task=attention data=data/babbling/attention_reach (checkpoints/README.md)"
        )
    a = payload["config"]["architecture"]
    model = PeripersonalAttentionNet(a["hidden"], a["activation"], a["min_diag_px"])
    model.load_state_dict(payload["state_dict"])
    return model.eval()
