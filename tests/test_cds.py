"""The five-block CDS (vmtorch.models.cds): rollout of a tiny model, batched == single, gradients, stability
certificates, checkpoints and errors."""

from pathlib import Path

import numpy as np
import pytest
import torch

from vmtorch.data.demos import Demo
from vmtorch.models.cds import CDS, coupling, load_cds, save_cds
from vmtorch.models.cds_training import compare_couplings, fit_cds, reproduction_errors, select_models
from vmtorch.models.gmm import GaussianMixture
from vmtorch.models.seds import SEDS, stability_certificate


def _synthetic_demos(n=6, seed=0):
    """Coupled exponential decays: the slaves are functions of their master's distance (what CDS assumes)."""
    rng = np.random.default_rng(seed)
    t = np.arange(40) * 0.04
    out = []
    for _ in range(n):
        e0 = rng.uniform(20, 60) * np.array([np.cos(a := rng.uniform(0, 6.28)), np.sin(a)])
        s = np.exp(-3.0 * t)[:, None]
        xi_e = e0 * s
        r = np.linalg.norm(xi_e, axis=1, keepdims=True) / 40.0  # ~ the master's progress
        xi_a = np.array([0.05, 0.09, 0.04]) * r + rng.normal(0, 1e-3, 3) * r
        xi_h = np.linspace(1.0, 2.0, 9) * np.tanh(3 * np.linalg.norm(xi_a, axis=1, keepdims=True) / 0.1)
        g = lambda x: np.gradient(x, 0.04, axis=0)  # noqa: E731
        out.append(Demo(t, xi_e, xi_a, xi_h, g(xi_e), g(xi_a), g(xi_h), {}))
    return out


@pytest.fixture(scope="module")
def tiny():
    demos = _synthetic_demos()
    model, info = fit_cds(demos, {"eye": 2, "arm": 2, "hand": 2, "eye_arm": 2, "arm_hand": 2},
                          seds={"max_steps": 10, "eps": {"eye": 1.0, "arm": 1.0, "hand": 1.0}})
    return model, demos, info


def _random_cds(seed=0, psi_e="norm", psi_a="norm"):
    torch.manual_seed(seed)
    blocks = []
    for d in (2, 3, 9):
        m = SEDS(2, d, eps=0.5)
        with torch.no_grad():
            for p in m.parameters():
                p.normal_(0, 0.3)
        blocks.append(m)
    gms = []
    for f in (1 + 3, 1 + 9) if psi_e == "norm" else (2 + 3, 1 + 9):
        gm = GaussianMixture(2, f, dtype=torch.float64)
        with torch.no_grad():
            for p in gm.parameters():
                p.normal_(0, 0.3)
        gms.append(gm)
    return CDS(*blocks, *gms, psi_e=psi_e, psi_a=psi_a, alpha_a=1.3, beta_a=0.9, alpha_h=1.1, beta_h=1.2)


def test_tiny_model_reproduces_and_converges(tiny):
    model, demos, info = tiny
    assert all(info[b]["stable"] for b in ("eye", "arm", "hand"))
    err = reproduction_errors(model, demos)
    # the demonstrations span 20-60 px, 3-16 cm and 1-2 rad. The eye DS alone reproduces its decay closely; the
    # slaves lag behind their moving desired state (the slave DS is learned on xi and driven by xi - xi~, Alg. 1)
    assert err["eye_rmse"] < 1.5 and err["arm_rmse"] < 0.03
    # the hand lags most (a short, fast closing); it still beats a hand that does not move at all
    still = np.mean([np.sqrt(np.sum((d.xi_h - d.xi_h[0]) ** 2, 1).mean()) for d in demos])
    assert err["hand_rmse"] < 0.8 * still
    x0 = [torch.as_tensor(np.stack([d.xi_e[0] for d in demos])), torch.as_tensor(np.stack([d.xi_a[0] for d in demos])),
          torch.as_tensor(np.stack([d.xi_h[0] for d in demos]))]
    r = model.frozen().rollout(*x0, 0.04, 150)
    assert r.xi_e[:, -1].norm(dim=1).max() < 0.5
    assert r.xi_a[:, -1].norm(dim=1).max() < 0.01 and r.xi_h[:, -1].norm(dim=1).max() < 0.2


