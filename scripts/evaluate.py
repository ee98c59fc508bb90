"""Evaluate a trained model: ``python scripts/evaluate.py suite=<name> ckpt=<file> [overrides]``.

``configs/evaluate.yaml`` composes ``configs/suite/<name>.yaml``, whose ``run`` names the suite function
(``vmtorch.experiments.gaze_eval.evaluate_gaze`` for ``suite=gaze``); it returns ``(metrics, objects)``;
``metrics.json`` and plots go to the Hydra run dir (or ``out_dir``).
"""

import hydra
from omegaconf import DictConfig

from vmtorch.experiments.evaluate import evaluate


@hydra.main(config_path="../configs", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    evaluate(cfg)


if __name__ == "__main__":
    main()
