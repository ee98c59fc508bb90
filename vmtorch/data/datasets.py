"""Torch datasets over babbling folders (written by ``scripts/babble.py``).

``BabblingDataset(folder, inputs=[...], targets=[...])`` loads a complete babbling folder (validating the
manifest against the shards: :func:`vmtorch.data.shards.load_arrays`) and serves ``(x, y)`` pairs, the
requested fields flattened and concatenated in the given order. ``BabblingDataModule`` adds seeded train /
val / test splits (thesis 5.2.1: 70 / 15 / 15).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Subset

from vmtorch.data.shards import load_arrays

__all__ = ["BabblingDataset", "BabblingDataModule", "split_indices"]


class BabblingDataset(Dataset):
    """Samples of a babbling folder as ``(x, y)`` tensors.

    Args:
        folder: a complete babbling folder (``manifest.json`` + shards).
        inputs, targets: field names (see the manifest's ``fields``); default: the data set's ``default_io``
            (e.g. gaze: ``xi -> dq``, Eq. 4.4-4.5).
        dataset: if given, the folder must hold this data set (e.g. ``"gaze"``).
        dtype: tensor dtype.
    Attributes:
        X: (N, D_in), Y: (N, D_out) tensors; ``input_columns`` / ``target_columns`` name every column
        (``field[i]``); ``units`` maps field -> unit; ``manifest`` is the parsed manifest.
    Raises:
        ManifestError / ShardError: missing, partial or inconsistent folder; KeyError: unknown field;
        ValueError: a requested field holds NaN (e.g. projection pixels of an unseen ball with
        ``require_visible=any``: select visible samples first).
    """

    def __init__(
        self,
        folder: str | Path,
        inputs: Sequence[str] | None = None,
        targets: Sequence[str] | None = None,
        dataset: str | None = None,
        dtype: torch.dtype = torch.float32,
    ):
        from vmtorch.data.shards import ManifestError, read_manifest

        manifest = read_manifest(folder)
        if dataset is not None and manifest["dataset"] != dataset:
            raise ManifestError(f"{folder} holds the {manifest['dataset']!r} data set, expected {dataset!r}")
        io = manifest.get("default_io", {})
        inputs = list(io.get("inputs", [])) if inputs is None else list(inputs)
        targets = list(io.get("targets", [])) if targets is None else list(targets)
        if not inputs or not targets:
            raise ValueError(f"{folder}: give inputs and targets (fields: {sorted(manifest['fields'])})")
        arrays, manifest = load_arrays(folder, names=sorted(set(inputs + targets)))
        self.folder = Path(folder)
        self.manifest = manifest
        self.inputs, self.targets = inputs, targets
        self.units = {k: manifest["fields"][k]["unit"] for k in inputs + targets}
        n = int(manifest["n_samples"])

        def stack(names: list[str]) -> tuple[torch.Tensor, list[str]]:
            cols, labels = [], []
            for k in names:
                a = arrays[k].reshape(n, -1)
                if np.isnan(a).any():
                    rows = np.nonzero(np.isnan(a).any(1))[0][:5].tolist()
                    raise ValueError(f"{folder}: field {k!r} has NaN in samples {rows}... (not visible?); filter first")
                cols.append(a)
                labels += [f"{k}[{i}]" for i in range(a.shape[1])]
            return torch.as_tensor(np.concatenate(cols, 1), dtype=dtype), labels

        self.X, self.input_columns = stack(inputs)  # (N, D_in)
        self.Y, self.target_columns = stack(targets)  # (N, D_out)

    def __len__(self) -> int:
        return self.X.shape[0]

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.X[i], self.Y[i]


def split_indices(n: int, fractions: Sequence[float], seed: int) -> list[np.ndarray]:
    """Seeded random partition of ``range(n)`` into len(fractions) parts (fractions sum to 1).

    Sizes are ``floor(f * n)`` with the remainder added to the first part, so every sample is used exactly once.
    """
    f = np.asarray(fractions, dtype=float)
    if f.ndim != 1 or len(f) < 1 or (f < 0).any() or not np.isclose(f.sum(), 1.0, atol=1e-6):
        raise ValueError(f"split fractions must be non-negative and sum to 1, got {list(fractions)}")
    sizes = np.floor(f * n).astype(int)
    sizes[0] += n - sizes.sum()
    perm = np.random.default_rng(int(seed)).permutation(n)
    return np.split(perm, np.cumsum(sizes)[:-1])


class BabblingDataModule(L.LightningDataModule):
    """Lightning data module with seeded train / val / test splits of a babbling folder.

    Args:
        folder, inputs, targets, dataset: as :class:`BabblingDataset`.
        splits: (train, val, test) fractions, summing to 1.
        split_seed: seed of the random partition (and of the training loader's shuffling).
        batch_size, num_workers: ``DataLoader`` settings.
    """

    def __init__(
        self,
        folder: str | Path,
        inputs: Sequence[str] | None = None,
        targets: Sequence[str] | None = None,
        dataset: str | None = None,
        splits: Sequence[float] = (0.7, 0.15, 0.15),
        split_seed: int = 0,
        batch_size: int = 256,
        num_workers: int = 0,
    ):
        super().__init__()
        if len(splits) != 3:
            raise ValueError(f"splits must be (train, val, test) fractions, got {list(splits)}")
        split_indices(10, splits, 0)  # validates the fractions now, not at setup()
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.folder = folder
        self.inputs = None if inputs is None else list(inputs)
        self.targets = None if targets is None else list(targets)
        self.dataset_name = dataset
        self.splits = tuple(float(s) for s in splits)
        self.split_seed = int(split_seed)
        self.batch_size = int(batch_size)
        self.num_workers = int(num_workers)
        self.data: BabblingDataset | None = None

    def setup(self, stage: str | None = None) -> None:
        if self.data is not None:
            return
        self.data = BabblingDataset(self.folder, self.inputs, self.targets, dataset=self.dataset_name)
        idx = split_indices(len(self.data), self.splits, self.split_seed)
        self.train_set, self.val_set, self.test_set = (Subset(self.data, i.tolist()) for i in idx)

    def _loader(self, ds: Subset, shuffle: bool) -> DataLoader:
        gen = torch.Generator().manual_seed(self.split_seed) if shuffle else None
        return DataLoader(ds, batch_size=self.batch_size, shuffle=shuffle, generator=gen, num_workers=self.num_workers)

    def train_dataloader(self) -> DataLoader:
        self.setup()
        return self._loader(self.train_set, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        self.setup()
        return self._loader(self.val_set, shuffle=False)

    def test_dataloader(self) -> DataLoader:
        self.setup()
        return self._loader(self.test_set, shuffle=False)
