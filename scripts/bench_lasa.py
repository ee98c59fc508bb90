"""LASA benchmark: SEDS vs unconstrained GMR on the LASA handwriting shapes (issue 3).

    python scripts/bench_lasa.py shapes=all
    python scripts/bench_lasa.py 'shapes=[Sshape,Angle]' n_components=6 objective=likelihood seed=0

Writes results.json, results.md, lasa_grid_seds.png, lasa_grid_gmr.png, seds_objective_curves.png,
reproductions.npz and metrics.json into the Hydra run dir. The work is done by
:func:`vmtorch.experiments.lasa_bench.run_lasa_bench`.
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from vmtorch.experiments.lasa_bench import run_lasa_bench


@hydra.main(config_path="../configs", config_name="bench_lasa", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out_dir = HydraConfig.get().runtime.output_dir
    metrics, objects = run_lasa_bench(cfg, out_dir=out_dir)
    print(objects["out_dir"] / "results.md")
    print((objects["out_dir"] / "results.md").read_text())


if __name__ == "__main__":
    main()
