"""Double-step saccade adaptation (thesis 4.4.3): ``python scripts/saccade_adaptation.py [step.mode=percent ...]``.

Config ``configs/saccade_adaptation.yaml``; the experiment is ``vmtorch.experiments.saccade_adaptation``;
``metrics.json``, ``trials.csv`` and the plots go to the Hydra run dir (or ``out_dir``).
"""

import hydra
import torch
from omegaconf import DictConfig

from vmtorch.experiments.saccade_adaptation import run_saccade_adaptation
from vmtorch.utils import write_metrics
from vmtorch.utils.runs import run_output_dir
from vmtorch.utils.seeding import seed_everything


@hydra.main(config_path="../configs", config_name="saccade_adaptation", version_base="1.3")
def main(cfg: DictConfig) -> None:
    seed_everything(int(cfg.seed))
    torch.set_num_threads(int(cfg.threads))
    metrics, _ = run_saccade_adaptation(cfg)
    write_metrics(run_output_dir(cfg, "saccade_adaptation"), metrics)


if __name__ == "__main__":
    main()
