"""The single-query numpy path of IMLE.predict_inverse (quadratic-feature ranking of all experts, exact factors for
the candidates) against the batched torch path on the SHIPPED maps, in and out of their domains."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from vmtorch.models.imle_training import GAZE_ARM_KIND, GAZE_KIND, load_map

ROOT = Path(__file__).resolve().parents[1]
F64 = torch.float64


def _in_domain_queries(model, n: int, seed: int, n_context: int = 0):
    """Queries the map has learned: forward predictions at the inputs of random experts (plus a little noise); the
    context (the last n_context inputs) is the input's own."""
    g = torch.Generator().manual_seed(seed)
    k = torch.randint(0, model.K, (n,), generator=g)
    Zn = model.nu[k] + 0.3 * model.sigma0 * torch.randn(n, model.d, generator=g, dtype=F64)
    Z = Zn * model.z_std + model.z_mean
    X = model.predict(Z, jacobian=False).mean
    return X, (Z[:, model.d - n_context :] if n_context else None)


def _assert_same(one, batch, i, what):
    n = int(one.n_solutions[0])
    assert n == int(batch.n_solutions[i]) >= 1, what
    assert torch.allclose(one.solutions[0, :n], batch.solutions[i, :n], atol=1e-9, rtol=0), what
    assert torch.allclose(one.weights[0], batch.weights[i], atol=1e-9), what
    assert torch.allclose(one.support[0], batch.support[i], atol=1e-9), what
    assert bool(one.valid[0].eq(batch.valid[i]).all()) and bool(one.in_domain[0] == batch.in_domain[i]), what
    assert bool(one.solutions[0, n:].isnan().all()), what


@pytest.mark.parametrize("kind", ["gaze_arm", "gaze"])
def test_fast_single_path_equals_torch_path_on_the_shipped_maps(kind):
    torch.set_num_threads(1)
    ckpt, ck_kind = (("imle_gaze_arm.pt", GAZE_ARM_KIND) if kind == "gaze_arm" else ("imle_gaze.pt", GAZE_KIND))
    model, payload = load_map(ROOT / "checkpoints" / ckpt, ck_kind)
    n_c = len(payload["config"]["task"].get("context_joints", [])) if kind == "gaze" else 0
    X, C = _in_domain_queries(model, 60, seed=11, n_context=n_c)
    # out of the domain: an output 30 standard deviations away (the context stays a learned posture)
    X = torch.cat([X, model.x_mean + 30.0 * model.x_std * torch.linspace(-1, 1, model.D, dtype=F64)[None]])
    if C is not None:
        C = torch.cat([C, C[:1]])
    for n_cand in (16, 32):
        model.fast_single = False
        batch = model.predict_inverse(X, context=C, n_candidates=n_cand, with_residual=False)
        model.fast_single = True
        for i in range(X.shape[0]):
            one = model.predict_inverse(X[i], context=None if C is None else C[i], n_candidates=n_cand,
                                        with_residual=False)  # fmt: skip
            _assert_same(one, batch, i, f"{kind} query {i}, n_candidates {n_cand}")
    assert bool(batch.in_domain[:-1].float().mean() > 0.9)  # the learned queries are in the domain ...
    assert not bool(one.in_domain[0]) and float(one.support[0, 0]) < model.support_min  # ... the far one is flagged
    # the expansion's rounding in log w (every expert, every query) is far below anything that matters: the
    # ranking product phi(y) . Theta_j against the factored form a_j - 1/2 |W_j y - b_j|^2 of the candidates' blocks
    s = model._np_static(n_c)
    p = s["plan"]
    Y = torch.cat([X, C], 1).numpy() if C is not None else X.numpy()
    Y = (Y - s["y_mean"]) / s["y_std"]
    q, f = Y.shape[1], model.d - n_c
    blk = p.table.reshape(model.K, q + 2 * f + 1, q + 1)
    Wb, a = blk[:, :q], blk[:, -1, q]  # sqrt(1/2) [W, -b], a
    iu = np.triu_indices(q)
    for y in Y:
        y1 = np.append(y, 1.0)
        exact = a - ((Wb @ y1) ** 2).sum(1)
        phi = np.concatenate([y[iu[0]] * y[iu[1]], y, (1.0,)])
        near = exact > exact.max() - 50.0  # the experts that can carry weight
        assert np.abs(phi @ p.ThetaT - exact)[near].max() < 1e-8
        assert np.allclose(np.multiply.outer(y1, y1).take(p.iuf), phi, rtol=1e-15, atol=0)  # the path's features


