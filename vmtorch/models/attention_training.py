"""Training of the learned maps of thesis chapter 5 with Lightning: projections (5.2.1) and peripersonal attention
(5.2.2).

* :class:`MapRegression` -- a LightningModule that wraps a model with a ``loss(x, y)`` method (it does not contain
  the maths; the model does). Early stopping on the validation loss, the optimiser from the config
  (``_partial_: true``).
* :func:`train_projection` -- ``python scripts/train.py task=projection data=<projection babbling folder>``:
  one :class:`~vmtorch.models.projection.ProjectionNet` per camera, 70/15/15 split, test error in pixels, timing of
  50 points through both cameras, checkpoint ``projection.pt``.
* :func:`train_attention` -- ``python scripts/train.py task=attention data=<attention babbling folder>``:
  :class:`~vmtorch.models.attention.PeripersonalAttentionNet`, test errors of mu and L, checkpoint ``attention.pt``.
* :class:`SearchTable` -- a Hydra callback that collects the runs of a multirun (the architecture search of 5.2.1,
  ``configs/experiment/projection_search.yaml``) into ``search_results.csv`` / ``.md``.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import lightning as L
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn
from torch.utils.data import Subset

from vmtorch.data.datasets import BabblingDataModule
from vmtorch.data.shards import load_arrays
from vmtorch.models.attention import PeripersonalAttentionNet, save_attention
from vmtorch.models.projection import ProjectionNet, StereoProjectionNet, load_projection, save_projection
from vmtorch.models.training import checkpoint_path, output_dir

__all__ = ["MapRegression", "fit_map", "train_projection", "train_attention", "time_projection", "SearchTable"]


class MapRegression(L.LightningModule):
    """Lightning wrapper around ``model`` with ``model.loss(x, y) -> scalar``.

    Args:
        model: the network (kept as ``self.model``; checkpoints store the model's own state_dict).
        optimizer: ``params -> torch.optim.Optimizer`` (a Hydra ``_partial_`` optimiser).
        target_cols: columns of the batch target used for this model (e.g. the left camera's (u, v)); None = all.
        plateau: optional ReduceLROnPlateau settings ``{factor, patience}`` on the validation loss.
    """

    def __init__(self, model: nn.Module, optimizer: Callable, target_cols: Sequence[int] | None = None,
                 plateau: dict | None = None):  # fmt: skip
        super().__init__()
        self.model = model
        self.make_optimizer = optimizer
        self.target_cols = None if target_cols is None else list(target_cols)
        self.plateau = plateau

    def _loss(self, batch) -> torch.Tensor:
        x, y = batch
        if self.target_cols is not None:
            y = y[:, self.target_cols]
        return self.model.loss(x, y)

    def training_step(self, batch, batch_idx):
        loss = self._loss(batch)
        self.log("train_loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=batch[0].shape[0])
        return loss

    def validation_step(self, batch, batch_idx):
        loss = self._loss(batch)
        self.log("val_loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=batch[0].shape[0])

    def configure_optimizers(self):
        opt = self.make_optimizer(self.model.parameters())
        if not self.plateau:
            return opt
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(
            opt, factor=float(self.plateau["factor"]), patience=int(self.plateau["patience"])
        )
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "monitor": "val_loss"}}


def _split_tensors(dm: BabblingDataModule, part: str) -> tuple[torch.Tensor, torch.Tensor]:
    dm.setup()
    sub = {"train": dm.train_set, "val": dm.val_set, "test": dm.test_set}[part]
    idx = torch.as_tensor(sub.indices, dtype=torch.long)
    return dm.data.X[idx], dm.data.Y[idx]


def fit_map(model: nn.Module, dm: BabblingDataModule, tcfg: DictConfig, target_cols: Sequence[int] | None = None
            ) -> dict[str, float]:  # fmt: skip
    """Fit ``model`` (normalisation already set) on ``dm`` with early stopping on the validation loss.

    ``tcfg``: ``optimizer`` (Hydra partial), ``max_epochs``, ``patience``, ``min_delta``, ``plateau``, ``progress``.
    The best-validation weights are restored at the end. Returns ``{epochs, best_val_loss, train_s}``.
    """
    import hydra
    from lightning.pytorch.callbacks import Callback, EarlyStopping

    class _KeepBest(Callback):  # in-memory best-weights copy (no checkpoint files per run)
        best, state = float("inf"), None

        def on_validation_epoch_end(self, trainer, pl_module):
            v = float(trainer.callback_metrics.get("val_loss", float("inf")))
            if v < self.best:
                self.best = v
                self.state = {k: t.detach().clone() for k, t in pl_module.model.state_dict().items()}

    keep = _KeepBest()
    lit = MapRegression(model, hydra.utils.instantiate(tcfg.optimizer), target_cols,
                        OmegaConf.to_container(tcfg.plateau) if tcfg.get("plateau") else None)  # fmt: skip
    trainer = L.Trainer(
        max_epochs=int(tcfg.max_epochs),
        callbacks=[EarlyStopping("val_loss", patience=int(tcfg.patience), min_delta=float(tcfg.min_delta)), keep],
        enable_checkpointing=False,
        logger=False,
        enable_progress_bar=bool(tcfg.progress),
        enable_model_summary=False,
        accelerator="cpu",
        num_sanity_val_steps=0,
        deterministic=True,
    )
    t0 = time.perf_counter()
    trainer.fit(lit, datamodule=dm)
    train_s = time.perf_counter() - t0
    if keep.state is not None:
        model.load_state_dict(keep.state)
    model.eval()
    return {"epochs": int(trainer.current_epoch), "best_val_loss": float(keep.best), "train_s": train_s}


def _datamodule(cfg: DictConfig, inputs: list[str], targets: list[str], dataset: str) -> BabblingDataModule:
    t = cfg.task
    return BabblingDataModule(cfg.data, inputs=inputs, targets=targets, dataset=dataset, splits=list(t.splits),
                              split_seed=int(t.split_seed), batch_size=int(t.batch_size))  # fmt: skip


@torch.no_grad()
def time_projection(model: StereoProjectionNet, n_points: int = 50, repeats: int = 200, seed: int = 0
                    ) -> dict[str, float]:  # fmt: skip
    """Median / 90th-percentile wall time [ms] to project ``n_points`` points through both cameras (one call of
    :meth:`StereoProjectionNet.project`, thesis 5.2.1: "< 1 ms for 50 points")."""
    g = torch.Generator().manual_seed(int(seed))
    ref = model["left"].c_mean
    lo, hi = model["left"].c_min, model["left"].c_max
    lo = torch.where(torch.isfinite(lo), lo, torch.zeros_like(lo))
    hi = torch.where(torch.isfinite(hi), hi, torch.ones_like(hi))
    c = lo + (hi - lo) * torch.rand(n_points, 12, generator=g).to(ref)
    pts, q = c[:, :3], c[0, 3:]
    for _ in range(10):
        model.project(pts, q)
    ts = []
    for _ in range(int(repeats)):
        t0 = time.perf_counter()
        model.project(pts, q)
        ts.append(time.perf_counter() - t0)
    ts = np.asarray(ts) * 1e3
    return {"median_ms": float(np.median(ts)), "p90_ms": float(np.percentile(ts, 90))}


def _pixel_errors(pred: torch.Tensor, true: torch.Tensor) -> np.ndarray:
    return torch.linalg.vector_norm(pred - true, dim=-1).cpu().numpy()  # (N,)


def train_projection(cfg: DictConfig) -> tuple[dict, dict]:
    """Task ``projection`` (thesis 5.2.1): learn ``f_left``, ``f_right`` of Eq. 5.1 from a ``projection`` babbling
    folder ``cfg.data`` (inputs ``[ball, q_proj]`` = c, target ``px``).

    Metrics: test-split pixel errors per camera (mean, median, 95th percentile, RMSE per coordinate), the error of
    the segmented pixels against the exact pinhole projection on the same test samples (the noise floor the
    network sees in its targets), the time to project 50 points through both cameras, epochs and training time.

    Adaptation (5.2.1, "adapted with the data obtained from the real robot"): ``task.init_from=<projection.pt>``
    fine-tunes a trained model (its normalisation kept) instead of training from scratch, and
    ``task.n_train_max=n`` trains on the first n samples of the train split only; the test split is unchanged.
    """
    t = cfg.task
    dm = _datamodule(cfg, ["ball", "q_proj"], ["px"], "projection")
    dm.setup()
    if t.get("n_train_max") is not None:  # adaptation curves: the first n samples of the (seeded) train split
        n = int(t.n_train_max)
        if not 1 <= n <= len(dm.train_set):
            raise ValueError(f"task.n_train_max={n} must be in [1, {len(dm.train_set)}] (the train split)")
        dm.train_set = Subset(dm.data, dm.train_set.indices[:n])
    init = load_projection(t.init_from) if t.get("init_from") else None
    model = StereoProjectionNet(list(t.hidden), str(t.activation)) if init is None else init
    Xtr, Ytr = _split_tensors(dm, "train")
    Xte, Yte = _split_tensors(dm, "test")
    metrics: dict[str, Any] = {"n_train": int(len(Xtr)), "n_test": int(len(Xte))}
    arrays, _ = load_arrays(cfg.data, names=["px_exact"])
    exact = torch.as_tensor(arrays["px_exact"], dtype=torch.float32)[torch.as_tensor(dm.test_set.indices)]  # (N, 4)
    errs = []
    for j, side in enumerate(("left", "right")):
        cols = [2 * j, 2 * j + 1]
        if init is None:
            torch.manual_seed(int(cfg.seed) * 2 + j)  # the initial weights of this camera's network
            net = model.nets[side] = ProjectionNet(list(t.hidden), str(t.activation))
            net.fit_normalization(Xtr, Ytr[:, cols])
        else:  # fine-tuning (adaptation, 5.2.1): start from the given weights, keep their normalisation
            net = model.nets[side]
            with torch.no_grad():
                e0 = _pixel_errors(net(Xte), Yte[:, cols])
            metrics[f"before_adaptation_test_error_{side}_px"] = float(e0.mean())
            net.train()
        fit = fit_map(net, dm, t.trainer, target_cols=cols)
        with torch.no_grad():
            pred = net(Xte)  # (N, 2)
        e = _pixel_errors(pred, Yte[:, cols])
        errs.append(e)
        rmse = torch.sqrt(((pred - Yte[:, cols]) ** 2).mean(0)).tolist()
        metrics.update({
            f"test_error_{side}_px": float(e.mean()),
            f"test_median_error_{side}_px": float(np.median(e)),
            f"test_p95_error_{side}_px": float(np.percentile(e, 95)),
            f"test_rmse_u_{side}_px": rmse[0],
            f"test_rmse_v_{side}_px": rmse[1],
            f"segmentation_vs_exact_{side}_px": float(_pixel_errors(Yte[:, cols], exact[:, cols]).mean()),
            f"prediction_vs_exact_{side}_px": float(_pixel_errors(pred, exact[:, cols]).mean()),
            f"epochs_{side}": fit["epochs"],
            f"best_val_loss_{side}": fit["best_val_loss"],
            f"train_{side}_s": fit["train_s"],
        })  # fmt: skip
    metrics["test_error_px"] = float(np.concatenate(errs).mean())
    metrics["n_params"] = int(sum(p.numel() for p in model.parameters()))
    timing = time_projection(model, n_points=int(t.timing.n_points), repeats=int(t.timing.repeats), seed=int(cfg.seed))
    metrics[f"project_{int(t.timing.n_points)}_stereo_ms"] = timing["median_ms"]
    metrics[f"project_{int(t.timing.n_points)}_stereo_p90_ms"] = timing["p90_ms"]
    out = output_dir(cfg)
    if t.save_checkpoint:
        path = checkpoint_path(cfg, "projection.pt")
        save_projection(path, model, config=OmegaConf.to_container(cfg, resolve=True),
                        extra={k: v for k, v in metrics.items() if isinstance(v, (int, float))})  # fmt: skip
        metrics["checkpoint"] = str(path)
    if t.plot:
        _plot_errors(out / "projection_test_errors.png", errs, ("left", "right"))
    return metrics, {"model": model, "datamodule": dm}


def _plot_errors(path: Path, errs: Sequence[np.ndarray], labels: Sequence[str]) -> None:
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    top = max(float(np.percentile(e, 99)) for e in errs)
    for e, lab in zip(errs, labels):
        ax.hist(e, bins=40, range=(0, top), alpha=0.6, label=f"{lab} (mean {e.mean():.2f} px)")
    ax.set_xlabel("test error [px]")
    ax.set_ylabel("samples")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def train_attention(cfg: DictConfig) -> tuple[dict, dict]:
    """Task ``attention`` (thesis 5.2.2, Eq. 5.3): learn ``g_i: [q_torso, q_head] (9) -> lambda_i = [mu (2), L11,
    L21, L22]`` for both cameras from an ``attention`` babbling folder ``cfg.data`` (the torso input: see
    :class:`~vmtorch.models.attention.PeripersonalAttentionNet`).

    Metrics on the test split: mean error of mu [px] per camera, mean absolute error of the Cholesky entries [px],
    the mean KL divergence between the predicted and the target Gaussians, and the time of one inference.
    """
    t = cfg.task
    dm = _datamodule(cfg, ["q_torso", "q_head"], ["lambda_left", "lambda_right"], "attention")
    torch.manual_seed(int(cfg.seed))
    model = PeripersonalAttentionNet(list(t.hidden), str(t.activation), min_diag_px=float(t.min_diag_px))
    Xtr, Ytr = _split_tensors(dm, "train")
    Xte, Yte = _split_tensors(dm, "test")
    model.fit_normalization(Xtr, Ytr)
    fit = fit_map(model, dm, t.trainer)
    metrics: dict[str, Any] = {"n_train": int(len(Xtr)), "n_test": int(len(Xte)), **{f"fit_{k}": v for k, v in
                               fit.items() if k != "train_s"}, "train_s": fit["train_s"]}  # fmt: skip
    with torch.no_grad():
        mu, Lc = model(Xte)  # (N, 2, 2), (N, 2, 2, 2)
    tgt_mu, tgt_L = PeripersonalAttentionNet.unpack(Yte)
    for j, side in enumerate(("left", "right")):
        metrics[f"test_mu_error_{side}_px"] = float(torch.linalg.vector_norm(mu[:, j] - tgt_mu[:, j], dim=-1).mean())
        tril = torch.tensor([[0, 0], [1, 0], [1, 1]])
        dl = (Lc[:, j][:, tril[:, 0], tril[:, 1]] - tgt_L[:, j][:, tril[:, 0], tril[:, 1]]).abs()  # (N, 3)
        metrics[f"test_chol_abs_error_{side}_px"] = float(dl.mean())
        metrics[f"test_kl_{side}"] = float(_gauss_kl(tgt_mu[:, j], tgt_L[:, j], mu[:, j], Lc[:, j]).mean())
        metrics[f"target_sigma_mean_{side}_px"] = float(tgt_L[:, j].diagonal(dim1=-2, dim2=-1).mean())
    q1 = Xte[:1]
    with torch.no_grad():
        for _ in range(10):
            model(q1)
        ts = []
        for _ in range(200):
            t0 = time.perf_counter()
            model(q1)
            ts.append(time.perf_counter() - t0)
    metrics["infer_attention_ms"] = float(np.median(ts) * 1e3)
    if t.save_checkpoint:
        path = checkpoint_path(cfg, "attention.pt")
        save_attention(path, model, config=OmegaConf.to_container(cfg, resolve=True),
                       extra={k: v for k, v in metrics.items() if isinstance(v, (int, float))})  # fmt: skip
        metrics["checkpoint"] = str(path)
    return metrics, {"model": model, "datamodule": dm}


def _gauss_kl(mu0: torch.Tensor, L0: torch.Tensor, mu1: torch.Tensor, L1: torch.Tensor) -> torch.Tensor:
    """KL(N0 || N1) of 2-D Gaussians given by Cholesky factors (N, 2), (N, 2, 2) -> (N,), via triangular solves."""
    M = torch.linalg.solve_triangular(L1, L0, upper=False)  # L1^-1 L0  (N, 2, 2)
    d = torch.linalg.solve_triangular(L1, (mu1 - mu0)[..., None], upper=False)[..., 0]  # (N, 2)
    logdet = 2 * (torch.log(L1.diagonal(dim1=-2, dim2=-1)).sum(-1) - torch.log(L0.diagonal(dim1=-2, dim2=-1)).sum(-1))
    return 0.5 * ((M**2).sum((-2, -1)) + (d**2).sum(-1) - 2 + logdet)


try:  # Hydra callback for the architecture search (hydra-core >= 1.1)
    from hydra.experimental.callback import Callback as _HydraCallback
except ImportError:  # pragma: no cover
    _HydraCallback = object


class SearchTable(_HydraCallback):
    """Hydra callback: at the end of a multirun, collect every job's ``metrics.json`` and overrides into
    ``<sweep dir>/search_results.csv`` and a Markdown table ``search_results.md`` (mean +- std over seeds per
    architecture, sorted by the mean test error; thesis 5.2.1 grid search)."""

    def __init__(self, group_by: str | Sequence[str] = "task.hidden", score: str = "test_error_px"):
        self.group_by = group_by if isinstance(group_by, str) else list(group_by)
        self.score = score

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        collect_search(Path(config.hydra.sweep.dir), self.group_by, self.score)


def collect_search(sweep_dir: str | Path, group_by: str | Sequence[str] = "task.hidden", score: str = "test_error_px"
                   ) -> list[dict]:  # fmt: skip
    """Rows ``{architecture, n_runs, mean, std, best}`` of a multirun folder, written as CSV + Markdown.

    ``group_by``: the override key (or keys, e.g. ``[task.init_from, task.n_train_max]``) whose values make a row;
    the other swept keys (the seeds) are aggregated."""
    sweep_dir = Path(sweep_dir)
    keys = [group_by] if isinstance(group_by, str) else [str(k) for k in group_by]
    group_by = ", ".join(keys)
    runs = []
    for mfile in sorted(sweep_dir.glob("*/metrics.json")):
        ov = OmegaConf.load(mfile.parent / ".hydra" / "overrides.yaml") if (mfile.parent / ".hydra").is_dir() else []
        ov = {o.split("=", 1)[0]: o.split("=", 1)[1] for o in ov if "=" in o}
        m = json.loads(mfile.read_text())
        arch = ov.get(keys[0], "?") if len(keys) == 1 else " ".join(f"{k}={ov.get(k, '?')}" for k in keys)
        runs.append({"job": mfile.parent.name, "arch": arch, "seed": ov.get("seed", "?"), **m})
    with open(sweep_dir / "search_results.csv", "w", newline="") as f:
        keys = sorted({k for r in runs for k in r})
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(runs)
    rows = []
    for arch in sorted({r["arch"] for r in runs}):  # noqa: B007
        v = np.array([r[score] for r in runs if r["arch"] == arch and score in r], dtype=float)
        if len(v):
            rows.append({"architecture": arch, "n_runs": len(v), "mean": v.mean(), "std": v.std(), "best": v.min()})
    rows.sort(key=lambda r: r["mean"])
    lines = [f"| architecture ({group_by}) | runs | mean {score} | std | best |", "|---|---|---|---|---|"]
    lines += [f"| {r['architecture']} | {r['n_runs']} | {r['mean']:.3f} | {r['std']:.3f} | {r['best']:.3f} |"
              for r in rows]  # fmt: skip
    (sweep_dir / "search_results.md").write_text("\n".join(lines) + "\n")
    return rows
