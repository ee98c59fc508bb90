"""BabblingDataset / BabblingDataModule over a small peripersonal folder: values, columns, seeded splits, errors."""

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from vmtorch.data.datasets import BabblingDataModule, BabblingDataset, split_indices
from vmtorch.data.runner import babble
from vmtorch.data.shards import ManifestError, load_arrays


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("pp")
    cfg = {"dataset": {"name": "peripersonal"}, "n_samples": 50, "seed": 0, "shard_size": 20, "out_dir": str(out),
           "progress": False}  # fmt: skip
    babble(cfg)
    return out


def test_dataset_serves_the_shard_arrays(folder):
    ds = BabblingDataset(folder)  # default io of peripersonal: q_arm -> palm
    arrays, _ = load_arrays(folder)
    assert len(ds) == 50 and ds.X.shape == (50, 7) and ds.Y.shape == (50, 3)
    np.testing.assert_array_equal(ds.X.numpy(), arrays["q_arm"])
    x, y = ds[7]
    np.testing.assert_array_equal(y.numpy(), arrays["palm"][7])
    assert ds.input_columns[0] == "q_arm[0]" and ds.target_columns == ["palm[0]", "palm[1]", "palm[2]"]
    assert ds.units == {"q_arm": "rad", "palm": "m"}
    both = BabblingDataset(folder, inputs=["q_torso", "q_arm"], targets=["palm"], dataset="peripersonal")
    assert both.X.shape == (50, 10)
    np.testing.assert_array_equal(both.X[:, 3:].numpy(), arrays["q_arm"])


def test_dataset_errors(folder, tmp_path):
    with pytest.raises(ManifestError, match="holds the 'peripersonal' data set, expected 'gaze'"):
        BabblingDataset(folder, dataset="gaze")
    with pytest.raises(KeyError, match="unknown fields"):
        BabblingDataset(folder, inputs=["q_head"], targets=["palm"])
    with pytest.raises(ManifestError, match="babbling folder not found"):
        BabblingDataset(tmp_path / "nothing")


def test_split_indices_partition_and_seed():
    parts = split_indices(50, [0.7, 0.15, 0.15], seed=0)
    assert [len(p) for p in parts] == [36, 7, 7]
    assert np.array_equal(np.sort(np.concatenate(parts)), np.arange(50))
    again = split_indices(50, [0.7, 0.15, 0.15], seed=0)
    assert all(np.array_equal(a, b) for a, b in zip(parts, again))
    assert not np.array_equal(split_indices(50, [0.7, 0.15, 0.15], seed=1)[0], parts[0])
    with pytest.raises(ValueError, match="sum to 1"):
        split_indices(50, [0.7, 0.2, 0.2], seed=0)


def test_datamodule_from_the_dataset_config(folder):
    cfg = OmegaConf.load(Path(__file__).resolve().parents[1] / "configs/dataset/peripersonal.yaml").datamodule
    dm = instantiate(cfg, folder=str(folder), batch_size=8)
    assert isinstance(dm, BabblingDataModule)
    dm.setup()
    sizes = (len(dm.train_set), len(dm.val_set), len(dm.test_set))
    assert sizes == (36, 7, 7)
    ids = [set(s.indices) for s in (dm.train_set, dm.val_set, dm.test_set)]
    assert not (ids[0] & ids[1]) and not (ids[0] & ids[2]) and not (ids[1] & ids[2])
    xb, yb = next(iter(dm.train_dataloader()))
    assert xb.shape == (8, 7) and yb.shape == (8, 3) and xb.dtype == torch.float32
    dm2 = BabblingDataModule(folder, splits=(0.7, 0.15, 0.15), split_seed=0, batch_size=8)
    dm2.setup()
    assert dm2.val_set.indices == dm.val_set.indices  # seeded
    with pytest.raises(ValueError, match="sum to 1"):
        BabblingDataModule(folder, splits=(0.5, 0.1, 0.1))
