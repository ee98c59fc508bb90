"""Attention timing experiment (thesis 5.4, Tables 5.1-5.4): ``python scripts/attention_timing.py [overrides]``.

Records CDS reach trials once (``suite.frames``, default ``data/attention/reach_frames.npz``), then times both
detectors x {full image, peripersonal, motor plans} per stage over the frames and measures recall / false positives.
Writes ``metrics.json``, ``attention_tables.md`` and ``fig_5_2.png``, ``fig_5_5.png``, ``fig_5_6.png`` into the
Hydra run dir (or ``out_dir``). Same as ``python scripts/evaluate.py suite=attention``.
"""

import hydra
from omegaconf import DictConfig

from vmtorch.utils.runs import dispatch


@hydra.main(config_path="../configs", config_name="attention_timing", version_base="1.3")
def main(cfg: DictConfig) -> None:
    metrics, objects = dispatch(cfg, "suite")
    print(objects["tables"])


if __name__ == "__main__":
    main()