def test_batched_equals_single_and_frozen_equals_differentiable():
    model = _random_cds()
    B = 7
    g = torch.Generator().manual_seed(1)
    E, A, H = (torch.randn(B, d, generator=g, dtype=torch.float64) for d in (2, 3, 9))
    out_b = model.step(E, A, H, 0.04)
    fz = model.frozen()
    out_f = fz.step(E, A, H, 0.04)
    for i in range(B):
        out_i = model.step(E[i:i + 1], A[i:i + 1], H[i:i + 1], 0.04)
        for k in ("xi_e", "xi_a", "xi_h", "xi_a_des", "xi_h_des"):
            torch.testing.assert_close(out_i[k][0], out_b[k][i], rtol=1e-10, atol=1e-12)
    for k in ("xi_e", "xi_a", "xi_h"):
        torch.testing.assert_close(out_f[k], out_b[k].detach(), rtol=1e-9, atol=1e-10)
    r1, r2 = model.rollout(E, A, H, 0.04, 5), fz.rollout(E, A, H, 0.04, 5)
    torch.testing.assert_close(r1.xi_h.detach(), r2.xi_h, rtol=1e-9, atol=1e-10)
    assert r1.xi_e.shape == (B, 6, 2) and r1.xi_a_des.shape == (B, 5, 3)


