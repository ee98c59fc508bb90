"""Main job (``make demo``): the simulated iCub world end to end (``vmtorch.experiments.demo.run_demo``).

    python scripts/demo.py hydra.run.dir=outputs/demo
    python scripts/demo.py stereo_eval.n_placements=100 vision=full_image
"""

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from vmtorch.experiments.demo import run_demo


@hydra.main(config_path="../configs", config_name="demo", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out_dir = HydraConfig.get().runtime.output_dir
    metrics, _ = run_demo(cfg, out_dir)
    keys = ("triangulation_error_m_median", "triangulation_error_m_p90", "stereo_vision_ms_median", "detection_rate")
    print(f"report written to {out_dir}: " + ", ".join(f"{k}={metrics[k]:.4g}" for k in keys if k in metrics))


if __name__ == "__main__":
    main()
