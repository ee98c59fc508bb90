"""SEDS: stability by construction, GMR consistency, training, rollouts, checkpoints, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from vmtorch.models.gmm import gmr
from vmtorch.models.rollout import rollout
from vmtorch.models.seds import SEDS, fit_seds, save_seds, stability_certificate
from vmtorch.utils import CheckpointError, save_checkpoint



def _random_seds(K: int, d: int, seed: int, scale: float = 2.0, eps: float = 1e-2) -> SEDS:
    g = torch.Generator().manual_seed(seed)
    m = SEDS(K, d, eps=eps)
    with torch.no_grad():
        for p in m.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=g, dtype=p.dtype))
        m.chol_x_raw.diagonal(dim1=-2, dim2=-1).clamp_(-1.0, 1.0)  # keep Sigma_xx reasonably conditioned
    return m


def _spiral_demos(n_demos: int = 4, T: int = 250, seed: int = 0):
    """Demonstrations of a known stable nonlinear 2-D system ending at the origin: (N, 2), (N, 2)."""
    rng = np.random.default_rng(seed)
    A = np.array([[-1.0, -2.5], [2.5, -1.0]])
    X, Xd = [], []
    dt = 0.03
    for _ in range(n_demos):
        x = np.array([3.0, 0.0]) + 0.3 * rng.normal(size=2)
        for _ in range(T):
            v = A @ x + 0.3 * np.array([np.sin(2 * x[1]), 0.0]) * np.linalg.norm(x)
            X.append(x.copy())
            Xd.append(v)
            x = x + dt * v
    return np.array(X), np.array(Xd)


# ---------------------------------------------------------------------------------------------- parameterisation
@pytest.mark.parametrize("K,d", [(1, 1), (4, 2), (5, 3), (3, 7)])
def test_random_parameters_are_always_certified(K, d):
    for seed in range(20):
        m = _random_seds(K, d, seed, scale=3.0)
        A = m.A().detach()
        sym_max = torch.linalg.eigvalsh(A + A.transpose(-1, -2)).max()
        assert sym_max <= -2 * float(m.eps) + 1e-9
        cert = stability_certificate(m)
        assert cert["stable"], cert
        assert len(cert["max_eig"]) == K


def test_certificate_rejects_an_unstable_gmm():
    # A raw joint GMM with A = +0.5 I (expanding) and b != 0 must fail the certificate.
    d, K = 2, 1
    Sxx = torch.eye(d, dtype=torch.float64)
    A = 0.5 * torch.eye(d, dtype=torch.float64)
    cov = torch.zeros(K, 2 * d, 2 * d, dtype=torch.float64)
    cov[0, :d, :d], cov[0, d:, :d], cov[0, :d, d:] = Sxx, A @ Sxx, Sxx @ A.T
    cov[0, d:, d:] = A @ Sxx @ A.T + 0.1 * torch.eye(d, dtype=torch.float64)
    means = torch.tensor([[1.0, 1.0, 2.0, 0.0]], dtype=torch.float64)
    cert = stability_certificate((torch.zeros(K, dtype=torch.float64), means, torch.linalg.cholesky(cov)), dim=d)
    assert not cert["stable"] and cert["max_eig_all"] == pytest.approx(1.0) and cert["max_abs_b"] > 0.1


def test_joint_gmm_has_the_seds_structure():
    m = _random_seds(3, 2, seed=1)
    log_priors, means, L = (t.detach() for t in m.joint_gmm())
    cov = L @ L.transpose(-1, -2)
    A, Lx, Lc = m.A().detach(), m.chol_x().detach(), m.chol_c().detach()
    Sxx = Lx @ Lx.transpose(-1, -2)
    torch.testing.assert_close(cov[:, :2, :2], Sxx)
    torch.testing.assert_close(cov[:, 2:, :2], A @ Sxx)  # cross-covariance A_k Sigma_k
    torch.testing.assert_close(cov[:, 2:, 2:], A @ Sxx @ A.transpose(-1, -2) + Lc @ Lc.transpose(-1, -2))
    torch.testing.assert_close(means[:, 2:], torch.einsum("kij,kj->ki", A, m.mu.detach()))  # b_k = 0
    assert torch.all(torch.diagonal(L, dim1=-2, dim2=-1) > 0)
    assert float(torch.logsumexp(log_priors, 0)) == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------------------------------------- forward == GMR
def test_forward_equals_gmr_of_joint_gmm_and_closed_form_and_gmr_package():
    import gmr as gmr_pkg

    m = _random_seds(4, 2, seed=3, scale=1.0)
    xi = torch.randn(50, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 2
    with torch.no_grad():
        f = m(xi)
        lp, mu, L = m.joint_gmm()
        f_gmr = gmr(lp, mu, L, [0, 1], xi)
        f_direct = m.velocity_direct(xi)  # sum_k h_k(xi) A_k xi
        f_plan = m.frozen()(xi)
        A = m.A()
        h = m.responsibilities(xi)
        f_loop = torch.stack([sum(h[b, k] * (A[k] @ xi[b]) for k in range(4)) for b in range(len(xi))])
    torch.testing.assert_close(f, f_gmr, rtol=0, atol=1e-12)
    torch.testing.assert_close(f, f_direct, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(f, f_loop, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(f, f_plan, rtol=1e-9, atol=1e-10)
    cov = (L @ L.transpose(-1, -2)).numpy()
    ref = gmr_pkg.GMM(4, priors=lp.exp().numpy(), means=mu.numpy(), covariances=cov).predict(np.array([0, 1]),
                                                                                           xi.numpy())
    np.testing.assert_allclose(f.numpy(), ref, rtol=1e-7, atol=1e-9)
    # the attractor is the origin
    with torch.no_grad():
        assert float(m(torch.zeros(1, 2, dtype=torch.float64)).abs().max()) < 1e-12


def test_forward_is_differentiable_in_every_parameter():
    m = _random_seds(3, 2, seed=4, scale=0.5)
    xi = torch.randn(20, 2, dtype=torch.float64)
    m(xi).pow(2).sum().backward()
    for name, p in m.named_parameters():
        if name == "chol_c_raw":  # the conditional covariance does not enter the conditional mean
            continue
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name
    assert torch.autograd.gradcheck(lambda a: _fwd_with_skew(m, a, xi[:3]), (m.a_skew.detach().clone()
                                                                             .requires_grad_(),))


def _fwd_with_skew(m: SEDS, a_skew: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    A = m.A().detach() - (m.a_skew - m.a_skew.transpose(-1, -2)).detach() + (a_skew - a_skew.transpose(-1, -2))
    h = m.responsibilities(xi).detach()
    return torch.einsum("bk,kij,bj->bi", h, A, xi)


# ---------------------------------------------------------------------------------------------- init projection
def test_projection_keeps_stable_matrices_and_clips_unstable_ones():
    d, eps = 2, 1e-2
    m = SEDS(2, d, eps=eps)
    A_stable = torch.tensor([[-1.0, 0.7], [-0.3, -2.0]], dtype=torch.float64)  # sym part < -2 eps
    A_bad = torch.tensor([[0.5, 1.0], [-1.0, -1.0]], dtype=torch.float64)  # sym eigenvalues 0.5, -1
    Sxx = torch.tensor([[1.0, 0.2], [0.2, 0.5]], dtype=torch.float64)
    cov = torch.zeros(2, 4, 4, dtype=torch.float64)
    means = torch.zeros(2, 4, dtype=torch.float64)
    for k, A in enumerate((A_stable, A_bad)):
        cov[k, :2, :2], cov[k, 2:, :2], cov[k, :2, 2:] = Sxx, A @ Sxx, Sxx @ A.T
        cov[k, 2:, 2:] = A @ Sxx @ A.T + 0.05 * torch.eye(2, dtype=torch.float64)
        means[k, :2] = torch.tensor([1.0 + k, -1.0])
        means[k, 2:] = A @ means[k, :2] + 0.3  # b != 0 is removed by the projection
    info = m.set_from_joint_gmm(torch.log(torch.tensor([0.4, 0.6], dtype=torch.float64)), means, cov)
    A_new = m.A().detach()
    torch.testing.assert_close(info["A_em"], torch.stack([A_stable, A_bad]))
    torch.testing.assert_close(A_new[0], A_stable)  # already stable: unchanged
    assert int(info["n_projected"]) == 1
    # unstable: skew part kept, symmetric part's eigenvalues clipped to <= -2 eps
    skew = lambda M: 0.5 * (M - M.T)
    torch.testing.assert_close(skew(A_new[1]), skew(A_bad))
    ev = torch.linalg.eigvalsh(0.5 * (A_new[1] + A_new[1].T))
    torch.testing.assert_close(ev, torch.tensor([-1.0, -2 * eps], dtype=torch.float64).sort().values)
    torch.testing.assert_close(m.chol_c().detach() @ m.chol_c().detach().transpose(-1, -2),
                               0.05 * torch.eye(2, dtype=torch.float64).expand(2, 2, 2))
    assert stability_certificate(m)["stable"]


def test_rescale_changes_units_only():
    m = _random_seds(3, 2, seed=5, scale=0.7)
    xi = torch.randn(30, 2, dtype=torch.float64)
    s = 37.5
    with torch.no_grad():
        ref = s * m(xi / s)
        A0 = m.A().clone()
        m.rescale_(s)
        torch.testing.assert_close(m(xi), ref, rtol=1e-9, atol=1e-10)
        torch.testing.assert_close(m.A(), A0)


# ---------------------------------------------------------------------------------------------- rollout
def test_rollout_euler_and_rk4_match_the_analytic_linear_solution():
    A = torch.tensor([[-0.5, 2.0], [-2.0, -0.5]], dtype=torch.float64)
    f = lambda x: x @ A.T
    x0 = torch.tensor([[1.0, 0.0], [-2.0, 1.5], [0.3, -0.7]], dtype=torch.float64)
    T = 2.0
    exact = x0 @ torch.linalg.matrix_exp(A * T).T
    errs = {}
    for method in ("euler", "rk4"):
        for dt in (1e-2, 5e-3):
            R = rollout(f, x0, dt, t_max=T, method=method)
            assert R.traj.shape == (3, round(T / dt) + 1, 2) and not R.reached.any()
            errs[method, dt] = float((R.traj[:, -1] - exact).norm(dim=-1).max())
    assert errs["rk4", 1e-2] < 1e-8
    assert errs["euler", 1e-2] < 5e-2
    assert 1.8 < errs["euler", 1e-2] / errs["euler", 5e-3] < 2.2  # first order
    assert 12 < errs["rk4", 1e-2] / errs["rk4", 5e-3] < 20  # fourth order: 2^4
    # Euler and RK4 agree to the Euler error along the whole trajectory
    Re, Rr = rollout(f, x0, 5e-3, t_max=T), rollout(f, x0, 5e-3, t_max=T, method="rk4")
    assert float((Re.traj - Rr.traj).norm(dim=-1).max()) < 2 * errs["euler", 5e-3] + 1e-3


def test_rollout_stops_each_trajectory_at_the_tolerance():
    f = lambda x: -x
    x0 = torch.tensor([[1.0, 0.0], [0.0, 10.0], [0.05, 0.0]], dtype=torch.float64)
    R = rollout(f, x0, 0.01, n_steps=2000, tol=0.1)
    assert R.reached.all()
    n = R.n_steps.tolist()
    assert n[2] == 0 and n[0] < n[1]
    # |x(t)| = |x0| exp(-t) with Euler: (1 - dt)^n |x0| <= tol for the first time at step n
    for i in (0, 1):
        r0 = float(x0[i].norm())
        assert n[i] == math.ceil(math.log(0.1 / r0) / math.log(0.99) - 1e-12)
        assert torch.equal(R.traj[i, n[i]:], R.traj[i, n[i]].expand_as(R.traj[i, n[i]:]))  # frozen after stop
    assert R.trajectory(0).shape == (n[0] + 1, 2)
    # a divergent system never reaches and is cut at diverge_norm
    Rd = rollout(lambda x: x, x0[:2], 0.1, n_steps=500, tol=0.1, diverge_norm=1e3)
    assert not Rd.reached.any() and torch.isfinite(Rd.traj).all()


def test_rollout_bad_input():
    f = lambda x: -x
    x0 = torch.zeros(2, 2)
    with pytest.raises(ValueError, match="exactly one"):
        rollout(f, x0, 0.1)
    with pytest.raises(ValueError, match="method"):
        rollout(f, x0, 0.1, n_steps=3, method="rk45")
    with pytest.raises(ValueError, match="NaN"):
        rollout(f, torch.tensor([[float("nan"), 0.0]]), 0.1, n_steps=3)
    with pytest.raises(ValueError, match="dt"):
        rollout(f, x0, 0.0, n_steps=3)
    with pytest.raises(FloatingPointError):
        rollout(lambda x: x * float("inf"), torch.ones(1, 2), 0.1, n_steps=3)


# ---------------------------------------------------------------------------------------------- training
def _converges_from_everywhere(model: SEDS, extent: float, seed: int = 0) -> torch.Tensor:
    """Rollouts from random starts in and far outside (x100) the data; returns the reached flags."""
    g = torch.Generator().manual_seed(seed)
    near = (torch.rand(100, model.dim, generator=g, dtype=torch.float64) - 0.5) * 2.4 * extent
    far = torch.randn(30, model.dim, generator=g, dtype=torch.float64)
    far = far / far.norm(dim=-1, keepdim=True) * 100 * extent
    R = rollout(model.frozen(), torch.cat([near, far]), 0.02, t_max=200.0, method="rk4", tol=0.01 * extent)
    return R.reached


@pytest.mark.parametrize("objective,optimizer,lr,steps", [("mse", "lbfgs", 1.0, 30), ("mse", "adam", 0.003, 150),
                                                          ("likelihood", "lbfgs", 1.0, 15),
                                                          ("likelihood", "adam", 0.001, 150)])
def test_trained_model_is_certified_fits_and_converges_from_random_starts(objective, optimizer, lr, steps):
    X, Xd = _spiral_demos()
    model, fit = fit_seds(X, Xd, 4, objective=objective, optimizer=optimizer, lr=lr, max_steps=steps, seed=0,
                          progress=False)
    assert stability_certificate(model)["stable"]
    c = fit.objective_curve
    assert len(c) == fit.n_steps + 1 and c[-1] < c[0] and all(math.isfinite(v) for v in c)
    with torch.no_grad():
        err = (model(torch.as_tensor(X)) - torch.as_tensor(Xd)).norm(dim=-1).mean()
    assert float(err) < 0.35 * float(np.linalg.norm(Xd, axis=1).mean())  # a fit, not just "stable"
    assert _converges_from_everywhere(model, extent=float(np.ptp(X, axis=0).max())).all()


def test_trained_model_on_a_lasa_shape_is_certified_and_converges():
    from vmtorch.data.lasa import load_lasa_shape

    shape = load_lasa_shape("Sshape")
    X, Xd = shape.arrays(20)
    Xv, Xdv = shape.arrays(20, 10)
    model, fit = fit_seds(X, Xd, 5, max_steps=25, X_val=Xv, Xdot_val=Xdv, seed=1, progress=False)
    assert stability_certificate(model)["stable"]
    assert len(fit.val_curve) == len(fit.objective_curve) and min(fit.val_curve) <= fit.val_curve[0]
    starts = torch.as_tensor(np.stack([d.pos[0] for d in shape.demos]))
    R = rollout(model.frozen(), starts, shape.dt, t_max=5 * shape.demos[0].t[-1], tol=0.5)
    assert R.reached.all()
    assert _converges_from_everywhere(model, extent=50.0, seed=2).all()


def test_trained_model_checkpoint_round_trip(tmp_path):
    X, Xd = _spiral_demos(n_demos=2)
    model, _ = fit_seds(X, Xd, 2, max_steps=3, progress=False)
    path = save_seds(tmp_path / "seds.pt", model, config={"note": "test"})
    back = SEDS.from_checkpoint(path)
    xi = torch.randn(10, 2, dtype=torch.float64)
    with torch.no_grad():
        torch.testing.assert_close(back(xi), model(xi), rtol=0, atol=0)
    payload = torch.load(path, weights_only=True)
    assert payload["kind"] == "seds" and payload["config"]["model"]["n_components"] == 2
    save_checkpoint(tmp_path / "other.pt", "gmm", model.state_dict())
    with pytest.raises(CheckpointError, match="expected 'seds'"):
        SEDS.from_checkpoint(tmp_path / "other.pt")


# ---------------------------------------------------------------------------------------------- bad input
def test_fit_bad_inputs():
    X, Xd = _spiral_demos(n_demos=2)
    Xnan = X.copy()
    Xnan[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fit_seds(Xnan, Xd, 2, progress=False)
    Xdinf = Xd.copy()
    Xdinf[0, 0] = np.inf
    with pytest.raises(ValueError, match="NaN/inf"):
        fit_seds(X, Xdinf, 2, progress=False)
    with pytest.raises(ValueError, match="fewer samples"):
        fit_seds(X[:3], Xd[:3], 5, progress=False)
    with pytest.raises(ValueError, match="too few"):
        fit_seds(X[:12], Xd[:12], 3, progress=False)
    with pytest.raises(ValueError, match="shape"):
        fit_seds(X, Xd[:, :1], 2, progress=False)
    with pytest.raises(ValueError, match="different numbers"):
        fit_seds(X, Xd[:-1], 2, progress=False)
    with pytest.raises(ValueError, match="objective"):
        fit_seds(X, Xd, 2, objective="elbo", progress=False)
    with pytest.raises(ValueError, match="optimizer"):
        fit_seds(X, Xd, 2, optimizer="sgd", progress=False)
    # a target off the origin: error, or an explicit, flagged shift
    target = np.array([10.0, -5.0])
    with pytest.raises(ValueError, match="never come within"):
        fit_seds(X + target, Xd, 2, progress=False)
    with pytest.raises(ValueError, match="not at the origin"):
        fit_seds(X + target, Xd, 2, target=target, progress=False)
    model, _ = fit_seds(X + target, Xd, 2, target=target, shift_to_target=True, max_steps=3, progress=False)
    ref, _ = fit_seds(X, Xd, 2, max_steps=3, progress=False)
    with torch.no_grad():
        xi = torch.as_tensor(X[:20])
        torch.testing.assert_close(model(xi), ref(xi), rtol=1e-3, atol=1e-3)  # same fit up to round-off
    with pytest.raises(ValueError, match=r"\(B, 2\)"):
        ref(torch.zeros(3, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="eps"):
        SEDS(2, 2, eps=0.0)


# ---------------------------------------------------------------------------------------------- train.py task
def test_train_task_seds_writes_checkpoint_and_metrics(tmp_path):
    from hydra import compose, initialize_config_dir

    from vmtorch.models.training import train

    X, Xd = _spiral_demos(n_demos=3, T=100)
    np.save(tmp_path / "demos.npy", np.hstack([X, Xd]))
    configs = str((__import__("pathlib").Path(__file__).resolve().parents[1] / "configs"))
    with initialize_config_dir(config_dir=configs, version_base="1.3"):
        cfg = compose(config_name="train", overrides=[
            "task=seds", f"data={tmp_path / 'demos.npy'}", f"ckpt_dir={tmp_path / 'ckpt'}",
            f"out_dir={tmp_path / 'out'}", "task.n_components=3", "task.max_steps=10", "task.val_fraction=0.2",
            "task.progress=false"])
    metrics, objects = train(cfg)
    assert metrics["seds_stable"] is True and metrics["seds_check_reach_rate"] == 1.0
    assert metrics["seds_objective_final"] < metrics["seds_objective_em"]
    assert metrics["n_samples"] == 240 and metrics["dim"] == 2
    assert (tmp_path / "out" / "metrics.json").is_file() and (tmp_path / "out" / "seds_objective.png").is_file()
    assert (tmp_path / "out" / "seds_streamlines.png").is_file()
    back = SEDS.from_checkpoint(tmp_path / "ckpt" / "seds.pt")
    xi = torch.as_tensor(X[:5])
    with torch.no_grad():
        torch.testing.assert_close(back(xi), objects["model"](xi))
