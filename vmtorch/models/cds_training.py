"""Learning the five CDS blocks from demonstrations (thesis 3.2.2, 3.3.1); task ``cds`` of ``scripts/train.py``.

    python scripts/demos.py                       # writes data/demos/{demos.npz, demos.csv, manifest.json}
    python scripts/train.py task=cds              # trains all five blocks -> checkpoints/cds.pt

* eye, arm, hand DS: SEDS (:func:`vmtorch.models.seds.fit_seds`) on ``(xi, xi_dot)`` of every demonstration;
* eye-arm coupling: EM on ``[Psi_e(xi_e), xi_a]``; arm-hand coupling: EM on ``[Psi_a(xi_a), xi_h]``.

Reproduction (:func:`reproduction_errors`): the kinematic CDS rollout from each demonstration's first state,
for as many 25 Hz steps as the demonstration has, compared point to point with it: RMSE and the average absolute
point-to-point difference (the thesis' measure for the comparison of the eye-arm coupling functions,
:func:`compare_couplings`). :func:`select_models` is the grid search with k-fold cross-validation on the
reproduction RMSE (3.3.1).
"""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from vmtorch.data.demos import Demo, load_demos
from vmtorch.models.cds import CDS, coupling, save_cds
from vmtorch.models.gmm import GaussianMixture
from vmtorch.models.seds import fit_seds, stability_certificate

__all__ = ["fit_cds", "fit_coupling", "reproduction_errors", "compare_couplings", "select_models", "finetune_cds",
           "train_cds"]

DEFAULT_K = {"eye": 4, "arm": 4, "hand": 3, "eye_arm": 4, "arm_hand": 5}


def _stack(demos: Sequence[Demo], name: str) -> np.ndarray:
    return np.concatenate([getattr(d, name) for d in demos], 0)


def fit_coupling(master: np.ndarray, slave: np.ndarray, psi: str, n_components: int, seed: int = 0,
                 reg_covar: float = 1e-8, dtype=torch.float64) -> GaussianMixture:
    """EM fit of ``P(Psi(master), slave)``: master (N, dm), slave (N, ds) -> GaussianMixture over m + ds features."""
    X = torch.as_tensor(master, dtype=dtype)
    Y = torch.as_tensor(slave, dtype=dtype)
    Z = torch.cat([coupling(psi, X), Y], 1)
    gm = GaussianMixture(int(n_components), Z.shape[1], dtype=dtype, reg_covar=reg_covar, max_iter=300, tol=1e-6)
    return gm.fit(Z, seed=seed)


def fit_cds(demos: Sequence[Demo], n_components: Mapping[str, int] | None = None, psi_e: str = "norm",
            psi_a: str = "norm", seed: int = 0, seds: Mapping[str, Any] | None = None,
            alpha_beta: Mapping[str, float] | None = None, progress: bool = False) -> tuple[CDS, dict]:
    """Train the five blocks on ``demos``; returns (model, info with per-block fit summaries).

    ``seds`` holds :func:`~vmtorch.models.seds.fit_seds` options; its ``eps`` (stability margin, 1/s) may be one
    number or ``{eye, arm, hand}``: every DS then contracts at least as ``exp(-eps t)``, so that the slow tails
    of the demonstrated profiles (minimum-jerk endings) do not make the controller crawl to the attractor.
    """
    if len(demos) < 1:
        raise ValueError("no demonstrations to learn from")
    K = dict(DEFAULT_K)
    K.update(dict(n_components or {}))
    opts = dict(objective="mse", optimizer="lbfgs", max_steps=40, eps={"eye": 4.0, "arm": 2.0, "hand": 4.0}, tol=1e-5,
                patience=5)
    opts.update(dict(seds or {}))
    info: dict[str, Any] = {"n_components": K, "psi_e": psi_e, "psi_a": psi_a}
    ds = {}
    eps = opts.pop("eps")
    if not isinstance(eps, Mapping):
        eps = {"eye": eps, "arm": eps, "hand": eps}
    for name, key in (("eye", "xi_e"), ("arm", "xi_a"), ("hand", "xi_h")):
        t0 = time.perf_counter()
        model, res = fit_seds(_stack(demos, key), _stack(demos, f"{key}_dot"), K[name], seed=seed,
                              progress=progress, eps=float(eps[name]), **opts)
        ds[name] = model
        info[name] = {"objective": res.objective_curve[-1], "em_objective": res.em_objective, "steps": res.n_steps,
                      "fit_s": time.perf_counter() - t0, "stable": stability_certificate(model)["stable"]}
    ea = fit_coupling(_stack(demos, "xi_e"), _stack(demos, "xi_a"), psi_e, K["eye_arm"], seed=seed)
    ah = fit_coupling(_stack(demos, "xi_a"), _stack(demos, "xi_h"), psi_a, K["arm_hand"], seed=seed)
    model = CDS(ds["eye"], ds["arm"], ds["hand"], ea, ah, psi_e=psi_e, psi_a=psi_a, **dict(alpha_beta or {}))
    return model, info


