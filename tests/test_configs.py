"""Every config composes (STYLE.md: "a test walks configs/").

Primary configs are the YAML files at the top of ``configs/``. For every config group
that a primary config selects in its defaults list, each option of that group is
composed too, so a broken scene/dataset/task file fails here and not in a user's run.
Objects with ``_target_`` are checked to point at importable callables.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, ListConfig, OmegaConf

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PRIMARIES = sorted(p.stem for p in CONFIGS.glob("*.yaml"))


def _group_options() -> list[tuple[str, str, str]]:
    cases = []
    for primary in PRIMARIES:
        raw = OmegaConf.load(CONFIGS / f"{primary}.yaml")
        for entry in raw.get("defaults", []) or []:
            if isinstance(entry, (dict, DictConfig)):
                for group in entry:
                    group = str(group).split("@")[0].lstrip("/")
                    if group.startswith("override ") or group == "hydra":
                        continue
                    for opt in sorted((CONFIGS / group).glob("*.yaml")):
                        cases.append((primary, group, opt.stem))
    return cases


def _check_targets(node) -> None:
    if isinstance(node, (DictConfig, dict)):
        for key, value in node.items():
            if key == "_target_":
                module, _, name = str(value).rpartition(".")
                obj = importlib.import_module(module)
                assert callable(getattr(obj, name)), f"{value} is not callable"
            else:
                _check_targets(value)
    elif isinstance(node, (ListConfig, list)):
        for value in node:
            _check_targets(value)


def test_there_are_primary_configs():
    assert PRIMARIES, "configs/ has no primary config"


@pytest.mark.parametrize("primary", PRIMARIES)
def test_primary_config_composes(primary):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name=primary)
    _check_targets(OmegaConf.to_container(cfg, resolve=False))


@pytest.mark.parametrize("primary,group,option", _group_options())
def test_group_option_composes(primary, group, option):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name=primary, overrides=[f"{group}={option}"])
    _check_targets(OmegaConf.to_container(cfg, resolve=False))


@pytest.mark.parametrize("suite", ["reach", "reach_joint", "obstacle"])
def test_trial_suites_refuse_zero_trials_before_writing(suite, tmp_path):
    """suite.n_trials < 1 is a clear error of the shared trial_suite_setup, raised before the output folder exists."""
    from vmtorch.experiments.evaluate import evaluate

    out = tmp_path / "run"
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name="evaluate", overrides=[f"suite={suite}", "suite.n_trials=0", f"out_dir={out}"])
    with pytest.raises(ValueError, match="n_trials must be >= 1"):
        evaluate(cfg)
    assert not out.exists()