def test_step_follows_algorithm_1_by_hand():
    """Independent reference: the five blocks composed by hand from the SEDS closed form and the coupling GMR."""
    model = _random_cds(3)
    E, A, H = torch.randn(4, 2, dtype=torch.float64), torch.randn(4, 3, dtype=torch.float64), torch.randn(4, 9, dtype=torch.float64)
    dt = 0.04
    e1 = E + dt * model.eye.velocity_direct(E)
    a_des = model.beta_a * model.eye_arm.condition([0], e1.norm(dim=1, keepdim=True))
    a1 = A + dt * model.alpha_a * model.arm.velocity_direct(A - a_des)
    h_des = model.beta_h * model.arm_hand.condition([0], a1.norm(dim=1, keepdim=True))
    h1 = H + dt * model.alpha_h * model.hand.velocity_direct(H - h_des)
    out = model.step(E, A, H, dt)
    torch.testing.assert_close(out["xi_h"], h1, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(out["xi_a_des"], a_des, rtol=1e-9, atol=1e-10)


def test_rollout_gradients_match_finite_differences():
    model = _random_cds(2)
    E, A, H = torch.randn(3, 2, dtype=torch.float64), torch.randn(3, 3, dtype=torch.float64), torch.randn(3, 9, dtype=torch.float64)

    def loss():
        r = model.rollout(E, A, H, 0.04, 4)
        return (r.xi_a ** 2).sum() + (r.xi_h ** 2).sum() + (r.xi_e ** 2).sum()

    params = [model.alpha_a, model.beta_h, model.eye_arm.means, model.arm_hand._chol_raw, model.arm.a_tril,
              model.hand.mu, model.eye.prior_logits]
    model.zero_grad()
    loss().backward()
    for p in params:
        assert p.grad is not None and torch.isfinite(p.grad).all()
        idx = tuple(np.unravel_index(int(p.grad.abs().argmax()), p.shape)) if p.dim() else ()
        h = 1e-6
        with torch.no_grad():
            p[idx] += h
            lp = float(loss())
            p[idx] -= 2 * h
            lm = float(loss())
            p[idx] += h
        fd = (lp - lm) / (2 * h)
        assert abs(fd - float(p.grad[idx])) <= 1e-5 * max(1.0, abs(fd)), (p.shape, fd, float(p.grad[idx]))


def test_gradcheck_alpha_beta():
    model = _random_cds(4)
    E, A, H = torch.randn(2, 2, dtype=torch.float64), torch.randn(2, 3, dtype=torch.float64), torch.randn(2, 9, dtype=torch.float64)

    def f(aa, ba, ah, bh):
        with torch.no_grad():
            model.alpha_a.copy_(aa), model.beta_a.copy_(ba), model.alpha_h.copy_(ah), model.beta_h.copy_(bh)
        model.alpha_a.data, model.beta_a.data = aa, ba  # share storage so autograd sees the inputs
        out = torch.func.functional_call(model, {"alpha_a": aa, "beta_a": ba, "alpha_h": ah, "beta_h": bh},
                                         (E, A, H, 0.04), strict=False) if False else None
        return out

    # gradcheck through torch.func.functional_call of step (parameters replaced by the inputs)
    def g(aa, ba, ah, bh):
        out = torch.func.functional_call(model, {"alpha_a": aa, "beta_a": ba, "alpha_h": ah, "beta_h": bh},
                                         args=(E, A, H, 0.04), kwargs=None, strict=False, tie_weights=True)
        return out["xi_h"]

    model.forward = model.step  # functional_call calls forward
    inputs = tuple(torch.tensor(v, dtype=torch.float64, requires_grad=True) for v in (1.2, 0.8, 1.1, 0.9))
    assert torch.autograd.gradcheck(g, inputs)


def test_stability_certificates_of_the_shipped_checkpoint():
    model = load_cds("checkpoints/cds.pt")
    for b in (model.eye, model.arm, model.hand):
        cert = stability_certificate(b)
        assert cert["stable"] and cert["max_eig_all"] < 0


def test_checkpoint_round_trip_and_errors(tiny, tmp_path):
    model, demos, _ = tiny
    path = save_cds(tmp_path / "cds.pt", model)
    back = load_cds(path)
    x = [torch.as_tensor(demos[0].xi_e[:3]), torch.as_tensor(demos[0].xi_a[:3]), torch.as_tensor(demos[0].xi_h[:3])]
    torch.testing.assert_close(back.step(*x, 0.04)["xi_h"], model.step(*x, 0.04)["xi_h"])
    with pytest.raises(ValueError, match="state representation"):
        load_cds(path, expect_representation={"xi_e": "joint_angles", "dims": [2, 3, 9]})
    from vmtorch.models.seds import save_seds
    from vmtorch.utils.checkpoint import CheckpointError

    save_seds(tmp_path / "seds.pt", model.eye)
    with pytest.raises(CheckpointError):
        load_cds(tmp_path / "seds.pt")


def test_bad_inputs():
    model = _random_cds()
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        model.step(torch.zeros(2, 2, dtype=torch.float64), torch.zeros(2, 2, dtype=torch.float64), torch.zeros(2, 9, dtype=torch.float64), 0.04)
    with pytest.raises(ValueError, match="NaN"):
        model.frozen().step(torch.full((1, 2), float("nan"), dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64),
                            torch.zeros(1, 9, dtype=torch.float64), 0.04)
    with pytest.raises(ValueError, match="coupling function"):
        coupling("diagonal", torch.zeros(1, 2))
    with pytest.raises(ValueError, match="eye_arm coupling"):
        CDS(model.eye, model.arm, model.hand, model.arm_hand, model.arm_hand)
    with pytest.raises(ValueError, match="no demonstrations"):
        fit_cds([])


def test_coupling_functions_and_comparison(tiny):
    x = torch.tensor([[3.0, -4.0]])
    assert float(coupling("norm", x)) == pytest.approx(5.0)
    assert float(coupling("horizontal", x)) == 3.0 and float(coupling("vertical", x)) == -4.0
    assert coupling("full", x).shape == (1, 2)
    model, demos, _ = tiny
    rows = compare_couplings(model, demos, K=2)
    assert [r["psi_e"] for r in rows] == ["vertical", "horizontal", "full", "norm"]
    assert all(np.isfinite(r["arm_mad_m"]) and r["arm_mad_m"] >= 0 for r in rows)


def test_model_selection_grid(tiny):
    _, demos, _ = tiny
    rows = select_models(demos, {"arm": [1, 2]}, n_folds=2, seds={"max_steps": 3})
    assert len(rows) == 2 and rows[0]["cv_score"] <= rows[1]["cv_score"]


def test_train_task_cds_round_trip(tmp_path):
    """python scripts/train.py task=cds data=<demos> on a tiny config: checkpoint + metrics, reloadable."""
    from hydra import compose, initialize_config_dir

    from vmtorch.data.demos import save_demos
    from vmtorch.models.training import train

    save_demos(tmp_path / "demos", _synthetic_demos(5), {"note": "synthetic"})
    configs = str(Path(__file__).resolve().parents[1] / "configs")
    with initialize_config_dir(config_dir=configs, version_base="1.3"):
        cfg = compose(config_name="train", overrides=[
            "task=cds", f"data={tmp_path / 'demos'}", f"ckpt_dir={tmp_path / 'ck'}", f"out_dir={tmp_path / 'out'}",
            "task.n_val=1", "task.seds.max_steps=3", "task.plot=false",
            "task.n_components={eye: 1, arm: 1, hand: 1, eye_arm: 2, arm_hand: 2}"])
    metrics, objects = train(cfg)
    assert metrics["n_train"] == 4 and metrics["n_val"] == 1
    assert metrics["eye_stable"] and metrics["arm_stable"] and metrics["hand_stable"]
    assert metrics["best_eye_arm_coupling"] in ("norm", "horizontal", "vertical", "full")
    back = load_cds(tmp_path / "ck" / "cds.pt")
    assert back.eye.n_components == 1 and (tmp_path / "out" / "metrics.json").is_file()


def test_finetuning_lowers_the_rollout_error(tiny):
    import copy

    from vmtorch.models.cds_training import finetune_cds

    model, demos, _ = tiny
    tuned = copy.deepcopy(model)
    curve = finetune_cds(tuned, demos[:3], steps=6, lr=1e-2)
    assert len(curve) == 6 and curve[-1] < curve[0]
    for b in (tuned.eye, tuned.arm, tuned.hand):
        assert stability_certificate(b)["stable"]  # stable by construction, whatever the training did


def test_split_validation_holds_out_the_last_demos_and_refuses_an_empty_training_set():
    from vmtorch.models.cds_training import split_validation

    demos = ["d0", "d1", "d2"]
    assert split_validation(demos, 1) == (["d0", "d1"], ["d2"])
    assert split_validation(demos, 0) == (demos, [])
    for bad in (3, -1):
        with pytest.raises(ValueError, match="n_val"):
            split_validation(demos, bad)
