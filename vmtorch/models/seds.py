"""SEDS: a globally asymptotically stable dynamical system encoded by a GMM (thesis 3.2.1).

The motion is a first-order autonomous DS ``xi_dot = f(xi)`` (Eq. 3.1) with the attractor at the
origin of the state (the target frame, ``xi* = 0``). ``f`` is the GMR of a Gaussian mixture over
``[xi, xi_dot]`` (Eqs. 3.2-3.6)::

    xi_dot = sum_k h_k(xi) (A_k xi + b_k),   A_k = Sigma_dx^k (Sigma_xx^k)^-1,  b_k = mu_dot^k - A_k mu_x^k

SEDS (Khansari-Zadeh & Billard, IEEE T-RO 2011) constrains ``b_k = 0`` and ``A_k + A_k^T < 0``; then
``V(xi) = xi^T xi`` is a Lyapunov function, ``dV/dt = sum_k h_k xi^T (A_k + A_k^T) xi < 0`` for every
``xi != 0``, and the DS is globally asymptotically stable at the origin.

Here the constraints hold BY CONSTRUCTION, for every value of the parameters (no penalty):

* ``A_k = -(L_k L_k^T + eps I) + (S_k - S_k^T)`` with ``L_k`` lower triangular and ``S_k`` free, so
  ``A_k + A_k^T = -2 (L_k L_k^T + eps I) <= -2 eps I``;
* the joint mixture is assembled from ``mu_x^k``, the Cholesky factor ``Lx^k`` of ``Sigma_xx^k`` and the
  Cholesky factor ``Lc^k`` of the conditional covariance ``Sigma_{dot|x}^k``::

      mean_k       = [mu_x^k, A_k mu_x^k]                  (so b_k = 0)
      scale_tril_k = [[Lx^k, 0], [A_k Lx^k, Lc^k]]         (so Sigma_dx^k = A_k Sigma_xx^k and
                                                            Sigma_dd^k = A_k Sigma_xx^k A_k^T + Lc Lc^T)

  which is a valid 2d-dimensional GMM (positive Cholesky diagonal) that can be conditioned like any other
  (:meth:`SEDS.joint_gmm`), and whose GMR is exactly ``sum_k h_k A_k xi``.

Training (:func:`fit_seds`): EM on ``[xi, xi_dot]`` (``vmtorch.models.gmm.GaussianMixture``), projection of
the EM regression matrices onto the stable set (:meth:`SEDS.set_from_joint_gmm`), then L-BFGS or Adam on the
SEDS objectives (velocity MSE or negative log-likelihood) with early stopping.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from vmtorch.models.gmm import GaussianMixture, GMRPlan, gmr, mixture_log_prob

CHECKPOINT_KIND = "seds"
CHECKPOINT_VERSION = 1


def _tril_exp_diag(raw: torch.Tensor) -> torch.Tensor:
    """Lower-triangular factor with a positive diagonal from an unconstrained square matrix.

    raw: (..., d, d) -> L: (..., d, d) with ``L_ii = exp(raw_ii)`` and ``L_ij = raw_ij`` for ``i > j``.
    """
    return torch.tril(raw, -1) + torch.diag_embed(torch.diagonal(raw, dim1=-2, dim2=-1).exp())


def _tril_to_raw(L: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`_tril_exp_diag` for a Cholesky factor with a positive diagonal."""
    return torch.tril(L, -1) + torch.diag_embed(torch.diagonal(L, dim1=-2, dim2=-1).log())


