"""Projection networks f_i (thesis 5.2.1, Eq. 5.1): normalisation buffers, batched projection, approximation of the
exact kinematic + pinhole map, the Lightning task round trip and the search-table callback."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from vmtorch.models.projection import ProjectionNet, StereoProjectionNet, load_projection, save_projection
from vmtorch.sim.joints import limits
from vmtorch.utils import CheckpointError

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_normalisation_lives_in_the_state_dict_and_outputs_are_raw_pixels():
    torch.manual_seed(0)
    net = ProjectionNet((7, 5))
    C = torch.randn(200, 12) * 3 + 1
    P = torch.randn(200, 2) * 40 + 150
    net.fit_normalization(C, P)
    sd = net.state_dict()
    for k in ("c_mean", "c_std", "p_mean", "p_std", "c_min", "c_max"):
        assert k in sd
    torch.testing.assert_close(net(C), net.normalized(C) * P.std(0) + P.mean(0))
    clone = ProjectionNet((7, 5))
    clone.load_state_dict(sd)
    torch.testing.assert_close(clone(C), net(C))
    torch.testing.assert_close(net.double()(C.double()), clone(C).double(), rtol=1e-5, atol=1e-4)


def test_stereo_project_batched_matches_per_point_forward_and_checks_input():
    torch.manual_seed(1)
    model = StereoProjectionNet((6,), right_hidden=(4, 4))
    pts, q = torch.randn(3, 11, 3), torch.randn(3, 9)
    uv = model.project(pts, q)  # (3, 11, 2, 2)
    assert uv.shape == (3, 11, 2, 2)
    for b in range(3):
        c = torch.cat([pts[b], q[b].expand(11, 9)], 1)  # (11, 12)
        torch.testing.assert_close(uv[b, :, 0], model["left"](c))
        torch.testing.assert_close(uv[b, :, 1], model["right"](c))
    torch.testing.assert_close(model.project(pts[2], q[2]), uv[2])
    with pytest.raises(ValueError, match="go with"):
        model.project(pts, q[0])
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        model.project(torch.zeros(5, 2), q[0])
    with pytest.raises(ValueError, match="NaN"):
        model.project(torch.full((5, 3), float("nan")), q[0])
    for side in ("left", "right"):
        model[side].fit_normalization(torch.rand(50, 12), torch.rand(50, 2))
    with pytest.raises(ValueError, match="training range"):
        model.project(torch.full((2, 3), 5.0), torch.zeros(9), check_range=True)


def test_checkpoint_round_trip_and_wrong_kind(tmp_path):
    torch.manual_seed(2)
    model = StereoProjectionNet((5, 5), right_hidden=(3,))
    for side in ("left", "right"):
        model[side].fit_normalization(torch.randn(30, 12), torch.randn(30, 2) * 9)
    path = save_projection(tmp_path / "p.pt", model, {"note": "test"})
    back = load_projection(path)
    assert back["right"].hidden == (3,)
    x, q = torch.randn(4, 3), torch.randn(9)
    torch.testing.assert_close(back.project(x, q), model.project(x, q))
    from vmtorch.utils import save_checkpoint

    save_checkpoint(tmp_path / "g.pt", "gmm", {}, {})
    with pytest.raises(CheckpointError, match="expected 'projection'"):
        load_projection(tmp_path / "g.pt")


def test_network_approximates_the_kinematic_projection_map():
    """Fitted on the exact map of Eq. 5.1 (pytorch-kinematics FK + pinhole, an independent reference) over a
    modest joint box, the 25-25 tanh network predicts held-out pixels to a few pixels."""
    from vmtorch.sim.kinematics import ICubKinematics

    torch.manual_seed(3)
    kin = ICubKinematics()
    lo, hi = (torch.as_tensor(v, dtype=torch.float32) for v in limits("proj"))
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * 0.25
    n = 5000
    q = mid + half * (2 * torch.rand(n, 9) - 1)
    x = torch.tensor([-0.3, 0.05, 0.1]) + torch.tensor([0.06, 0.08, 0.06]) * (2 * torch.rand(n, 3) - 1)
    c = torch.cat([x, q], 1)
    with torch.no_grad():
        p = kin.projection_map(c, "left")  # (n, 2)
    ok = ((p >= 0) & (p <= torch.tensor([319.0, 239.0]))).all(1)
    c, p = c[ok], p[ok]
    assert len(c) > 800
    tr, te = slice(0, len(c) - 200), slice(len(c) - 200, None)
    net = ProjectionNet((25, 25))
    net.fit_normalization(c[tr], p[tr])
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.StepLR(opt, 400, 0.3)
    for _ in range(1200):
        opt.zero_grad()
        loss = net.loss(c[tr], p[tr])
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        err = torch.linalg.vector_norm(net(c[te]) - p[te], dim=1)
        base = torch.linalg.vector_norm(p[te] - p[tr].mean(0), dim=1)
    assert float(err.mean()) < 0.1 * float(base.mean())
    assert float(err.mean()) < 5.0


@pytest.fixture(scope="module")
def projection_folder(tmp_path_factory):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from vmtorch.data.runner import babble

    out = tmp_path_factory.mktemp("proj")
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name="babble", overrides=["dataset=projection", "dataset.pixels_from=exact",
                      "n_samples=120", "shard_size=120", f"out_dir={out / 'data'}", "progress=false"])  # fmt: skip
    cfg = OmegaConf.to_container(cfg, resolve=True)
    babble(cfg)
    return out


def _compose(overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def test_projection_task_round_trip(projection_folder):
    from vmtorch.models.training import train

    out = projection_folder
    cfg = _compose(["task=projection", f"data={out / 'data'}", f"ckpt_dir={out / 'ckpt'}", f"out_dir={out / 'run'}",
                    "task.trainer.max_epochs=15", "task.trainer.optimizer.max_iter=10", "task.hidden=[10]",
                    "task.timing.repeats=20"])  # fmt: skip
    metrics, objects = train(cfg)
    saved = json.loads((out / "run" / "metrics.json").read_text())
    assert saved["test_error_px"] == pytest.approx(metrics["test_error_px"])
    assert (out / "run" / "projection_test_errors.png").is_file()
    model = load_projection(out / "ckpt" / "projection.pt")
    dm = objects["datamodule"]
    idx = torch.as_tensor(dm.test_set.indices)
    X, Y = dm.data.X[idx], dm.data.Y[idx]
    with torch.no_grad():
        e_left = torch.linalg.vector_norm(model["left"](X) - Y[:, :2], dim=1).mean()
        base = torch.linalg.vector_norm(Y[:, :2] - Y[:, :2].mean(0), dim=1).mean()
    assert float(e_left) == pytest.approx(metrics["test_error_left_px"], rel=1e-5)
    assert float(e_left) < float(base)  # trained: better than the mean pixel
    assert metrics["segmentation_vs_exact_left_px"] == 0.0  # pixels_from=exact
    assert metrics["project_50_stereo_ms"] > 0
    assert metrics["n_train"] + metrics["n_test"] < 120 and metrics["n_test"] == 18  # 70/15/15


def test_search_table_collects_a_multirun(tmp_path):
    from vmtorch.models.attention_training import collect_search

    for i, (arch, seed, err) in enumerate([("[5]", 0, 4.0), ("[5]", 1, 6.0), ("[25,25]", 0, 1.0)]):
        job = tmp_path / str(i)
        (job / ".hydra").mkdir(parents=True)
        (job / ".hydra" / "overrides.yaml").write_text(f"- task.hidden={arch}\n- seed={seed}\n")
        (job / "metrics.json").write_text(json.dumps({"test_error_px": err}))
    rows = collect_search(tmp_path)
    assert [r["architecture"] for r in rows] == ["[25,25]", "[5]"]
    assert rows[1]["mean"] == pytest.approx(5.0) and rows[1]["std"] == pytest.approx(1.0)
    assert "| [25,25] | 1 |" in (tmp_path / "search_results.md").read_text()
    assert (tmp_path / "search_results.csv").read_text().count("\n") == 4


def test_projection_search_config_composes_as_a_multirun():
    cfg = _compose(["+experiment=projection_search", "data=x"])
    from omegaconf import OmegaConf

    raw = OmegaConf.load(CONFIGS / "experiment" / "projection_search.yaml")
    params = raw.hydra.sweeper.params
    assert len(str(params["task.hidden"]).split("],")) == 10 and params.seed == "range(0,10)"
    assert cfg.task.save_checkpoint is False and cfg.task.run._target_.endswith("train_projection")
    assert np.isclose(sum(cfg.task.splits), 1.0) and list(cfg.task.splits) == [0.7, 0.15, 0.15]


def test_projection_task_fine_tunes_from_a_checkpoint_on_few_samples(projection_folder):
    from vmtorch.models.training import train

    out = projection_folder
    common = [f"data={out / 'data'}", "task=projection", "task.trainer.max_epochs=5",
              "task.trainer.optimizer.max_iter=10", "task.hidden=[6]", "task.timing.repeats=5", "task.plot=false"]
    train(_compose([*common, f"ckpt_dir={out / 'a'}", f"out_dir={out / 'ra'}"]))
    start = load_projection(out / "a" / "projection.pt")
    metrics, objects = train(_compose([*common, f"ckpt_dir={out / 'b'}", f"out_dir={out / 'rb'}",
                                       f"task.init_from={out / 'a' / 'projection.pt'}", "task.n_train_max=20"]))
    assert metrics["n_train"] == 20
    dm = objects["datamodule"]
    idx = torch.as_tensor(dm.test_set.indices)
    with torch.no_grad():
        e0 = torch.linalg.vector_norm(start["left"](dm.data.X[idx]) - dm.data.Y[idx, :2], dim=1).mean()
    assert metrics["before_adaptation_test_error_left_px"] == pytest.approx(float(e0), rel=1e-5)
    tuned = load_projection(out / "b" / "projection.pt")
    torch.testing.assert_close(tuned["left"].c_mean, start["left"].c_mean)  # normalisation kept
    with pytest.raises(ValueError, match="n_train_max"):
        train(_compose([*common, f"ckpt_dir={out / 'c'}", f"out_dir={out / 'rc'}", "task.n_train_max=1000"]))
