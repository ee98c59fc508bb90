"""Grasp + lift + fixation feasibility over the reach workspace: ``python scripts/reach_feasibility.py [n=5]``.

Config ``configs/reach_feasibility.yaml``; ``metrics.json`` (fraction feasible per lift and height) goes to the Hydra
run dir (or ``out_dir``). Why the suite's box is 15 x 15 x 7.5 cm: docs/reach.md.
"""

import hydra
import torch
from omegaconf import DictConfig

from vmtorch.experiments.reach_eval import workspace_feasibility
from vmtorch.utils import write_metrics
from vmtorch.utils.runs import run_output_dir
from vmtorch.utils.seeding import seed_everything


@hydra.main(config_path="../configs", config_name="reach_feasibility", version_base="1.3")
def main(cfg: DictConfig) -> None:
    seed_everything(int(cfg.seed))
    torch.set_num_threads(int(cfg.threads))
    metrics, _ = workspace_feasibility(cfg)
    for k, v in metrics.items():
        print(f"{k}: {v}")
    write_metrics(run_output_dir(cfg, "reach_feasibility"), metrics)


if __name__ == "__main__":
    main()
