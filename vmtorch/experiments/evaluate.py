"""Generic evaluation dispatcher behind ``scripts/evaluate.py`` (like ``vmtorch.models.training.train``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from omegaconf import DictConfig

from vmtorch.utils.runs import dispatch, run_output_dir

__all__ = ["evaluate", "output_dir", "trial_suite_setup", "suite_robot"]


def output_dir(cfg: DictConfig) -> Path:
    """``cfg.out_dir`` if set, else the Hydra run dir, else ``outputs/evaluate``."""
    return run_output_dir(cfg, "evaluate")


def trial_suite_setup(cfg: DictConfig) -> tuple[Path, int]:
    """The output folder (created) and the number of trials ``cfg.suite.n_trials`` of a trial suite (reach, joint,
    obstacle); raises ValueError for fewer than one trial."""
    n = int(cfg.suite.n_trials)
    if n < 1:
        raise ValueError(f"suite.n_trials must be >= 1, got {n}")
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    return out, n


def suite_robot(suite: Mapping[str, Any], **kwargs: Any):
    """A fresh :class:`~vmtorch.sim.robot.ICub` built from the suite's ``robot`` config
    (:func:`vmtorch.sim.robot.robot_from_config`: a name in ``configs/robot/``, default ``icub``, or a YAML path;
    ``kwargs`` override its keys, e.g. ``intrinsics``); the suite key ``left_arm: true`` adds the mirrored left arm
    (a controller with a second arm)."""
    from vmtorch.sim.robot import robot_from_config

    return robot_from_config(suite.get("robot") or "icub", left_arm=suite.get("left_arm"), **kwargs)


def evaluate(cfg: DictConfig) -> tuple[dict, dict]:
    """Seed, run the suite function of ``cfg.suite.run`` and write ``metrics.json`` into :func:`output_dir`."""
    return dispatch(cfg, "suite")
