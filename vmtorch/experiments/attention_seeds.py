"""Peripersonal attention recall over Gibbs sampler seeds, for several attention checkpoints on the same frames.

``python scripts/evaluate.py suite=attention_seeds`` (``configs/suite/attention_seeds.yaml``).

One peripersonal histogram pass per frame and seed (no timing), scored like the suite ``attention``
(:func:`vmtorch.experiments.attention_eval._frame_hits`). A different landscape redraws all windows, so a single run
differs by a few hundredths between networks even when their landscapes are nearly equal; the mean over seeds
compares them. Keys per checkpoint label: ``recall_rate_{target,obstacle}_mean_<label>``,
``recall_rate_obstacle_std_<label>`` (over seeds), ``..._min_`` / ``..._max_``, ``false_positive_rate_mean_<label>``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig

from vmtorch.utils.config import to_container

__all__ = ["evaluate_attention_seeds"]


def evaluate_attention_seeds(cfg: DictConfig) -> tuple[dict, dict]:
    import cv2
    from tqdm.auto import tqdm

    from vmtorch.experiments.attention_eval import _frame_hits, _like, build_detectors, get_frames
    from vmtorch.models.attention import load_attention
    from vmtorch.models.projection import load_projection
    from vmtorch.vision.attention_tracker import AttentionPipeline

    s = to_container(cfg.suite)
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    ckpts: dict[str, Any] = dict(s.get("checkpoints") or {})
    if not ckpts:
        raise ValueError("suite.checkpoints must map labels to attention checkpoints, e.g. "
                         "{shipped: checkpoints/attention.pt}")
    bad = [k for k in ckpts if not str(k).replace("_", "").isalnum() or str(k) != str(k).lower()]
    if bad:
        raise ValueError(f"checkpoint labels become metric keys: use snake_case, got {bad}")
    n_seeds = int(s["n_seeds"])
    if n_seeds < 1:
        raise ValueError(f"n_seeds must be >= 1, got {n_seeds}")
    frames = get_frames(s, int(cfg.seed), bool(s.get("progress", True)))
    n = len(frames["rgb"]) if s.get("max_frames") is None else min(len(frames["rgb"]), int(s["max_frames"]))
    hist, _ = build_detectors(frames, s["detectors"], int(s.get("template_frame", 0)))
    like, roles = _like(frames, s), [str(r) for r in frames["roles"]]
    tol, min_area = float(s["tol_px"]["histogram"]), float(s["min_area_px"])
    proj = load_projection(s["projection_ckpt"])
    metrics: dict[str, Any] = {"n_frames": n, "n_seeds": n_seeds}
    for label, path in ckpts.items():
        att = load_attention(path)
        rates = []  # (seed, [target, obstacle, distractor])
        for k in tqdm(range(n_seeds), desc=f"seeds {label}", disable=not s.get("progress", True)):
            pipe = AttentionPipeline(att, proj, hist, None, s["attention"], seed=int(cfg.seed) + k)
            h = {r: [0, 0] for r in ("target", "obstacle", "distractor")}
            for i in range(n):
                r = pipe.run(frames["rgb"][i], frames["q_proj"][i], "peripersonal", "histogram")
                for key, (a, b) in _frame_hits(frames, i, r, roles, like, tol, 1, min_area).items():
                    h[key][0] += a
                    h[key][1] += b
            rates.append([h[key][0] / max(1, h[key][1]) for key in ("target", "obstacle", "distractor")])
        rates = np.asarray(rates)
        metrics.update({
            f"recall_rate_target_mean_{label}": float(rates[:, 0].mean()),
            f"recall_rate_obstacle_mean_{label}": float(rates[:, 1].mean()),
            f"recall_rate_obstacle_std_{label}": float(rates[:, 1].std()),
            f"recall_rate_obstacle_min_{label}": float(rates[:, 1].min()),
            f"recall_rate_obstacle_max_{label}": float(rates[:, 1].max()),
            f"false_positive_rate_mean_{label}": float(rates[:, 2].mean()),
        })  # fmt: skip
    return metrics, {}
