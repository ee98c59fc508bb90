"""GaussianMixture: EM against the generating mixture, batched against looped, log_prob against torch.distributions."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment

from vmtorch.models.gmm import GaussianMixture, _lloyd, em_fit, kmeans_plusplus

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])



def _true_mixture(D: int = 2, dtype=torch.float64) -> GaussianMixture:
    """Three well separated components with distinct weights and correlated covariances."""
    priors = torch.tensor([0.5, 0.3, 0.2])
    means = torch.tensor([[0.0, 0.0, 0.0], [6.0, 1.0, -2.0], [-3.0, 7.0, 3.0]])[:, :D]
    A = torch.tensor([[[1.0, 0.0, 0.0], [0.6, 0.8, 0.0], [0.1, -0.3, 0.5]],
                      [[0.5, 0.0, 0.0], [-0.4, 1.2, 0.0], [0.0, 0.2, 0.7]],
                      [[1.5, 0.0, 0.0], [0.0, 0.4, 0.0], [0.3, 0.3, 0.9]]])[:, :D, :D]
    cov = A @ A.transpose(-1, -2)
    return GaussianMixture.from_params(priors.to(dtype), means.to(dtype), cov.to(dtype))


def _match(est_means: torch.Tensor, true_means: torch.Tensor) -> np.ndarray:
    """Permutation of the estimated components that best matches the true ones (Hungarian)."""
    cost = torch.cdist(true_means, est_means).cpu().numpy()
    _, col = linear_sum_assignment(cost)
    return col


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_em_recovers_known_mixture(device, dtype):
    truth = _true_mixture(D=3, dtype=torch.float64)
    X = truth.sample(4000, generator=torch.Generator().manual_seed(0)).to(device, dtype)
    gm = GaussianMixture(3, 3, dtype=dtype).to(device).fit(X, seed=1, n_init=3, max_iter=200, tol=1e-6)
    assert gm.means.device.type == device and gm.means.dtype == dtype
    p = _match(gm.means.detach().double().cpu(), truth.means.detach())
    est_w = gm.priors.detach().double().cpu()[p]
    est_mu = gm.means.detach().double().cpu()[p]
    est_cov = gm.covariances.detach().double().cpu()[p]
    tw, tmu, tcov = (t.detach() for t in (truth.priors, truth.means, truth.covariances))
    assert torch.allclose(est_w, tw, atol=0.025), (est_w, tw)
    assert torch.allclose(est_mu, tmu, atol=0.12), (est_mu, tmu)
    scale = tcov.diagonal(dim1=-2, dim2=-1).amax(-1)[:, None, None]
    assert ((est_cov - tcov).abs() / scale).max() < 0.12
    # the fitted log-likelihood is at least that of the generating parameters (EM maximises it)
    with torch.no_grad():
        assert float(gm.log_prob(X).mean()) >= float(truth.log_prob(X.double().cpu()).mean()) - 1e-3


def test_em_fit_batched_equals_loop():
    """Batched EM from given initial centres equals a loop of single EM runs (frozen-when-converged)."""
    g = torch.Generator().manual_seed(3)
    truth = _true_mixture(D=2)
    with torch.no_grad():
        truth.means.mul_(0.25)  # overlapping components: EM needs many iterations
    X = torch.stack([truth.sample(300, generator=g) * (1 + 0.3 * b) for b in range(4)])  # (4, 300, 2)
    init = kmeans_plusplus(X, 3, torch.Generator().manual_seed(0))
    lp, mu, L, ll, it = em_fit(X, init, max_iter=60, tol=1e-6)
    for b in range(4):
        lpb, mub, Lb, llb, itb = em_fit(X[b], init[b], max_iter=60, tol=1e-6)
        assert int(it[b]) == int(itb)
        for got, ref in ((lp[b], lpb), (mu[b], mub), (L[b], Lb), (ll[b], llb)):
            torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-10)
    assert len(set(it.tolist())) > 1  # the mixtures really converged at different iterations


def test_fit_batched_matches_single_fits():
    """fit() on a batch of data sets finds the same mixtures as fitting each one alone (up to permutation)."""
    g = torch.Generator().manual_seed(5)
    truth = _true_mixture(D=2)
    X = torch.stack([truth.sample(500, generator=g) for _ in range(3)])  # (3, 500, 2)
    gb = GaussianMixture(3, 2, batch_shape=(3,), dtype=torch.float64).fit(X, seed=0, tol=1e-8, max_iter=300)
    for b in range(3):
        gs = GaussianMixture(3, 2, dtype=torch.float64).fit(X[b], seed=b + 10, tol=1e-8, max_iter=300)
        torch.testing.assert_close(gb.fit_log_likelihood_[b], gs.fit_log_likelihood_, rtol=0, atol=1e-6)
        p = _match(gb.means[b].detach(), gs.means.detach())
        torch.testing.assert_close(gb.means[b].detach()[p], gs.means.detach(), rtol=0, atol=1e-4)


def test_fit_and_sample_multi_dim_batch_float32():
    """batch_shape (2, 3): fit on 6 data sets at once, shapes of every output, restarts pick per mixture."""
    truth = _true_mixture(D=2)
    g = torch.Generator().manual_seed(6)
    X = torch.stack([truth.sample(400, generator=g) + b for b in range(6)]).reshape(2, 3, 400, 2).float()
    gm = GaussianMixture(3, 2, batch_shape=(2, 3)).fit(X, seed=0, n_init=2)
    assert gm.log_prob(X).shape == (2, 3, 400) and gm.responsibilities(X).shape == (2, 3, 400, 3)
    assert gm.sample(7).shape == (2, 3, 7, 2) and gm.bic(X).shape == (2, 3)
    for i, j in [(0, 0), (1, 2)]:
        p = _match(gm.means[i, j].detach().double(), truth.means.detach() + 3 * i + j)
        torch.testing.assert_close(gm.means[i, j].detach().double()[p], truth.means.detach() + 3 * i + j,
                                   rtol=0, atol=0.2)
    with torch.no_grad():
        ll = gm.log_prob(X).mean(-1)
    torch.testing.assert_close(ll, gm.fit_log_likelihood_, rtol=0, atol=1e-4)


def test_log_prob_equals_torch_distributions():
    g = torch.Generator().manual_seed(0)
    B, K, D = 2, 4, 3
    priors = torch.rand(B, K, generator=g, dtype=torch.float64) + 0.1
    means = torch.randn(B, K, D, generator=g, dtype=torch.float64)
    A = torch.randn(B, K, D, D, generator=g, dtype=torch.float64)
    cov = A @ A.transpose(-1, -2) + 0.3 * torch.eye(D, dtype=torch.float64)
    gm = GaussianMixture.from_params(priors, means, cov)
    ref = torch.distributions.MixtureSameFamily(
        torch.distributions.Categorical(probs=priors / priors.sum(-1, keepdim=True)),
        torch.distributions.MultivariateNormal(means, covariance_matrix=cov))
    X = 2 * torch.randn(B, 50, D, generator=g, dtype=torch.float64)
    torch.testing.assert_close(gm.log_prob(X), ref.log_prob(X.transpose(0, 1)).transpose(0, 1), rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(gm.covariances, cov, rtol=1e-10, atol=1e-10)
    # responsibilities: Bayes' rule with the component densities of torch.distributions
    comp = torch.distributions.MultivariateNormal(means[:, None], covariance_matrix=cov[:, None])
    joint = comp.log_prob(X[:, :, None, :]) + torch.log(priors / priors.sum(-1, keepdim=True))[:, None]
    torch.testing.assert_close(gm.responsibilities(X), torch.softmax(joint, -1), rtol=1e-9, atol=1e-12)


def test_log_prob_gradcheck_in_parameters():
    """Likelihood training (SEDS) differentiates log_prob through the Cholesky parameterisation."""
    truth = _true_mixture(D=2)
    X = truth.sample(6, generator=torch.Generator().manual_seed(1))
    gm = GaussianMixture(3, 2, dtype=torch.float64)
    args = tuple(p.detach().clone().requires_grad_(True) for p in (truth.prior_logits, truth.means, truth._chol_raw))

    def f(logits, means, raw):
        return torch.func.functional_call(gm, {"prior_logits": logits, "means": means, "_chol_raw": raw}, (X,),
                                          strict=True)

    assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-6)


def test_sample_moments():
    truth = _true_mixture(D=2)
    X = truth.sample(40000, generator=torch.Generator().manual_seed(2))
    mean = (truth.priors[:, None] * truth.means).sum(0).detach()
    dev = truth.means.detach() - mean
    cov = (truth.priors[:, None, None] * (truth.covariances + dev[:, :, None] * dev[:, None, :])).sum(0).detach()
    torch.testing.assert_close(X.mean(0), mean, rtol=0, atol=0.06)
    torch.testing.assert_close(torch.cov(X.T), cov, rtol=0.03, atol=0.1)
    # seeded: same generator seed, same samples
    torch.testing.assert_close(truth.sample(5, torch.Generator().manual_seed(7)),
                               truth.sample(5, torch.Generator().manual_seed(7)))


@pytest.mark.parametrize("criterion", ["bic", "cv"])
def test_select_finds_true_k(criterion):
    truth = _true_mixture(D=2)
    X = truth.sample(600, generator=torch.Generator().manual_seed(4))
    best, table = GaussianMixture.select(X, range(1, 6), criterion=criterion, n_folds=3, seed=0, tol=1e-5)
    assert best.n_components == 3, table
    assert [r["k"] for r in table] == [1, 2, 3, 4, 5]


def test_bic_formula():
    truth = _true_mixture(D=2)
    X = truth.sample(100, generator=torch.Generator().manual_seed(0))
    p = 2 + 3 * 2 + 3 * 3  # (K-1) + K D + K D (D+1)/2
    assert truth.n_parameters() == p
    torch.testing.assert_close(truth.bic(X), -2 * truth.log_prob(X).sum() + p * np.log(100))


def test_state_dict_round_trip():
    truth = _true_mixture(D=3)
    other = GaussianMixture(3, 3, dtype=torch.float64)
    other.load_state_dict(truth.state_dict())
    X = torch.randn(10, 3, dtype=torch.float64)
    torch.testing.assert_close(other.log_prob(X), truth.log_prob(X))
    # the GMR plan cache notices the in-place load
    other.requires_grad_(False)
    y0 = other.condition([0], X[:, :1])
    other.load_state_dict(_true_mixture(D=3).state_dict() | {"means": truth.means.detach() + 1.0})
    assert not torch.allclose(other.condition([0], X[:, :1]), y0)


# ---------------------------------------------------------------------------------------------- bad input
def test_fewer_samples_than_components():
    with pytest.raises(ValueError, match="fewer samples"):
        GaussianMixture(5, 2).fit(torch.randn(4, 2))


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_nonfinite_data_rejected(bad):
    X = torch.randn(50, 2)
    X[3, 1] = bad
    gm = GaussianMixture(2, 2)
    with pytest.raises(ValueError, match="NaN/inf"):
        gm.fit(X)
    with pytest.raises(ValueError, match="NaN/inf"):
        gm.log_prob(X)


def test_mismatched_dimensions_rejected():
    gm = GaussianMixture(2, 3)
    with pytest.raises(ValueError, match=r"shape \(\*B, N, 3\)"):
        gm.fit(torch.randn(50, 2))
    with pytest.raises(ValueError, match="batch shape"):
        gm.fit(torch.randn(2, 50, 3))
    with pytest.raises(ValueError, match="inconsistent shapes"):
        GaussianMixture.from_params(torch.ones(2), torch.zeros(2, 3), torch.eye(2).expand(2, 2, 2))
    with pytest.raises(ValueError, match="positive definite"):
        GaussianMixture.from_params(torch.ones(1), torch.zeros(1, 2), torch.tensor([[[1.0, 2.0], [2.0, 1.0]]]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_duplicated_and_collinear_data_regularised(dtype):
    """Singular sample covariances: the documented reg_covar (with escalation) keeps everything finite."""
    g = torch.Generator().manual_seed(0)
    dup = torch.tensor([[1.0, -2.0, 3.0]], dtype=dtype).repeat(40, 1)  # all points identical
    t = torch.rand(200, 1, generator=g, dtype=dtype) * 100.0
    line = torch.cat([t, 2 * t + 1, -t], dim=-1)  # collinear, large scale (hard in float32)
    for X in (dup, line, torch.cat([dup, line])):
        gm = GaussianMixture(3, 3, dtype=dtype).fit(X, seed=0)
        assert torch.isfinite(gm.log_prob(X)).all()
        assert torch.isfinite(gm.means).all() and torch.isfinite(gm.scale_tril).all()
        gm.requires_grad_(False)
        y, c = gm.condition([0], X[:5, :1], return_cov=True)
        assert torch.isfinite(y).all() and torch.isfinite(c).all()
        # the conditioned collinear coordinates are recovered (regularisation is tiny relative to the data)
        if X is line:
            torch.testing.assert_close(y, X[:5, 1:], rtol=1e-3, atol=1e-2)
