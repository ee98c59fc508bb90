"""scripts/train.py task=gmm: train -> checkpoint -> load -> same log-likelihood; data loading errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from vmtorch.models.gmm import GaussianMixture
from vmtorch.models.training import load_array, train
from vmtorch.utils import CheckpointError, load_checkpoint

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _restore_threads():
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def _blobs(n: int = 240, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.normal([0.0, 0.0], 0.3, (n // 2, 2)), rng.normal([3.0, 1.0], [0.2, 0.5], (n // 2, 2))])


def test_train_checkpoint_round_trip(tmp_path):
    X = _blobs()
    np.save(tmp_path / "pts.npy", X)
    run_dir, ckpt_dir = tmp_path / "run", tmp_path / "ckpt"
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "task=gmm", f"data={tmp_path / 'pts.npy'}",
           "task.n_components=2", "task.n_init=2", f"ckpt_dir={ckpt_dir}", f"hydra.run.dir={run_dir}", "threads=1"]
    res = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["n_components"] == 2 and metrics["n_samples"] == len(X) and metrics["n_features"] == 2
    assert (run_dir / "gmm_fit.png").stat().st_size > 0
    ckpt = ckpt_dir / "gmm.pt"
    payload = torch.load(ckpt, weights_only=True)  # self-describing, no pickled objects
    assert payload["kind"] == "gmm" and payload["config"]["run"]["task"]["n_components"] == 2
    gm = GaussianMixture.from_checkpoint(ckpt)
    with torch.no_grad():
        ll = float(gm.log_prob(torch.as_tensor(X)).mean())
    assert ll == pytest.approx(metrics["log_likelihood"], abs=1e-10)
    # the two blobs were found
    mu = gm.means.detach().numpy()
    assert np.abs(np.sort(mu[:, 0]) - [0.0, 3.0]).max() < 0.15
    with pytest.raises(CheckpointError, match="expected 'seds'"):
        load_checkpoint(ckpt, kind="seds")


def _compose(overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(config_name="train", overrides=overrides)


def test_train_selects_k_by_bic_from_csv_columns(tmp_path):
    X = _blobs(300, seed=1)
    extra = np.random.default_rng(2).normal(size=(len(X), 1))  # a column that must be left out
    np.savetxt(tmp_path / "pts.csv", np.hstack([extra, X]), delimiter=",", header="noise,x,y", comments="")
    cfg = _compose([f"data={tmp_path / 'pts.csv'}", "task.columns=[x,y]", "task.select.criterion=bic",
                    "task.select.k_range=[1,2,3,4]", f"ckpt_dir={tmp_path}", f"out_dir={tmp_path / 'out'}",
                    "task.plot=false", "task.n_init=1", "threads=1"])
    metrics, objects = train(cfg)
    assert metrics["n_components"] == 2 and metrics["n_features"] == 2
    assert [r["k"] for r in objects["selection"]] == [1, 2, 3, 4]
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["n_components"] == 2
    assert GaussianMixture.from_checkpoint(tmp_path / "gmm.pt").n_components == 2


def test_load_array_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        load_array(tmp_path / "missing.npy")
    np.savez(tmp_path / "two.npz", a=np.zeros((3, 2)), b=np.ones((3, 2)))
    with pytest.raises(ValueError, match="set the key"):
        load_array(tmp_path / "two.npz")
    assert load_array(tmp_path / "two.npz", key="b").sum() == 6
    with pytest.raises(ValueError, match="no array 'c'"):
        load_array(tmp_path / "two.npz", key="c")
    bad = np.ones((4, 2))
    bad[2, 1] = np.nan
    np.savetxt(tmp_path / "bad.csv", bad, delimiter=",")
    with pytest.raises(ValueError, match="NaN/inf"):
        load_array(tmp_path / "bad.csv")
    np.save(tmp_path / "cube.npy", np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="2-D"):
        load_array(tmp_path / "cube.npy")
    with pytest.raises(ValueError, match="unsupported"):
        (tmp_path / "x.json").write_text("[]")
        load_array(tmp_path / "x.json")
    with pytest.raises(ValueError, match="out of range"):
        load_array(tmp_path / "two.npz", key="a", columns=[5])