def test_fast_single_is_a_constructor_key_and_off_means_the_torch_path():
    from vmtorch.models.imle import IMLE

    g = torch.Generator().manual_seed(3)
    Z = torch.rand(400, 2, generator=g, dtype=F64) * 2 - 1
    X = torch.sin(2 * Z[:, :1]) + Z[:, 1:]
    on, off = IMLE(2, 1, sigma0=0.4, psi0=1e-3), IMLE(2, 1, sigma0=0.4, psi0=1e-3, fast_single=False)
    on.fit(Z, X, batch_size=20)
    off.load_state_dict(on.state_dict())
    assert on.fast_single and not off.fast_single and "fast_single" not in on.hparams
    calls = []
    off._predict_inverse_one = lambda *a, **k: calls.append(1)  # must not be consulted
    a, b = on.predict_inverse(torch.tensor([0.3], dtype=F64)), off.predict_inverse(torch.tensor([0.3], dtype=F64))
    assert not calls
    n = int(a.n_solutions[0])
    assert n == int(b.n_solutions[0]) and torch.allclose(a.solutions[0, :n], b.solutions[0, :n], atol=1e-10)


def test_numpy_in_and_out_gives_the_same_prediction_and_bad_single_queries_still_raise():
    """``as_numpy=True`` (numpy fields, the cheapest single-query call) and numpy / float32 / grad-carrying inputs
    give the tensor path's answers; many candidates (> 62: the candidate sets no longer fit one int64 bit mask)
    too; NaN / inf / wrong shapes / no candidates raise clear errors on the single-query path."""
    torch.set_num_threads(1)
    model, _ = load_map(ROOT / "checkpoints" / "imle_gaze_arm.pt", GAZE_ARM_KIND)
    X, _ = _in_domain_queries(model, 12, seed=5)
    for n_cand in (16, 80):
        model.fast_single = False
        batch = model.predict_inverse(X, n_candidates=n_cand, with_residual=True)
        model.fast_single = True
        both = model.predict_inverse(X, n_candidates=n_cand, with_residual=True, as_numpy=True)  # batched, numpy
        assert isinstance(both.solutions, np.ndarray) and np.array_equal(both.solutions, batch.solutions.numpy(),
                                                                         equal_nan=True)  # fmt: skip
        for i in range(X.shape[0]):
            one = model.predict_inverse(X[i].numpy(), n_candidates=n_cand, with_residual=True, as_numpy=True)
            assert all(isinstance(v, np.ndarray) for v in one._fields())
            assert one.solutions.shape == (1, model.max_solutions, model.d) and one.valid.dtype == bool
            _assert_same(one.tensors(), batch, i, f"numpy query {i}, n_candidates {n_cand}")
            assert np.allclose(one.residual[0, : int(one.n_solutions[0])], batch.residual[i, : int(one.n_solutions[0])].numpy(),
                               atol=1e-8)  # fmt: skip
            for x in (X[i].float(), X[i].clone().requires_grad_(True), X[i : i + 1]):  # float32, grad, (1, D)
                model.fast_single = False
                ref = model.predict_inverse(x.detach().reshape(1, -1), n_candidates=n_cand, with_residual=False)
                model.fast_single = True
                _assert_same(model.predict_inverse(x, n_candidates=n_cand, with_residual=False), ref, 0,
                             f"query {i} as {x.dtype}, grad {x.requires_grad}, shape {tuple(x.shape)}")  # fmt: skip
    x0 = X[0].numpy().copy()
    for bad in (np.nan, np.inf):
        x0[2] = bad
        with pytest.raises(ValueError, match="NaN"):
            model.predict_inverse(x0)
        with pytest.raises(ValueError, match="NaN"):
            model.predict_inverse(torch.as_tensor(x0), as_numpy=True)
    with pytest.raises(ValueError, match="shape"):
        model.predict_inverse(np.zeros(model.D + 1))
    with pytest.raises(ValueError, match="n_candidates"):
        model.predict_inverse(X[0], n_candidates=0)
    with pytest.raises(ValueError, match="max_solutions"):
        model.predict_inverse(X[0], max_solutions=-1)


def test_single_query_result_wraps_its_fields_lazily_and_behaves_like_the_dataclass():
    import copy
    import dataclasses
    import pickle

    from vmtorch.models.imle import InversePrediction

    model, _ = load_map(ROOT / "checkpoints" / "imle_gaze_arm.pt", GAZE_ARM_KIND)
    X, _ = _in_domain_queries(model, 2, seed=9)
    one = model.predict_inverse(X[0], n_candidates=16)
    model.fast_single = False
    ref = model.predict_inverse(X[:1], n_candidates=16)
    model.fast_single = True
    assert isinstance(one, InversePrediction)
    assert torch.allclose(one.best, ref.best, atol=1e-9) and one.best.shape == (1, model.d)  # before any field is read ...
    for f in dataclasses.fields(InversePrediction):  # ... and every field, as tensors
        a, b = getattr(one, f.name), getattr(ref, f.name)
        assert isinstance(a, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape, f.name
    _assert_same(one, ref, 0, "lazy fields")
    assert torch.equal(one.best, one.solutions[:, 0])
    for other in (copy.copy(one), pickle.loads(pickle.dumps(one)), dataclasses.replace(one, weights=one.weights * 2)):
        assert torch.equal(other.solutions.nan_to_num(), one.solutions.nan_to_num()) and torch.equal(other.best, one.best)
    one.solutions = torch.zeros_like(one.solutions)  # an assigned field wins over the arrays
    assert float(one.best.abs().max()) == 0.0
    with pytest.raises(AttributeError):
        one.no_such_field
