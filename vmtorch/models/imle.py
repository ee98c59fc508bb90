"""Infinite mixture of linear experts (IMLE), online EM, forward and multi-valued inverse predictions.

Thesis 4.3.2 (Eqs. 4.1-4.2) and the algorithm it cites (Damas & Santos-Victor, "Online learning of single- and
multivalued functions with an infinite mixture of linear experts", Neural Computation 2013). Inputs ``z`` (d),
outputs ``x`` (D). Expert ``j`` is a Gaussian input region and a linear output model::

    p(z | j)    = N(z; nu_j, Sigma_j)                                          (Eq. 4.2)
    p(x | z, j) = N(x; mu_j + Lambda_j (z - nu_j), Psi_j),  Psi_j diagonal    (Eq. 4.1)

with mixing weights ``pi_j`` proportional to the experts' effective sample counts ``S_h,j`` and MAP estimates under priors shared by all experts (in normalised units, below):
``Sigma_j`` shrinks to ``sigma0^2 I`` with weight ``w_sigma`` (inverse-Wishart-like), ``Psi_j`` to ``psi0`` with
weight ``w_psi`` (inverse-gamma-like, per output), ``Lambda_j`` to the slope ``Lambda0_j`` inherited at creation
from the most responsible expert, with weight ``w_lambda`` (Gaussian prior worth ``w_lambda`` pseudo-samples spread
like ``sigma0^2 I`` on the line of slope ``Lambda0_j``: a ridge ``w_lambda sigma0^2 I`` towards ``Lambda0_j``).

Online EM with forgetting (one sample at a time, or a mini-batch)
------------------------------------------------------------------
E-step: responsibilities ``h_ij = p(z_i, x_i | j) / sum_k p(z_i, x_i | k)`` (log domain, softmax).
Sufficient statistics of expert ``j`` (``S_h``, ``S_z``, ``S_zz``, ``S_x``, ``S_xz``, ``S_xx`` = diag) decay by
``alpha ** h_ij`` and gain ``h_ij`` times the sample's moments, so an expert forgets only in proportion to how
much it is used (unvisited regions keep their models). M-step: the MAP parameters from the statistics.
The output likelihood used by the E-step is the *predictive* one of Bayesian linear regression: residual
``r = x - mu - Lambda (z - nu)`` with variance ``Psi_j s_j(z)``, ``s_j(z) = 1 + (z - nu)^T V_j (z - nu)``,
``V_j = (C_zz,j + w_lambda sigma0^2 I)^-1`` (the slope's posterior scale). A young expert, whose slope is still
unknown, thus explains samples around it instead of rejecting them all (which would create one expert per sample).
A sample is an *outlier* to expert ``j`` when the p-value of its squared Mahalanobis distance
``(z - nu)^T Sigma^-1 (z - nu) + sum_k r_k^2 / (Psi_k s_j(z))`` under chi^2(d + D) is below ``p0``; a sample that is an
outlier to every expert creates a new one centred on it (``nu = z``, ``mu = x``, ``Sigma`` and ``Psi`` at their
priors, ``Lambda0`` = slope of the expert with the highest p-value). This is what makes the mixture "infinite".

A mini-batch ``update(Z, X)`` runs one E-step for the whole batch with the current parameters, accumulates the
statistics with exactly the decay a sequential pass with those responsibilities would apply (reverse cumulative
sums of ``h log alpha``), creates experts for the batch's outliers in order (an outlier explained by an expert
created earlier in the same batch joins it) and runs one M-step. With batch size 1 it *is* the sequential
algorithm; larger batches trade a stale E-step for speed (``tests/test_imle.py`` compares the two).

Predictions (batched over queries)
----------------------------------
* :meth:`IMLE.predict` (forward): ``w_j(z) ~ pi_j N(z; nu_j, Sigma_j)``; mean ``sum_j w_j xhat_j``, variance (mixture
  variance, per output), the exact Jacobian ``d mean / d z`` (expert slopes plus the derivative of the weights),
  and the *support*: the largest p-value of ``z`` under the experts' input Gaussians (chi^2(d)). A query with
  support below ``support_min`` lies outside the learned domain and is flagged (``in_domain`` False): its mean is
  an extrapolation, not a confident estimate.
* :meth:`IMLE.predict_inverse`: every expert's inverse estimate, the mode of ``p(z | x*, j)``::

      R_j = (Sigma_j^-1 + Lambda_j^T Psi_j^-1 Lambda_j)^-1,   zhat_j = nu_j + R_j Lambda_j^T Psi_j^-1 (x* - mu_j)

  weighted by ``pi_j p(x* | j) = pi_j N(x*; mu_j, Psi_j + Lambda_j Sigma_j Lambda_j^T)``; the estimates are grouped greedily,
  best weight first: an estimate joins a solution when its Mahalanobis distance ``(zhat - s)^T Sigma_s^-1 (zhat - s)``
  to the solution's seed ``s`` (under the seed expert's input covariance ``Sigma_s``) is below the chi^2(d) quantile
  ``significance``, else it opens a new one (up to ``max_solutions``); a solution is the weight-averaged estimate of
  its members. (The posterior covariance ``R_j`` would be the paper's statistical yardstick, but it only holds the
  output noise: two experts' estimates of one branch differ by their model error, which is far larger, so
  ``R_j`` splits one branch into many. Estimates inside one expert's input region are one solution.) Solutions come back best first
  with their normalised weights and a support (the largest p-value of ``x*`` under the members' output
  marginals). Optional ``context``: the last ``c`` inputs are known (e.g. the current posture); every expert is
  first conditioned on them (Gaussian conditioning of ``Sigma_j``, and ``mu_j`` shifted by ``Lambda_j,c``), so the
  inverse solves only for the free inputs. Optional ``refine_steps``: damped Gauss-Newton steps on the forward mixture
  ``zhat <- zhat + J^T (J J^T + l I)^-1 (x* - f(zhat))`` (standardised units, the free inputs only) polish each
  solution.

Cost: one query is answered by a numpy path (:meth:`IMLE._predict_inverse_one`). Expert ``j``'s inverse weight is a
Gaussian in the query ``y = [x*; c]`` (output and context), so its log is a quadratic form in ``y``; expanded, it is
linear in the query's quadratic features ``phi(y) = [y_i y_k (i <= k); y; 1]``, and ranking ALL experts is one
(F,) @ (F, K) product with a per-expert table ``Theta`` cached until the next M-step (21 features for the gaze-arm
map, 55 for the gaze map with its 5 context joints). Only the ``n_candidates`` best experts are then evaluated from
their factors: ONE gathered block per candidate, affine in ``[y; 1]``, gives the whitened residual, the estimate
``zhat_j = z0_j + H_j y`` in original units, its grouping-metric image and the weight's constant in one product, so
their weights, supports and estimates are exact; the expansion's rounding (below 1e-10 in
``log w`` on the shipped maps) can only reorder experts whose weights agree to that precision at the edge of the
candidate set. The greedy grouping runs in plain Python on the candidates' pairwise metric (one product), with the
candidates within the threshold of each other as int bit masks (one ``&`` tests a candidate against every seed).
The rules and results are the batched torch path's (``tests/test_imle.py``, ``tests/test_imle_fast_path.py``, on a
synthetic map and on the shipped maps); ``fast_single=False`` turns the numpy path off; ``as_numpy=True`` returns the
numpy arrays themselves (no tensor wrapping: the cheapest call, docs/results/imle.md). (A spatial index over the experts' centres was
measured and not adopted: the gaze-arm experts' output marginals are thin, condition number ~1e3, because the
fixating head joints live near a 3-D manifold, so the 64 Euclidean nearest centres hold the best expert for only
92 % of queries, 256 for 99.4 % (the previous gaze-arm map, 2314 experts); and a k-d tree query alone costs more
than the product over all experts, docs/results/imle.md.) Batches are answered by the torch path in blocks of ``inverse_chunk`` queries, with estimates for the
candidates only.
:meth:`IMLE.forget` discounts all statistics once (a robot known to have changed, ``suite=gaze_adapt``).

Normalisation: inputs and outputs are standardised with buffers (``set_normalization``, from data); priors
(``sigma0``, ``psi0``) are in those normalised units. All state is float64 buffers, ``state_dict()`` carries it
and the expert count; :meth:`IMLE.load_state_dict` resizes the expert buffers to the stored count.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor, nn

__all__ = ["IMLE", "ForwardPrediction", "InversePrediction", "CHECKPOINT_KIND", "CHECKPOINT_VERSION"]

CHECKPOINT_KIND = "imle"
CHECKPOINT_VERSION = 1
_LOG_2PI = math.log(2.0 * math.pi)
_POW2 = 1 << np.arange(62, dtype=np.int64)  # bit masks of candidate sets
# row-wise dot product (a ufunc in numpy >= 2, cheaper to call than einsum)
_rowdot = getattr(np, "vecdot", None) or (lambda a, b: np.einsum("...i,...i->...", a, b))
_PLAN_KEYS = tuple(f"plan{i}" for i in range(16))  # cache keys of the single-query plans by context size
_STATS = ("S_h", "S_z", "S_zz", "S_x", "S_xz", "S_xx", "Lambda0")
_PARAMS = ("nu", "Sigma", "mu", "Lambda", "Psi", "V")


@dataclass
class ForwardPrediction:
    """Result of :meth:`IMLE.predict` (original units).

    mean (B, D), var (B, D), jacobian (B, D, d), support (B,) in [0, 1], in_domain (B,) bool.
    """

    mean: Tensor
    var: Tensor
    jacobian: Tensor | None
    support: Tensor
    in_domain: Tensor


@dataclass
class InversePrediction:
    """Result of :meth:`IMLE.predict_inverse` (original units), solutions best first.

    solutions (B, S, d_free); weights (B, S) summing to 1 over the valid ones, 0 for padding;
    valid (B, S) bool; n_solutions (B,); support (B, S) p-value of ``x*`` under the solution's experts;
    in_domain (B,) bool (best solution's support >= support_min); residual (B, S, D) = f(solution) - x*
    from the forward model (original units). Fields are tensors, or numpy arrays from
    ``predict_inverse(..., as_numpy=True)`` (:meth:`numpy` / :meth:`tensors` convert, sharing memory).
    """

    solutions: Tensor
    weights: Tensor
    valid: Tensor
    n_solutions: Tensor
    support: Tensor
    in_domain: Tensor
    residual: Tensor

    @property
    def best(self) -> Tensor:
        """(B, d_free) best solution of every query."""
        return self.solutions[:, 0]

    def numpy(self) -> "InversePrediction":
        """The same prediction with numpy arrays as fields (``predict_inverse(..., as_numpy=True)``)."""
        return InversePrediction(*(v if isinstance(v, np.ndarray) else v.numpy() for v in self._fields()))

    def tensors(self) -> "InversePrediction":
        """The same prediction with tensors as fields (numpy fields become tensor views, no copy)."""
        if not isinstance(self.solutions, np.ndarray):
            return self
        return InversePrediction(*(torch.from_numpy(v) for v in self._fields()))

    def _fields(self) -> tuple:
        """The field values in the constructor's order."""
        return tuple(getattr(self, f.name) for f in dataclasses.fields(InversePrediction))


_INVERSE_FIELDS = frozenset(f.name for f in dataclasses.fields(InversePrediction))


class _LazyInversePrediction(InversePrediction):
    """An :class:`InversePrediction` of the single-query numpy path with tensor fields: each field becomes a tensor
    view of its numpy array when it is first read (a controller reading ``best`` pays one wrap, not seven)."""

    def __init__(self, arrays: InversePrediction | None = None, **fields: Any) -> None:
        if arrays is None:  # the dataclass signature (dataclasses.replace, copies)
            InversePrediction.__init__(self, **fields)
        self.__dict__["_arrays"] = arrays

    def __getattr__(self, name: str):  # only for attributes not set yet
        arrays = self.__dict__.get("_arrays")
        if arrays is None or name not in _INVERSE_FIELDS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        v = torch.from_numpy(getattr(arrays, name))
        self.__dict__[name] = v
        return v

    @property
    def best(self) -> Tensor:
        d = self.__dict__
        if "solutions" in d or d.get("_arrays") is None:
            return self.solutions[:, 0]
        return torch.from_numpy(d["_arrays"].solutions[:, 0])  # a view, without wrapping every field


def _gammaincc_np(a: float, x):
    from scipy.special import gammaincc

    global _gammaincc_np
    _gammaincc_np = gammaincc  # resolve the import once
    return gammaincc(a, x)


def _chi2_sf(x: Tensor, dof: int) -> Tensor:
    """Survival function of chi^2(dof) at x (regularised upper incomplete gamma)."""
    return torch.special.gammaincc(torch.full_like(x, 0.5 * dof), (0.5 * x).clamp_min(0.0))


@functools.lru_cache(maxsize=64)
def _chi2_ppf(p: float, dof: int) -> float:
    from scipy.stats import chi2

    return float(chi2.ppf(p, dof))


class _SinglePlan:
    """Per-expert numpy arrays of the single-query inverse (:meth:`IMLE._np_static`, key ``plan``): plain attributes,
    so the per-query code reads them without dictionary or ``nn.Module`` look-ups."""

    __slots__ = ("K", "q", "f", "n_c", "ThetaT", "iuf", "A_x", "A_c", "b1", "n_blk", "table", "Lz", "z_std", "z_mean", "half_q")

    def __init__(self, **kw: Any) -> None:
        for k, v in kw.items():
            setattr(self, k, v)


class IMLE(nn.Module):
    """Infinite mixture of linear experts (see the module docstring for the model and the algorithm).

    Args:
        d: input dimension (``z``), D: output dimension (``x``).
        alpha: forgetting factor in (0, 1] (1 = no forgetting).
        sigma0: prior input width of an expert (normalised units); w_sigma: its weight (pseudo-samples).
        psi0: prior output noise variance (normalised units, scalar or (D,)); w_psi: its weight.
        w_lambda: weight of the slope prior (ridge towards the inherited slope).
        p0: outlier p-value threshold that creates experts.
        significance: chi^2 quantile that groups inverse estimates into one solution.
        max_solutions: cap on the inverse solutions returned per query.
        support_min: p-value below which a query is flagged as outside the learned domain.
        max_experts: hard cap on the number of experts (creation beyond it raises).
        fast_single: answer ONE inverse query with the numpy path (:meth:`_predict_inverse_one`, the same results
            as the batched torch path, several times faster); False: the torch path for every query. A runtime
            choice, not stored with the model's hyper-parameters (the attribute can be flipped at any time).
    """

    def __init__(
        self,
        d: int,
        D: int,
        alpha: float = 0.999,
        sigma0: float = 0.1,
        w_sigma: float = 4.0,
        psi0: float | list[float] = 1e-3,
        w_psi: float = 10.0,
        w_lambda: float = 0.01,
        p0: float = 0.01,
        significance: float = 0.99,
        max_solutions: int = 8,
        support_min: float = 1e-3,
        max_experts: int = 5000,
        fast_single: bool = True,
    ) -> None:
        super().__init__()
        if int(d) < 1 or int(D) < 1:
            raise ValueError(f"IMLE needs d >= 1 and D >= 1, got d={d}, D={D}")
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {alpha}")
        if not 0.0 <= p0 < 1.0 or not 0.0 < significance < 1.0:
            raise ValueError(f"p0 must be in [0, 1) and significance in (0, 1), got {p0}, {significance}")
        if sigma0 <= 0 or w_sigma <= 0 or w_psi <= 0 or w_lambda <= 0 or int(max_solutions) < 1:
            raise ValueError("sigma0, w_sigma, w_psi, w_lambda must be > 0 and max_solutions >= 1")
        self.d, self.D = int(d), int(D)
        psi0_t = torch.as_tensor(psi0, dtype=torch.float64).flatten()
        if psi0_t.numel() == 1:
            psi0_t = psi0_t.expand(self.D).clone()
        if psi0_t.shape != (self.D,) or not bool((psi0_t > 0).all()):
            raise ValueError(f"psi0 must be a positive scalar or a list of {self.D} positive values, got {psi0}")
        self.hparams: dict[str, Any] = dict(
            d=self.d, D=self.D, alpha=float(alpha), sigma0=float(sigma0), w_sigma=float(w_sigma),
            psi0=psi0_t.tolist(), w_psi=float(w_psi), w_lambda=float(w_lambda), p0=float(p0),
            significance=float(significance), max_solutions=int(max_solutions), support_min=float(support_min),
            max_experts=int(max_experts),
        )  # fmt: skip
        self.alpha, self.sigma0, self.w_sigma = float(alpha), float(sigma0), float(w_sigma)
        self.w_psi, self.w_lambda, self.p0 = float(w_psi), float(w_lambda), float(p0)
        self.significance, self.max_solutions = float(significance), int(max_solutions)
        self.support_min, self.max_experts = float(support_min), int(max_experts)
        self.refine_damping = 1e-2  # damping of refine steps (standardised output units squared)
        self.fast_single = bool(fast_single)  # single inverse queries take the numpy path (_predict_inverse_one)
        self.inverse_chunk = 128  # batched inverse queries are answered in blocks of this many
        f64 = dict(dtype=torch.float64)
        self.register_buffer("psi0", psi0_t)
        self.register_buffer("z_mean", torch.zeros(self.d, **f64))
        self.register_buffer("z_std", torch.ones(self.d, **f64))
        self.register_buffer("x_mean", torch.zeros(self.D, **f64))
        self.register_buffer("x_std", torch.ones(self.D, **f64))
        self.register_buffer("normalized", torch.zeros((), dtype=torch.bool))
        self.register_buffer("n_experts", torch.zeros((), dtype=torch.int64))
        self.register_buffer("n_seen", torch.zeros((), dtype=torch.int64))
        d_, D_ = self.d, self.D
        shapes = {
            "S_h": (0,), "S_z": (0, d_), "S_zz": (0, d_, d_), "S_x": (0, D_), "S_xz": (0, D_, d_), "S_xx": (0, D_),
            "Lambda0": (0, D_, d_), "nu": (0, d_), "Sigma": (0, d_, d_), "mu": (0, D_), "Lambda": (0, D_, d_),
            "Psi": (0, D_), "V": (0, d_, d_),
        }  # fmt: skip
        for name, shape in shapes.items():
            self.register_buffer(name, torch.zeros(shape, **f64))
        self._cache: dict[str, Tensor] = {}

    # ------------------------------------------------------------------------------------------------------
    # checks, normalisation, state
    # ------------------------------------------------------------------------------------------------------
    @property
    def K(self) -> int:
        """Number of experts."""
        return int(self.S_h.shape[0])

    def _check(self, name: str, t: Tensor, dim: int) -> Tensor:
        t = torch.as_tensor(t)
        if not torch.is_floating_point(t):
            t = t.to(torch.float64)
        if t.ndim == 1:
            t = t[None]
        if t.ndim != 2 or t.shape[-1] != dim:
            raise ValueError(f"{name} must have shape ({dim},) or (B, {dim}), got {tuple(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            rows = torch.nonzero(~torch.isfinite(t).all(1)).flatten()[:5].tolist()
            raise ValueError(f"{name} contains NaN/inf values (rows {rows})")
        return t.to(torch.float64)

    def _require_experts(self, what: str) -> None:
        if self.K == 0:
            raise RuntimeError(f"IMLE.{what}: the model has no experts yet; train it with update()/fit() first")

    def set_normalization(self, Z: Tensor, X: Tensor) -> None:
        """Standardise inputs/outputs with the mean and std of data (N, d), (N, D); only before any update."""
        if int(self.n_seen) > 0:
            raise RuntimeError("set_normalization must be called before the first update (experts exist)")
        Z, X = self._check("Z", Z, self.d), self._check("X", X, self.D)
        if Z.shape[0] != X.shape[0] or Z.shape[0] < 2:
            raise ValueError(f"Z and X need the same number (>= 2) of rows, got {Z.shape[0]} and {X.shape[0]}")
        for name, A in (("input", Z), ("output", X)):
            std = A.std(0)
            if bool((std < 1e-12).any()):
                dims = torch.nonzero(std < 1e-12).flatten().tolist()
                raise ValueError(f"{name} dimension(s) {dims} are constant in the data; drop them from the map")
        self.z_mean.copy_(Z.mean(0))
        self.z_std.copy_(Z.std(0))
        self.x_mean.copy_(X.mean(0))
        self.x_std.copy_(X.std(0))
        self.normalized.fill_(True)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Experts grow: resize the expert buffers to the stored count before the default copy.
        key = prefix + "S_h"
        if key in state_dict:
            k = int(state_dict[key].shape[0])
            nk = state_dict.get(prefix + "n_experts")
            if nk is not None and int(nk) != k:
                raise RuntimeError(f"IMLE state_dict is inconsistent: n_experts={int(nk)} but S_h holds {k} experts")
            for name in _STATS + _PARAMS:
                src = state_dict.get(prefix + name)
                if src is None:
                    continue
                if src.shape[0] != k:
                    raise RuntimeError(f"IMLE state_dict: {name} holds {src.shape[0]} experts, S_h holds {k}")
                setattr(self, name, torch.zeros_like(src, dtype=torch.float64))
        self._cache = {}
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def compact_state_dict(self, dtype: torch.dtype = torch.float32) -> dict[str, Tensor]:
        """A small state: the expert parameters (``S_h``, ``nu``, the lower triangle of ``Sigma``, ``mu``,
        ``Lambda``, ``Psi``) in ``dtype`` plus the normalisation in float64. The sufficient statistics are a function
        of these (the M-step inverted), so :meth:`load_compact_state_dict` restores a model that predicts the same
        (to ``dtype`` precision) and can keep learning; the only thing not kept is the slope prior's centre
        ``Lambda0``, which restarts at the current slope (the restored M-step gives back exactly ``Lambda``).
        About 4 (d^2/2 + d D) bytes per expert in float32, against 8 (3 d^2 + 3 d D) for ``state_dict()``."""
        tri = torch.tril_indices(self.d, self.d)
        sd = {k: getattr(self, k).clone() for k in ("psi0", "z_mean", "z_std", "x_mean", "x_std", "normalized",
                                                    "n_experts", "n_seen")}  # fmt: skip
        sd["Sigma_tril"] = self.Sigma[:, tri[0], tri[1]].to(dtype)
        for k in ("S_h", "nu", "mu", "Lambda", "Psi"):
            sd[k] = getattr(self, k).to(dtype)
        return sd

    def load_compact_state_dict(self, sd: Mapping[str, Tensor]) -> None:
        """Inverse of :meth:`compact_state_dict`: parameters -> sufficient statistics -> M-step."""
        f64 = torch.float64
        k = int(sd["S_h"].shape[0])
        if int(sd["n_experts"]) != k:
            raise RuntimeError(f"IMLE compact state is inconsistent: n_experts={int(sd['n_experts'])}, S_h has {k}")
        for name in ("psi0", "z_mean", "z_std", "x_mean", "x_std", "normalized", "n_experts", "n_seen"):
            getattr(self, name).copy_(sd[name])
        tri = torch.tril_indices(self.d, self.d)
        Sig = torch.zeros(k, self.d, self.d, dtype=f64)
        Sig[:, tri[0], tri[1]] = sd["Sigma_tril"].to(f64)
        Sig = Sig + torch.tril(Sig, -1).transpose(1, 2)
        n, nu, mu = sd["S_h"].to(f64), sd["nu"].to(f64), sd["mu"].to(f64)
        Lam, Psi = sd["Lambda"].to(f64), sd["Psi"].to(f64)
        Lam0 = Lam.clone()  # slope prior restarts at the current slope (compact_state_dict docstring)
        eye = torch.eye(self.d, dtype=f64)
        r0 = self.w_lambda * self.sigma0**2
        Czz = Sig * (n + self.w_sigma)[:, None, None] - self.w_sigma * self.sigma0**2 * eye
        Cxz = Lam @ (Czz + r0 * eye) - r0 * Lam0
        rss = Psi * (n + self.w_psi)[:, None] - self.w_psi * self.psi0
        Cxx = rss + 2.0 * torch.einsum("kDd,kDd->kD", Lam, Cxz) - torch.einsum("kDi,kij,kDj->kD", Lam, Czz, Lam)
        self.S_h, self.Lambda0 = n, Lam0
        self.S_z = n[:, None] * nu
        self.S_zz = Czz + n[:, None, None] * nu[:, :, None] * nu[:, None, :]
        self.S_x = n[:, None] * mu
        self.S_xz = Cxz + n[:, None, None] * mu[:, :, None] * nu[:, None, :]
        self.S_xx = Cxx + n[:, None] * mu**2
        for name in _PARAMS:  # right shapes before the M-step fills them
            setattr(self, name, torch.zeros((k,) + tuple(getattr(self, name).shape[1:]), dtype=f64))
        self._m_step()

    @classmethod
    def from_checkpoint(cls, payload: Mapping[str, Any], key: str = "model") -> "IMLE":
        """Build from a loaded checkpoint dict: ``payload["config"][key]`` holds ``hparams``, the state dict
        is ``payload["state_dict"]`` (keys prefixed ``f"{key}."``)."""
        hp = payload["config"][key]
        model = cls(**hp)
        pre = f"{key}."
        sd = {k[len(pre):]: v for k, v in payload["state_dict"].items() if k.startswith(pre)}
        if not sd:
            raise KeyError(f"checkpoint state_dict has no entries for {key!r}")
        model.load_state_dict(sd)
        return model

    # ------------------------------------------------------------------------------------------------------
    # learning
    # ------------------------------------------------------------------------------------------------------
    def _norm_z(self, Z: Tensor) -> Tensor:
        return (Z - self.z_mean) / self.z_std

    def _norm_x(self, X: Tensor) -> Tensor:
        return (X - self.x_mean) / self.x_std

    def _joint_log_lik(self, z: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
        """log p(z, x | j) (B, K) and the squared Mahalanobis distance (B, K), normalised units."""
        c = self._factors()
        dz = z[:, None, :] - self.nu[None]  # (B, K, d)
        wz = torch.linalg.solve_triangular(c["L_sigma"][None], dz[..., None], upper=False)[..., 0]  # (B, K, d)
        mz = (wz**2).sum(-1)  # (B, K)
        r = x[:, None, :] - self.mu[None] - torch.einsum("kDd,bkd->bkD", self.Lambda, dz)  # (B, K, D)
        s = 1.0 + torch.einsum("bki,kij,bkj->bk", dz, self.V, dz)  # (B, K) slope uncertainty (predictive)
        mx = (r**2 / self.Psi[None]).sum(-1) / s  # (B, K)
        logdet = c["logdet_sigma"] + torch.log(self.Psi).sum(-1)  # (K,)
        ll = -0.5 * (mz + mx + logdet[None] + self.D * torch.log(s) + (self.d + self.D) * _LOG_2PI)
        return ll + self._log_pi()[None], mz + mx

    def _log_pi(self) -> Tensor:
        """(K,) log mixing weights pi_j = S_h,j / sum_k S_h,k (the experts' effective sample counts)."""
        n = self.S_h.clamp_min(1e-12)
        return torch.log(n) - torch.log(n.sum())

    def _factors(self) -> dict[str, Tensor]:
        """Cholesky factor of Sigma_j (K, d, d) and its log-determinant (K,), cached until the next M-step."""
        if "L_sigma" not in self._cache:
            L = torch.linalg.cholesky(self.Sigma)
            self._cache["L_sigma"] = L
            self._cache["logdet_sigma"] = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        return self._cache

    def _new_expert(self, z: Tensor, x: Tensor, lambda0: Tensor) -> None:
        """Append one expert centred on (z, x) (normalised, (d,), (D,)) with inherited slope ``lambda0``."""
        if self.K >= self.max_experts:
            raise RuntimeError(f"IMLE reached max_experts={self.max_experts}; raise it or increase sigma0/p0")
        new = {
            "S_h": torch.zeros(1, dtype=torch.float64), "S_z": torch.zeros(1, self.d, dtype=torch.float64),
            "S_zz": torch.zeros(1, self.d, self.d, dtype=torch.float64),
            "S_x": torch.zeros(1, self.D, dtype=torch.float64),
            "S_xz": torch.zeros(1, self.D, self.d, dtype=torch.float64),
            "S_xx": torch.zeros(1, self.D, dtype=torch.float64), "Lambda0": lambda0[None].to(torch.float64),
            "nu": z[None], "Sigma": (self.sigma0**2 * torch.eye(self.d, dtype=torch.float64))[None],
            "mu": x[None], "Lambda": lambda0[None].to(torch.float64), "Psi": self.psi0[None].clone(),
            "V": (torch.eye(self.d, dtype=torch.float64) / (self.w_lambda * self.sigma0**2))[None],
        }  # fmt: skip
        for name, t in new.items():
            setattr(self, name, torch.cat([getattr(self, name), t], 0))
        self.n_experts.fill_(self.K)
        self._cache = {}

    def _accumulate(self, z: Tensor, x: Tensor, h: Tensor) -> None:
        """Add samples (B, d), (B, D) with responsibilities h (B, K) in order, forgetting by alpha ** h."""
        la = math.log(self.alpha)
        # decay of sample i's contribution = alpha ** (sum of h over the later samples), per expert
        cum = torch.flip(torch.cumsum(torch.flip(h, [0]), 0), [0])  # (B, K) sum_{i' >= i} h_i'j
        later = cum - h  # (B, K)
        g = h * torch.exp(la * later)  # (B, K) effective weights
        decay = torch.exp(la * cum[0])  # (K,) decay of the old statistics
        self.S_h.mul_(decay).add_(g.sum(0))
        self.S_z.mul_(decay[:, None]).add_(g.T @ z)
        self.S_zz.mul_(decay[:, None, None]).add_(torch.einsum("bk,bi,bj->kij", g, z, z))
        self.S_x.mul_(decay[:, None]).add_(g.T @ x)
        self.S_xz.mul_(decay[:, None, None]).add_(torch.einsum("bk,bi,bj->kij", g, x, z))
        self.S_xx.mul_(decay[:, None]).add_(g.T @ (x**2))

    def _m_step(self) -> None:
        """MAP parameters from the statistics (module docstring)."""
        n = self.S_h  # (K,)
        ns = n.clamp_min(1e-300)
        nu = self.S_z / ns[:, None]
        mu = self.S_x / ns[:, None]
        eye = torch.eye(self.d, dtype=torch.float64)
        Czz = self.S_zz - n[:, None, None] * nu[:, :, None] * nu[:, None, :]  # (K, d, d) centred scatter
        Cxz = self.S_xz - n[:, None, None] * mu[:, :, None] * nu[:, None, :]  # (K, D, d)
        Cxx = self.S_xx - n[:, None] * mu**2  # (K, D)
        self.Sigma = (Czz + self.w_sigma * self.sigma0**2 * eye) / (n + self.w_sigma)[:, None, None]
        # slope prior = w_lambda pseudo-samples spread like the input prior, sigma0^2 I, on the line Lambda0
        r0 = self.w_lambda * self.sigma0**2
        A = Czz + r0 * eye  # (K, d, d) ridge towards Lambda0
        rhs = Cxz + r0 * self.Lambda0  # (K, D, d)
        Lam = torch.linalg.solve(A, rhs.transpose(1, 2)).transpose(1, 2)  # Lam A = rhs (A symmetric)
        rss = Cxx - 2.0 * torch.einsum("kDd,kDd->kD", Lam, Cxz) + torch.einsum("kDi,kij,kDj->kD", Lam, Czz, Lam)
        self.Psi = (rss.clamp_min(0.0) + self.w_psi * self.psi0) / (n + self.w_psi)[:, None]
        self.V = torch.linalg.inv(A)  # (K, d, d) slope posterior scale: Var[Lambda row k] = Psi_k V
        self.V = 0.5 * (self.V + self.V.transpose(1, 2))
        self.nu, self.mu, self.Lambda = nu, mu, Lam
        self._cache = {}

    @torch.no_grad()
    def update(self, Z: Tensor, X: Tensor) -> dict[str, int]:
        """One online EM step on a sample (d,), (D,) or a mini-batch (B, d), (B, D), in order.

        Returns ``{"n_new_experts": ..., "n_experts": ...}``.
        """
        Z, X = self._check("z", Z, self.d), self._check("x", X, self.D)
        if Z.shape[0] != X.shape[0]:
            raise ValueError(f"z and x have different batch sizes: {Z.shape[0]} vs {X.shape[0]}")
        if Z.shape[0] == 0:
            return {"n_new_experts": 0, "n_experts": self.K}
        z, x = self._norm_z(Z), self._norm_x(X)
        K_old = self.K
        if K_old > 0:
            ll, m2 = self._joint_log_lik(z, x)  # (B, K)
            pval = _chi2_sf(m2, self.d + self.D)  # (B, K)
            outlier = pval.max(1).values < self.p0  # (B,)
            h = torch.softmax(ll, dim=1) * (~outlier)[:, None]
            best = pval.argmax(1)  # (B,)
        else:
            outlier = torch.ones(z.shape[0], dtype=torch.bool)
            h = torch.zeros(z.shape[0], 0, dtype=torch.float64)
            best = torch.zeros(z.shape[0], dtype=torch.int64)
        # outliers in order: create an expert, or join the experts created earlier in this batch
        idx_out = torch.nonzero(outlier).flatten().tolist()
        h_new: list[tuple[int, Tensor]] = []
        for i in idx_out:
            if self.K > K_old:
                ll_n, m2_n = self._joint_log_lik_subset(z[i : i + 1], x[i : i + 1], K_old)
                p_n = _chi2_sf(m2_n, self.d + self.D)[0]
                if bool(p_n.max() >= self.p0):
                    h_new.append((i, torch.softmax(ll_n[0], 0)))
                    continue
            lam0 = self.Lambda[best[i]] if K_old > 0 else torch.zeros(self.D, self.d, dtype=torch.float64)
            self._new_expert(z[i], x[i], lam0)
            h_new.append((i, None))
        K = self.K
        H = torch.zeros(z.shape[0], K, dtype=torch.float64)
        H[:, :K_old] = h
        for i, hn in h_new:
            if hn is None:  # created by sample i: fully responsible
                k = self._owner_of(i, h_new, K_old)
                H[i, k] = 1.0
            else:
                H[i, K_old : K_old + hn.shape[0]] = hn
        self._accumulate(z, x, H)
        self._m_step()
        self.n_seen.add_(z.shape[0])
        return {"n_new_experts": K - K_old, "n_experts": K}

    @torch.no_grad()
    def forget(self, factor: float) -> None:
        """Discount everything learned so far by ``factor`` in (0, 1]: every expert's sufficient statistics are
        multiplied by it (what ``alpha ** n`` forgetting does to an expert after n samples), then the M-step. The
        experts keep their places and models as a starting point but weigh like ``factor`` times their samples,
        so new data (``update``) overrides them quickly: for a robot known to have changed."""
        if not 0.0 < float(factor) <= 1.0:
            raise ValueError(f"forget factor must be in (0, 1], got {factor}")
        self._require_experts("forget")
        for name in ("S_h", "S_z", "S_zz", "S_x", "S_xz", "S_xx"):
            getattr(self, name).mul_(float(factor))
        self._m_step()

    @staticmethod
    def _owner_of(i: int, h_new: list, K_old: int) -> int:
        k = K_old
        for j, hn in h_new:
            if hn is None:
                if j == i:
                    return k
                k += 1
        raise AssertionError("unreachable")

    def _joint_log_lik_subset(self, z: Tensor, x: Tensor, start: int) -> tuple[Tensor, Tensor]:
        """Joint log-likelihood against the experts [start:], which still sit at their priors."""
        nu, mu, Lam, Psi, Sig = self.nu[start:], self.mu[start:], self.Lambda[start:], self.Psi[start:], self.Sigma[start:]
        L = torch.linalg.cholesky(Sig)
        dz = z[:, None] - nu[None]
        wz = torch.linalg.solve_triangular(L[None], dz[..., None], upper=False)[..., 0]
        mz = (wz**2).sum(-1)
        r = x[:, None] - mu[None] - torch.einsum("kDd,bkd->bkD", Lam, dz)
        s = 1.0 + torch.einsum("bki,kij,bkj->bk", dz, self.V[start:], dz)
        mx = (r**2 / Psi[None]).sum(-1) / s
        logdet = 2.0 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1) + torch.log(Psi).sum(-1)
        return -0.5 * (mz + mx + logdet[None] + self.D * torch.log(s) + (self.d + self.D) * _LOG_2PI), mz + mx

    def fit(
        self, Z: Tensor, X: Tensor, batch_size: int = 1, epochs: int = 1, progress: bool = False,
        callback=None, callback_every: int = 0,
    ) -> "IMLE":  # fmt: skip
        """Batch training from a data set (N, d), (N, D): ``epochs`` ordered passes of ``update`` in mini-batches.

        Sets the normalisation from the data first if it was not set. ``callback(n_seen)`` is called every
        ``callback_every`` samples (learning curves).
        """
        from tqdm.auto import tqdm

        Z, X = self._check("Z", Z, self.d), self._check("X", X, self.D)
        if Z.shape[0] != X.shape[0]:
            raise ValueError(f"Z and X have different numbers of rows: {Z.shape[0]} vs {X.shape[0]}")
        if not bool(self.normalized) and int(self.n_seen) == 0:
            self.set_normalization(Z, X)
        N, bs = Z.shape[0], int(batch_size)
        next_cb = callback_every if callback_every else None
        with tqdm(total=N * epochs, desc="imle fit", unit="sample", disable=not progress) as bar:
            for _ in range(int(epochs)):
                for s in range(0, N, bs):
                    self.update(Z[s : s + bs], X[s : s + bs])
                    bar.update(min(bs, N - s))
                    if next_cb is not None and int(self.n_seen) >= next_cb and callback is not None:
                        callback(int(self.n_seen))
                        next_cb += callback_every
        return self

    # ------------------------------------------------------------------------------------------------------
    # forward prediction
    # ------------------------------------------------------------------------------------------------------
    def predict(self, Z: Tensor, jacobian: bool = True) -> ForwardPrediction:
        """Forward prediction for queries (B, d) or (d,): mean, variance, Jacobian (None when ``jacobian`` is
        False), support (module docstring)."""
        self._require_experts("predict")
        Zq = self._check("z", Z, self.d)
        z = self._norm_z(Zq)
        c = self._factors()
        dz = z[:, None, :] - self.nu[None]  # (B, K, d)
        wz = torch.linalg.solve_triangular(c["L_sigma"][None], dz[..., None], upper=False)[..., 0]  # (B, K, d)
        m2 = (wz**2).sum(-1)  # (B, K)
        logw = -0.5 * (m2 + c["logdet_sigma"][None]) + self._log_pi()[None]
        w = torch.softmax(logw, dim=1)  # (B, K)
        xhat = self.mu[None] + torch.einsum("kDd,bkd->bkD", self.Lambda, dz)  # (B, K, D)
        mean = (w[..., None] * xhat).sum(1)  # (B, D)
        dev = xhat - mean[:, None]
        s_pred = 1.0 + torch.einsum("bki,kij,bkj->bk", dz, self.V, dz)  # (B, K) slope uncertainty
        var = (w[..., None] * (self.Psi[None] * s_pred[..., None] + dev**2)).sum(1)  # (B, D)
        J = None
        if jacobian:
            # d w_j / d z = w_j (g_j - sum_k w_k g_k), g_j = -Sigma_j^-1 (z - nu_j)
            gj = -torch.cholesky_solve(dz[..., None], c["L_sigma"][None])[..., 0]  # (B, K, d)
            gbar = (w[..., None] * gj).sum(1, keepdim=True)
            dw = w[..., None] * (gj - gbar)  # (B, K, d)
            J = torch.einsum("bk,kDd->bDd", w, self.Lambda) + torch.einsum("bkD,bkd->bDd", dev, dw)
        support = _chi2_sf(m2, self.d).max(1).values  # (B,)
        sx, sz = self.x_std, self.z_std
        return ForwardPrediction(
            mean=mean * sx + self.x_mean,
            var=var * sx**2,
            jacobian=None if J is None else J * sx[None, :, None] / sz[None, None, :],
            support=support,
            in_domain=support >= self.support_min,
        )

    # ------------------------------------------------------------------------------------------------------
    # inverse prediction
    # ------------------------------------------------------------------------------------------------------
    def _inverse_static(self, n_c: int) -> dict[str, Tensor]:
        """Per-expert quantities of the inverse that do not depend on the query (cached until the next M-step):
        with the last ``n_c`` inputs known, A = S_fc S_cc^-1 (K, f, n_c), Sigma_f (K, f, f) and its Cholesky factor,
        the posterior gain G = R Lambda_f^T Psi^-1 (K, f, D), the Cholesky factor of the output marginal
        Psi + Lambda_f Sigma_f Lambda_f^T (K, D, D), log-determinants, Cholesky factor of S_cc (K, n_c, n_c)."""
        key = f"inv{n_c}"
        if key in self._cache:
            return self._cache[key]
        f = self.d - n_c
        S = self.Sigma
        out: dict[str, Tensor] = {}
        if n_c:
            S_ff, S_fc, S_cc = S[:, :f, :f], S[:, :f, f:], S[:, f:, f:]
            L_cc = torch.linalg.cholesky(S_cc)  # (K, n_c, n_c)
            A = torch.cholesky_solve(S_fc.transpose(1, 2), L_cc).transpose(1, 2)  # (K, f, n_c)
            Sig_f = S_ff - A @ S_fc.transpose(1, 2)  # (K, f, f) conditional covariance
            eye_c = torch.eye(n_c, dtype=torch.float64).expand(self.K, n_c, n_c)
            out.update(L_cc_inv=torch.linalg.solve_triangular(L_cc, eye_c, upper=False))
            out.update(L_cc=L_cc, A=A, logdet_c=2.0 * torch.log(torch.diagonal(L_cc, dim1=-2, dim2=-1)).sum(-1))
        else:
            Sig_f = S
        Lam_f = self.Lambda[:, :, :f]
        L_sf = torch.linalg.cholesky(Sig_f)
        eye = torch.eye(f, dtype=torch.float64)
        Sig_inv = torch.cholesky_solve(eye.expand(self.K, f, f), L_sf)  # (K, f, f)
        LtP = Lam_f.transpose(1, 2) / self.Psi[:, None, :]  # (K, f, D)
        R = torch.linalg.inv(Sig_inv + LtP @ Lam_f)  # (K, f, f) posterior covariance of the free inputs
        R = 0.5 * (R + R.transpose(1, 2))
        M = Lam_f @ Sig_f @ Lam_f.transpose(1, 2) + torch.diag_embed(self.Psi)  # (K, D, D)
        L_m = torch.linalg.cholesky(M)
        eye_D = torch.eye(self.D, dtype=torch.float64).expand(self.K, self.D, self.D)
        # explicit inverses of the small triangular factors: the per-query work becomes batched matmuls
        out.update(
            L_sf=L_sf, L_sf_inv=torch.linalg.solve_triangular(L_sf, eye.expand(self.K, f, f), upper=False),
            L_m_inv=torch.linalg.solve_triangular(L_m, eye_D, upper=False), G=R @ LtP, L_m=L_m, logdet_m=2.0 * torch.log(torch.diagonal(L_m, dim1=-2, dim2=-1)).sum(-1),
            Lam_f=Lam_f,
        )  # fmt: skip
        self._cache[key] = out
        return out

    def _conditioned_experts(self, c: Tensor | None, st: dict[str, Tensor]):
        """Experts conditioned on the known last inputs c (B, n_c) (normalised): prior mean of the free inputs
        nu_f (B|1, K, f), output offset mu_f (B|1, K, D), log p(c | j) (B|1, K) and the context's squared
        Mahalanobis distance (B|1, K)."""
        if c is None:
            zero = torch.zeros(1, self.K, dtype=torch.float64)
            return self.nu[None], self.mu[None], zero, zero
        n_c = c.shape[1]
        f = self.d - n_c
        dc = c[:, None, :] - self.nu[None, :, f:]  # (B, K, n_c)
        dnu = torch.einsum("kfc,bkc->bkf", st["A"], dc)  # (B, K, f)
        nu_f = self.nu[None, :, :f] + dnu
        Lam_f, Lam_c = self.Lambda[:, :, :f], self.Lambda[:, :, f:]
        mu_f = self.mu[None] + torch.einsum("kDf,bkf->bkD", Lam_f, dnu) + torch.einsum("kDc,bkc->bkD", Lam_c, dc)
        wc = torch.einsum("kij,bkj->bki", st["L_cc_inv"], dc)  # (B, K, n_c) whitened context
        m2c = (wc**2).sum(-1)  # (B, K) squared Mahalanobis distance of the context
        log_pc = -0.5 * (m2c + st["logdet_c"][None] + n_c * _LOG_2PI)  # (B, K)
        return nu_f, mu_f, log_pc, m2c

    def predict_inverse(
        self,
        X: Tensor,
        context: Tensor | None = None,
        max_solutions: int | None = None,
        refine_steps: int = 0,
        n_candidates: int = 32,
        with_residual: bool = True,
        as_numpy: bool = False,
    ) -> InversePrediction:
        """Inverse prediction: all input solutions z (the free inputs) that produce the outputs X (B, D).

        Args:
            X: desired outputs (B, D) or (D,) (a tensor or a numpy array).
            context: known values of the LAST ``n_c`` inputs (B, n_c) or (n_c,), or None (all inputs free).
            max_solutions: cap on the solutions per query (default: the model's ``max_solutions``).
            refine_steps: Gauss-Newton steps of each solution on the forward mixture (module docstring).
            n_candidates: the best-weighted experts considered per query (the rest carry negligible weight).
            with_residual: also return the forward-model residual of every solution (costs one forward pass per
                solution; ``residual`` is NaN when False).
            as_numpy: the fields of the result are numpy arrays instead of tensors (same values; a single query
                then skips the tensor wrapping, the cheapest call for a controller that works in numpy).
        """
        S_max = int(max_solutions or self.max_solutions)
        if S_max < 1 or n_candidates < 1:
            raise ValueError(f"predict_inverse needs max_solutions >= 1 and n_candidates >= 1, got {S_max}, {n_candidates}")
        if self.fast_single:  # one query: numpy path (same results, see _predict_inverse_one)
            one = self._predict_inverse_one(X, context, S_max, refine_steps, int(n_candidates), with_residual, as_numpy)
            if one is not None:
                return one
        self._require_experts("predict_inverse")
        inv = self._predict_inverse_batched(X, context, S_max, refine_steps, int(n_candidates), with_residual)
        return inv.numpy() if as_numpy else inv

    def _predict_inverse_batched(self, X, context, S_max: int, refine_steps: int, n_candidates: int,
                                 with_residual: bool) -> InversePrediction:  # fmt: skip
        """The batched torch path of :meth:`predict_inverse` (any number of queries)."""
        Xq = self._check("x", X, self.D).detach()  # the inverse is not differentiable (greedy grouping)
        B = Xq.shape[0]
        C = None
        if context is not None:
            Cq = torch.as_tensor(context, dtype=torch.float64).detach()
            if Cq.ndim == 1:
                Cq = Cq[None]
            n_c = Cq.shape[-1]
            if not 0 < n_c < self.d:
                raise ValueError(f"context must give 1..{self.d - 1} of the last inputs, got {n_c} values")
            Cq = self._check("context", Cq, n_c)
            if Cq.shape[0] == 1 and B > 1:
                Cq = Cq.expand(B, n_c)
            if Cq.shape[0] != B:
                raise ValueError(f"context batch {Cq.shape[0]} does not match x batch {B}")
            C = (Cq - self.z_mean[self.d - n_c :]) / self.z_std[self.d - n_c :]
        if B > self.inverse_chunk:  # bounded (chunk, K, D) temporaries: the same answers, block by block
            parts = [
                self._predict_inverse_batched(Xq[i : i + self.inverse_chunk],
                                              None if C is None else Cq[i : i + self.inverse_chunk],
                                              S_max, refine_steps, n_candidates, with_residual)
                for i in range(0, B, self.inverse_chunk)
            ]  # fmt: skip
            return InversePrediction(**{k: torch.cat([getattr(q, k) for q in parts]) for k in
                                        ("solutions", "weights", "valid", "n_solutions", "support", "in_domain", "residual")})  # fmt: skip
        x = self._norm_x(Xq)  # (B, D)
        n_c = 0 if C is None else C.shape[1]
        st = self._inverse_static(n_c)
        nu_f, mu_f, log_pc, m2c = self._conditioned_experts(C, st)
        f = self.d - n_c
        # posterior mode of the free inputs given x, per expert: zhat = nu_f + R Lambda_f^T Psi^-1 (x - mu_f)
        r = x[:, None, :] - mu_f  # (B, K, D)
        # weights: p(x | c, j) p(c | j) pi_j, output marginal N(mu_f, Psi + Lam Sig Lam^T)
        wr = torch.einsum("kij,bkj->bki", st["L_m_inv"], r)  # (B, K, D) whitened residual
        m2 = (wr**2).sum(-1)  # (B, K)
        logdet_m = st["logdet_m"]
        L_sf_inv = st["L_sf_inv"]
        logw = -0.5 * (m2 + logdet_m[None]) + log_pc + self._log_pi()[None]  # (B, K)
        w = torch.softmax(logw, dim=1)
        # the best-weighted candidates only: their estimates and supports (the rest carry negligible weight)
        M_c = min(int(n_candidates), self.K)
        w_top, idx = torch.topk(w, M_c, dim=1)  # (B, M)
        r_top = torch.gather(r, 1, idx[..., None].expand(B, M_c, self.D))  # (B, M, D)
        nu_top = torch.gather(nu_f.expand(B, self.K, f), 1, idx[..., None].expand(B, M_c, f))
        z_top = nu_top + (st["G"][idx] @ r_top[..., None])[..., 0]  # (B, M, f)
        m2c_top = torch.gather(m2c.expand(B, self.K), 1, idx)
        p_top = _chi2_sf(torch.gather(m2, 1, idx) + m2c_top, self.D + n_c)  # support of (x*, context)
        L_R = L_sf_inv  # (K, f, f) grouping metric: the seed expert's (conditioned) input region, see the docstring
        thr = _chi2_ppf(self.significance, f)
        if B == 1:  # single query: the same greedy grouping on small numpy arrays (per-op overhead)
            sol_sum, sol_w, sol_p, n_sol = self._group_one(z_top[0], w_top[0], p_top[0], L_R[idx[0]], S_max, thr)
        else:
            sol_sum = torch.zeros(B, S_max, f, dtype=torch.float64)
            sol_w = torch.zeros(B, S_max, dtype=torch.float64)
            sol_seed = torch.zeros(B, S_max, f, dtype=torch.float64)
            sol_L = torch.zeros(B, S_max, f, f, dtype=torch.float64)
            sol_p = torch.zeros(B, S_max, dtype=torch.float64)
            n_sol = torch.zeros(B, dtype=torch.int64)
            ar = torch.arange(B)
            active = torch.ones(B, S_max, dtype=torch.bool)
            for m in range(M_c):
                zc, wc, pc = z_top[:, m], w_top[:, m], p_top[:, m]  # (B, f), (B,), (B,)
                used = torch.arange(S_max)[None] < n_sol[:, None]  # (B, S)
                dd = zc[:, None, :] - sol_seed  # (B, S, f)
                wd = (sol_L @ dd[..., None])[..., 0]  # (B, S, f) whitened by the seed's inverse Cholesky factor
                dist = torch.where(used & active, (wd**2).sum(-1), torch.full_like(dd[..., 0], float("inf")))
                dmin, smin = dist.min(1)
                join = dmin < thr
                opens = ~join & (n_sol < S_max) & (wc > 1e-12)
                tgt = torch.where(join, smin, n_sol.clamp_max(S_max - 1))
                take = join | opens
                wt = torch.where(take, wc, torch.zeros_like(wc))
                sol_sum[ar, tgt] += wt[:, None] * zc
                sol_w[ar, tgt] += wt
                sol_p[ar, tgt] = torch.where(take, torch.maximum(sol_p[ar, tgt], pc), sol_p[ar, tgt])
                Lk = L_R[idx[:, m]]  # (B, f, f)
                sol_seed[ar, tgt] = torch.where(opens[:, None], zc, sol_seed[ar, tgt])
                sol_L[ar, tgt] = torch.where(opens[:, None, None], Lk, sol_L[ar, tgt])
                n_sol = n_sol + opens.to(torch.int64)
        valid = torch.arange(S_max)[None] < n_sol[:, None]
        sols = sol_sum / sol_w.clamp_min(1e-300)[..., None]  # (B, S, f) normalised
        # order best first (weights), padding last
        key = torch.where(valid, sol_w, torch.full_like(sol_w, -1.0))
        order = torch.argsort(key, dim=1, descending=True)
        sols = torch.gather(sols, 1, order[..., None].expand_as(sols))
        sol_w = torch.gather(sol_w, 1, order)
        sol_p = torch.gather(sol_p, 1, order)
        valid = torch.gather(valid, 1, order)
        sol_w = torch.where(valid, sol_w, torch.zeros_like(sol_w))
        sol_w = sol_w / sol_w.sum(1, keepdim=True).clamp_min(1e-300)
        # back to original units (free inputs = the first f inputs)
        Zs = sols * self.z_std[:f] + self.z_mean[:f]  # (B, S, f)
        Cfull = None if context is None else Cq
        for _ in range(int(refine_steps)):
            Zs = self._refine(Zs, Xq, Cfull, valid)
        if with_residual:
            res = self._residual(Zs, Xq, Cfull)
        else:
            res = torch.full((B, S_max, self.D), float("nan"), dtype=torch.float64)
        Zs = torch.where(valid[..., None], Zs, torch.full_like(Zs, float("nan")))
        res = torch.where(valid[..., None], res, torch.full_like(res, float("nan")))
        return InversePrediction(
            solutions=Zs, weights=sol_w, valid=valid, n_solutions=n_sol, support=sol_p,
            in_domain=sol_p[:, 0] >= self.support_min, residual=res,
        )  # fmt: skip

    # ------------------------------------------------------------------------------------------------------
    # single-query fast path (numpy): the same computation as the batched torch path, without per-op overhead
    # ------------------------------------------------------------------------------------------------------
    def _np_static(self, n_c: int) -> dict[str, Any]:
        """Per-expert arrays of the single-query inverse (numpy, normalised units), cached until the next M-step.

        With the query ``y = [x (D); c (n_c)]`` (normalised output and context, ``q = D + n_c``), expert ``j``'s
        inverse weight is a Gaussian in ``y`` (``p(x | c, j) p(c | j) = p(x, c | j)``)::

            log w_j(y) = a_j - 1/2 |W_j y - b_j|^2,   W_j = [[L_m^-1, -L_m^-1 B_c], [0, L_cc^-1]],
            b_j = [L_m^-1 mu_off; L_cc^-1 nu_c]   (mu_f(c) = mu_off + B_c c, B_c = Lambda_f A + Lambda_c)

        and expanding the square makes it LINEAR in the query's quadratic features::

            log w_j(y) = Theta_j . phi(y),   phi(y) = [y_i y_k (i <= k); y; 1]   (q (q + 3) / 2 + 1 features)

        so ranking all K experts is ONE (K, F) @ (F,) product (``Theta``), instead of K whitening products.
        The candidates' estimates are affine in ``y`` too: ``zhat_j = nu_f(c) + G_j (x - mu_f(c)) = z0_j + H_j y``.
        Key ``plan``: the :class:`_SinglePlan` the per-query code reads (also cached as ``plan<n_c>``). Also the
        forward mixture's factors (refine, residual)."""
        key = f"np{n_c}"
        if key in self._cache:
            return self._cache[key]
        st = self._inverse_static(n_c)
        K, D, f = self.K, self.D, self.d - n_c
        q = D + n_c
        f64 = torch.float64
        Lm_inv, G = st["L_m_inv"], st["G"]  # (K, D, D), (K, f, D)
        W = torch.zeros(K, q, q, dtype=f64)
        W[:, :D, :D] = Lm_inv
        a = -0.5 * st["logdet_m"] + self._log_pi()  # (K,)
        if n_c:
            A, nu_c = st["A"], self.nu[:, f:]
            Bc = self.Lambda[:, :, :f] @ A + self.Lambda[:, :, f:]  # (K, D, n_c)
            mu_off = self.mu - torch.einsum("kDc,kc->kD", Bc, nu_c)
            nu_off = self.nu[:, :f] - torch.einsum("kfc,kc->kf", A, nu_c)
            W[:, :D, D:] = -Lm_inv @ Bc
            W[:, D:, D:] = st["L_cc_inv"]
            b = torch.cat([torch.einsum("kij,kj->ki", Lm_inv, mu_off), torch.einsum("kij,kj->ki", st["L_cc_inv"], nu_c)], 1)
            H = torch.cat([G, A - G @ Bc], 2)  # (K, f, q)
            a = a - 0.5 * (st["logdet_c"] + n_c * _LOG_2PI)
        else:
            mu_off, nu_off = self.mu, self.nu
            b = torch.einsum("kij,kj->ki", Lm_inv, mu_off)
            H = G
        z0 = nu_off - torch.einsum("kfD,kD->kf", G, mu_off)  # (K, f)
        Aq = W.transpose(1, 2) @ W  # (K, q, q) precision of the query under expert j
        iu = torch.triu_indices(q, q)
        off = (iu[0] != iu[1]).to(f64) + 1.0  # off-diagonal products appear twice in y^T Aq y
        Theta = torch.cat([-0.5 * Aq[:, iu[0], iu[1]] * off, torch.einsum("kij,ki->kj", W, b),
                           (a - 0.5 * (b**2).sum(1))[:, None]], 1)  # fmt: skip
        out: dict[str, Any] = dict(ThetaT=Theta.T.contiguous().numpy())
        # the lean plan of _predict_inverse_one, in the augmented query y1 = [y; 1] (q + 1):
        # phi(y) = the upper triangle of y1 y1^T (its last column holds y and 1), so phi = (y1 y1^T).take(iuf);
        # y1 = x @ A_x (+ c @ A_c) + b_1 (the standardisation); per expert ONE (q + 2 f + 1, q + 1) block
        # [sqrt(1/2) [W, -b]; [z_std H, z_std z0 + z_mean]; L' (that); [0, a]] gives 0.5 |W y - b|^2, the estimate
        # z' in ORIGINAL units, its image under the grouping metric L' = L_sf^-1 diag(1 / z_std) (which acts on
        # original units) and the weight's constant at once
        y_std = torch.cat([self.x_std, self.z_std[f:]])
        y_mean = torch.cat([self.x_mean, self.z_mean[f:]])
        A1 = torch.zeros(q, q + 1, dtype=f64)
        A1[range(q), range(q)] = 1.0 / y_std
        b1 = torch.cat([-y_mean / y_std, torch.ones(1, dtype=f64)])
        zs, zm = self.z_std[:f], self.z_mean[:f]
        # rows of one expert's block, all affine in y1: [sqrt(1/2) [W, -b] (q); z' (f); L' z' (f); a (1)]
        Lz = st["L_sf_inv"] / zs[None, None, :]  # (K, f, f) grouping metric on original units
        Zr = torch.cat([zs[None, :, None] * H, (zs[None] * z0 + zm[None])[:, :, None]], 2)  # (K, f, q + 1): z'
        blk = torch.cat([math.sqrt(0.5) * torch.cat([W, -b[:, :, None]], 2), Zr, Lz @ Zr,
                         torch.cat([torch.zeros(K, 1, q, dtype=f64), a[:, None, None]], 2)], 1)  # fmt: skip
        iuf = torch.cat([iu[0] * (q + 1) + iu[1], torch.arange(q) * (q + 1) + q, torch.tensor([q * (q + 1) + q])])
        out["plan"] = _SinglePlan(
            K=K, q=q, f=f, n_c=n_c, ThetaT=out["ThetaT"], iuf=iuf.numpy(), A_x=A1[: self.D].contiguous().numpy(),
            A_c=A1[self.D :].contiguous().numpy(), b1=b1.numpy(), n_blk=blk.shape[1] * (q + 1),
            table=blk.reshape(K, -1).contiguous().numpy(), Lz=Lz.contiguous().numpy(),
            z_std=zs.numpy(), z_mean=zm.numpy(), half_q=0.5 * q,
        )  # fmt: skip
        f_ = self._factors()
        L_sig_inv = torch.linalg.solve_triangular(
            f_["L_sigma"], torch.eye(self.d, dtype=f64).expand(K, self.d, self.d), upper=False
        )  # fmt: skip
        Sig_inv = L_sig_inv.transpose(1, 2) @ L_sig_inv
        out.update(
            # forward mixture
            Ls=L_sig_inv.reshape(K * self.d, self.d).numpy(), ls0=torch.einsum("kij,kj->ki", L_sig_inv, self.nu).numpy(),
            Si_flat=Sig_inv.reshape(K * self.d, self.d).numpy(), si0=torch.einsum("kij,kj->ki", Sig_inv, self.nu).numpy(),
            nu=self.nu.numpy(), Lam=self.Lambda.numpy(),
            Lam_flat=self.Lambda.reshape(K * D, self.d).numpy(),
            x0=(self.mu - torch.einsum("kDd,kd->kD", self.Lambda, self.nu)).numpy(),
            logw_fwd=(-0.5 * f_["logdet_sigma"] + self._log_pi()).numpy(),
            z_mean=self.z_mean.numpy(), z_std=self.z_std.numpy(), x_mean=self.x_mean.numpy(), x_std=self.x_std.numpy(),
            y_mean=torch.cat([self.x_mean, self.z_mean[f:]]).numpy(), y_std=torch.cat([self.x_std, self.z_std[f:]]).numpy(),
        )  # fmt: skip
        self._cache[key] = out
        self._cache[f"plan{n_c}"] = out["plan"]
        return out

    def _np_forward(self, Zn, s: dict, jacobian: bool):
        """Forward mixture at a few normalised inputs Zn (S, d) in numpy: mean (S, D), Jacobian (S, D, d) or None."""
        K, d, D = self.K, self.d, self.D
        S = Zn.shape[0]
        wz = (s["Ls"] @ Zn.T).reshape(K, d, S) - s["ls0"][:, :, None]  # (K, d, S)
        logw = s["logw_fwd"][:, None] - 0.5 * (wz**2).sum(1)  # (K, S)
        logw -= logw.max(0)
        w = np.exp(logw)
        w /= w.sum(0)
        xhat = (s["Lam_flat"] @ Zn.T).reshape(K, D, S) + s["x0"][:, :, None]  # (K, D, S)
        mean = np.einsum("ks,kDs->sD", w, xhat)
        if not jacobian:
            return mean, None
        # d w_j / d z = w_j (g_j - sum_k w_k g_k), g_j = -Sigma_j^-1 (z - nu_j); every sum over experts is a GEMM
        g = s["si0"][:, :, None] - (s["Si_flat"] @ Zn.T).reshape(K, d, S)  # (K, d, S)
        gbar = np.einsum("ks,kds->ds", w, g)  # (d, S)
        dw = w[:, None, :] * (g - gbar[None])  # (K, d, S)
        dev = xhat - mean.T[None]  # (K, D, S)
        J = (w.T @ s["Lam"].reshape(K, D * d)).reshape(S, D, d)
        J += np.matmul(dev.transpose(2, 1, 0), dw.transpose(2, 0, 1))  # (S, D, K) @ (S, K, d)
        return mean, J

    def _predict_inverse_one(self, X, context, S_max: int, refine_steps: int, n_candidates: int, with_residual: bool,
                             as_numpy: bool = False):
        """``predict_inverse`` for ONE query in numpy: the same rules and results as the batched torch path
        (``tests/test_imle.py``, ``tests/test_imle_fast_path.py`` check both on a synthetic map and on the shipped
        maps); returns None when the input is not a single plain finite query (the torch path then answers or raises
        its detailed error).

        Cost (:class:`_SinglePlan`, built by :meth:`_np_static`): the experts are ranked by ONE product
        ``phi(y) @ Theta``; the ``n_candidates`` best get their weight, support and estimate (original units)
        recomputed from the factored form by ONE gathered block product (so the expansion's rounding, ~1e-12 in
        ``log w`` on the shipped maps, can at most swap two candidates whose weights agree to that precision), the
        pairwise grouping metric by one more, then the greedy grouping on those few in plain Python."""
        try:  # a CPU tensor of a numpy dtype, or anything numpy takes; else the torch path
            x = (X.numpy() if not X.requires_grad else X.detach().numpy()) if isinstance(X, Tensor) else np.asarray(X)
            if x.ndim == 2 and x.shape[0] == 1:
                x = x[0]
            if x.shape != (self.D,) or x.dtype.kind != "f":
                return None
            c = None
            n_c = 0
            if context is not None:
                if isinstance(context, Tensor):
                    c = context.numpy() if not context.requires_grad else context.detach().numpy()
                else:
                    c = np.asarray(context)
                if c.ndim == 2 and c.shape[0] == 1:
                    c = c[0]
                if c.ndim != 1 or not 0 < c.shape[0] < self.d or c.dtype.kind != "f":
                    return None
                n_c = c.shape[0]
            if not math.isfinite(sum(x.tolist()) if c is None else sum(x.tolist()) + sum(c.tolist())):
                return None  # NaN/inf: the torch path raises the detailed error
        except (RuntimeError, TypeError):
            return None
        p = self._cache.get(_PLAN_KEYS[n_c] if n_c < len(_PLAN_KEYS) else f"plan{n_c}")
        if p is None:
            if self.K == 0:
                return None  # the torch path raises
            p = self._np_static(n_c)["plan"]
        K, q, f = p.K, p.q, p.f
        y1 = x @ p.A_x + p.b1 if c is None else x @ p.A_x + c @ p.A_c + p.b1  # (q + 1,) [y; 1], y normalised
        logw = np.multiply.outer(y1, y1).take(p.iuf) @ p.ThetaT  # (K,) log weights of every expert (Theta_j . phi)
        M = n_candidates if n_candidates < K else K
        idx = np.argpartition(logw, K - M)[K - M :] if M < K else np.arange(K)
        # the candidates from the factored form (one gathered row each): 0.5 |W y - b|^2, the estimate z' (original
        # units), L' z' (its grouping metric) and log of the weight's constant, exact
        R = p.table.take(idx, 0)  # (M, row)
        u = (R.reshape(M * (q + 2 * f + 1), q + 1) @ y1).reshape(M, q + 2 * f + 1)  # (M, q + 2 f + 1)
        h = _rowdot(u[:, :q], u[:, :q])  # (M,) half the squared Mahalanobis distance of (x*, c)
        lw = u[:, -1] - h
        lwl = lw.tolist()
        if not math.isfinite(sum(lwl)):
            return None  # overflow of a huge query: the torch path answers
        order = sorted(range(M), key=lwl.__getitem__, reverse=True)  # best weight first (stable, as argsort)
        w = np.exp(lw - lwl[order[0]])  # relative to the best candidate
        wl, hl = w.tolist(), h.tolist()
        z = u[:, q : q + f]  # (M, f) estimates, original units
        # pairwise seed metric |L_a (z_b - z_a)|^2 (a = seed) of every pair: one (M, f, f) @ (f, M) product
        Lz = (p.Lz.take(idx, 0).reshape(M * f, f) @ z.T).reshape(M, f, M)  # (a, f, b): L_a z_b
        Lz -= u[:, q + f : q + 2 * f, None]  # minus L_a z_a
        D2 = np.einsum("afb,afb->ba", Lz, Lz)  # D2[b, a]: candidate b under candidate a's metric
        thr = _chi2_ppf(self.significance, f)
        # near[b]: the candidates a with D2[b, a] < thr as the bits of an int (a set intersected in one operation)
        near = ((D2 < thr) @ _POW2[:M]).tolist() if M <= 62 else [sum(1 << a for a in np.flatnonzero(r).tolist()) for r in D2 < thr]
        # greedy grouping, best weight first (the torch path's rule): a candidate joins the nearest earlier seed
        # within thr, else opens a new solution (up to S_max) if it carries > 1e-12 of the total weight
        # Z = sum_j exp(log w_j - log w_best) in [1, K]
        m0 = order[0]
        seeds, sw, hmin = [m0], [wl[m0]], [hl[m0]]  # per solution: seed, weight sum, best member's h
        sol_of = {m0: 0}  # candidate -> its solution, for the seeds
        seed_bits = 1 << m0
        mem_m, mem_k = [m0], [0]  # members and their solutions
        z_all = None
        for m in order[1:]:
            nb = near[m] & seed_bits  # the seeds within thr
            if nb:
                if nb & (nb - 1) == 0:  # one: the nearest seed
                    k = sol_of[nb.bit_length() - 1]
                else:  # several: the nearest, the first one on ties
                    dm = D2[m].tolist()
                    ds = [dm[a] for a in seeds]
                    k = ds.index(min(ds))
            elif len(seeds) < S_max and wl[m] > 1e-12:
                if wl[m] <= 1e-12 * K:
                    if z_all is None:
                        z_all = float(np.exp(np.maximum(logw - logw.max(), -60.0)).sum())
                    if wl[m] <= 1e-12 * z_all:
                        continue
                k = len(seeds)
                sol_of[m] = k
                seed_bits |= 1 << m
                seeds.append(m)
                sw.append(0.0)
                hmin.append(math.inf)
            else:
                continue
            mem_m.append(m)
            mem_k.append(k)
            sw[k] += wl[m]
            if hl[m] < hmin[k]:
                hmin[k] = hl[m]
        n = len(seeds)
        o = sorted(range(n), key=sw.__getitem__, reverse=True)  # solutions by weight (stable)
        rank = [0] * n
        for i, k in enumerate(o):
            rank[k] = i
        pad = S_max - n
        # the solutions: weighted means of their members, (S_max, M) weights @ (M, f); padding rows NaN
        Wm = np.zeros(S_max * M)
        Wm[[rank[k] * M + m for m, k in zip(mem_m, mem_k)]] = [wl[m] / sw[k] for m, k in zip(mem_m, mem_k)]
        sols = Wm.reshape(S_max, M) @ z
        sols[n:] = np.nan
        total = sum(sw)
        # weights and the best members' h in one array (rows), padding 0 and inf (support 0)
        wh = np.array([[sw[k] / total for k in o] + [0.0] * pad, [hmin[k] for k in o] + [math.inf] * pad])
        sol_w = wh[:1]
        sol_p = _gammaincc_np(p.half_q, wh[1:])
        res = np.full((1, S_max, self.D), np.nan)
        if refine_steps or with_residual:  # Gauss-Newton on the forward mixture (normalised units), residual
            s = self._np_static(n_c)
            y = y1[:q]
            zn_c, xn = y[self.D :], y[: self.D]
            Zs = (sols[:n] - p.z_mean) / p.z_std
            for _ in range(int(refine_steps)):
                Zfull = np.concatenate([Zs, np.broadcast_to(zn_c, (n, n_c))], 1)
                mean, J = self._np_forward(Zfull, s, jacobian=True)
                Js = J[:, :, :f]
                Gm = Js @ Js.transpose(0, 2, 1) + self.refine_damping * np.eye(self.D)
                step = np.einsum("sDf,sD->sf", Js, np.linalg.solve(Gm, (xn[None] - mean)[..., None])[..., 0])
                Zs = Zs + step
            if with_residual:
                Zfull = np.concatenate([Zs, np.broadcast_to(zn_c, (n, n_c))], 1)
                mean, _ = self._np_forward(Zfull, s, jacobian=False)
                res[0, :n] = (mean - xn[None]) * s["x_std"]
            sols[:n] = Zs * p.z_std + p.z_mean
        one = InversePrediction(
            solutions=sols[None], weights=sol_w, valid=np.array([[True] * n + [False] * pad]), n_solutions=np.array([n]),
            support=sol_p, in_domain=np.array([sol_p[0, 0] >= self.support_min]), residual=res,
        )  # fmt: skip
        return one if as_numpy else _LazyInversePrediction(one)

    @staticmethod
    def _group_one(z: Tensor, w: Tensor, p: Tensor, Linv: Tensor, S_max: int, thr: float):
        """Greedy grouping of one query's candidates (M, f) in numpy; same rule as the batched loop."""
        z, w, p, Linv = z.numpy(), w.numpy(), p.numpy(), Linv.numpy()
        f = z.shape[1]
        s_sum, s_w, s_p = np.zeros((S_max, f)), np.zeros(S_max), np.zeros(S_max)
        seeds, Ls = [], []
        for m in range(z.shape[0]):
            best, dmin = -1, np.inf
            for k in range(len(seeds)):
                dd = Ls[k] @ (z[m] - seeds[k])
                dist = float(dd @ dd)
                if dist < dmin:
                    best, dmin = k, dist
            if dmin < thr:
                k = best
            elif len(seeds) < S_max and w[m] > 1e-12:
                k = len(seeds)
                seeds.append(z[m])
                Ls.append(Linv[m])
            else:
                continue
            s_sum[k] += w[m] * z[m]
            s_w[k] += w[m]
            s_p[k] = max(s_p[k], p[m])
        t = lambda a: torch.from_numpy(a)[None]  # noqa: E731
        return t(s_sum), t(s_w), t(s_p), torch.tensor([len(seeds)])

    def _full_inputs(self, Zs: Tensor, C: Tensor | None) -> Tensor:
        B, S, f = Zs.shape
        if C is None:
            return Zs.reshape(B * S, f)
        return torch.cat([Zs, C[:, None, :].expand(B, S, C.shape[1])], -1).reshape(B * S, self.d)

    def _residual(self, Zs: Tensor, X: Tensor, C: Tensor | None) -> Tensor:
        """f(solution) - x* (B, S, D) from the forward mixture (NaN solutions give NaN rows)."""
        B, S, f = Zs.shape
        Zf = torch.nan_to_num(self._full_inputs(Zs, C))
        pred = self.predict(Zf, jacobian=False)
        return pred.mean.reshape(B, S, self.D) - X[:, None, :]

    def _refine(self, Zs: Tensor, X: Tensor, C: Tensor | None, valid: Tensor) -> Tensor:
        """One minimum-norm Gauss-Newton step on the forward mixture, free inputs only (original units)."""
        B, S, f = Zs.shape
        Zf = torch.nan_to_num(self._full_inputs(Zs, C))
        pred = self.predict(Zf)
        r = (X[:, None, :] - pred.mean.reshape(B, S, self.D)).reshape(B * S, self.D, 1)
        J = pred.jacobian[:, :, :f]  # (BS, D, f)
        # damped least squares in standardised units: J~ = J diag(z_std) / x_std; step = J~^T (J~ J~^T + l I)^-1 r~.
        # The damping keeps the step finite where outputs are (nearly) redundant (e.g. the two eyes' v errors).
        Js = J * self.z_std[None, None, :f] / self.x_std[None, :, None]  # (BS, D, f)
        rs = r / self.x_std[None, :, None]
        G = Js @ Js.transpose(1, 2) + self.refine_damping * torch.eye(self.D, dtype=torch.float64)
        step = (Js.transpose(1, 2) @ torch.linalg.solve(G, rs))[..., 0] * self.z_std[None, :f]  # (BS, f)
        step = step.reshape(B, S, f)
        return torch.where(valid[..., None], Zs + step, Zs)
