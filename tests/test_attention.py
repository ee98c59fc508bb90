"""Peripersonal attention network (Eq. 5.3), Gaussian landscape with the 3-sigma cut-off (Eqs. 5.4, 5.5), the
balanced mixture (Eq. 5.10), motor-plans kernel landscapes (Eqs. 5.7-5.9) and the attention training task."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import stats

from vmtorch.models.attention import (
    PeripersonalAttentionNet,
    gaussian_landscape,
    kernel_landscape,
    load_attention,
    motor_plan_landscapes,
)
from vmtorch.models.projection import StereoProjectionNet
from vmtorch.utils import CheckpointError

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


# ------------------------------------------------------------------------------------ Cholesky parameterisation


def test_covariance_is_positive_definite_by_construction():
    torch.manual_seed(0)
    net = PeripersonalAttentionNet(hidden=(16,), min_diag_px=0.5)
    with torch.no_grad():  # wild weights and inputs far outside any training range
        for p in net.parameters():
            p.mul_(50.0)
    q = torch.randn(4000, 9) * 20.0
    mu, L = net(q)
    assert mu.shape == (4000, 2, 2) and L.shape == (4000, 2, 2, 2)
    assert torch.isfinite(L).all()
    assert (L[..., 0, 1] == 0).all()  # lower triangular
    assert (L.diagonal(dim1=-2, dim2=-1) >= 0.5).all()  # positive diagonal, floored
    Ld = L.double()
    S = Ld @ Ld.transpose(-1, -2)
    assert (torch.linalg.eigvalsh(S) > 0).all()
    # the Cholesky factor of the rebuilt covariance is L itself (uniqueness with a positive diagonal)
    torch.testing.assert_close(torch.linalg.cholesky(S), Ld, rtol=1e-6, atol=1e-6)


def test_unpack_matches_the_lambda_layout_and_flags_out_of_range_heads():
    lam = torch.arange(20.0).view(2, 10) + 1
    mu, L = PeripersonalAttentionNet.unpack(lam)
    assert mu[1, 1].tolist() == [16.0, 17.0]
    assert L[1, 1].tolist() == [[18.0, 0.0], [19.0, 20.0]]
    net = PeripersonalAttentionNet()
    q = torch.rand(100, 9) * 0.4 - 0.2
    q[:, 1] = 0.0  # torso roll held constant in the training data
    net.fit_normalization(q, torch.rand(100, 10) + 1.0)
    assert net.q_std[1] == 1.0  # a constant joint is not normalised by its zero std
    assert not net.out_of_range(q).any()
    far = q[:3].clone()
    far[1, 7] = 1.0  # eyes_version beyond the training range
    far[2, 0] = -0.5  # torso pitch beyond the training range: the flag uses the torso too
    assert net.out_of_range(far).tolist() == [False, True, True]
    with pytest.raises(ValueError, match="eyes_version"):
        net.check_range(far[:2])
    with pytest.raises(ValueError, match="torso_pitch"):
        net.check_range(far[2:])
    with pytest.raises(ValueError, match="outside the attention network's training range"):
        net.landscapes(far[1])
    assert net.out_of_range(far[:1] + torch.tensor([0.0, 0.01] + [0.0] * 7), tol=0.02).tolist() == [False]
    with pytest.raises(ValueError, match=r"\(B, 9\) of the joints .*torso_pitch"):
        net(torch.zeros(3, 6))  # the head joints alone (the version-1 input) are refused


# ------------------------------------------------------------------------------------ peripersonal landscape


def _reference(mu, L, shape, sigma=3.0):
    """Independent reference: scipy's bivariate normal density on every pixel, cut with the Mahalanobis radius
    computed from the inverse covariance."""
    H, W = shape
    S = L @ L.T
    vv, uu = np.mgrid[0:H, 0:W]
    p = np.stack([uu, vv], -1).reshape(-1, 2).astype(float)
    d = p - mu
    m = np.einsum("ni,ij,nj->n", d, np.linalg.inv(S), d)
    dens = stats.multivariate_normal(mu, S).pdf(p)
    return np.where(m <= sigma**2, dens, 0.0).reshape(H, W), m.reshape(H, W)


@pytest.mark.parametrize("mu,L", [([150.0, 110.0], [[40.0, 0.0], [15.0, 25.0]]),
                                  ([300.0, 10.0], [[30.0, 0.0], [-20.0, 12.0]]),  # cut by the image border
                                  ([40.5, 200.25], [[6.0, 0.0], [0.0, 9.0]])])  # fmt: skip
def test_landscape_matches_the_gaussian_inside_the_3_sigma_ellipse_and_is_zero_outside(mu, L):
    mu, L = np.array(mu), np.array(L)
    lam = gaussian_landscape(torch.tensor(mu), torch.tensor(L), (240, 320)).numpy()
    ref, m = _reference(mu, L, (240, 320))
    edge = np.abs(m - 9.0) < 1e-9  # pixels exactly on the ellipse: either side of the cut is rounding
    np.testing.assert_allclose(lam[~edge], ref[~edge], rtol=1e-9, atol=1e-15)
    assert (lam[m > 9.0 + 1e-9] == 0).all() and (lam[m < 8.9] > 0).all()


def test_landscape_mass_and_cut_off_radius():
    mu, L = torch.tensor([160.0, 120.0]), torch.tensor([[20.0, 0.0], [8.0, 15.0]], dtype=torch.float64)
    for sigma in (1.0, 2.0, 3.0):  # mass inside the sigma-ellipse of a 2-D Gaussian: 1 - exp(-sigma^2 / 2)
        s = float(gaussian_landscape(mu, L, (240, 320), sigma=sigma).sum())
        assert s == pytest.approx(1 - math.exp(-(sigma**2) / 2), abs=0.01)


def test_balanced_mixture_is_flatter_and_keeps_the_support():
    mu, L = torch.tensor([150.0, 100.0]), torch.tensor([[30.0, 0.0], [10.0, 20.0]], dtype=torch.float64)
    g = gaussian_landscape(mu, L)
    for pi in (0.0, 0.2, 1.0):
        b = gaussian_landscape(mu, L, mix=pi)
        inside = g > 0
        assert torch.equal(b > 0, inside)
        n = int(inside.sum())
        torch.testing.assert_close(b[inside], pi * g[inside] + (1 - pi) / n)  # Eq. 5.10, uniform on the domain
        assert float(b.sum()) == pytest.approx(pi * float(g.sum()) + (1 - pi), rel=1e-9)
    b = gaussian_landscape(mu, L, mix=0.2)
    assert b.max() / b[b > 0].min() < g.max() / g[g > 0].min()


def test_landscape_bad_input_and_empty_view():
    mu = torch.tensor([1000.0, -500.0])  # the ellipse misses the image: a zero landscape (callers fall back)
    assert not gaussian_landscape(mu, torch.eye(2) * 10).any()
    with pytest.raises(ValueError, match="positive diagonal"):
        gaussian_landscape(torch.zeros(2), torch.tensor([[0.0, 0.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="lower triangular"):
        gaussian_landscape(torch.zeros(2), torch.tensor([[1.0, 1.0], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="NaN"):
        gaussian_landscape(torch.tensor([float("nan"), 0.0]), torch.eye(2))
    with pytest.raises(ValueError, match=r"mix .* \[0, 1\]"):
        gaussian_landscape(torch.zeros(2), torch.eye(2), mix=1.5)


# ------------------------------------------------------------------------------------ motor-plans landscape


def _loop_reference(points, shape, h, kernel):
    H, W = shape
    k = (lambda z: np.maximum(0.0, 1 - np.abs(z))) if kernel == "triangular" else stats.norm.pdf
    out = np.zeros((H, W))
    for u_n, v_n in points:
        out += np.outer(k((np.arange(H) - v_n) / h[1]), k((np.arange(W) - u_n) / h[0]))
    return out / (len(points) * h[0] * h[1])


@pytest.mark.parametrize("kernel", ["triangular", "gaussian"])
def test_kernel_landscape_matches_a_loop_over_points(kernel):
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-20, 100, 15), rng.uniform(-10, 70, 15)]  # some outside the image
    lam = kernel_landscape(torch.tensor(pts), (60, 80), (7.0, 5.0), kernel).numpy()
    np.testing.assert_allclose(lam, _loop_reference(pts, (60, 80), (7.0, 5.0), kernel), rtol=1e-10, atol=1e-15)


def test_triangular_kernel_support_and_unit_mass():
    pts = torch.tensor([[100.0, 80.0], [160.0, 120.0], [220.3, 150.7]], dtype=torch.float64)
    lam = kernel_landscape(pts, (240, 320), (12.0, 9.0))
    assert float(lam.sum()) == pytest.approx(1.0, abs=1e-9)  # Eq. 5.7 integrates to 1 for interior points
    vv, uu = torch.meshgrid(torch.arange(240.0), torch.arange(320.0), indexing="ij")
    near = torch.zeros(240, 320, dtype=torch.bool)
    for u, v in pts:
        near |= ((uu - u).abs() < 12.0) & ((vv - v).abs() < 9.0)
    assert torch.equal(lam > 0, near)
    with pytest.raises(ValueError, match="kernel must be"):
        kernel_landscape(pts, kernel="box")
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        kernel_landscape(torch.zeros(4, 3))


def test_motor_plan_landscapes_project_the_path_through_both_cameras():
    torch.manual_seed(0)
    proj = StereoProjectionNet(hidden=(8,)).double()
    path = torch.rand(3, 20, 3, dtype=torch.float64) * 0.2 - torch.tensor([0.3, 0.0, 0.0], dtype=torch.float64)
    q = torch.rand(3, 9, dtype=torch.float64) * 0.2
    with torch.no_grad():  # scale the untrained nets' output to pixels inside the image
        for side in ("left", "right"):
            proj[side].p_mean.fill_(150.0)
            proj[side].p_std.fill_(40.0)
    out = motor_plan_landscapes(proj, path, q, (240, 320), (15.0, 15.0))
    assert out.shape == (3, 2, 240, 320)
    uv = proj.project(path, q)  # (3, 20, 2, 2)
    for b in range(3):
        for j in range(2):
            torch.testing.assert_close(out[b, j], kernel_landscape(uv[b, :, j], (240, 320), (15.0, 15.0)))
    torch.testing.assert_close(motor_plan_landscapes(proj, path[1], q[1], (240, 320), (15.0, 15.0)), out[1])


# ------------------------------------------------------------------------------------ training round trip


@pytest.fixture(scope="module")
def attention_folder(tmp_path_factory):
    from vmtorch.data.runner import babble

    out = tmp_path_factory.mktemp("att")
    cfg = {"dataset": {"name": "attention", "cloud_size": 150}, "n_samples": 120, "seed": 0, "workers": 1,
           "shard_size": 120, "out_dir": str(out / "data"), "progress": False}  # fmt: skip
    babble(cfg)
    return out


def test_attention_task_trains_saves_and_reloads(attention_folder):
    from hydra import compose, initialize_config_dir

    from vmtorch.models.training import train

    out = attention_folder
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[
            "task=attention", f"data={out / 'data'}", f"ckpt_dir={out / 'ckpt'}", f"out_dir={out / 'run'}",
            "task.trainer.max_epochs=60", "task.hidden=[12]", "task.batch_size=32"])  # fmt: skip
    metrics, objects = train(cfg)
    model = load_attention(out / "ckpt" / "attention.pt")
    dm = objects["datamodule"]
    idx = torch.as_tensor(dm.test_set.indices)
    X, Y = dm.data.X[idx], dm.data.Y[idx]
    with torch.no_grad():
        mu, _ = model(X)
    tmu, _ = PeripersonalAttentionNet.unpack(Y)
    err = float(torch.linalg.vector_norm(mu[:, 0] - tmu[:, 0], dim=-1).mean())
    assert err == pytest.approx(metrics["test_mu_error_left_px"], rel=1e-5)
    # learned something: better than predicting the training mean
    base = float(torch.linalg.vector_norm(tmu[:, 0] - model.mu_mean[0], dim=-1).mean())
    assert err < 0.8 * base
    from vmtorch.models.projection import load_projection

    with pytest.raises(CheckpointError, match="expected 'projection'"):
        load_projection(out / "ckpt" / "attention.pt")


def test_a_version_1_head_only_checkpoint_is_refused_with_an_input_dimension_error(tmp_path):
    from vmtorch.models.projection import make_mlp
    from vmtorch.utils import save_checkpoint

    old = torch.nn.Module()  # the layout of the version-1 network: 6 head joints in
    old.net = make_mlp(6, 10, (25, 25), "tanh")
    state = {**old.state_dict(), "q_mean": torch.zeros(6), "q_std": torch.ones(6), "q_min": -torch.ones(6),
             "q_max": torch.ones(6), "mu_mean": torch.zeros(2, 2), "mu_std": torch.ones(2, 2),
             "diag_scale": torch.ones(2, 2), "l21_mean": torch.zeros(2), "l21_std": torch.ones(2)}  # fmt: skip
    arch = {"architecture": {"hidden": [25, 25], "activation": "tanh", "min_diag_px": 0.5}}
    save_checkpoint(tmp_path / "v1.pt", "attention", state, arch, 1)
    with pytest.raises(CheckpointError, match=r"version 1 takes 6 input joints.*input dimension mismatch"):
        load_attention(tmp_path / "v1.pt")
    save_checkpoint(tmp_path / "v2_6.pt", "attention", state, arch, 2)  # a mislabelled one: caught by the shape
    with pytest.raises(CheckpointError, match="takes 6 input joints"):
        load_attention(tmp_path / "v2_6.pt")


@pytest.fixture(scope="module")
def reach_generator():
    from omegaconf import OmegaConf

    from vmtorch.data.babbling import make_generator

    cfg = OmegaConf.to_container(OmegaConf.load(CONFIGS / "dataset" / "attention.yaml"))
    cfg.update(OmegaConf.to_container(OmegaConf.load(CONFIGS / "dataset" / "attention_reach.yaml")))
    cfg = {k: v for k, v in cfg.items() if k not in ("defaults", "datamodule")}
    gen = make_generator("attention", cfg)  # the shipped checkpoint's data set (its cloud: 2000 points)
    yield gen
    gen.close()


def test_the_torso_input_moves_the_shipped_landscape_like_the_projected_cloud(reach_generator):
    """The shipped network against its independent reference, the generator's projected reachable cloud (the
    Gaussian of its in-image part): for head postures of the reach, the torso leaning 8 and 28 deg (the range the
    reach controller used) changes the landscape, and the network's landscape at each lean is closer to the
    reference at that lean than to the reference at the other lean (a torso-blind network cannot be, for both)."""
    ckpt = Path(__file__).resolve().parents[1] / "checkpoints" / "attention.pt"
    net = load_attention(ckpt)

    def lam_of(mu, L):  # (2, 2), (2, 2, 2) -> (2, H, W) landscapes of both cameras
        return torch.stack([gaussian_landscape(torch.as_tensor(mu[j]), torch.as_tensor(L[j]), (240, 320))
                            for j in range(2)]).double()  # fmt: skip

    for hd in ([-25.0, 0.0, -5.0, -10.0, 10.0, 12.0], [-28.0, 0.0, 0.0, -25.0, 20.0, 10.0]):
        q_head = np.radians(hd)
        nets, refs = [], []
        for pitch in (8.0, 28.0):
            q_t = np.radians([pitch, 0.0, 0.0])
            ref = reach_generator.summarise(q_t, q_head)
            mu_r, L_r = PeripersonalAttentionNet.unpack(
                torch.tensor(np.r_[ref["lambda_left"], ref["lambda_right"]])[None])  # fmt: skip
            refs.append(lam_of(mu_r[0], L_r[0]))
            nets.append(net.landscapes(torch.tensor(np.r_[q_t, q_head], dtype=torch.float32)).double())
        d = [[float((nets[a] - refs[b]).abs().sum()) for b in range(2)] for a in range(2)]  # L1 of unit masses
        assert float((refs[0] - refs[1]).abs().sum()) > 0.1, hd  # the lean changes the reference
        assert d[0][0] < 0.7 * d[0][1] and d[1][1] < 0.7 * d[1][0], (hd, d)


def test_the_cloud_torso_range_is_the_reachable_space_with_the_torso(reach_generator):
    from vmtorch.data.babbling import make_generator
    from vmtorch.data.runner import BabblingError

    cfg = {"cloud_size": 60, "cloud_x_max_m": 1.0}
    fixed = make_generator("attention", {**cfg, "torso_deg": [20.0, 0.0, 0.0]})
    same = make_generator("attention", {**cfg, "cloud_torso_lo_deg": [20.0, 0, 0], "cloud_torso_hi_deg": [20.0, 0, 0]})
    spread = make_generator("attention", {**cfg, "cloud_torso_lo_deg": [0.0, 0, 0], "cloud_torso_hi_deg": [40.0, 0, 0]})
    try:  # a degenerate range is the fixed torso: the same arm draws, the same palms
        np.testing.assert_allclose(same.cloud, fixed.cloud, atol=1e-9)
        assert np.abs(spread.cloud - fixed.cloud).max() > 0.05
    finally:
        for g in (fixed, same, spread):
            g.close()
    g = reach_generator  # postures: torso pitch uniform in 0-40 deg, roll and yaw 0
    rng = np.random.default_rng(0)
    t = np.degrees(np.stack([_draw(g, rng)["q_torso"] for _ in range(20)]))
    assert (t[:, 0] >= 0).all() and (t[:, 0] <= 40).all() and t[:, 0].std() > 5 and (t[:, 1:] == 0).all()
    with pytest.raises(BabblingError, match="torso_lo_deg"):
        make_generator("attention", {"cloud_size": 10, "torso_lo_deg": [0, 0, 0]})
    with pytest.raises(BabblingError, match="cloud_frame"):
        make_generator("attention", {"cloud_size": 10, "cloud_frame": "world"})
    with pytest.raises(BabblingError, match="within the torso limits"):
        make_generator("attention", {"cloud_size": 10, "cloud_torso_lo_deg": [0, 0, 0],
                                     "cloud_torso_hi_deg": [90, 0, 0]})  # fmt: skip


def test_a_cloud_moving_with_the_chest_makes_the_torso_irrelevant_and_a_root_fixed_one_does_not():
    """The physics behind the torso input: arm and cameras both ride on the chest, so a chest-fixed cloud projects the
    same for any lean (the thesis' head-only Eq. 5.3 is exact there); a root-fixed reachable space does not."""
    from vmtorch.data.babbling import make_generator

    cfg = {"cloud_size": 200, "stats": "front", "min_in_front": 0.0, "min_in_image": 0.0, "torso_deg": [15.0, 0, 0]}
    q_head = np.radians([-25.0, 0.0, -5.0, -10.0, 10.0, 12.0])
    out = {}
    for frame in ("chest", "root"):
        g = make_generator("attention", {**cfg, "cloud_frame": frame})
        try:
            out[frame] = [np.r_[(sm := g.summarise(np.radians([p, 0, 0]), q_head))["lambda_left"], sm["lambda_right"]]
                          for p in (8.0, 28.0)]  # fmt: skip
        finally:
            g.close()
    np.testing.assert_allclose(out["chest"][0], out["chest"][1], atol=1e-3)  # px (pybullet float32 poses)
    assert np.abs(out["root"][0][[0, 1, 5, 6]] - out["root"][1][[0, 1, 5, 6]]).max() > 20.0  # the means move


def _draw(gen, rng):
    from vmtorch.data.runner import Rejected

    while True:
        try:
            return gen.propose(rng)
        except Rejected:
            pass


def test_the_cloud_height_band_keeps_the_points_in_it_and_leaves_other_fingerprints_alone():
    """Optional ``cloud_z_band_m`` (beyond the thesis: the reachable space just above the table): the band's cloud is
    exactly the plain cloud's points in the band; a config without it resolves as before (same fingerprint)."""
    from vmtorch.data.babbling import AttentionGenerator, make_generator
    from vmtorch.data.runner import BabblingError

    cfg = {"cloud_size": 120, "cloud_x_max_m": 1.0}
    plain = make_generator("attention", cfg)
    band = make_generator("attention", {**cfg, "cloud_z_band_m": [-0.05, 0.10]})
    try:
        z = plain.cloud[:, 2]
        inside = (z >= -0.05) & (z <= 0.10)
        assert 0 < inside.sum() < len(z)
        np.testing.assert_allclose(band.cloud, plain.cloud[inside])
    finally:
        plain.close()
        band.close()
    assert "cloud_z_band_m" not in AttentionGenerator.resolve(cfg)
    assert AttentionGenerator.resolve({**cfg, "cloud_z_band_m": None}) == AttentionGenerator.resolve(cfg)
    with pytest.raises(BabblingError, match="cloud_z_band_m"):
        make_generator("attention", {"cloud_size": 10, "cloud_z_band_m": [0.2, 0.1]})
