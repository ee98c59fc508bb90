"""IMLE (thesis 4.3.2, Eqs. 4.1-4.2; Damas & Santos-Victor 2013): recovery of known functions, the branches of a
multi-valued inverse, batched vs sequential updates, Jacobian vs autograd, checkpoints with grown experts, bad
inputs."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from vmtorch.models.imle import IMLE
from vmtorch.utils import load_checkpoint, save_checkpoint

F64 = torch.float64



def _piecewise(Z):
    """Two linear pieces meeting at z0 = 0: slopes (2, 1) for z0 > 0 and (-1, 0.5) for z0 <= 0."""
    return torch.where(Z[:, :1] > 0, 2 * Z[:, :1] + Z[:, 1:], -Z[:, :1] + 0.5 * Z[:, 1:])


@pytest.fixture(scope="module")
def piecewise_model():
    g = torch.Generator().manual_seed(0)
    Z = torch.rand(3000, 2, generator=g, dtype=F64) * 2 - 1
    X = _piecewise(Z) + 0.01 * torch.randn(3000, 1, generator=g, dtype=F64)
    with torch.no_grad():
        torch.set_num_threads(1)
        m = IMLE(2, 1, sigma0=0.3, psi0=1e-3, p0=0.01, alpha=0.999).fit(Z, X, batch_size=10, epochs=2)
    return m


@pytest.fixture(scope="module")
def cos_model():
    g = torch.Generator().manual_seed(1)
    Z = (torch.rand(3000, 1, generator=g, dtype=F64) * 4 - 2) * math.pi  # z in [-2 pi, 2 pi]
    X = torch.cos(Z) + 0.01 * torch.randn(3000, 1, generator=g, dtype=F64)
    torch.set_num_threads(1)
    return IMLE(1, 1, sigma0=0.1, psi0=1e-3, p0=0.01).fit(Z, X, batch_size=10, epochs=2)


def test_piecewise_linear_function_recovered(piecewise_model):
    m = piecewise_model
    g = torch.Generator().manual_seed(5)
    Zt = torch.rand(2000, 2, generator=g, dtype=F64) * 1.8 - 0.9
    pred = m.predict(Zt)
    err = (pred.mean - _piecewise(Zt))[:, 0].abs()
    away = Zt[:, 0].abs() > 0.2  # away from the kink, where the blend of the two pieces is expected
    assert err[away].pow(2).mean().sqrt() < 0.04  # output range is about [-3, 3], noise 0.01
    assert err.pow(2).mean().sqrt() < 0.08
    assert bool(pred.in_domain.all())
    # local slopes: the Jacobian recovers each piece's coefficients
    right = (Zt[:, 0] > 0.4) & (Zt[:, 0] < 0.8)
    left = (Zt[:, 0] < -0.4) & (Zt[:, 0] > -0.8)
    J = pred.jacobian[:, 0]  # (B, 2)
    assert torch.allclose(J[right].median(0).values, torch.tensor([2.0, 1.0], dtype=F64), atol=0.2)
    assert torch.allclose(J[left].median(0).values, torch.tensor([-1.0, 0.5], dtype=F64), atol=0.2)
    assert 2 <= m.K < 300


def test_jacobian_matches_autograd(piecewise_model):
    m = piecewise_model
    Z = torch.tensor([[0.3, -0.2], [-0.5, 0.7], [0.05, 0.1]], dtype=F64)
    J = m.predict(Z).jacobian  # (3, 1, 2)
    for b in range(3):
        Ja = torch.autograd.functional.jacobian(lambda z: m.predict(z[None]).mean[0], Z[b])  # (1, 2)
        assert torch.allclose(J[b], Ja, atol=1e-8)


def test_inverse_of_cosine_gives_all_branches(cos_model):
    m = cos_model
    for y in (0.5, -0.3):
        inv = m.predict_inverse(torch.tensor([[y]], dtype=F64), refine_steps=2)
        a = math.acos(y)
        truth = torch.tensor([-2 * math.pi + a, -a, a, 2 * math.pi - a], dtype=F64)  # the 4 branches in range
        n = int(inv.n_solutions[0])
        assert n == 4, f"y={y}: expected 4 branches, got {n}: {inv.solutions[0, :n, 0]}"
        sols = inv.solutions[0, :n, 0].sort().values
        assert torch.allclose(sols, truth, atol=0.05)
        assert torch.allclose(inv.weights[0].sum(), torch.tensor(1.0, dtype=F64))
        assert bool((inv.weights[0, :-1] >= inv.weights[0, 1:]).all())  # best first
        assert inv.residual[0, :n].abs().max() < 0.02
        assert bool(inv.in_domain[0])
    # a cap on the number of solutions
    capped = m.predict_inverse(torch.tensor([0.5], dtype=F64), max_solutions=2)
    assert capped.solutions.shape == (1, 2, 1) and int(capped.n_solutions[0]) == 2
    # batched queries give the same answer as one at a time
    Y = torch.tensor([[0.5], [-0.3], [0.9]], dtype=F64)
    batch = m.predict_inverse(Y)
    for b in range(3):
        one = m.predict_inverse(Y[b])
        n = int(one.n_solutions[0])
        assert torch.allclose(batch.solutions[b, :n], one.solutions[0, :n], atol=1e-10)


def test_batched_update_equals_sequential_for_fixed_experts():
    """With no expert creation (p0 = 0) a batch update applies exactly the sequential forgetting."""
    g = torch.Generator().manual_seed(2)
    Z = torch.randn(60, 3, generator=g, dtype=F64)
    X = Z @ torch.randn(3, 2, generator=g, dtype=F64) + 0.1 * torch.randn(60, 2, generator=g, dtype=F64)
    a, b = IMLE(3, 2, alpha=0.95, p0=0.0), IMLE(3, 2, alpha=0.95, p0=0.0)
    for m in (a, b):
        m.set_normalization(Z, X)
        m.update(Z[0], X[0])  # the first sample creates the only expert
    for i in range(1, 60):
        a.update(Z[i], X[i])
    b.update(Z[1:], X[1:])
    assert a.K == b.K == 1
    for name in ("S_h", "S_z", "S_zz", "S_x", "S_xz", "S_xx", "nu", "Sigma", "mu", "Lambda", "Psi"):
        assert torch.allclose(getattr(a, name), getattr(b, name), rtol=1e-10, atol=1e-12), name
    # and the forgetting is the geometric one: S_h = sum_i alpha^(N-1-i)
    assert torch.allclose(a.S_h, torch.tensor([(1 - 0.95**60) / (1 - 0.95)], dtype=F64))


def test_batched_and_single_updates_agree():
    g = torch.Generator().manual_seed(3)
    Z = torch.rand(1500, 2, generator=g, dtype=F64) * 2 - 1
    X = torch.sin(2 * Z[:, :1]) * Z[:, 1:] + 0.01 * torch.randn(1500, 1, generator=g, dtype=F64)
    single = IMLE(2, 1, sigma0=0.3).fit(Z, X, batch_size=1)
    batched = IMLE(2, 1, sigma0=0.3).fit(Z, X, batch_size=25)
    assert torch.allclose(single.z_mean, batched.z_mean)
    Zt = torch.rand(500, 2, generator=g, dtype=F64) * 1.8 - 0.9
    truth = torch.sin(2 * Zt[:, :1]) * Zt[:, 1:]
    e_s = (single.predict(Zt).mean - truth).pow(2).mean().sqrt()
    e_b = (batched.predict(Zt).mean - truth).pow(2).mean().sqrt()
    assert e_s < 0.05 and e_b < 0.05
    assert (single.predict(Zt).mean - batched.predict(Zt).mean).abs().median() < 0.02
    assert 0.5 < batched.K / single.K < 2.0


def test_checkpoint_round_trip_with_grown_experts(tmp_path, cos_model):
    m = cos_model
    assert m.K > 10
    path = save_checkpoint(
        tmp_path / "imle.pt", "imle", {f"model.{k}": v for k, v in m.state_dict().items()},
        config={"model": m.hparams}, version=1,
    )  # fmt: skip
    payload = load_checkpoint(path, kind="imle", version=1)
    m2 = IMLE.from_checkpoint(payload)
    assert m2.K == m.K and int(m2.n_experts) == m.K and int(m2.n_seen) == int(m.n_seen)
    Z = torch.linspace(-6, 6, 50, dtype=F64)[:, None]
    assert torch.equal(m2.predict(Z).mean, m.predict(Z).mean)
    inv, inv2 = m.predict_inverse(torch.tensor([0.2])), m2.predict_inverse(torch.tensor([0.2]))
    assert torch.equal(torch.nan_to_num(inv.solutions), torch.nan_to_num(inv2.solutions))
    # loading into a model that already has a different number of experts resizes it
    other = IMLE(**m.hparams)
    other.fit(Z[:5], torch.cos(Z[:5]))
    other.load_state_dict(m.state_dict())
    assert other.K == m.K
    # the learning continues identically after the round trip
    z_new, x_new = torch.tensor([[0.1]], dtype=F64), torch.tensor([[0.99]], dtype=F64)
    m_copy = IMLE.from_checkpoint(payload)
    m_copy.update(z_new, x_new)
    m2.update(z_new, x_new)
    assert torch.equal(m_copy.Lambda, m2.Lambda)
    # an inconsistent state dict is refused
    sd = m.state_dict()
    sd["n_experts"] = torch.tensor(m.K + 1)
    with pytest.raises(RuntimeError, match="inconsistent"):
        IMLE(**m.hparams).load_state_dict(sd)


def test_compact_state_round_trip(piecewise_model):
    """The compact (float32 parameters) state rebuilds the statistics: same predictions, same further learning."""
    m = piecewise_model
    m2 = IMLE(**m.hparams)
    m2.load_compact_state_dict(m.compact_state_dict())
    assert m2.K == m.K
    for name in ("S_h", "S_z", "S_zz", "S_x"):
        assert torch.allclose(getattr(m2, name), getattr(m, name), rtol=1e-4, atol=1e-4), name
    for name in ("Lambda", "Sigma", "Psi"):  # the M-step on the rebuilt statistics gives the parameters back
        assert torch.allclose(getattr(m2, name), getattr(m, name), rtol=1e-3, atol=1e-5), name
    Z = torch.rand(200, 2, dtype=F64) * 1.8 - 0.9
    assert torch.allclose(m2.predict(Z).mean, m.predict(Z).mean, atol=1e-4)
    nbytes = sum(v.numel() * v.element_size() for v in m.compact_state_dict().values())
    assert nbytes < 0.5 * sum(v.numel() * v.element_size() for v in m.state_dict().values())


def test_bad_inputs(cos_model):
    empty = IMLE(2, 1)
    with pytest.raises(RuntimeError, match="no experts"):
        empty.predict(torch.zeros(1, 2))
    with pytest.raises(RuntimeError, match="no experts"):
        empty.predict_inverse(torch.zeros(1, 1))
    with pytest.raises(ValueError, match="NaN"):
        empty.update(torch.tensor([0.0, float("nan")]), torch.tensor([1.0]))
    with pytest.raises(ValueError, match=r"shape \(2,\) or \(B, 2\)"):
        empty.update(torch.zeros(3), torch.zeros(1))
    with pytest.raises(ValueError, match="batch sizes"):
        empty.update(torch.zeros(3, 2), torch.zeros(2, 1))
    with pytest.raises(ValueError, match="constant"):
        IMLE(2, 1).set_normalization(torch.stack([torch.arange(5.0), torch.ones(5)], 1), torch.arange(5.0)[:, None])
    m = cos_model
    with pytest.raises(ValueError, match="NaN"):
        m.predict(torch.tensor([[float("nan")]]))
    with pytest.raises(ValueError, match="shape"):
        m.predict(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="context"):
        m.predict_inverse(torch.zeros(1, 1), context=torch.zeros(1, 1))  # d = 1: nothing left to solve for
    # queries outside the learned domain are flagged, not returned as confident answers
    far = m.predict(torch.tensor([[30.0], [0.0]], dtype=F64))
    assert not bool(far.in_domain[0]) and bool(far.in_domain[1])
    assert far.support[0] < 1e-6 < far.support[1]
    inv = m.predict_inverse(torch.tensor([[3.0], [0.0]], dtype=F64))  # cos never reaches 3
    assert not bool(inv.in_domain[0]) and bool(inv.in_domain[1])


def test_context_inverse_matches_a_known_linear_map():
    """x = A [u; c]: with the context c known the inverse solves for u only (here exactly determined)."""
    g = torch.Generator().manual_seed(4)
    A = torch.tensor([[1.0, 0.5, -0.3], [0.2, -1.0, 0.4]], dtype=F64)  # 2 free inputs + 1 context -> 2 outputs
    Z = torch.rand(800, 3, generator=g, dtype=F64) * 2 - 1
    X = Z @ A.T
    m = IMLE(3, 2, sigma0=0.5, psi0=1e-4).fit(Z, X, batch_size=20)
    Zt = torch.rand(20, 3, generator=g, dtype=F64) * 1.4 - 0.7
    inv = m.predict_inverse(Zt @ A.T, context=Zt[:, 2:], refine_steps=1)
    assert inv.solutions.shape[-1] == 2
    err = (inv.best - Zt[:, :2]).abs()
    assert err.median() < 0.005 and err.max() < 0.05


def IMLE_row(inv, i):
    """Row i of an InversePrediction as a one-query prediction."""
    from vmtorch.models.imle import InversePrediction

    return InversePrediction(**{k: getattr(inv, k)[i : i + 1] for k in
                                ("solutions", "weights", "valid", "n_solutions", "support", "in_domain", "residual")})  # fmt: skip


def _compare_inverse(a, b, i, n_atol=1e-9):
    n = int(a.n_solutions[0])
    assert n == int(b.n_solutions[i]) >= 1
    assert torch.allclose(a.solutions[0, :n], b.solutions[i, :n], atol=n_atol)
    assert torch.allclose(a.weights[0], b.weights[i], atol=1e-10)
    assert torch.allclose(a.support[0], b.support[i], atol=1e-10)
    assert bool(a.valid[0].eq(b.valid[i]).all()) and bool(a.in_domain[0] == b.in_domain[i])
    assert torch.allclose(a.residual[0, :n], b.residual[i, :n], atol=1e-8)
    assert bool(a.solutions[0, n:].isnan().all())


@pytest.mark.parametrize("with_context", [False, True])
def test_single_query_numpy_path_matches_batched_torch_path(with_context):
    """One query takes the numpy path (``IMLE._predict_inverse_one``); it must give the batched torch path's
    solutions, weights, supports, residuals, with and without context and refine steps, and so must the torch
    path run on one query (``fast_single`` off)."""
    g = torch.Generator().manual_seed(7)
    Z = torch.rand(1500, 4, generator=g, dtype=F64) * 2 - 1
    X = torch.stack([torch.sin(2 * Z[:, 0]) + Z[:, 1] * Z[:, 3], torch.cos(Z[:, 1] + Z[:, 2]) - Z[:, 0] ** 2], 1)
    m = IMLE(4, 2, sigma0=0.4, psi0=1e-3).fit(Z, X, batch_size=25)
    assert m.K > 5  # several experts: grouping and candidate selection are exercised
    Zq = torch.rand(6, 4, generator=g, dtype=F64) * 1.6 - 0.8
    Xq = torch.stack([torch.sin(2 * Zq[:, 0]) + Zq[:, 1] * Zq[:, 3], torch.cos(Zq[:, 1] + Zq[:, 2]) - Zq[:, 0] ** 2], 1)
    C = Zq[:, 3:] if with_context else None
    for refine, n_cand in ((0, 32), (2, 5)):
        batch = m.predict_inverse(Xq, context=C, refine_steps=refine, n_candidates=n_cand)
        m.inverse_chunk = 4  # large batches are answered block by block: same answers
        try:
            blocks = m.predict_inverse(Xq, context=C, refine_steps=refine, n_candidates=n_cand)
        finally:
            m.inverse_chunk = 128
        for i in range(Xq.shape[0]):
            _compare_inverse(IMLE_row(blocks, i), batch, i)
            ci = None if C is None else C[i]
            one = m.predict_inverse(Xq[i], context=ci, refine_steps=refine, n_candidates=n_cand)
            _compare_inverse(one, batch, i)
            m.fast_single = False
            try:
                one_t = m.predict_inverse(Xq[i : i + 1], context=ci, refine_steps=refine, n_candidates=n_cand)
            finally:
                m.fast_single = True
            _compare_inverse(one_t, batch, i)
    # the numpy path's cache follows the model: after an update it must not serve stale experts
    before = m.predict_inverse(Xq[0], context=None if C is None else C[0]).best.clone()
    m.update(Z[:200] * 0.5, X[:200] + 0.5)
    after = m.predict_inverse(Xq[0], context=None if C is None else C[0])
    m.fast_single = False
    ref = m.predict_inverse(Xq[:1], context=None if C is None else C[:1])
    m.fast_single = True
    assert torch.allclose(after.best, ref.best, atol=1e-9) and not torch.allclose(before, after.best)
    # bad single queries still raise the torch path's clear errors
    with pytest.raises(ValueError, match="NaN"):
        m.predict_inverse(torch.tensor([float("nan"), 0.0], dtype=F64), context=None if C is None else C[0])
    with pytest.raises(ValueError, match="shape"):
        m.predict_inverse(torch.zeros(3, dtype=F64))


def test_forget_lets_new_data_override_the_old_model():
    """IMLE.forget(f) scales the statistics by f: after a change of the function, few new samples override the old
    model, while without it the old samples keep half the say (alpha = 1, as many new as old samples)."""
    g = torch.Generator().manual_seed(8)
    Z = torch.rand(400, 1, generator=g, dtype=F64) * 2 - 1
    old = IMLE(1, 1, sigma0=0.5, psi0=1e-3, alpha=1.0).fit(Z, 2 * Z, batch_size=20)
    slow, fast = copy.deepcopy(old), copy.deepcopy(old)
    n_old = float(old.S_h.sum())
    fast.forget(0.01)
    assert float(fast.S_h.sum()) == pytest.approx(0.01 * n_old)
    Zn = torch.rand(400, 1, generator=g, dtype=F64) * 2 - 1
    for m in (slow, fast):
        m.update(Zn, 2 * Zn + 0.3)  # the robot changed: an offset of 0.3
    q = torch.tensor([[-0.5], [0.0], [0.5]], dtype=F64)
    err_fast = (fast.predict(q).mean - (2 * q + 0.3)).abs().max()
    err_slow = (slow.predict(q).mean - (2 * q + 0.3)).abs().max()
    assert err_fast < 0.03 < 0.1 < err_slow
    with pytest.raises(ValueError, match="forget"):
        fast.forget(0.0)
