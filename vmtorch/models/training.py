"""Learning tasks dispatched by ``scripts/train.py`` (``task=<name>`` selects ``configs/task/<name>.yaml``).

Each task is a plain function ``f(cfg) -> (metrics, objects)`` of the whole composed config, named in its task
config as ``run: {_target_: <dotted path>, _partial_: true}``; :func:`train` seeds, calls it and writes
``metrics.json``. Shared helpers for task functions: :func:`output_dir`, :func:`load_array`,
:func:`checkpoint_path`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from vmtorch.models.gmm import GaussianMixture, save_gmm
from vmtorch.utils.runs import dispatch, run_output_dir


def output_dir(cfg: DictConfig) -> Path:
    """Where a task writes plots and metrics: ``cfg.out_dir`` if set, else the Hydra run dir, else ``outputs/``."""
    return run_output_dir(cfg, "train")


def checkpoint_path(cfg: DictConfig, default_name: str) -> Path:
    """``cfg.ckpt_dir / (cfg.ckpt_name or default_name)``."""
    return Path(cfg.ckpt_dir) / (cfg.get("ckpt_name") or default_name)


def load_array(
    path: str | Path,
    key: str | None = None,
    columns: Sequence[int | str] | None = None,
    delimiter: str = ",",
) -> np.ndarray:
    """Load a 2-D float array (N, D) from ``.npy``, ``.npz`` (``key``) or ``.csv`` (optional header row).

    ``columns`` selects columns by index, or by name for a CSV file with a header. Raises
    FileNotFoundError for a missing file and ValueError for an unknown format/key/column, a non-2-D array
    or non-finite values (never silently dropped).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"data file not found: {path}")
    header: list[str] | None = None
    suffix = path.suffix.lower()
    if suffix == ".npy":
        arr = np.load(path, allow_pickle=False)
    elif suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            names = list(z.keys())
            if key is None:
                if len(names) != 1:
                    raise ValueError(f"{path} holds arrays {names}: set the key (task.key=...)")
                key = names[0]
            if key not in names:
                raise ValueError(f"{path} has no array {key!r} (it has {names})")
            arr = z[key]
    elif suffix in (".csv", ".txt"):
        with open(path) as f:
            first = f.readline()
        try:
            [float(v) for v in first.strip().split(delimiter)]
            skip = 0
        except ValueError:
            header = [h.strip() for h in first.strip().split(delimiter)]
            skip = 1
        arr = np.loadtxt(path, delimiter=delimiter, skiprows=skip, ndmin=2)
    else:
        raise ValueError(f"unsupported data format {suffix!r} for {path} (use .npy, .npz or .csv)")
    arr = np.asarray(arr)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{path}: expected a 2-D array (N, D), got shape {arr.shape}")
    if columns is not None:
        idx = []
        for c in columns:
            if isinstance(c, str):
                if header is None or c not in header:
                    raise ValueError(f"{path}: no column named {c!r} (header: {header})")
                idx.append(header.index(c))
            else:
                if not -arr.shape[1] <= int(c) < arr.shape[1]:
                    raise ValueError(f"{path}: column {c} out of range for {arr.shape[1]} columns")
                idx.append(int(c))
        arr = arr[:, idx]
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{path}: array dtype {arr.dtype} is not numeric")
    arr = arr.astype(np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        rows = np.unique(np.nonzero(bad)[0])[:5].tolist()
        raise ValueError(f"{path}: {int(bad.sum())} NaN/inf value(s), e.g. in rows {rows}")
    return arr


def train(cfg: DictConfig) -> tuple[dict, dict]:
    """Seed, run the task function of ``cfg.task.run`` and write ``metrics.json`` into :func:`output_dir`."""
    return dispatch(cfg, "task")


# ---------------------------------------------------------------------------------------------- task: gmm
def fit_gmm(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Task ``gmm``: fit a GaussianMixture (K fixed, or chosen by BIC / CV) on ``cfg.data``; checkpoint + plot.

    Task keys (``configs/task/gmm.yaml``): ``n_components``, ``select.{criterion,k_range,n_folds}``,
    EM settings (``max_iter``, ``tol``, ``n_init``, ``reg_covar``, ``kmeans_iter``), ``dtype``, ``device``,
    data selection (``key``, ``columns``, ``delimiter``) and ``plot``.
    """
    t = cfg.task
    X_np = load_array(cfg.data, key=t.get("key"), columns=t.get("columns"), delimiter=t.get("delimiter", ","))
    dtype = getattr(torch, str(t.dtype))
    X = torch.as_tensor(X_np, dtype=dtype, device=torch.device(t.device))
    N, D = X.shape
    em = dict(max_iter=int(t.max_iter), tol=float(t.tol), n_init=int(t.n_init), kmeans_iter=int(t.kmeans_iter))
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    table = None
    criterion = t.select.criterion if t.get("select") else None
    if criterion:
        gm, table = GaussianMixture.select(X, list(t.select.k_range), criterion=str(criterion),
                                           n_folds=int(t.select.n_folds), seed=int(cfg.seed),
                                           reg_covar=float(t.reg_covar), **em)
        (out / "selection.json").write_text(json.dumps(table, indent=2) + "\n")
    else:
        gm = GaussianMixture(int(t.n_components), D, dtype=dtype, reg_covar=float(t.reg_covar), **em)
        gm = gm.to(X.device).fit(X, seed=int(cfg.seed))
    fit_s = time.perf_counter() - t0
    with torch.no_grad():
        ll = float(gm.log_prob(X).mean())
        bic = float(gm.bic(X))
    ckpt = checkpoint_path(cfg, f"{t.name}.pt")
    save_gmm(ckpt, gm, config=OmegaConf.to_container(cfg, resolve=True),
             extra={"data": str(cfg.data), "n_samples": N, "log_likelihood": ll})
    metrics = {
        "n_samples": N, "n_features": D, "n_components": gm.n_components,
        "log_likelihood": ll, "bic": bic, "em_iterations": int(gm.fit_n_iter_), "fit_s": fit_s,
    }
    if t.get("plot", True) and D == 2:
        _plot_gmm_2d(gm, X_np, out / "gmm_fit.png")
    print(f"[gmm] K={gm.n_components} on {N}x{D} from {cfg.data}: mean log-lik {ll:.4f}, BIC {bic:.1f}, "
          f"{fit_s:.2f} s -> {ckpt}")
    return metrics, {"model": gm, "checkpoint": ckpt, "selection": table}


def _plot_gmm_2d(gm: GaussianMixture, X: np.ndarray, path: Path) -> None:
    """Data, log-density contours and 1/2-sigma ellipses of every component."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo, hi = X.min(0), X.max(0)
    pad = 0.1 * (hi - lo + 1e-9)
    gx, gy = np.meshgrid(np.linspace(lo[0] - pad[0], hi[0] + pad[0], 150), np.linspace(lo[1] - pad[1], hi[1] + pad[1], 150))
    grid = torch.as_tensor(np.stack([gx.ravel(), gy.ravel()], -1), dtype=gm.means.dtype, device=gm.means.device)
    with torch.no_grad():
        dens = gm.log_prob(grid).cpu().numpy().reshape(gx.shape)
        mu, cov, w = (t.detach().cpu().numpy() for t in (gm.means, gm.covariances, gm.priors))
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.contourf(gx, gy, dens, levels=20, cmap="Blues", alpha=0.6)
    ax.scatter(X[:, 0], X[:, 1], s=4, c="k", alpha=0.5, label="data")
    ang = np.linspace(0, 2 * np.pi, 100)
    circle = np.stack([np.cos(ang), np.sin(ang)])
    for k in range(len(w)):
        L = np.linalg.cholesky(cov[k])
        for s in (1, 2):
            e = mu[k][:, None] + s * L @ circle
            ax.plot(e[0], e[1], "r-", lw=1.5 if s == 1 else 0.8)
        ax.annotate(f"{w[k]:.2f}", mu[k], color="r")
    ax.set_title(f"GMM fit, K={len(w)} (1 and 2 sigma, priors)")
    ax.legend(loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
