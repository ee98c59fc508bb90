"""Config values as plain Python objects."""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf


def to_container(x: Any) -> Any:
    """A resolved plain dict/list for an OmegaConf container; any other value is returned unchanged."""
    if isinstance(x, (DictConfig, ListConfig)):
        return OmegaConf.to_container(x, resolve=True)
    return x
