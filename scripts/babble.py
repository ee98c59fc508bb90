"""Babbling data sets for the learned maps (thesis 4.3.2, 5.2.1, 5.2.2).

    python scripts/babble.py dataset=gaze n_samples=200 seed=0 out_dir=/tmp/b_gaze workers=1
    python scripts/babble.py dataset=projection dataset.pixels_from=exact n_samples=5000 workers=2
    python scripts/babble.py dataset=attention n_samples=200 out_dir=/tmp/b_att   # re-run to resume

Datasets: gaze, gaze_arm, projection, peripersonal, attention (``configs/dataset/``). Writes shards and
``manifest.json`` into ``out_dir``, and ``metrics.json`` (counts, rejections by reason, samples_per_s_rate) and a
quick-look figure ``babbling_<dataset>.png`` into the Hydra run dir. The work is done by
:func:`vmtorch.data.runner.babble`.
"""

from __future__ import annotations

import json

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from pathlib import Path

from vmtorch.data.plots import plot_babbling
from vmtorch.data.runner import babble
from vmtorch.utils import write_metrics


@hydra.main(config_path="../configs", config_name="babble", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    metrics, objects = babble(cfg)
    write_metrics(run_dir, metrics)
    if cfg.plot and metrics["complete"]:
        plot_babbling(objects["out_dir"], run_dir / f"babbling_{cfg.dataset.name}.png")
    print(json.dumps({"out_dir": str(objects["out_dir"]), **metrics}, indent=2))


if __name__ == "__main__":
    main()
