"""The one dispatcher behind ``scripts/train.py`` and ``scripts/evaluate.py``.

A config group (``task`` or ``suite``) holds ``run: {_target_: <plain function>, _partial_: true}``; the
function takes the whole config and returns ``(metrics, objects)``.
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig

from vmtorch.utils.metrics import write_metrics
from vmtorch.utils.seeding import seed_everything


def run_output_dir(cfg: DictConfig, fallback: str) -> Path:
    """``cfg.out_dir`` if set, else the Hydra run dir, else ``outputs/<fallback>`` (outside a Hydra app)."""
    if cfg.get("out_dir"):
        return Path(cfg.out_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # not inside a Hydra app (e.g. a test composing the config itself)
        return Path("outputs") / fallback


def dispatch(cfg: DictConfig, group: str) -> tuple[dict, dict]:
    """Seed, set the torch threads, run ``cfg[group].run`` and write ``metrics.json`` into the run folder."""
    import hydra

    seed_everything(int(cfg.seed))
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    metrics, objects = hydra.utils.instantiate(cfg[group].run)(cfg)
    write_metrics(run_output_dir(cfg, "train" if group == "task" else "evaluate"), metrics)
    return metrics, objects