def reproduction_errors(model: CDS, demos: Sequence[Demo], dt: float | None = None) -> dict[str, float]:
    """Rollout from each demonstration's first state for its length; RMSE and mean absolute point-to-point
    difference per block (``*_rmse``, ``*_mad``; units of the states: px, m, rad), averaged over demonstrations."""
    fz = model.frozen()
    out: dict[str, list] = {}
    for d in demos:
        step = float(dt if dt is not None else np.mean(np.diff(d.t)))
        to = lambda x: torch.as_tensor(x[None, 0], dtype=model.dtype)  # noqa: E731
        r = fz.rollout(to(d.xi_e), to(d.xi_a), to(d.xi_h), step, d.n - 1)
        for name, sim, ref in (("eye", r.xi_e, d.xi_e), ("arm", r.xi_a, d.xi_a), ("hand", r.xi_h, d.xi_h)):
            diff = sim[0].numpy() - ref
            out.setdefault(f"{name}_rmse", []).append(float(np.sqrt((diff**2).sum(1).mean())))
            out.setdefault(f"{name}_mad", []).append(float(np.abs(diff).mean()))
    return {k: float(np.mean(v)) for k, v in out.items()}


def compare_couplings(model: CDS, demos: Sequence[Demo], K: int, seed: int = 0,
                      names: Sequence[str] = ("vertical", "horizontal", "full", "norm")) -> list[dict]:
    """Thesis 3.3.1: refit the eye-arm coupling with each coupling function (other blocks kept) and report the
    average absolute point-to-point difference of the arm trajectories to the demonstrations."""
    rows = []
    for psi in names:
        ea = fit_coupling(_stack(demos, "xi_e"), _stack(demos, "xi_a"), psi, K, seed=seed)
        m = CDS(model.eye, model.arm, model.hand, ea, model.arm_hand, psi_e=psi, psi_a=model.psi_a)
        e = reproduction_errors(m, demos)
        rows.append({"psi_e": psi, "arm_mad_m": e["arm_mad"], "arm_rmse_m": e["arm_rmse"]})
    return rows


def select_models(demos: Sequence[Demo], grid: Mapping[str, Sequence[int]], n_folds: int = 5, seed: int = 0,
                  **fit_kwargs) -> list[dict]:
    """Grid search over component numbers with k-fold CV (folds of demonstrations) on the reproduction RMSE of
    the held-out demonstrations (sum of the per-block RMSEs, each divided by its demonstrations' RMS size).
    Returns rows sorted by ascending ``cv_score``."""
    keys = list(grid)
    n = len(demos)
    if not 2 <= n_folds <= n:
        raise ValueError(f"n_folds={n_folds} must be in [2, n_demos={n}]")
    perm = np.random.default_rng(seed).permutation(n)
    folds = np.array_split(perm, n_folds)
    scale = {b: float(np.sqrt(np.mean(np.sum(_stack(demos, k) ** 2, 1)))) for b, k in
             (("eye", "xi_e"), ("arm", "xi_a"), ("hand", "xi_h"))}
    rows = []
    for values in itertools.product(*(grid[k] for k in keys)):
        K = dict(zip(keys, values))
        scores, per = [], []
        for f in folds:
            train = [demos[i] for i in perm if i not in set(f.tolist())]
            test = [demos[i] for i in f]
            m, _ = fit_cds(train, n_components=K, seed=seed, **fit_kwargs)
            e = reproduction_errors(m, test)
            per.append(e)
            scores.append(sum(e[f"{b}_rmse"] / scale[b] for b in scale))
        row = {**{f"k_{k}": v for k, v in K.items()}, "cv_score": float(np.mean(scores))}
        for b in scale:
            row[f"{b}_rmse"] = float(np.mean([e[f"{b}_rmse"] for e in per]))
        rows.append(row)
    return sorted(rows, key=lambda r: r["cv_score"])


