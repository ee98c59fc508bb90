"""Generic evaluation dispatcher behind ``scripts/evaluate.py`` (like ``vmtorch.models.training.train``)."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from vmtorch.utils.runs import dispatch, run_output_dir

__all__ = ["evaluate", "output_dir"]


def output_dir(cfg: DictConfig) -> Path:
    """``cfg.out_dir`` if set, else the Hydra run dir, else ``outputs/evaluate``."""
    return run_output_dir(cfg, "evaluate")


def evaluate(cfg: DictConfig) -> tuple[dict, dict]:
    """Seed, run the suite function of ``cfg.suite.run`` and write ``metrics.json`` into :func:`output_dir`."""
    return dispatch(cfg, "suite")
