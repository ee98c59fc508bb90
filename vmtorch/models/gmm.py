"""Gaussian mixture models with Cholesky parameters, EM, and Gaussian Mixture Regression.

Thesis 3.2.1 (Eqs. 3.2-3.6). A mixture over D features with K components::

    P(x) = sum_k pi_k N(x; mu_k, Sigma_k)                                   (Eq. 3.2, 3.3)

Conditioning on the input block ``x_i`` (indices ``in_idx``) gives the GMR estimate of the output block
``x_o`` (the complement of ``in_idx`` in ascending order)::

    E[x_o | x_i] = sum_k h_k(x_i) (A_k x_i + b_k)                            (Eq. 3.5)
    h_k(x_i) = pi_k N(x_i; mu_k,i, Sigma_k,ii) / sum_j pi_j N(x_i; mu_j,i, Sigma_j,ii)
    A_k = Sigma_k,oi Sigma_k,ii^-1,   b_k = mu_k,o - A_k mu_k,i              (Eq. 3.6)

Numerics
--------
* Covariances are stored and used only through lower Cholesky factors ``L`` (``Sigma = L L^T``); no
  matrix is ever inverted explicitly in :func:`gmr`, :meth:`GaussianMixture.log_prob` or EM. For a split
  ``(in_idx, out_idx)`` we take the Cholesky factor of the *permuted* covariance ``P Sigma P^T`` (inputs
  first). Its blocks give everything at once: ``L_ii`` is the factor of ``Sigma_ii`` (marginal density),
  ``z = L_ii^-1 (x_i - mu_i)`` is the whitened input (Mahalanobis distance ``|z|^2``), the conditional
  mean is ``mu_o + L_oi z`` (because ``A = L_oi L_ii^-1``) and ``L_oo`` is the Cholesky factor of the
  conditional covariance ``Sigma_oo - A Sigma_io``. When ``in_idx`` is already the leading block the
  stored factor is used directly.
* The responsibilities ``h_k`` are computed in the log domain with log-sum-exp / softmax, so a query far
  from every component still gets well-defined weights (no 0/0).
* Regularisation: EM adds ``reg_covar * I`` (absolute, in squared data units, like scikit-learn) to every
  covariance estimate. If a Cholesky factorisation still fails (duplicated or collinear data in float32),
  the regulariser of the failing components is multiplied by 10 and the factorisation retried, up to
  ``_MAX_REG_ESCALATIONS`` times; after that a ``ValueError`` names the problem. No NaN is ever returned.
* Parameterisation of :class:`GaussianMixture`: ``prior_logits`` (*B, K) (priors = softmax),
  ``means`` (*B, K, D), ``_chol_raw`` (*B, K, D, D) whose strictly lower part is the free lower part of
  ``L`` and whose diagonal is ``log(diag L)``, i.e. ``diag L = exp(diag raw) > 0`` for any real raw value
  (the upper part is ignored). Every real parameter vector is a valid mixture, so gradient-based
  training (SEDS) needs no constraint on the covariances.

Fast path
---------
Single-query latency on CPU is dominated by per-op overhead. :class:`GMRPlan` precomputes, once per set of
parameters and split, the triangular inverses ``L_ii^-1`` and the regression matrices ``A_k`` of every
component (stacked) and the constant terms, so that a query costs two matmuls, a softmax and a weighted
sum (about 15 tensor ops, none of them a solve). The explicit triangular inverse is the one departure from
"solve, never invert"; its float32 error against the float64 ``gmr`` package stays below 1e-6 relative in
``scripts/bench_speed.py``, also for covariance condition numbers up to 1e6.
:meth:`GaussianMixture.condition` caches a plan and
uses it whenever no gradient with respect to the mixture parameters is needed (gradients with respect to
the query ``x`` still flow through the plan); otherwise it calls :func:`gmr`, differentiable in everything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor, nn

__all__ = ["gmr", "GMRPlan", "GaussianMixture", "kmeans_plusplus", "em_fit", "mixture_log_prob", "save_gmm"]

CHECKPOINT_KIND = "gmm"
CHECKPOINT_VERSION = 1
_MAX_REG_ESCALATIONS = 12
_LOG_2PI = math.log(2.0 * math.pi)


# ----------------------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------------------
def _check_finite(name: str, t: Tensor) -> None:
    if not torch.is_floating_point(t):
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {t.dtype}")
    if not bool(torch.isfinite(t).all()):
        n_bad = int((~torch.isfinite(t)).sum())
        raise ValueError(f"{name} contains {n_bad} NaN/inf value(s)")


def _check_finite_fast(name: str, t: Tensor) -> None:
    """Same check as :func:`_check_finite`, one reduction in the common (finite) case."""
    if not torch.is_floating_point(t):
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {t.dtype}")
    if not bool(torch.isfinite(t.sum())):  # NaN/inf, or finite values whose sum overflows: check exactly
        _check_finite(name, t)


def _split_indices(in_idx: Sequence[int], n_features: int) -> tuple[list[int], list[int]]:
    """Validate ``in_idx`` and return ``(in_idx, out_idx)`` with out_idx the ascending complement."""
    if isinstance(in_idx, Tensor):
        in_idx = in_idx.tolist()
    try:
        idx = [int(i) for i in in_idx]
    except TypeError as exc:
        raise ValueError(f"in_idx must be a sequence of ints, got {in_idx!r}") from exc
    if len(idx) == 0:
        raise ValueError("in_idx is empty: condition on at least one feature")
    if len(set(idx)) != len(idx):
        raise ValueError(f"in_idx has repeated indices: {idx}")
    if min(idx) < 0 or max(idx) >= n_features:
        raise ValueError(f"in_idx {idx} out of range for a mixture over {n_features} features")
    if len(idx) == n_features:
        raise ValueError(f"in_idx {idx} covers all {n_features} features: nothing left to predict")
    out = [i for i in range(n_features) if i not in set(idx)]
    return idx, out


def _check_params(log_priors: Tensor, means: Tensor, scale_tril: Tensor) -> tuple[int, int]:
    if means.dim() < 2:
        raise ValueError(f"means must have shape (*B, K, D), got {tuple(means.shape)}")
    K, D = means.shape[-2:]
    if log_priors.shape[-1:] != (K,):
        raise ValueError(f"log_priors shape {tuple(log_priors.shape)} does not match K={K} of means")
    if scale_tril.shape[-3:] != (K, D, D):
        raise ValueError(f"scale_tril shape {tuple(scale_tril.shape)} does not match (*B, K={K}, D={D}, D)")
    return K, D


def _permuted_tril(means: Tensor, scale_tril: Tensor, perm: list[int]) -> tuple[Tensor, Tensor]:
    """Means and Cholesky factor of the covariance with features reordered by ``perm``."""
    D = means.shape[-1]
    if perm == list(range(D)):
        return means, scale_tril
    p = torch.as_tensor(perm, device=means.device)
    cov = scale_tril @ scale_tril.transpose(-1, -2)  # (*B, K, D, D)
    cov = cov.index_select(-1, p).index_select(-2, p)
    return means.index_select(-1, p), torch.linalg.cholesky(cov)


# ----------------------------------------------------------------------------------------------------------
# GMR, functional
# ----------------------------------------------------------------------------------------------------------
def gmr(
    log_priors: Tensor,
    means: Tensor,
    scale_tril: Tensor,
    in_idx: Sequence[int],
    x: Tensor,
    return_cov: bool = False,
) -> Tensor | tuple[Tensor, Tensor]:
    """Gaussian Mixture Regression: conditional mean (Eq. 3.5, 3.6) and optionally covariance.

    Args:
        log_priors: (*B, K) log mixing weights (normalised or not: they enter a softmax).
        means: (*B, K, D).
        scale_tril: (*B, K, D, D) lower Cholesky factors of the covariances.
        in_idx: indices of the conditioning features; the outputs are the remaining features, ascending.
        x: (*B, Q, Din) query points (batch dims broadcast with the parameters').
        return_cov: also return the covariance of the conditional mixture,
            ``sum_k h_k (C_k + (m_k - m)(m_k - m)^T)`` (law of total covariance), with ``C_k`` the
            per-component conditional covariance and ``m_k`` its conditional mean.

    Returns:
        mean (*B, Q, Dout) [, cov (*B, Q, Dout, Dout)]. Differentiable in ``x`` and every parameter.
    """
    K, D = _check_params(log_priors, means, scale_tril)
    i_in, i_out = _split_indices(in_idx, D)
    din = len(i_in)
    if x.dim() < 2 or x.shape[-1] != din:
        raise ValueError(f"query x must have shape (*B, Q, {din}) for in_idx={i_in}, got {tuple(x.shape)}")
    if x.dtype != means.dtype:
        raise ValueError(f"query x dtype {x.dtype} differs from the mixture dtype {means.dtype}")
    _check_finite_fast("query x", x)

    mu, L = _permuted_tril(means, scale_tril, i_in + i_out)  # (*B, K, D), (*B, K, D, D)
    L_ii, L_oi = L[..., :din, :din], L[..., din:, :din]  # (*B, K, Din, Din), (*B, K, Dout, Din)
    diff = x.unsqueeze(-3) - mu[..., :din].unsqueeze(-2)  # (*B, K, Q, Din)
    # whitened inputs z = L_ii^-1 (x - mu_i), solved for all queries at once
    z = torch.linalg.solve_triangular(L_ii, diff.transpose(-1, -2), upper=False)  # (*B, K, Din, Q)
    maha = (z * z).sum(-2)  # (*B, K, Q)
    half_logdet = torch.diagonal(L_ii, dim1=-2, dim2=-1).log().sum(-1)  # (*B, K)
    log_w = log_priors.unsqueeze(-1) - half_logdet.unsqueeze(-1) - 0.5 * maha  # (*B, K, Q)
    h = torch.softmax(log_w, dim=-2)  # (*B, K, Q)  responsibilities h_k(x), Eq. 3.6
    m_k = mu[..., din:].unsqueeze(-1) + L_oi @ z  # (*B, K, Dout, Q)  = A_k x + b_k
    mean = (h.unsqueeze(-2) * m_k).sum(-3).transpose(-1, -2).contiguous()  # (*B, Q, Dout)
    if not return_cov:
        return mean
    L_oo = L[..., din:, din:]  # (*B, K, Dout, Dout)
    C_k = L_oo @ L_oo.transpose(-1, -2)  # (*B, K, Dout, Dout)
    hq = h.transpose(-1, -2)  # (*B, Q, K)
    cov = torch.einsum("...qk,...kij->...qij", hq, C_k)  # (*B, Q, Dout, Dout)
    dev = m_k.movedim(-1, -3) - mean.unsqueeze(-2)  # (*B, Q, K, Dout)
    cov = cov + torch.einsum("...qk,...qki,...qkj->...qij", hq, dev, dev)
    return mean, cov


@dataclass
class GMRPlan:
    """Precomputed GMR for a fixed mixture and split (fast path of :func:`gmr`, same maths).

    ``z = Wz x + cz`` gives the whitened inputs ``L_ii,k^-1 (x - mu_i,k)`` of all K components and
    ``m = Wm x + cm`` their regressions ``A_k x + b_k`` (Eq. 3.6), each in one matmul; a query then costs a
    softmax over K and a weighted sum. Queries are laid out along the last (contiguous) axis, so the
    softmax and sums over K stay vectorised over queries (a softmax over a short last axis of size K is
    several times slower for 10^4 queries). Built with differentiable ops: a plan built with grad enabled
    back-propagates into the parameters it came from.

    Attributes:
        Wz: (*B, K * Din, Din) stacked ``L_ii,k^-1``;  cz: (*B, K * Din, 1) stacked ``-L_ii,k^-1 mu_i,k``.
        Wm: (*B, K * Dout, Din) stacked ``A_k``;       cm: (*B, K * Dout, 1) stacked ``b_k``.
        log_const: (*B, K, 1) ``log pi_k - 1/2 log|Sigma_ii,k|``.
        C: (*B, K, Dout, Dout) conditional covariances of the components.
    """

    Wz: Tensor
    cz: Tensor
    Wm: Tensor
    cm: Tensor
    log_const: Tensor
    C: Tensor
    in_idx: tuple[int, ...]
    out_idx: tuple[int, ...]

    @classmethod
    def build(cls, log_priors: Tensor, means: Tensor, scale_tril: Tensor, in_idx: Sequence[int]) -> "GMRPlan":
        K, D = _check_params(log_priors, means, scale_tril)
        i_in, i_out = _split_indices(in_idx, D)
        din, dout = len(i_in), len(i_out)
        mu, L = _permuted_tril(means, scale_tril, i_in + i_out)
        L_ii, L_oi, L_oo = L[..., :din, :din], L[..., din:, :din], L[..., din:, din:]
        eye = torch.eye(din, dtype=L.dtype, device=L.device)
        L_ii_inv = torch.linalg.solve_triangular(L_ii, eye.expand_as(L_ii), upper=False)  # (*B, K, Din, Din)
        A = L_oi @ L_ii_inv  # (*B, K, Dout, Din)   Eq. 3.6
        mu_i, mu_o = mu[..., :din], mu[..., din:]
        cz = -(L_ii_inv @ mu_i.unsqueeze(-1)).squeeze(-1)  # (*B, K, Din)
        b = mu_o - (A @ mu_i.unsqueeze(-1)).squeeze(-1)  # (*B, K, Dout)   Eq. 3.6
        batch = L.shape[:-3]
        half_logdet = torch.diagonal(L_ii, dim1=-2, dim2=-1).log().sum(-1)
        return cls(
            Wz=L_ii_inv.reshape(*batch, K * din, din).contiguous(), cz=cz.reshape(*batch, K * din, 1).contiguous(),
            Wm=A.reshape(*batch, K * dout, din).contiguous(), cm=b.reshape(*batch, K * dout, 1).contiguous(),
            log_const=(log_priors - half_logdet).unsqueeze(-1).contiguous(), C=L_oo @ L_oo.transpose(-1, -2),
            in_idx=tuple(i_in), out_idx=tuple(i_out),
        )

    def __call__(self, x: Tensor, return_cov: bool = False, check: bool = True):
        """x (*B, Q, Din) -> mean (*B, Q, Dout) [, cov (*B, Q, Dout, Dout)] (Eq. 3.5)."""
        din, dout = len(self.in_idx), len(self.out_idx)
        if check:
            if x.dim() < 2 or x.shape[-1] != din:
                raise ValueError(f"query x must have shape (*B, Q, {din}), got {tuple(x.shape)}")
            if x.dtype != self.Wz.dtype:
                raise ValueError(f"query x dtype {x.dtype} differs from the mixture dtype {self.Wz.dtype}")
            _check_finite_fast("query x", x)
        K = self.log_const.shape[-2]
        xT = x.transpose(-1, -2)  # (*B, Din, Q)
        if x.dim() == 2 and self.Wz.dim() == 2:  # unbatched: fused matmul-add
            z = torch.addmm(self.cz, self.Wz, xT)  # (K*Din, Q)
            m_k = torch.addmm(self.cm, self.Wm, xT)  # (K*Dout, Q)
        else:
            z = self.Wz @ xT + self.cz  # (*B, K*Din, Q)
            m_k = self.Wm @ xT + self.cm  # (*B, K*Dout, Q)
        z = z.unflatten(-2, (K, din))  # (*B, K, Din, Q)
        m_k = m_k.unflatten(-2, (K, dout))  # (*B, K, Dout, Q)
        h = torch.softmax(self.log_const - 0.5 * z.square().sum(-2), dim=-2)  # (*B, K, Q)
        mean = (h.unsqueeze(-2) * m_k).sum(-3).transpose(-1, -2).contiguous()  # (*B, Q, Dout)
        if not return_cov:
            return mean
        hq = h.transpose(-1, -2)  # (*B, Q, K)
        cov = torch.einsum("...qk,...kij->...qij", hq, self.C)
        dev = m_k.movedim(-1, -3) - mean.unsqueeze(-2)  # (*B, Q, K, Dout)
        cov = cov + torch.einsum("...qk,...qki,...qkj->...qij", hq, dev, dev)
        return mean, cov


# ----------------------------------------------------------------------------------------------------------
# densities
# ----------------------------------------------------------------------------------------------------------
def _component_log_prob(X: Tensor, means: Tensor, scale_tril: Tensor) -> Tensor:
    """log N(x_n; mu_k, L_k L_k^T) for X (*B, N, D) -> (*B, N, K) (Eq. 3.3), via a triangular solve."""
    D = X.shape[-1]
    diff = X.unsqueeze(-3) - means.unsqueeze(-2)  # (*B, K, N, D)
    z = torch.linalg.solve_triangular(scale_tril, diff.transpose(-1, -2), upper=False)  # (*B, K, D, N)
    maha = (z * z).sum(-2)  # (*B, K, N)
    half_logdet = torch.diagonal(scale_tril, dim1=-2, dim2=-1).log().sum(-1)  # (*B, K)
    lp = -0.5 * (D * _LOG_2PI + maha) - half_logdet.unsqueeze(-1)
    return lp.transpose(-1, -2)  # (*B, N, K)


def mixture_log_prob(X: Tensor, log_priors: Tensor, means: Tensor, scale_tril: Tensor) -> tuple[Tensor, Tensor]:
    """Joint log-densities ``log pi_k + log N_k`` (*B, N, K) and the mixture log-density (*B, N) (Eq. 3.2)."""
    joint = _component_log_prob(X, means, scale_tril) + log_priors.unsqueeze(-2)
    return joint, torch.logsumexp(joint, dim=-1)


# ----------------------------------------------------------------------------------------------------------
# EM
# ----------------------------------------------------------------------------------------------------------
def kmeans_plusplus(X: Tensor, n_components: int, generator: torch.Generator | None = None) -> Tensor:
    """k-means++ seeding (Arthur & Vassilvitskii 2007), batched: X (*B, N, D) -> centres (*B, K, D).

    Each new centre is drawn with probability proportional to the squared distance to the nearest chosen
    centre (uniformly when all points coincide with chosen centres, e.g. duplicated data).
    """
    batch, (N, D) = X.shape[:-2], X.shape[-2:]
    Xf = X.reshape(-1, N, D)  # (B, N, D)
    Bf = Xf.shape[0]
    ar = torch.arange(Bf, device=X.device)
    u = torch.rand(Bf, n_components, generator=generator, device="cpu", dtype=torch.float64).to(X.device)
    first = (u[:, 0] * N).long().clamp_max(N - 1)
    centres = [Xf[ar, first]]  # list of (B, D)
    d2 = ((Xf - centres[0].unsqueeze(1)) ** 2).sum(-1)  # (B, N)
    for k in range(1, n_components):
        w = d2.to(torch.float64)
        tot = w.sum(-1, keepdim=True)
        w = torch.where(tot > 0, w / tot.clamp_min(1e-300), torch.full_like(w, 1.0 / N))
        cdf = w.cumsum(-1)
        idx = torch.searchsorted(cdf, (u[:, k : k + 1] * cdf[:, -1:]).contiguous()).squeeze(-1).clamp_max(N - 1)
        c = Xf[ar, idx]
        centres.append(c)
        d2 = torch.minimum(d2, ((Xf - c.unsqueeze(1)) ** 2).sum(-1))
    return torch.stack(centres, dim=1).reshape(*batch, n_components, D)


def _lloyd(X: Tensor, centres: Tensor, n_iter: int) -> Tensor:
    """A few batched k-means (Lloyd) iterations from ``centres``; empty clusters keep their centre."""
    K = centres.shape[-2]
    for _ in range(n_iter):
        lab = torch.cdist(X, centres).argmin(-1)  # (*B, N)
        onehot = torch.nn.functional.one_hot(lab, K).to(X.dtype)  # (*B, N, K)
        cnt = onehot.sum(-2)  # (*B, K)
        new = (onehot.transpose(-1, -2) @ X) / cnt.clamp_min(1.0).unsqueeze(-1)
        centres = torch.where((cnt > 0).unsqueeze(-1), new, centres)
    return centres


def _safe_cholesky(cov: Tensor, reg: float) -> Tensor:
    """Cholesky of ``cov + reg I`` with escalation of ``reg`` (x10) for the matrices that fail."""
    D = cov.shape[-1]
    eye = torch.eye(D, dtype=cov.dtype, device=cov.device)
    reg_t = torch.full(cov.shape[:-2], float(reg), dtype=cov.dtype, device=cov.device)
    if reg <= 0:
        reg_t = reg_t + torch.finfo(cov.dtype).eps
    for _ in range(_MAX_REG_ESCALATIONS + 1):
        L, info = torch.linalg.cholesky_ex(cov + reg_t[..., None, None] * eye)
        bad = info > 0
        if not bool(bad.any()):
            return L
        reg_t = torch.where(bad, reg_t * 10.0, reg_t)
    raise ValueError(
        f"covariance is not positive definite even with regularisation up to {float(reg_t.max()):.3g}; "
        "check the data for extreme scales or NaN"
    )


def _m_step(X: Tensor, resp: Tensor, reg: float, prev_means: Tensor | None = None):
    """M-step: weights, means, Cholesky factors from responsibilities resp (*B, N, K)."""
    eps = 10 * torch.finfo(X.dtype).eps
    nk = resp.sum(-2) + eps  # (*B, K)
    means = (resp.transpose(-1, -2) @ X) / nk.unsqueeze(-1)  # (*B, K, D)
    if prev_means is not None:  # empty component: keep its previous mean (its weight ~ 0 anyway)
        means = torch.where((nk > 2 * eps).unsqueeze(-1), means, prev_means)
    diff = X.unsqueeze(-3) - means.unsqueeze(-2)  # (*B, K, N, D)
    w = resp.transpose(-1, -2).unsqueeze(-1)  # (*B, K, N, 1)
    cov = (w * diff).transpose(-1, -2) @ diff / nk[..., None, None]  # (*B, K, D, D)
    cov = 0.5 * (cov + cov.transpose(-1, -2))
    L = _safe_cholesky(cov, reg)
    log_priors = torch.log(nk) - torch.log(nk.sum(-1, keepdim=True))
    return log_priors, means, L


@torch.no_grad()
def em_fit(
    X: Tensor,
    init_means: Tensor,
    max_iter: int = 100,
    tol: float = 1e-4,
    reg_covar: float = 1e-6,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Batched EM for full-covariance mixtures from given initial means (hard k-means assignment).

    Args:
        X: (*B, N, D) data, one independent data set per batch element.
        init_means: (*B, K, D) initial centres.
        max_iter, tol: stop a mixture once its mean log-likelihood per sample changes by less than ``tol``;
            converged mixtures are frozen while the others continue, so a batched fit equals a loop of
            single fits.
        reg_covar: added to the diagonal of every covariance (see module docstring).

    Returns:
        log_priors (*B, K), means (*B, K, D), scale_tril (*B, K, D, D), mean log-likelihood (*B,),
        number of iterations (*B,) (int).
    """
    K = init_means.shape[-2]
    lab = torch.cdist(X, init_means).argmin(-1)
    resp = torch.nn.functional.one_hot(lab, K).to(X.dtype)  # (*B, N, K)
    log_priors, means, L = _m_step(X, resp, reg_covar, prev_means=init_means)
    batch = X.shape[:-2]
    ll = torch.full(batch, -math.inf, dtype=X.dtype, device=X.device)
    active = torch.ones(batch, dtype=torch.bool, device=X.device)
    n_iter = torch.zeros(batch, dtype=torch.long, device=X.device)
    for _ in range(max_iter):
        joint, lp = mixture_log_prob(X, log_priors, means, L)  # E-step, log domain
        new_ll = lp.mean(-1)
        resp = torch.exp(joint - lp.unsqueeze(-1))
        done = (new_ll - ll).abs() < tol
        ll = torch.where(active, new_ll, ll)
        active = active & ~done
        if not bool(active.any()):
            break
        n_iter = n_iter + active.long()
        lpn, mn, Ln = _m_step(X, resp, reg_covar, prev_means=means)
        a1 = active.reshape(*batch, 1)
        log_priors = torch.where(a1, lpn, log_priors)
        means = torch.where(a1.unsqueeze(-1), mn, means)
        L = torch.where(a1[..., None, None], Ln, L)
    else:  # max_iter reached: likelihood of the final parameters
        _, lp = mixture_log_prob(X, log_priors, means, L)
        ll = torch.where(active, lp.mean(-1), ll)
    return log_priors, means, L, ll, n_iter


# ----------------------------------------------------------------------------------------------------------
# module
# ----------------------------------------------------------------------------------------------------------
def _tril_to_raw(L: Tensor) -> Tensor:
    return torch.tril(L, -1) + torch.diag_embed(torch.log(torch.diagonal(L, dim1=-2, dim2=-1)))


class GaussianMixture(nn.Module):
    """Full-covariance GMM (Eq. 3.2-3.4), batched over ``batch_shape`` independent mixtures.

    Parameters (``nn.Parameter``): ``prior_logits`` (*B, K), ``means`` (*B, K, D), ``_chol_raw`` (*B, K, D, D)
    (diagonal through ``exp``, strictly lower part free; see the module docstring). Non-trained fit
    settings live in buffers/attributes. Device and dtype follow ``.to()``.

    Args:
        n_components: K.
        n_features: D.
        batch_shape: shape of the batch of independent mixtures.
        dtype: parameter dtype.
        reg_covar: default covariance regulariser for :meth:`fit`.
        max_iter, tol, n_init, kmeans_iter: default EM settings (overridable per :meth:`fit` call).
    """

    def __init__(
        self,
        n_components: int,
        n_features: int,
        batch_shape: Sequence[int] = (),
        dtype: torch.dtype = torch.float32,
        reg_covar: float = 1e-6,
        max_iter: int = 100,
        tol: float = 1e-4,
        n_init: int = 3,
        kmeans_iter: int = 10,
    ):
        super().__init__()
        if int(n_components) < 1 or int(n_features) < 1:
            raise ValueError(f"need n_components >= 1 and n_features >= 1, got {n_components}, {n_features}")
        self.n_components, self.n_features = int(n_components), int(n_features)
        self.batch_shape = torch.Size(batch_shape)
        K, D, B = self.n_components, self.n_features, self.batch_shape
        self.prior_logits = nn.Parameter(torch.zeros(*B, K, dtype=dtype))
        self.means = nn.Parameter(torch.zeros(*B, K, D, dtype=dtype))
        self._chol_raw = nn.Parameter(torch.zeros(*B, K, D, D, dtype=dtype))
        self.reg_covar, self.max_iter, self.tol = float(reg_covar), int(max_iter), float(tol)
        self.n_init, self.kmeans_iter = int(n_init), int(kmeans_iter)
        self._plans: dict = {}

    # ---- parameters ------------------------------------------------------------------------------------
    @property
    def log_priors(self) -> Tensor:  # (*B, K)
        return torch.log_softmax(self.prior_logits, dim=-1)

    @property
    def priors(self) -> Tensor:  # (*B, K)
        return torch.softmax(self.prior_logits, dim=-1)

    @property
    def scale_tril(self) -> Tensor:  # (*B, K, D, D)
        raw = self._chol_raw
        return torch.tril(raw, -1) + torch.diag_embed(torch.exp(torch.diagonal(raw, dim1=-2, dim2=-1)))

    @property
    def covariances(self) -> Tensor:  # (*B, K, D, D)
        L = self.scale_tril
        return L @ L.transpose(-1, -2)

    @torch.no_grad()
    def set_params(self, log_priors: Tensor, means: Tensor, scale_tril: Tensor) -> "GaussianMixture":
        """Overwrite the parameters in place from log-priors, means and Cholesky factors."""
        self.prior_logits.copy_(log_priors)
        self.means.copy_(means)
        self._chol_raw.copy_(_tril_to_raw(scale_tril))
        self._plans.clear()
        return self

    @classmethod
    def from_params(cls, priors, means, covariances, **kwargs) -> "GaussianMixture":
        """Build from priors (*B, K), means (*B, K, D), covariances (*B, K, D, D) (tensors or arrays).

        The dtype follows ``means`` (float64 numpy arrays give a float64 model). Covariances must be
        symmetric positive definite (ValueError otherwise).
        """
        means = torch.as_tensor(means)
        if not torch.is_floating_point(means):
            means = means.to(torch.get_default_dtype())
        priors = torch.as_tensor(priors, dtype=means.dtype, device=means.device)
        covariances = torch.as_tensor(covariances, dtype=means.dtype, device=means.device)
        for name, t in (("priors", priors), ("means", means), ("covariances", covariances)):
            _check_finite(name, t)
        K, D = means.shape[-2:]
        if priors.shape != means.shape[:-1] or covariances.shape != means.shape + (D,):
            raise ValueError(
                f"inconsistent shapes: priors {tuple(priors.shape)}, means {tuple(means.shape)}, "
                f"covariances {tuple(covariances.shape)}; expected (*B, K), (*B, K, D), (*B, K, D, D)"
            )
        if bool((priors <= 0).any()):
            raise ValueError("priors must be strictly positive")
        L, info = torch.linalg.cholesky_ex(covariances)
        if bool((info > 0).any()):
            raise ValueError("covariances must be symmetric positive definite (Cholesky failed)")
        gm = cls(K, D, batch_shape=means.shape[:-2], dtype=means.dtype, **kwargs).to(means.device)
        return gm.set_params(torch.log(priors / priors.sum(-1, keepdim=True)), means, L)

    def _check_data(self, X: Tensor, name: str = "X") -> Tensor:
        """Shape/finiteness checks; arrays and integer tensors are converted, tensors must be on our device."""
        if isinstance(X, Tensor) and X.device != self.means.device:
            raise ValueError(f"{name} is on {X.device} but the mixture is on {self.means.device}")
        X = torch.as_tensor(X, device=self.means.device)
        if not torch.is_floating_point(X):
            X = X.to(self.means.dtype)
        if X.dim() < 2 or X.shape[-1] != self.n_features:
            raise ValueError(f"{name} must have shape (*B, N, {self.n_features}), got {tuple(X.shape)}")
        _check_finite(name, X)
        return X.to(self.means.dtype)

    # ---- densities -------------------------------------------------------------------------------------
    def log_prob(self, X: Tensor) -> Tensor:
        """Mixture log-density (Eq. 3.2): X (*B, N, D) -> (*B, N)."""
        X = self._check_data(X)
        return mixture_log_prob(X, self.log_priors, self.means, self.scale_tril)[1]

    def forward(self, X: Tensor) -> Tensor:
        """Same as :meth:`log_prob` (so ``gm(X)`` and ``torch.func.functional_call`` give log-densities)."""
        return self.log_prob(X)

    def responsibilities(self, X: Tensor) -> Tensor:
        """Posterior component probabilities: X (*B, N, D) -> (*B, N, K), computed in the log domain."""
        X = self._check_data(X)
        joint, lp = mixture_log_prob(X, self.log_priors, self.means, self.scale_tril)
        return torch.exp(joint - lp.unsqueeze(-1))

    @torch.no_grad()
    def sample(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """Draw ``n`` samples from every mixture: -> (*B, n, D)."""
        dev = self.means.device
        probs = self.priors.detach().reshape(-1, self.n_components)  # (Bf, K)
        comp = torch.multinomial(probs.cpu().double(), n, replacement=True, generator=generator).to(dev)
        eps = torch.randn(probs.shape[0], n, self.n_features, generator=generator, dtype=self.means.dtype)
        eps = eps.to(dev)
        mu = self.means.reshape(-1, self.n_components, self.n_features)
        L = self.scale_tril.reshape(-1, self.n_components, self.n_features, self.n_features)
        ar = torch.arange(probs.shape[0], device=dev).unsqueeze(-1)
        x = mu[ar, comp] + (L[ar, comp] @ eps.unsqueeze(-1)).squeeze(-1)  # (Bf, n, D)
        return x.reshape(*self.batch_shape, n, self.n_features)

    def n_parameters(self) -> int:
        """Free parameters of one mixture: (K - 1) + K D + K D (D + 1) / 2."""
        K, D = self.n_components, self.n_features
        return (K - 1) + K * D + K * D * (D + 1) // 2

    def bic(self, X: Tensor) -> Tensor:
        """Bayesian information criterion ``-2 log L + p log N`` (lower is better): (*B,)."""
        X = self._check_data(X)
        N = X.shape[-2]
        return -2.0 * self.log_prob(X).sum(-1) + self.n_parameters() * math.log(N)

    # ---- EM --------------------------------------------------------------------------------------------
    @torch.no_grad()
    def fit(
        self,
        X: Tensor,
        max_iter: int | None = None,
        tol: float | None = None,
        n_init: int | None = None,
        seed: int | None = None,
        reg_covar: float | None = None,
        kmeans_iter: int | None = None,
    ) -> "GaussianMixture":
        """Fit by EM (k-means++ seeding + Lloyd iterations, ``n_init`` restarts, best log-likelihood kept).

        Args:
            X: (*B, N, D) with ``*B == batch_shape``: one data set per mixture. A tensor on another device
                moves the mixture there (the device follows the data); EM runs in the mixture's dtype.
            seed: seeds the ``torch.Generator`` of the k-means++ draws (default 0).
            others: override the defaults given to the constructor.
        Returns self.
        """
        if isinstance(X, Tensor) and X.device != self.means.device:
            self.to(X.device)
        X = self._check_data(X)
        if X.shape[:-2] != self.batch_shape:
            raise ValueError(f"X batch shape {tuple(X.shape[:-2])} != model batch_shape {tuple(self.batch_shape)}")
        N, K = X.shape[-2], self.n_components
        if N < K:
            raise ValueError(f"fewer samples ({N}) than components ({K})")
        max_iter = self.max_iter if max_iter is None else int(max_iter)
        tol = self.tol if tol is None else float(tol)
        n_init = self.n_init if n_init is None else int(n_init)
        reg = self.reg_covar if reg_covar is None else float(reg_covar)
        kmeans_iter = self.kmeans_iter if kmeans_iter is None else int(kmeans_iter)
        if n_init < 1 or max_iter < 0:
            raise ValueError(f"need n_init >= 1 and max_iter >= 0, got {n_init}, {max_iter}")
        gen = torch.Generator().manual_seed(0 if seed is None else int(seed))
        Xr = X.unsqueeze(0).expand(n_init, *X.shape)  # (R, *B, N, D): restarts batched as well
        centres = _lloyd(Xr, kmeans_plusplus(Xr, K, gen), kmeans_iter)
        lpri, mu, L, ll, n_it = em_fit(Xr, centres, max_iter=max_iter, tol=tol, reg_covar=reg)
        best = ll.argmax(0)  # (*B,) index of the best restart of every mixture

        def pick(t: Tensor) -> Tensor:  # (R, *B, ...) -> (*B, ...)
            idx = best.reshape(1, *best.shape, *(1,) * (t.dim() - 1 - best.dim()))
            return t.gather(0, idx.expand(1, *t.shape[1:])).squeeze(0)

        self.set_params(pick(lpri), pick(mu), pick(L))
        self.fit_log_likelihood_ = pick(ll)  # (*B,) mean log-likelihood per sample of the kept restart
        self.fit_n_iter_ = pick(n_it)  # (*B,) EM iterations of the kept restart
        return self

    @classmethod
    def select(
        cls,
        X: Tensor,
        k_range: Sequence[int],
        criterion: str = "bic",
        n_folds: int = 5,
        seed: int = 0,
        **fit_kwargs,
    ) -> tuple["GaussianMixture", list[dict]]:
        """Choose K by BIC or by k-fold cross-validated held-out log-likelihood; X (N, D), one data set.

        Returns the best mixture refitted on all of X and a table (list of dicts: ``k``, ``bic`` or
        ``cv_log_likelihood``, ``train_log_likelihood``).
        """
        X = torch.as_tensor(X)
        if X.dim() != 2:
            raise ValueError(f"select expects one data set X of shape (N, D), got {tuple(X.shape)}")
        if not torch.is_floating_point(X):
            X = X.to(torch.get_default_dtype())
        k_range = [int(k) for k in k_range]
        if not k_range:
            raise ValueError("k_range is empty")
        if criterion not in ("bic", "cv"):
            raise ValueError(f"criterion must be 'bic' or 'cv', got {criterion!r}")
        N, D = X.shape
        ctor = {k: fit_kwargs.pop(k) for k in ("reg_covar",) if k in fit_kwargs}
        table, models = [], {}
        if criterion == "cv":
            if not 2 <= n_folds <= N:
                raise ValueError(f"n_folds={n_folds} must be in [2, N={N}]")
            perm = torch.randperm(N, generator=torch.Generator().manual_seed(int(seed))).to(X.device)
            folds = perm.chunk(n_folds)
        for k in k_range:
            gm = cls(k, D, dtype=X.dtype, **ctor).to(X.device).fit(X, seed=seed, **fit_kwargs)
            models[k] = gm
            row = {"k": k, "train_log_likelihood": float(gm.fit_log_likelihood_)}
            if criterion == "bic":
                with torch.no_grad():
                    row["bic"] = float(gm.bic(X))
            else:
                scores = []
                for f, test_idx in enumerate(folds):
                    mask = torch.ones(N, dtype=torch.bool, device=X.device)
                    mask[test_idx] = False
                    if int(mask.sum()) < k:
                        raise ValueError(f"fold {f} leaves fewer training samples than components ({k})")
                    gf = cls(k, D, dtype=X.dtype, **ctor).to(X.device).fit(X[mask], seed=seed + f, **fit_kwargs)
                    with torch.no_grad():
                        scores.append(float(gf.log_prob(X[test_idx]).mean()))
                row["cv_log_likelihood"] = sum(scores) / len(scores)
            table.append(row)
        if criterion == "bic":
            best = min(table, key=lambda r: r["bic"])["k"]
        else:
            best = max(table, key=lambda r: r["cv_log_likelihood"])["k"]
        return models[best], table

    # ---- GMR -------------------------------------------------------------------------------------------
    def _params_need_grad(self) -> bool:
        return torch.is_grad_enabled() and any(
            p.requires_grad for p in (self.prior_logits, self.means, self._chol_raw))

    def plan(self, in_idx: Sequence[int]) -> GMRPlan:
        """Cached :class:`GMRPlan` for ``in_idx`` (rebuilt when the parameters change in place)."""
        params = (self.prior_logits, self.means, self._chol_raw)
        key = (tuple(int(i) for i in in_idx),)
        stamp = tuple((p._version, p.data_ptr(), p.dtype, p.device) for p in params)
        hit = self._plans.get(key)
        if hit is not None and hit[0] == stamp:
            return hit[1]
        with torch.no_grad():
            plan = GMRPlan.build(self.log_priors, self.means, self.scale_tril, key[0])
        self._plans[key] = (stamp, plan)
        return plan

    def condition(self, in_idx: Sequence[int], x: Tensor, return_cov: bool = False):
        """GMR (Eq. 3.5): x (*B, Q, Din) -> mean (*B, Q, Dout) [, cov (*B, Q, Dout, Dout)].

        A single query of an unbatched model may be given as (Din,), returning (Dout,). Uses the cached
        plan (fast path) unless gradients with respect to the parameters are needed.
        """
        single = x.dim() == 1 and len(self.batch_shape) == 0
        if single:
            x = x.unsqueeze(0)
        if self._params_need_grad():
            out = gmr(self.log_priors, self.means, self.scale_tril, in_idx, x, return_cov=return_cov)
        else:
            out = self.plan(in_idx)(x, return_cov=return_cov)
        if single:
            return tuple(o.squeeze(0) for o in out) if return_cov else out.squeeze(0)
        return out

    # ---- checkpoints -----------------------------------------------------------------------------------
    def model_config(self) -> dict:
        """Constructor arguments, stored in checkpoints."""
        return {"n_components": self.n_components, "n_features": self.n_features,
                "batch_shape": list(self.batch_shape), "dtype": str(self.means.dtype).replace("torch.", ""),
                "reg_covar": self.reg_covar, "max_iter": self.max_iter, "tol": self.tol, "n_init": self.n_init,
                "kmeans_iter": self.kmeans_iter}

    @classmethod
    def from_checkpoint(cls, path, map_location="cpu") -> "GaussianMixture":
        """Load a mixture written by :func:`save_gmm` (kind ``"gmm"``, version ``CHECKPOINT_VERSION``)."""
        from vmtorch.utils import load_checkpoint

        payload = load_checkpoint(path, kind=CHECKPOINT_KIND, version=CHECKPOINT_VERSION, map_location=map_location)
        mc = dict(payload["config"]["model"])
        dtype = getattr(torch, mc.pop("dtype"))
        gm = cls(mc.pop("n_components"), mc.pop("n_features"), batch_shape=mc.pop("batch_shape"), dtype=dtype, **mc)
        gm.load_state_dict(payload["state_dict"])
        return gm

    def extra_repr(self) -> str:
        return f"n_components={self.n_components}, n_features={self.n_features}, batch_shape={tuple(self.batch_shape)}"


def save_gmm(path, model: GaussianMixture, config: dict | None = None, extra: dict | None = None):
    """Self-describing checkpoint (kind ``"gmm"``): state_dict + model config + the caller's run config."""
    from vmtorch.utils import save_checkpoint

    cfg = {"model": model.model_config(), **({"run": config} if config is not None else {})}
    return save_checkpoint(path, CHECKPOINT_KIND, model.state_dict(), cfg, CHECKPOINT_VERSION, extra)
