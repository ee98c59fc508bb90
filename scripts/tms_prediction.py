"""The model's testable prediction (thesis 4.4.4): ``python scripts/tms_prediction.py [pulse.onset_s=...]``.

Config ``configs/tms_prediction.yaml``; the experiment is ``vmtorch.experiments.prediction``; ``metrics.json`` and
``tms_prediction.png`` go to the Hydra run dir (or ``out_dir``).
"""

import hydra
import torch
from omegaconf import DictConfig

from vmtorch.experiments.prediction import run_prediction
from vmtorch.utils import write_metrics
from vmtorch.utils.runs import run_output_dir
from vmtorch.utils.seeding import seed_everything


@hydra.main(config_path="../configs", config_name="tms_prediction", version_base="1.3")
def main(cfg: DictConfig) -> None:
    seed_everything(int(cfg.seed))
    torch.set_num_threads(int(cfg.threads))
    metrics, _ = run_prediction(cfg)
    write_metrics(run_output_dir(cfg, "tms_prediction"), metrics)


if __name__ == "__main__":
    main()
