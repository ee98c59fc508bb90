"""A short tour of the chapter-4 experiments for ``make demo`` (the lead's demo calls :func:`demo_chapter4`).

Runs, each from the shipped checkpoints and with its own config (``configs/<name>.yaml``) and a few overrides
that keep it short: the double-step saccade adaptation (``n_trials`` trials in a small region instead of 1,000 over
the workspace), the virtual lesion
of the arm-hand coupling (kinematic grip profiles only) and the TMS-like efference-copy prediction. Writes each
experiment's plots and ``metrics.json`` into ``<out_dir>/<name>/`` and returns their metrics.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from vmtorch.utils.paths import CONFIGS

__all__ = ["demo_chapter4"]


def demo_chapter4(out_dir="outputs/demo_chapter4", n_trials: int = 60) -> dict[str, dict[str, Any]]:
    """Saccade adaptation (``n_trials`` in a 4 cm region of the workspace, where the map adapts within tens of
    saccades; the full experiment needs hundreds over the whole workspace), lesion (kinematic), TMS prediction;
    returns ``{name: metrics}``."""
    from hydra import compose, initialize_config_dir

    from vmtorch.experiments.lesion import run_lesion
    from vmtorch.experiments.prediction import run_prediction
    from vmtorch.experiments.saccade_adaptation import run_saccade_adaptation
    from vmtorch.utils import write_metrics

    out = Path(out_dir)
    local = ["targets.size=[0.04,0.04,0.04]", "start.pitch_deg=[-26,-24]", "start.yaw_deg=[-6,-4]",
             "start.vergence_deg=[11,12]"]
    runs = (("saccade_adaptation", run_saccade_adaptation, [f"n_trials={int(n_trials)}", "progress=false", *local]),
            ("lesion", run_lesion, ["grasp.n_trials=0"]),
            ("tms_prediction", run_prediction, []))
    results = {}
    for name, fn, overrides in runs:
        with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
            cfg = compose(config_name=name, overrides=[f"out_dir={(out / name).resolve()}", *overrides])
        metrics, _ = fn(cfg)
        write_metrics(out / name, metrics)
        results[name] = metrics
    return results
