"""Task ``seds`` of ``scripts/train.py``: fit a :class:`~vmtorch.models.seds.SEDS` model and checkpoint it.

    python scripts/train.py task=seds data=demos.npy task.n_components=6     # (N, 2d) array [xi, xi_dot]
    python scripts/train.py task=seds task.lasa_shape=Sshape task.subsample=10 data=null

Data: ``cfg.data`` is an (N, 2d) array file (``.npy`` / ``.npz`` with ``task.key`` / ``.csv``, see
:func:`vmtorch.models.training.load_array`) whose first d columns are the state ``xi`` in the target frame and
whose last d columns are ``xi_dot``; or, with ``task.lasa_shape`` set, one LASA shape
(:mod:`vmtorch.data.lasa`, every ``task.subsample``-th sample of the 7 demonstrations). A target that is not
the origin is an error unless ``task.target`` is given with ``task.shift_to_target=true`` (explicit shift).

Outputs: checkpoint ``<ckpt_dir>/<task.name>.pt`` (kind ``"seds"``, :func:`~vmtorch.models.seds.save_seds`;
reload with ``SEDS.from_checkpoint``), ``seds_objective.png`` (objective curve) and, for d = 2,
``seds_streamlines.png`` in the run dir; ``metrics.json`` is written by :func:`vmtorch.models.training.train`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from vmtorch.models.rollout import rollout
from vmtorch.models.seds import SEDS, SEDSFitResult, fit_seds, save_seds, stability_certificate


def _load_data(cfg: DictConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, str]:
    """(X, Xdot, X_val, Xdot_val, description) from the task config (see module docstring)."""
    t = cfg.task
    if t.get("lasa_shape"):
        from vmtorch.data.lasa import load_lasa_shape

        shape = load_lasa_shape(str(t.lasa_shape), shift_to_target=bool(t.get("shift_to_target", False)))
        sub = int(t.get("subsample", 1))
        X, Xd = shape.arrays(sub)
        Xv, Xdv = shape.arrays(sub, sub // 2) if sub > 1 else (None, None)
        return X, Xd, Xv, Xdv, f"lasa:{t.lasa_shape} (every {sub}th sample)"
    from vmtorch.models.training import load_array

    if cfg.get("data") is None:
        raise ValueError("task=seds needs data=<file with an (N, 2d) array [xi, xi_dot]> or task.lasa_shape=<name>")
    Z = load_array(cfg.data, key=t.get("key"), columns=t.get("columns"), delimiter=t.get("delimiter", ","))
    if Z.shape[1] % 2:
        raise ValueError(f"{cfg.data}: expected an even number of columns [xi (d), xi_dot (d)], got {Z.shape[1]}")
    sub = int(t.get("subsample", 1))
    Z = Z[::sub]
    d = Z.shape[1] // 2
    frac = float(t.get("val_fraction", 0.0))
    if not 0.0 <= frac < 1.0:
        raise ValueError(f"task.val_fraction must be in [0, 1), got {frac}")
    if frac > 0:
        rng = np.random.default_rng(int(cfg.seed))
        perm = rng.permutation(len(Z))
        n_val = int(round(frac * len(Z)))
        val, train = Z[perm[:n_val]], Z[perm[n_val:]]
        return train[:, :d], train[:, d:], val[:, :d], val[:, d:], str(cfg.data)
    return Z[:, :d], Z[:, d:], None, None, str(cfg.data)


def train_seds(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Task ``seds``: EM init + SEDS optimisation (``configs/task/seds.yaml``); checkpoint, plots, metrics.

    Returns ``(metrics, {"model", "fit", "certificate", "checkpoint"})``; metrics: ``n_samples``, ``dim``,
    ``n_components``, ``seds_objective_em``, ``seds_objective_final``, ``seds_n_steps``, ``seds_train_s``,
    ``seds_vrmse`` (training data, data units/time), ``seds_max_eig`` (largest eigenvalue of any
    ``A_k + A_k^T``), ``seds_stable``, ``seds_check_reach_rate`` (Euler rollouts from the ``task.n_check``
    training states farthest from the target reach ``task.check_tol_frac`` of the data extent).
    """
    from vmtorch.models.training import checkpoint_path, output_dir

    t = cfg.task
    X, Xd, Xv, Xdv, source = _load_data(cfg)
    dtype = getattr(torch, str(t.get("dtype", "float64")))
    target = list(t.target) if t.get("target") is not None else None
    model, fit = fit_seds(
        X, Xd, int(t.n_components), objective=str(t.objective), optimizer=str(t.optimizer),
        max_steps=int(t.max_steps), lr=float(t.lr), tol=float(t.tol), patience=int(t.patience), eps=float(t.eps),
        X_val=Xv, Xdot_val=Xdv, em_max_iter=int(t.em.max_iter), em_tol=float(t.em.tol),
        em_n_init=int(t.em.n_init), seed=int(cfg.seed), normalise=bool(t.normalise), target=target,
        shift_to_target=bool(t.get("shift_to_target", False)), dtype=dtype, progress=bool(t.get("progress", True)))
    if target is not None and t.get("shift_to_target", False):
        X = X - np.asarray(target)
    cert = stability_certificate(model)
    Xt = torch.as_tensor(X, dtype=dtype)
    with torch.no_grad():
        vrmse = float(((model(Xt) - torch.as_tensor(Xd, dtype=dtype)) ** 2).sum(-1).mean().sqrt())
    # convergence check from the training states farthest from the target
    extent = float((X.max(0) - X.min(0)).max())
    n_check = min(int(t.get("n_check", 10)), len(X))
    far = torch.as_tensor(X[np.argsort(-np.linalg.norm(X, axis=1))[:n_check]], dtype=dtype)
    speed = float(np.linalg.norm(Xd, axis=1).mean())
    dt = float(t.get("check_dt") or (extent / max(speed, 1e-12)) / 200.0)
    R = rollout(model.frozen(), far, dt, n_steps=int(t.get("check_steps", 5000)), method="euler",
                tol=float(t.get("check_tol_frac", 0.01)) * extent)

    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = checkpoint_path(cfg, f"{t.name}.pt")
    save_seds(ckpt, model, config=OmegaConf.to_container(cfg, resolve=True),
              extra={"data": source, "n_samples": int(len(X)), "length_scale": fit.length_scale,
                     "objective_curve": fit.objective_curve})
    if t.get("plot", True):
        plot_objective_curve(fit, out / "seds_objective.png")
        if model.dim == 2:
            plot_streamlines(model, X, out / "seds_streamlines.png", trajs=[R.trajectory(i).numpy()
                                                                            for i in range(n_check)])
    metrics = {
        "n_samples": int(len(X)), "dim": model.dim, "n_components": model.n_components,
        "seds_objective_em": fit.em_objective, "seds_objective_final": fit.objective_curve[-1],
        "seds_n_steps": fit.n_steps, "seds_train_s": fit.train_time_s, "seds_vrmse": vrmse,
        "seds_max_eig": cert["max_eig_all"], "seds_stable": cert["stable"],
        "seds_check_reach_rate": float(R.reached.double().mean()),
    }
    print(f"[seds] K={model.n_components} d={model.dim} on {len(X)} samples from {source}: objective "
          f"{fit.em_objective:.4g} (EM) -> {fit.objective_curve[-1]:.4g} in {fit.n_steps} steps, "
          f"{fit.train_time_s:.1f} s, stable={cert['stable']} (max eig {cert['max_eig_all']:.3g}) -> {ckpt}")
    return metrics, {"model": model, "fit": fit, "certificate": cert, "checkpoint": ckpt}