class SEDS(nn.Module):
    """Stable GMM dynamical system ``xi_dot = sum_k h_k(xi) A_k xi`` (thesis Eqs. 3.5-3.6, b_k = 0).

    Args:
        n_components: K, number of Gaussians.
        dim: d, dimension of the state ``xi`` (the joint mixture lives in 2d dimensions).
        eps: stability margin (units 1/time): ``A_k + A_k^T <= -2 eps I`` for every parameter value, so
            ``|xi(t)| <= |xi(0)| exp(-eps t)`` in the worst case.
        dtype: parameter dtype.

    Parameters (all unconstrained):
        prior_logits (K,), mu (K, d), chol_x_raw (K, d, d) -> Lx, chol_c_raw (K, d, d) -> Lc,
        a_tril (K, d, d) -> L_k (lower part only), a_skew (K, d, d) -> S_k.
    """

    def __init__(self, n_components: int, dim: int, eps: float = 1e-2, dtype: torch.dtype = torch.float64):
        super().__init__()
        if n_components < 1 or dim < 1:
            raise ValueError(f"SEDS needs n_components >= 1 and dim >= 1, got {n_components}, {dim}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0 (it is the stability margin), got {eps}")
        K, d = int(n_components), int(dim)
        self.n_components, self.dim = K, d
        kw = dict(dtype=dtype)
        self.prior_logits = nn.Parameter(torch.zeros(K, **kw))
        self.mu = nn.Parameter(torch.zeros(K, d, **kw))
        self.chol_x_raw = nn.Parameter(torch.zeros(K, d, d, **kw))
        self.chol_c_raw = nn.Parameter(torch.zeros(K, d, d, **kw))
        self.a_tril = nn.Parameter(torch.zeros(K, d, d, **kw))
        self.a_skew = nn.Parameter(torch.zeros(K, d, d, **kw))
        self.register_buffer("eps", torch.tensor(float(eps), **kw))

    # ------------------------------------------------------------------ parameterisation
    def A(self) -> torch.Tensor:
        """Regression matrices ``A_k = -(L_k L_k^T + eps I) + (S_k - S_k^T)``; (K, d, d)."""
        L = torch.tril(self.a_tril)
        eye = torch.eye(self.dim, dtype=L.dtype, device=L.device)
        return -(L @ L.transpose(-1, -2) + self.eps * eye) + (self.a_skew - self.a_skew.transpose(-1, -2))

    def chol_x(self) -> torch.Tensor:
        """Cholesky factor of ``Sigma_xx^k``; (K, d, d)."""
        return _tril_exp_diag(self.chol_x_raw)

    def chol_c(self) -> torch.Tensor:
        """Cholesky factor of the conditional covariance ``Sigma_{dot|x}^k``; (K, d, d)."""
        return _tril_exp_diag(self.chol_c_raw)

    def joint_gmm(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The 2d-dimensional mixture over ``[xi, xi_dot]`` (Eqs. 3.2-3.4).

        Returns:
            log_priors (K,), means (K, 2d) = [mu_x, A mu_x], scale_tril (K, 2d, 2d) = [[Lx, 0], [A Lx, Lc]].
        """
        A = self.A()  # (K, d, d)
        Lx, Lc = self.chol_x(), self.chol_c()  # (K, d, d)
        mu_dot = torch.einsum("kij,kj->ki", A, self.mu)  # (K, d)
        top = torch.cat([Lx, torch.zeros_like(Lx)], dim=-1)  # (K, d, 2d)
        bottom = torch.cat([A @ Lx, Lc], dim=-1)  # (K, d, 2d)
        scale_tril = torch.cat([top, bottom], dim=-2)  # (K, 2d, 2d)
        means = torch.cat([self.mu, mu_dot], dim=-1)  # (K, 2d)
        return torch.log_softmax(self.prior_logits, -1), means, scale_tril

    # ------------------------------------------------------------------ dynamics
    def forward(self, xi: torch.Tensor) -> torch.Tensor:
        """Velocity by GMR of :meth:`joint_gmm` on the position block (Eq. 3.5). xi (B, d) -> xi_dot (B, d)."""
        _check_state(xi, self.dim)
        log_priors, means, scale_tril = self.joint_gmm()
        return gmr(log_priors, means, scale_tril, list(range(self.dim)), xi.to(means.dtype))

    def responsibilities(self, xi: torch.Tensor) -> torch.Tensor:
        """``h_k(xi)`` of Eq. 3.6 by log-sum-exp; xi (B, d) -> (B, K)."""
        mvn = torch.distributions.MultivariateNormal(self.mu, scale_tril=self.chol_x())
        logp = mvn.log_prob(xi.to(self.mu.dtype).unsqueeze(-2))  # (B, K)
        return torch.softmax(logp + torch.log_softmax(self.prior_logits, -1), dim=-1)

    def velocity_direct(self, xi: torch.Tensor) -> torch.Tensor:
        """``sum_k h_k(xi) A_k xi`` written out (the closed form the GMR must equal); (B, d) -> (B, d)."""
        _check_state(xi, self.dim)
        h = self.responsibilities(xi)  # (B, K)
        Axi = torch.einsum("kij,bj->bki", self.A(), xi.to(self.mu.dtype))  # (B, K, d)
        return (h.unsqueeze(-1) * Axi).sum(-2)

    def joint_log_prob(self, Z: torch.Tensor) -> torch.Tensor:
        """Log density of ``Z = [xi, xi_dot]`` under the joint mixture (Eq. 3.2); Z (N, 2d) -> (N,)."""
        log_priors, means, scale_tril = self.joint_gmm()
        return mixture_log_prob(Z.to(means.dtype), log_priors, means, scale_tril)[1]

    @torch.no_grad()
    def frozen(self) -> GMRPlan:
        """Fast, non-differentiable-in-parameters copy of :meth:`forward` for rollouts: a
        :class:`~vmtorch.models.gmm.GMRPlan` of the joint mixture (same maths, one matmul per query batch).
        Rebuild it after changing the parameters."""
        return GMRPlan.build(*self.joint_gmm(), list(range(self.dim)))

    # ------------------------------------------------------------------ construction
    @torch.no_grad()
    def set_from_joint_gmm(
        self, log_priors: torch.Tensor, means: torch.Tensor, covariances: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Initialise from an (unconstrained) GMM over ``[xi, xi_dot]`` and project it onto the stable set.

        For each component the EM regression matrix ``A_em = Sigma_dx Sigma_xx^-1`` (Eq. 3.6) is split into
        its symmetric part ``M = (A_em + A_em^T)/2`` and its skew part ``W``. The eigenvalues of ``M`` are
        clipped to ``<= -2 eps``; this is the Frobenius-nearest matrix whose symmetric part is
        ``<= -2 eps I`` (the symmetric and skew parts are orthogonal). Then ``L_k = chol(-M_clip - eps I)``
        and ``S_k = W / 2`` (so ``S_k - S_k^T = W``). ``b_k`` is set to zero, i.e. the velocity mean
        becomes ``A_k mu_x``; priors, ``mu_x``, ``Sigma_xx`` and the conditional covariance
        ``Sigma_dd - Sigma_dx Sigma_xx^-1 Sigma_xd`` are kept from the GMM.

        Args: log_priors (K,), means (K, 2d), covariances (K, 2d, 2d).
        Returns: ``{"A_em": (K, d, d), "A": (K, d, d), "n_projected": ()}`` for logging.
        """
        K, d = self.n_components, self.dim
        if means.shape != (K, 2 * d) or covariances.shape != (K, 2 * d, 2 * d) or log_priors.shape != (K,):
            raise ValueError(
                f"expected a GMM with K={K} over 2d={2 * d} dims, got log_priors {tuple(log_priors.shape)}, "
                f"means {tuple(means.shape)}, covariances {tuple(covariances.shape)}"
            )
        dt = self.mu.dtype
        log_priors, means, cov = (t.to(self.mu) for t in (log_priors, means, covariances))
        Sxx, Sdx, Sdd = cov[:, :d, :d], cov[:, d:, :d], cov[:, d:, d:]
        Lx = torch.linalg.cholesky(Sxx)
        # A_em = Sdx Sxx^-1 via Cholesky solves: A_em^T = Sxx^-1 Sxd.
        A_em = torch.cholesky_solve(Sdx.transpose(-1, -2), Lx).transpose(-1, -2)  # (K, d, d)
        M = 0.5 * (A_em + A_em.transpose(-1, -2))
        W = 0.5 * (A_em - A_em.transpose(-1, -2))
        evals, evecs = torch.linalg.eigh(M)
        n_projected = (evals.max(-1).values > -2 * self.eps).sum()
        evals = torch.clamp(evals, max=-2 * float(self.eps))
        M_clip = evecs @ torch.diag_embed(evals) @ evecs.transpose(-1, -2)
        eye = torch.eye(d, dtype=dt, device=self.mu.device)
        N = -M_clip - self.eps * eye
        L = torch.linalg.cholesky(0.5 * (N + N.transpose(-1, -2)))
        S_cond = Sdd - Sdx @ torch.cholesky_solve(Sdx.transpose(-1, -2), Lx)  # Schur complement (K, d, d)
        Lc = torch.linalg.cholesky(0.5 * (S_cond + S_cond.transpose(-1, -2)))
        self.prior_logits.copy_(log_priors - log_priors.max())
        self.mu.copy_(means[:, :d])
        self.chol_x_raw.copy_(_tril_to_raw(Lx))
        self.chol_c_raw.copy_(_tril_to_raw(Lc))
        self.a_tril.copy_(L)
        self.a_skew.copy_(0.5 * W)
        return {"A_em": A_em, "A": self.A().detach(), "n_projected": n_projected}

    @torch.no_grad()
    def rescale_(self, length_scale: float) -> "SEDS":
        """Change the length unit: a model trained on ``xi / s`` becomes the model of ``xi`` (in place).

        ``f_s(xi) = s f(xi / s)``: means and Cholesky factors scale by ``s``; ``A_k`` (units 1/time), the
        priors and therefore the stability certificate are unchanged.
        """
        s = float(length_scale)
        if not (s > 0 and math.isfinite(s)):
            raise ValueError(f"length_scale must be a positive finite number, got {length_scale}")
        self.mu.mul_(s)
        for raw in (self.chol_x_raw, self.chol_c_raw):
            L = _tril_exp_diag(raw) * s
            raw.copy_(_tril_to_raw(L))
        return self

    def model_config(self) -> dict[str, Any]:
        """Constructor arguments, stored in checkpoints."""
        return {"n_components": self.n_components, "dim": self.dim, "eps": float(self.eps),
                "dtype": str(self.mu.dtype).replace("torch.", "")}

    @classmethod
    def from_checkpoint(cls, path) -> "SEDS":
        """Load a model written by :func:`save_seds`."""
        from vmtorch.utils import load_checkpoint

        payload = load_checkpoint(path, kind=CHECKPOINT_KIND, version=CHECKPOINT_VERSION)
        mc = payload["config"]["model"]
        model = cls(mc["n_components"], mc["dim"], eps=mc["eps"], dtype=getattr(torch, mc["dtype"]))
        model.load_state_dict(payload["state_dict"])
        return model


def save_seds(path, model: SEDS, config: dict | None = None, extra: dict | None = None):
    """Self-describing checkpoint (kind ``"seds"``): state_dict + model config + the caller's config."""
    from vmtorch.utils import save_checkpoint

    cfg = {"model": model.model_config(), **({"run": config} if config is not None else {})}
    return save_checkpoint(path, CHECKPOINT_KIND, model.state_dict(), cfg, CHECKPOINT_VERSION, extra)


def _check_state(xi: torch.Tensor, dim: int) -> None:
    if not isinstance(xi, torch.Tensor) or xi.ndim != 2 or xi.shape[-1] != dim:
        raise ValueError(f"expected a state batch of shape (B, {dim}), got "
                         f"{tuple(xi.shape) if isinstance(xi, torch.Tensor) else type(xi).__name__}")


# ---------------------------------------------------------------------- certificate
def stability_certificate(model: SEDS | Sequence[torch.Tensor], dim: int | None = None,
                          b_tol: float = 1e-8) -> dict[str, Any]:
    """Check the SEDS sufficient conditions on the joint mixture itself (independent of the parameterisation).

    From the joint GMM (Eq. 3.6) ``A_k = Sigma_dx Sigma_xx^-1`` and ``b_k = mu_dot - A_k mu_x`` are
    recomputed; the DS is certified globally asymptotically stable at the origin (Lyapunov function
    ``xi^T xi``) when every ``A_k + A_k^T`` is negative definite and every ``b_k`` is zero.

    Args:
        model: a :class:`SEDS`, or a tuple ``(log_priors (K,), means (K, 2d), scale_tril (K, 2d, 2d))`` of
            any GMM over ``[xi, xi_dot]`` (then ``dim`` = d is required).
        b_tol: tolerance on ``max |b_k|`` relative to ``max(1, max |mu_dot|, max |A_k mu_x|)`` (round-off).

    Returns:
        ``{"max_eig": [K floats] (largest eigenvalue of A_k + A_k^T), "max_eig_all": float,
        "max_abs_b": float, "stable": bool}``.
    """
    with torch.no_grad():
        if isinstance(model, SEDS):
            _, means, scale_tril = model.joint_gmm()
            d = model.dim
        else:
            _, means, scale_tril = model
            if dim is None:
                raise ValueError("dim is required when a raw (log_priors, means, scale_tril) tuple is given")
            d = int(dim)
        # A = Sigma_dx Sigma_xx^-1 = L_dx L_xx^-1 for the Cholesky factor of the joint covariance
        # (Sigma_xx = L_xx L_xx^T, Sigma_dx = L_dx L_xx^T): one triangular solve, no explicit inverse.
        L_xx, L_dx = scale_tril[:, :d, :d], scale_tril[:, d:, :d]
        A = torch.linalg.solve_triangular(L_xx.transpose(-1, -2), L_dx.transpose(-1, -2), upper=True)
        A = A.transpose(-1, -2)  # (K, d, d)
        A_mu = torch.einsum("kij,kj->ki", A, means[:, :d])
        b = means[:, d:] - A_mu
        eig = torch.linalg.eigvalsh(A + A.transpose(-1, -2)).max(-1).values  # (K,)
        max_abs_b = float(b.abs().max())
        ref = float(torch.cat([means[:, d:].abs(), A_mu.abs()]).max())
        b_ok = max_abs_b <= b_tol * max(1.0, ref)
        return {
            "max_eig": [float(e) for e in eig],
            "max_eig_all": float(eig.max()),
            "max_abs_b": max_abs_b,
            "stable": bool((eig < 0).all()) and b_ok,
        }


# ---------------------------------------------------------------------- training
@dataclass
class SEDSFitResult:
    """What :func:`fit_seds` returns next to the model."""

    objective_curve: list[float]  # training objective per optimiser step (index 0: after EM + projection)
    val_curve: list[float]  # validation objective per step (empty without validation data)
    em_objective: float  # training objective of the projected EM initialisation
    n_steps: int
    stopped_early: bool
    train_time_s: float
    length_scale: float
    n_projected: int  # components whose EM A_k had to be projected onto the stable set
    info: dict = field(default_factory=dict)


def _as_tensor(name: str, X, d: int | None, dtype) -> torch.Tensor:
    T = torch.as_tensor(np.asarray(X) if not isinstance(X, torch.Tensor) else X).to(dtype)
    if T.ndim != 2 or (d is not None and T.shape[1] != d):
        raise ValueError(f"{name} must have shape (N, {d if d is not None else 'd'}), got {tuple(T.shape)}")
    if not torch.isfinite(T).all():
        bad = int((~torch.isfinite(T)).any(1).sum())
        raise ValueError(f"{name} contains NaN/inf in {bad} rows; clean the data first (nothing is dropped silently)")
    return T


def seds_objective(model: SEDS, X: torch.Tensor, Xdot: torch.Tensor, objective: str) -> torch.Tensor:
    """SEDS objectives: ``"mse"`` = mean_i |f(xi_i) - xi_dot_i|^2 / 2 (SEDS-MSE), ``"likelihood"`` =
    -mean_i log P(xi_i, xi_dot_i) (SEDS-Likelihood, Eq. 3.2)."""
    if objective == "mse":
        return 0.5 * ((model(X) - Xdot) ** 2).sum(-1).mean()
    if objective == "likelihood":
        return -model.joint_log_prob(torch.cat([X, Xdot], dim=-1)).mean()
    raise ValueError(f"objective must be 'mse' or 'likelihood', got {objective!r}")


def fit_seds(
    X,
    Xdot,
    n_components: int,
    *,
    objective: str = "mse",
    optimizer: str = "lbfgs",
    max_steps: int = 200,
    lr: float = 1.0,
    tol: float = 1e-6,
    patience: int = 10,
    eps: float = 1e-2,
    X_val=None,
    Xdot_val=None,
    em_max_iter: int = 200,
    em_tol: float = 1e-6,
    em_n_init: int = 3,
    seed: int = 0,
    normalise: bool = True,
    target=None,
    shift_to_target: bool = False,
    origin_tol: float = 0.05,
    dtype: torch.dtype = torch.float64,
    progress: bool = True,
) -> tuple[SEDS, SEDSFitResult]:
    """Fit a SEDS model to demonstrations ``{xi_i, xi_dot_i}`` given in the target frame.

    Args:
        X, Xdot: positions and velocities, (N, d) each (numpy or torch).
        n_components: K.
        objective: ``"mse"`` or ``"likelihood"`` (see :func:`seds_objective`).
        optimizer: ``"lbfgs"`` (torch L-BFGS, strong-Wolfe line search, <= 20 inner iterations per step)
            or ``"adam"`` (one gradient step per step).
        max_steps, lr: optimiser steps and learning rate.
        tol, patience: early stopping. Without validation data: stop when the training objective improved by
            less than ``tol * max(1, |J|)`` over the last ``patience`` steps. With ``X_val/Xdot_val``: stop when
            the validation objective has not improved for ``patience`` steps. Either way the parameters with
            the best objective seen (validation if given, else training; the projected EM initialisation
            included) are returned; ``objective_curve`` lists every step.
        eps: stability margin of :class:`SEDS`.
        em_*, seed: EM initialisation (``GaussianMixture.fit`` on ``[xi, xi_dot]``, k-means++ draws seeded by
            ``seed``); the optimisation itself is deterministic.
        normalise: train on ``xi / s`` with ``s`` the largest extent of ``X`` (conditioning of the Cholesky
            parameters), then :meth:`SEDS.rescale_` back; the returned model works in the input units.
        target, shift_to_target: SEDS puts the attractor at the origin. If ``target`` (d,) is given and is
            not the origin, ``shift_to_target=True`` subtracts it from ``X`` explicitly (the returned model
            is then in the target frame); otherwise a ValueError is raised. Without ``target``, data that
            never come within ``origin_tol`` (fraction of the data extent) of the origin raise a ValueError.

    Returns:
        (model, SEDSFitResult). The model passes :func:`stability_certificate` for every parameter value.
    """
    X = _as_tensor("X", X, None, dtype)
    d = X.shape[1]
    Xdot = _as_tensor("Xdot", Xdot, d, dtype)
    if Xdot.shape[0] != X.shape[0]:
        raise ValueError(f"X and Xdot have different numbers of samples: {X.shape[0]} vs {Xdot.shape[0]}")
    N, K = X.shape[0], int(n_components)
    if N < K:
        raise ValueError(f"fewer samples ({N}) than components ({K}): cannot fit a {K}-component SEDS model")
    if N < K * (2 * d + 1):
        raise ValueError(f"{N} samples are too few for K={K} full-covariance Gaussians in {2 * d} dims "
                         f"(need at least K*(2d+1) = {K * (2 * d + 1)})")
    extent = float((X.max(0).values - X.min(0).values).max())
    if not extent > 0:
        raise ValueError("all positions are identical: the data span no workspace")
    if target is not None:
        target = _as_tensor("target", torch.as_tensor(target).reshape(1, -1), d, dtype)[0]
        if float(target.norm()) > 1e-9 * max(1.0, extent):
            if not shift_to_target:
                raise ValueError(
                    f"the target {target.tolist()} is not at the origin: SEDS places the attractor at xi = 0 "
                    "(target frame). Express the data relative to the target or pass shift_to_target=True.")
            X = X - target
    else:
        closest = float(X.norm(dim=-1).min())
        if closest > origin_tol * extent:
            raise ValueError(
                f"the demonstrations never come within {origin_tol:.0%} of the data extent of the origin "
                f"(closest point at {closest:.4g}, extent {extent:.4g}): SEDS needs the target at xi = 0. "
                "Shift the data into the target frame (or pass target=..., shift_to_target=True).")
    if optimizer not in ("lbfgs", "adam"):
        raise ValueError(f"optimizer must be 'lbfgs' or 'adam', got {optimizer!r}")
    if objective not in ("mse", "likelihood"):
        raise ValueError(f"objective must be 'mse' or 'likelihood', got {objective!r}")
    has_val = X_val is not None or Xdot_val is not None
    if has_val:
        if X_val is None or Xdot_val is None:
            raise ValueError("give both X_val and Xdot_val, or neither")
        X_val = _as_tensor("X_val", X_val, d, dtype)
        Xdot_val = _as_tensor("Xdot_val", Xdot_val, d, dtype)
        if target is not None and shift_to_target:
            X_val = X_val - target

    t0 = time.perf_counter()
    s = extent if normalise else 1.0
    Xs, Xds = X / s, Xdot / s
    gm = GaussianMixture(K, 2 * d, dtype=dtype)
    gm.fit(torch.cat([Xs, Xds], dim=-1), max_iter=em_max_iter, tol=em_tol, n_init=em_n_init, seed=seed)
    model = SEDS(K, d, eps=eps, dtype=dtype)
    init = model.set_from_joint_gmm(gm.log_priors.detach(), gm.means.detach(), gm.covariances.detach())
    if has_val:
        Xvs, Xdvs = X_val / s, Xdot_val / s

    def J() -> torch.Tensor:
        return seds_objective(model, Xs, Xds, objective)

    def J_val() -> float:
        with torch.no_grad():
            return float(seds_objective(model, Xvs, Xdvs, objective))

    params = [p for p in model.parameters()]
    if objective == "mse":  # the conditional covariance does not enter the MSE objective
        params = [p for n, p in model.named_parameters() if n != "chol_c_raw"]
    if optimizer == "lbfgs":
        opt = torch.optim.LBFGS(params, lr=lr, max_iter=20, history_size=20, line_search_fn="strong_wolfe")
    else:
        opt = torch.optim.Adam(params, lr=lr)

    def closure():
        opt.zero_grad()
        loss = J()
        loss.backward()
        return loss

    with torch.no_grad():
        curve = [float(J())]
    val_curve = [J_val()] if has_val else []
    em_objective = curve[0]
    best_val, since_best = (val_curve[0] if has_val else math.inf), 0
    best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
    stopped_early = False
    best_train = curve[0]
    bar = tqdm(range(max_steps), desc=f"SEDS {objective}/{optimizer}", disable=not progress, leave=False)
    for step in bar:
        opt.step(closure)
        with torch.no_grad():
            j = float(J())
        if not math.isfinite(j):  # a diverging step: stop; the best finite parameters are restored below
            stopped_early = True
            break
        curve.append(j)
        bar.set_postfix(J=f"{j:.4g}")
        if has_val:
            v = J_val()
            val_curve.append(v)
            if v < best_val:
                since_best = 0 if v < best_val - tol * max(1.0, abs(best_val)) else since_best + 1
                best_val = v
                best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
            else:
                since_best += 1
            if since_best >= patience:
                stopped_early = True
                break
            continue
        if j < best_train:
            best_train = j
            best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
        if len(curve) > patience and curve[-1 - patience] - curve[-1] < tol * max(1.0, abs(curve[-1])):
            stopped_early = True
            break
    model.load_state_dict(best_state)  # the best parameters seen (validation objective, else training)
    if normalise:
        model.rescale_(s)
    result = SEDSFitResult(
        objective_curve=curve, val_curve=val_curve, em_objective=em_objective, n_steps=len(curve) - 1,
        stopped_early=stopped_early, train_time_s=time.perf_counter() - t0, length_scale=s,
        n_projected=int(init["n_projected"]),
        info={"objective": objective, "optimizer": optimizer, "objective_units": "normalised (xi / s)"},
    )
    return model, result
