"""Generate human-like demonstrations on the simulated iCub: ``python scripts/demos.py [n_demos=..] [seed=..]``.

Writes ``demos.npz``, ``demos.csv`` and ``manifest.json`` into ``out_dir`` (``configs/demos.yaml``) and
``metrics.json`` into the Hydra run dir (``vmtorch.data.demos.run_demos``).
"""

import hydra
from omegaconf import DictConfig

from vmtorch.data.demos import run_demos


@hydra.main(config_path="../configs", config_name="demos", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_demos(cfg)


if __name__ == "__main__":
    main()