def finetune_cds(model: CDS, demos: Sequence[Demo], steps: int = 30, lr: float = 1e-2, dt: float = 0.04) -> list[float]:
    """End-to-end fine-tuning (optional stage): Adam on the mean squared rollout error of all three states to the
    demonstrations (each block divided by its demonstrations' RMS size), through the differentiable batched
    rollout; every GMM parameter and alpha/beta are trained. The SEDS blocks stay stable for every parameter value
    (their parameterisation). Returns the loss curve. Rollouts are padded to the longest demonstration and masked."""
    if steps < 1:
        return []
    T = max(d.n for d in demos)
    dt_t = model.dtype

    def pad(name, d):
        x = getattr(d, name)
        return np.concatenate([x, np.repeat(x[-1:], T - d.n, 0)], 0)

    ref = {k: torch.as_tensor(np.stack([pad(k, d) for d in demos]), dtype=dt_t) for k in ("xi_e", "xi_a", "xi_h")}
    mask = torch.as_tensor(np.stack([np.arange(T) < d.n for d in demos]), dtype=dt_t)  # (B, T)
    scale = {k: float(torch.sqrt((ref[k] ** 2).sum(-1).mean())) for k in ref}
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    curve = []
    for _ in range(int(steps)):
        opt.zero_grad()
        r = model.rollout(ref["xi_e"][:, 0], ref["xi_a"][:, 0], ref["xi_h"][:, 0], dt, T - 1)
        loss = sum((((getattr(r, k) - ref[k]) ** 2).sum(-1) * mask).sum() / mask.sum() / scale[k] ** 2 for k in ref)
        loss.backward()
        opt.step()
        curve.append(float(loss.detach()))
    return curve


