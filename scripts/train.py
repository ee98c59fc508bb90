"""Train any learning task of the project: ``python scripts/train.py task=<name> data=<file> [overrides]``.

``configs/train.yaml`` composes ``configs/task/<name>.yaml``, whose ``run`` names the task function
(``vmtorch.models.training.fit_gmm`` for ``task=gmm``); it returns ``(metrics, objects)`` and writes its
checkpoint; ``metrics.json`` and plots go to the Hydra run dir.
"""

import hydra
from omegaconf import DictConfig

from vmtorch.models.training import train


@hydra.main(config_path="../configs", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    train(cfg)


if __name__ == "__main__":
    main()