def plot_objective_curve(fit: SEDSFitResult, path: Path) -> None:
    """Training (and validation) objective per optimiser step; step 0 is the projected EM initialisation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(fit.objective_curve, label="train")
    if fit.val_curve:
        ax.plot(fit.val_curve, label="validation")
    ax.set_xlabel("optimiser step (0 = projected EM init)")
    ax.set_ylabel(f"SEDS {fit.info.get('objective', '')} objective")
    if min(fit.objective_curve) > 0:
        ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_streamlines(model: SEDS, X: np.ndarray, path: Path, trajs=None) -> None:
    """Streamlines of a 2-D SEDS model over the data (+ optional rollouts)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo, hi = X.min(0), X.max(0)
    c, half = 0.5 * (lo + hi), 0.65 * float((hi - lo).max()) + 1e-12
    gx, gy = np.linspace(c[0] - half, c[0] + half, 50), np.linspace(c[1] - half, c[1] + half, 50)
    GX, GY = np.meshgrid(gx, gy)
    with torch.no_grad():
        V = model.frozen()(torch.as_tensor(np.stack([GX.ravel(), GY.ravel()], 1), dtype=model.mu.dtype)).numpy()
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.streamplot(gx, gy, V[:, 0].reshape(GX.shape), V[:, 1].reshape(GX.shape), color="0.7", density=1.0)
    ax.scatter(X[:, 0], X[:, 1], s=3, c="tab:blue", label="data")
    for tr in trajs or []:
        ax.plot(tr[:, 0], tr[:, 1], "tab:red", lw=1)
    ax.plot(0, 0, "k*", ms=10, label="target")
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
