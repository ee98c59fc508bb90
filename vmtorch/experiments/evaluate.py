"""Generic evaluation dispatcher behind ``scripts/evaluate.py`` (like ``vmtorch.models.training.train``)."""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig

from vmtorch.utils import seed_everything, write_metrics

__all__ = ["evaluate", "output_dir"]


def output_dir(cfg: DictConfig) -> Path:
    """``cfg.out_dir`` if set, else the Hydra run dir, else ``outputs/evaluate``."""
    if cfg.get("out_dir"):
        return Path(cfg.out_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # not inside a Hydra app (a test composing the config itself)
        return Path("outputs") / "evaluate"


def evaluate(cfg: DictConfig) -> tuple[dict, dict]:
    """Seed, run the suite function of ``cfg.suite.run`` and write ``metrics.json`` into :func:`output_dir`."""
    import hydra

    seed_everything(int(cfg.seed))
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    metrics, objects = hydra.utils.instantiate(cfg.suite.run)(cfg)
    write_metrics(output_dir(cfg), metrics)
    return metrics, objects
