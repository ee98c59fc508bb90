"""Config values as plain Python objects."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf


def to_container(x: Any) -> Any:
    """A resolved plain dict/list for an OmegaConf container; any other value is returned unchanged."""
    if isinstance(x, (DictConfig, ListConfig)):
        return OmegaConf.to_container(x, resolve=True)
    return x


def plain(obj: Any) -> Any:
    """JSON-able plain Python version of a config / numpy value: OmegaConf containers resolved, mappings with string
    keys, tuples as lists, arrays as (nested) lists, numpy scalars as Python scalars; anything else (torch tensors
    included) unchanged. Data fingerprints are hashes of its JSON, so its output must stay stable."""
    if isinstance(obj, (DictConfig, ListConfig)):
        return to_container(obj)
    if isinstance(obj, Mapping):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
