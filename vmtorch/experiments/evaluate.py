"""Generic evaluation dispatcher behind ``scripts/evaluate.py`` (like ``vmtorch.models.training.train``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from omegaconf import DictConfig, OmegaConf

from vmtorch.utils.runs import dispatch, run_output_dir

__all__ = ["evaluate", "output_dir", "trial_suite_setup", "suite_robot"]

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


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
    """A fresh :class:`~vmtorch.sim.robot.ICub` built from the suite's ``robot`` config: a name in
    ``configs/robot/`` (default ``icub``) or a path to a YAML file, instantiated like ``configs/robot/icub.yaml``
    (``kwargs`` override its keys, e.g. ``intrinsics``). So the robot's physics (forces, speeds, hand friction) is
    set in the config the suites run with, not by the constructor's defaults."""
    from hydra.utils import instantiate

    name = str(suite.get("robot") or "icub")
    path = Path(name) if name.endswith((".yaml", ".yml")) else CONFIGS / "robot" / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"robot config {name!r}: no file {path} (a name in {CONFIGS / 'robot'} or a .yaml path)")
    cfg = OmegaConf.load(path)
    if cfg.get("_target_") != "vmtorch.sim.robot.ICub":
        raise ValueError(f"robot config {path} must have _target_: vmtorch.sim.robot.ICub, got {cfg.get('_target_')!r}")
    return instantiate(cfg, **kwargs)


def evaluate(cfg: DictConfig) -> tuple[dict, dict]:
    """Seed, run the suite function of ``cfg.suite.run`` and write ``metrics.json`` into :func:`output_dir`."""
    return dispatch(cfg, "suite")
