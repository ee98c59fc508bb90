"""Self-describing checkpoints (see shared/STYLE.md, "Checkpoints").

A checkpoint is a plain dict saved with ``torch.save``::

    {"format": "vmtorch-checkpoint", "kind": "seds", "version": 1,
     "config": {...plain dict...}, "state_dict": {...tensors...}, "extra": {...}}

It loads with ``torch.load(path, weights_only=True)``: only tensors and plain
Python containers/scalars/strings are stored, never pickled objects.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import torch

from vmtorch.utils.config import plain

FORMAT = "vmtorch-checkpoint"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, of the wrong kind, or of an unsupported version."""


def save_checkpoint(
    path: str | Path,
    kind: str,
    state_dict: Mapping[str, torch.Tensor],
    config: Mapping[str, Any] | None = None,
    version: int = 1,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a self-describing checkpoint; returns the path written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "kind": str(kind),
        "version": int(version),
        "config": plain(config or {}),
        "state_dict": {k: v.detach().cpu() for k, v in state_dict.items()},
        "extra": plain(extra or {}),
    }
    torch.save(payload, path)
    return path


def load_checkpoint(
    path: str | Path,
    kind: str | None = None,
    version: int | None = None,
    map_location: str | torch.device = "cpu",
) -> dict:
    """Load a checkpoint written by :func:`save_checkpoint` and check what it is.

    Raises:
        CheckpointError: the file is missing, not a vmtorch checkpoint, or its
            ``kind``/``version`` differ from the expected ones.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    payload = torch.load(path, map_location=map_location, weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a vmtorch checkpoint (missing format={FORMAT!r})")
    if kind is not None and payload["kind"] != kind:
        raise CheckpointError(f"{path} holds a {payload['kind']!r} checkpoint, expected {kind!r}")
    if version is not None and payload["version"] != version:
        raise CheckpointError(
            f"{path} is {payload['kind']!r} format version {payload['version']}, expected version {version}"
        )
    return payload
