"""Virtual lesion of the arm-hand coupling (thesis 4.4.2): ``python scripts/lesion.py [grasp.n_trials=0]``.

Config ``configs/lesion.yaml``; the experiment is ``vmtorch.experiments.lesion``; ``metrics.json`` and
``grip_aperture.png`` go to the Hydra run dir (or ``out_dir``).
"""

import hydra
import torch
from omegaconf import DictConfig

from vmtorch.experiments.lesion import run_lesion
from vmtorch.utils import write_metrics
from vmtorch.utils.runs import run_output_dir
from vmtorch.utils.seeding import seed_everything


@hydra.main(config_path="../configs", config_name="lesion", version_base="1.3")
def main(cfg: DictConfig) -> None:
    seed_everything(int(cfg.seed))
    torch.set_num_threads(int(cfg.threads))
    metrics, _ = run_lesion(cfg)
    write_metrics(run_output_dir(cfg, "lesion"), metrics)


if __name__ == "__main__":
    main()
