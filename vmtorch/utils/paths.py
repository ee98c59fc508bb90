"""Paths of the source checkout that the experiment modules read their configs and checkpoints from."""

from __future__ import annotations

from pathlib import Path

__all__ = ["REPO_ROOT", "CONFIGS"]

REPO_ROOT = Path(__file__).resolve().parents[2]
"""The repository root (the folder holding ``configs/``, ``checkpoints/`` and ``data/``)."""

CONFIGS = REPO_ROOT / "configs"
"""The Hydra config folder (``configs/``)."""
