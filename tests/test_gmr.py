"""GMR (Eq. 3.5, 3.6) against the `gmr` package on identical parameters; gradients against finite differences."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from gmr import GMM

from vmtorch.models.gmm import GaussianMixture, GMRPlan, gmr

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])

SPLITS = [[0, 1, 2], [2], [4, 0], [1, 3, 5, 2], [5]]


def _random_params(K=4, D=6, batch=(), seed=0, cond=0.3):
    rng = np.random.default_rng(seed)
    priors = rng.random(batch + (K,)) + 0.2
    priors /= priors.sum(-1, keepdims=True)
    means = rng.normal(size=batch + (K, D))
    A = rng.normal(size=batch + (K, D, D))
    cov = A @ np.swapaxes(A, -1, -2) + cond * np.eye(D)
    return priors, means, cov


def _total_cov(cond_gmm: GMM) -> np.ndarray:
    """Covariance of the conditional mixture returned by gmr.GMM.condition (law of total covariance)."""
    m = cond_gmm.priors @ cond_gmm.means
    dev = cond_gmm.means - m
    return np.einsum("k,kij->ij", cond_gmm.priors, cond_gmm.covariances + dev[:, :, None] * dev[:, None, :])


@pytest.mark.parametrize("in_idx", SPLITS)
def test_gmr_equals_gmr_package(in_idx):
    priors, means, cov = _random_params()
    ref_model = GMM(len(priors), priors, means, cov)
    X = np.random.default_rng(1).normal(size=(64, len(in_idx))) * 1.5
    ref = ref_model.predict(in_idx, X)
    gm = GaussianMixture.from_params(priors, means, cov)
    assert gm.means.dtype == torch.float64
    Xt = torch.as_tensor(X)
    out = gmr(gm.log_priors, gm.means, gm.scale_tril, in_idx, Xt)
    np.testing.assert_allclose(out.detach().numpy(), ref, rtol=1e-8, atol=1e-10)
    with torch.no_grad():  # cached plan (fast path)
        np.testing.assert_allclose(gm.condition(in_idx, Xt).numpy(), ref, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(gm.condition(in_idx, Xt[0]).numpy(), ref[0], rtol=1e-8, atol=1e-10)
    # conditional covariance, both paths, against the conditional GMM of the package
    for q in (0, 7):
        ref_cov = _total_cov(ref_model.condition(in_idx, X[q]))
        _, c = gmr(gm.log_priors, gm.means, gm.scale_tril, in_idx, Xt[q : q + 1], return_cov=True)
        np.testing.assert_allclose(c[0].detach().numpy(), ref_cov, rtol=1e-8, atol=1e-10)
        with torch.no_grad():
            _, c2 = gm.condition(in_idx, Xt[q : q + 1], return_cov=True)
        np.testing.assert_allclose(c2[0].numpy(), ref_cov, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("device", DEVICES)
def test_gmr_float32_close_to_gmr_package(device):
    """float32 stays within 1e-5 of the float64 reference, relative to the output scale."""
    priors, means, cov = _random_params(K=5, D=6, seed=2, cond=1.0)
    ref_model = GMM(5, priors, means, cov)
    X = np.random.default_rng(3).normal(size=(500, 3))
    ref = ref_model.predict([0, 1, 2], X)
    gm = GaussianMixture.from_params(priors, means, cov).float().to(device).requires_grad_(False)
    out = gm.condition([0, 1, 2], torch.as_tensor(X, dtype=torch.float32, device=device)).cpu().double().numpy()
    rel = np.abs(out - ref).max(0) / np.abs(ref).max(0)
    assert rel.max() < 1e-5, rel


def test_gmr_batched_equals_loop():
    priors, means, cov = _random_params(K=3, D=5, batch=(2, 3), seed=4)
    gm = GaussianMixture.from_params(priors, means, cov).requires_grad_(False)
    X = torch.randn(2, 3, 10, 2, dtype=torch.float64)
    out, c = gmr(gm.log_priors, gm.means, gm.scale_tril, [3, 1], X, return_cov=True)
    pout, pc = gm.condition([3, 1], X, return_cov=True)
    assert out.shape == (2, 3, 10, 3) and c.shape == (2, 3, 10, 3, 3)
    for i in range(2):
        for j in range(3):
            ref = GMM(3, priors[i, j], means[i, j], cov[i, j]).predict([3, 1], X[i, j].numpy())
            np.testing.assert_allclose(out[i, j].numpy(), ref, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(pout[i, j].numpy(), ref, rtol=1e-8, atol=1e-10)
    torch.testing.assert_close(pc, c, rtol=1e-8, atol=1e-10)
    # queries broadcast against the batch of mixtures
    shared = gmr(gm.log_priors, gm.means, gm.scale_tril, [3, 1], X[0, 0])
    torch.testing.assert_close(shared[1, 2], gmr(gm.log_priors[1, 2], gm.means[1, 2], gm.scale_tril[1, 2], [3, 1], X[0, 0]))


def test_gmr_far_query_finite():
    """A query far from every component: log-sum-exp keeps h_k well defined (no 0/0)."""
    priors, means, cov = _random_params(K=3, D=4, seed=5)
    gm = GaussianMixture.from_params(priors, means, cov).requires_grad_(False)
    x = torch.tensor([[1e3, -1e3]], dtype=torch.float64)
    for out in (gmr(gm.log_priors, gm.means, gm.scale_tril, [0, 1], x), gm.condition([0, 1], x)):
        assert torch.isfinite(out).all()
        torch.testing.assert_close(out, gm.condition([0, 1], x), rtol=1e-8, atol=1e-6)


def test_gmr_gradcheck_inputs_and_parameters():
    priors, means, cov = _random_params(K=3, D=4, seed=6)
    gm = GaussianMixture.from_params(priors, means, cov)
    lp = gm.log_priors.detach().clone().requires_grad_(True)
    mu = gm.means.detach().clone().requires_grad_(True)
    L = gm.scale_tril.detach().clone().requires_grad_(True)
    x = torch.randn(5, 2, dtype=torch.float64, requires_grad=True)
    for in_idx in ([0, 1], [3, 0]):  # leading block (stored factor) and permuted (re-factorised)
        f = lambda lp, mu, L, x: gmr(lp, mu, torch.tril(L), in_idx, x, return_cov=True)
        assert torch.autograd.gradcheck(f, (lp, mu, L, x), eps=1e-6, atol=1e-6)
        g = lambda lp, mu, L, x: GMRPlan.build(lp, mu, torch.tril(L), in_idx)(x, return_cov=True)
        assert torch.autograd.gradcheck(g, (lp, mu, L, x), eps=1e-6, atol=1e-6)


def test_condition_differentiable_in_module_parameters():
    """condition() with grad enabled back-propagates into prior_logits, means and _chol_raw."""
    priors, means, cov = _random_params(K=2, D=3, seed=7)
    gm = GaussianMixture.from_params(priors, means, cov)
    x = torch.randn(4, 1, dtype=torch.float64)
    params = dict(gm.named_parameters())

    def cond(prior_logits, m, raw):
        return torch.func.functional_call(
            _CondWrapper(gm), {"gm.prior_logits": prior_logits, "gm.means": m, "gm._chol_raw": raw}, (x,))

    args = tuple(params[k].detach().clone().requires_grad_(True) for k in ("prior_logits", "means", "_chol_raw"))
    assert torch.autograd.gradcheck(cond, args, eps=1e-6, atol=1e-6)
    # and the module path equals the functional path
    y = gm.condition([1], x)
    assert y.requires_grad
    y.sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in gm.parameters())


class _CondWrapper(torch.nn.Module):
    def __init__(self, gm):
        super().__init__()
        self.gm = gm

    def forward(self, x):
        return self.gm.condition([1], x, return_cov=True)


def test_plan_cache_follows_parameter_updates():
    priors, means, cov = _random_params(K=2, D=3, seed=8)
    gm = GaussianMixture.from_params(priors, means, cov).requires_grad_(False)
    x = torch.randn(3, 2, dtype=torch.float64)
    y0 = gm.condition([0, 2], x)
    with torch.no_grad():
        gm.means.add_(1.0)
    y1 = gm.condition([0, 2], x)
    ref = gmr(gm.log_priors, gm.means, gm.scale_tril, [0, 2], x)
    torch.testing.assert_close(y1, ref)
    assert not torch.allclose(y0, y1)


def test_gmr_bad_inputs():
    priors, means, cov = _random_params(K=2, D=3, seed=9)
    gm = GaussianMixture.from_params(priors, means, cov).requires_grad_(False)
    args = (gm.log_priors, gm.means, gm.scale_tril)
    x = torch.zeros(2, 1, dtype=torch.float64)
    with pytest.raises(ValueError, match="out of range"):
        gmr(*args, [3], x)
    with pytest.raises(ValueError, match="repeated"):
        gmr(*args, [0, 0], torch.zeros(2, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="empty"):
        gmr(*args, [], x)
    with pytest.raises(ValueError, match="nothing left"):
        gmr(*args, [0, 1, 2], torch.zeros(2, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"shape \(\*B, Q, 1\)"):
        gmr(*args, [0], torch.zeros(2, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"shape \(\*B, Q, 1\)"):
        gm.condition([0], torch.zeros(2, 2, dtype=torch.float64))
    for bad in (float("nan"), float("inf")):
        xb = x.clone()
        xb[1, 0] = bad
        with pytest.raises(ValueError, match="NaN/inf"):
            gmr(*args, [0], xb)
        with pytest.raises(ValueError, match="NaN/inf"):
            gm.condition([0], xb)
    with pytest.raises(ValueError, match="dtype"):
        gmr(*args, [0], x.float())
    with pytest.raises(ValueError, match="dtype"):
        gm.condition([0], x.float())
    with pytest.raises(ValueError, match="does not match"):
        gmr(gm.log_priors[:1], gm.means, gm.scale_tril, [0], x)


def test_bench_speed_gmr_section_tiny(tmp_path, capsys):
    """bench_speed sections=[gmr] on a tiny config: every documented key, float32 within 1e-5 of `gmr`."""
    import importlib.util

    from hydra import compose, initialize_config_dir

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("bench_speed", root / "scripts" / "bench_speed.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    with initialize_config_dir(config_dir=str(root / "configs"), version_base="1.3"):
        cfg = compose(config_name="bench_speed", overrides=["sections=[gmr]", "repeats=1", "gmr.n_single=3",
                                                            "gmr.n_batched=200", "gmr.cds.inner=2"])
    m, _ = bench.bench_speed(cfg, tmp_path)
    assert json.loads((tmp_path / "metrics.json").read_text()) == pytest.approx(m)
    for key in ("gmr_single_speedup", "gmr_batched_speedup", "gmr_max_rel_error", "cds_step_ms",
                "gmr_k10_d7_single_speedup", "gmr_k10_d7_batched_speedup", "gmr_max_rel_error_f64"):
        assert key in m and m[key] > 0, key
    assert m["gmr_max_rel_error"] < 1e-5 and m["gmr_max_rel_error_f64"] < 1e-12
    assert m["cds_step_max_abs_diff"] < 1e-4  # the torch CDS step follows the package's step
    assert "speedup (median)" in capsys.readouterr().out and (tmp_path / "speed.md").is_file()
    with pytest.raises(ValueError, match="unknown benchmark section"):
        bench.bench_speed(_override(cfg, sections=["nope"]), tmp_path)


def _override(cfg, **changes):
    from omegaconf import OmegaConf

    c = OmegaConf.to_container(cfg)
    c.update(changes)
    return OmegaConf.create(c)