def plot_states(model: CDS, demos: Sequence[Demo], path: Path, n_show: int = 4,
                titles: Sequence[str] = ("|xi_e| [px]", "|xi_a| [m]", "|xi_h| [rad]"), suptitle: str | None = None) -> None:
    """Norms of the three states over time: the demonstrations (solid) and the CDS rollouts from their first
    states (dashed), one panel per state (``titles``); used by ``task=cds`` and ``task=cds_joint``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fz = model.frozen()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for i, d in enumerate(demos[:n_show]):
        to = lambda x: torch.as_tensor(x[None, 0], dtype=model.dtype)  # noqa: E731
        r = fz.rollout(to(d.xi_e), to(d.xi_a), to(d.xi_h), float(np.mean(np.diff(d.t))), d.n - 1)
        for ax, ref, sim in zip(axes, (d.xi_e, d.xi_a, d.xi_h), (r.xi_e, r.xi_a, r.xi_h)):
            c = f"C{i}"
            ax.plot(d.t, np.linalg.norm(ref, axis=1), c + "-", lw=1, label="demo" if i == 0 else None)
            ax.plot(d.t, np.linalg.norm(sim[0].numpy(), axis=1), c + "--", lw=1.5, label="CDS" if i == 0 else None)
    for ax, title in zip(axes, titles):
        ax.set_title(title)
        ax.set_xlabel("t [s]")
    axes[0].legend()
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def split_validation(demos: Sequence[Demo], n_val: int) -> tuple[list[Demo], list[Demo]]:
    """The last ``n_val`` demonstrations held out for validation: ``(train, val)``; at least one must train."""
    if not 0 <= int(n_val) < len(demos):
        raise ValueError(f"task.n_val={n_val} must leave at least one training demonstration (have {len(demos)})")
    n_train = len(demos) - int(n_val)
    return list(demos[:n_train]), list(demos[n_train:])


def train_cds(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Task ``cds`` (``configs/task/cds.yaml``): train the five blocks, checkpoint ``<ckpt_dir>/cds.pt``, report
    the reproduction errors, the coupling-function comparison and (optionally) the model-selection grid."""
    from hydra.utils import to_absolute_path

    from vmtorch.models.training import checkpoint_path, output_dir

    t = cfg.task
    data = None if OmegaConf.is_missing(cfg, "data") else cfg.get("data")
    src = to_absolute_path(str(data if data else t.demos))
    demos = load_demos(src)
    train_d, val_d = split_validation(demos, int(t.get("n_val", 0)))
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    K = OmegaConf.to_container(t.n_components, resolve=True)
    seds_opts = OmegaConf.to_container(t.seds, resolve=True)
    ab = OmegaConf.to_container(t.alpha_beta, resolve=True)
    model, info = fit_cds(train_d, K, psi_e=str(t.psi_e), psi_a=str(t.psi_a), seed=int(cfg.seed), seds=seds_opts,
                          alpha_beta=ab, progress=bool(t.get("progress", False)))
    fit_s = time.perf_counter() - t0
    ckpt = checkpoint_path(cfg, f"{t.name}.pt")
    save_cds(ckpt, model, config=OmegaConf.to_container(cfg, resolve=True),
             extra={"demos": str(src), "n_train": len(train_d), "n_val": len(val_d)})
    metrics: dict[str, Any] = {"n_demos": len(demos), "n_train": len(train_d), "n_val": len(val_d), "fit_s": fit_s}
    for b in ("eye", "arm", "hand"):
        metrics[f"{b}_stable"] = bool(info[b]["stable"])
    for k, v in reproduction_errors(model, train_d).items():
        metrics[f"train_{k}"] = v
    if val_d:
        for k, v in reproduction_errors(model, val_d).items():
            metrics[f"val_{k}"] = v
    ft = t.get("finetune")
    if ft and ft.get("enabled", False):
        import copy

        tuned = copy.deepcopy(model)
        curve = finetune_cds(tuned, train_d, steps=int(ft.steps), lr=float(ft.lr))
        metrics["finetune_loss_start"], metrics["finetune_loss_end"] = curve[0], curve[-1]
        if val_d:
            e = reproduction_errors(tuned, val_d)
            for k, v in e.items():
                metrics[f"finetuned_val_{k}"] = v
            base = sum(metrics[f"val_{b}_rmse"] / max(metrics[f"val_{b}_rmse"], 1e-12) for b in ("eye", "arm", "hand"))
            tuned_score = sum(e[f"{b}_rmse"] / max(metrics[f"val_{b}_rmse"], 1e-12) for b in ("eye", "arm", "hand"))
            metrics["finetune_beats_per_block_fit"] = bool(tuned_score < base)
        if ft.get("save", False):
            model = tuned
            save_cds(ckpt, model, config=OmegaConf.to_container(cfg, resolve=True),
                     extra={"demos": str(src), "n_train": len(train_d), "n_val": len(val_d), "finetuned": True})
    if t.get("compare_couplings", True):
        rows = compare_couplings(model, train_d, int(K.get("eye_arm", DEFAULT_K["eye_arm"])), seed=int(cfg.seed))
        (out / "coupling_comparison.json").write_text(json.dumps(rows, indent=1))
        for r in rows:
            metrics[f"coupling_{r['psi_e']}_arm_mad_m"] = r["arm_mad_m"]
        metrics["best_eye_arm_coupling"] = min(rows, key=lambda r: r["arm_mad_m"])["psi_e"]
    if t.get("select") and t.select.get("enabled", False):
        grid = OmegaConf.to_container(t.select.grid, resolve=True)
        rows = select_models(train_d, grid, n_folds=int(t.select.n_folds), seed=int(cfg.seed), seds=seds_opts)
        (out / "model_selection.json").write_text(json.dumps(rows, indent=1))
        _write_table(out / "model_selection.md", rows)
        metrics["selection_best_cv_score"] = rows[0]["cv_score"]
    if t.get("plot", True):
        plot_states(model, val_d or train_d, out / "cds_reproduction.png")
    print(f"[cds] {len(train_d)} demos, fit {fit_s:.1f} s -> {ckpt}; arm RMSE {metrics['train_arm_rmse']:.4f} m")
    return metrics, {"model": model, "checkpoint": ckpt, "info": info}


def _write_table(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(f"{r[k]:.4g}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    path.write_text("\n".join(lines) + "\n")
