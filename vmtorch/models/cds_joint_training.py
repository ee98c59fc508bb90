"""The joint-space CDS of thesis 4.3.3 (Algorithm 2) learned from the demonstrations; task ``cds_joint``.

    python scripts/demos.py                          # data/demos (the same demonstrations as task=cds)
    python scripts/train.py task=cds_joint threads=1 # -> checkpoints/cds_joint.pt

States (:data:`vmtorch.models.cds.JOINT_STATE_REPRESENTATION`), all with the attractor at 0, from the joints that
:mod:`vmtorch.data.demos` records with every demonstration:

* ``xi_e = q_c - q_t`` (6): head joints minus the head joints at the end of the demonstration (the gaze fixates
  the target there: the gaze target in head-joint coordinates, Eq. 4.6) [rad];
* ``xi_a = x_c - x_t`` (7): arm joints minus the arm joints at the grasp [rad];
* ``xi_h = h_c - h_t`` (9): hand motors minus the grasp configuration [rad] (as in chapter 3).

Velocities are the recorded joint velocities (``dq_head``, ``dq_arm``) and the hand state's own derivative.
Both couplings use the FULL state (``Psi = xi``: 6D gaze error -> 7D arm error, 7D arm error -> 9D hand error),
the thesis' choice for this controller (4.4.1). The five blocks are fitted by
:func:`vmtorch.models.cds_training.fit_cds`, which is dimension-agnostic.

Neck roll is 0 in every demonstration (the gaze maps use the 5 other head joints too): its state component is
identically 0. SEDS and EM see a constant coordinate; a small noise floor (``task.neck_roll_jitter``, rad, seeded)
keeps the covariances regular; the learned neck-roll velocity is then ~0, which is the demonstrated behaviour.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np
from omegaconf import DictConfig, OmegaConf

from vmtorch.data.demos import Demo, load_demos
from vmtorch.models.cds import JOINT_STATE_REPRESENTATION, save_cds

__all__ = ["joint_space_demos", "train_cds_joint"]


def joint_space_demos(demos: Sequence[Demo], neck_roll_jitter: float = 0.0, seed: int = 0) -> list[Demo]:
    """Demonstrations in the joint-space states (module docstring); the target joints are each demo's last sample.

    Raises ValueError when a demonstration lacks the ``q_head``/``q_arm`` joint columns."""
    rng = np.random.default_rng(seed)
    out = []
    for i, d in enumerate(demos):
        missing = [k for k in ("q_head", "q_arm") if k not in d.extra]
        if missing:
            raise ValueError(f"demonstration {i} has no {missing} columns: the joint-space CDS learns from the "
                             "recorded joints (write demonstrations with scripts/demos.py)")
        q_head, q_arm = d.extra["q_head"], d.extra["q_arm"]
        dt = float(np.mean(np.diff(d.t)))
        xi_e = q_head - q_head[-1]
        xi_a = q_arm - q_arm[-1]
        dq_head = d.extra.get("dq_head", np.gradient(q_head, dt, axis=0))
        dq_arm = d.extra.get("dq_arm", np.gradient(q_arm, dt, axis=0))
        if neck_roll_jitter > 0 and np.ptp(xi_e[:, 1]) == 0.0:
            # a decaying jitter (0 at the end: the attractor stays at 0), its velocity consistent with it
            decay = np.linalg.norm(xi_e, axis=1) / max(np.linalg.norm(xi_e[0]), 1e-12)
            roll = neck_roll_jitter * rng.standard_normal() * decay
            xi_e = xi_e.copy()
            dq_head = np.array(dq_head, copy=True)
            xi_e[:, 1] = roll
            dq_head[:, 1] = np.gradient(roll, dt)
        extra = dict(d.extra)
        extra["q_t"], extra["x_t"] = q_head[-1].copy(), q_arm[-1].copy()
        out.append(Demo(t=d.t, xi_e=xi_e, xi_a=xi_a, xi_h=d.xi_h, xi_e_dot=np.asarray(dq_head),
                        xi_a_dot=np.asarray(dq_arm), xi_h_dot=d.xi_h_dot, extra=extra))
    return out


def train_cds_joint(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Task ``cds_joint`` (``configs/task/cds_joint.yaml``): the five joint-space blocks -> ``<ckpt_dir>/cds_joint.pt``,
    reproduction errors on the training and held-out demonstrations (rad)."""
    from hydra.utils import to_absolute_path

    from vmtorch.models.cds_training import fit_cds, plot_states, reproduction_errors
    from vmtorch.models.training import checkpoint_path, output_dir

    t = cfg.task
    data = None if OmegaConf.is_missing(cfg, "data") else cfg.get("data")
    src = to_absolute_path(str(data if data else t.demos))
    demos = joint_space_demos(load_demos(src), float(t.neck_roll_jitter), int(cfg.seed))
    n_val = int(t.get("n_val", 0))
    if not 0 <= n_val < len(demos):
        raise ValueError(f"task.n_val={n_val} must leave at least one training demonstration (have {len(demos)})")
    train_d, val_d = demos[: len(demos) - n_val], demos[len(demos) - n_val:]
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model, info = fit_cds(train_d, OmegaConf.to_container(t.n_components, resolve=True), psi_e=str(t.psi_e),
                          psi_a=str(t.psi_a), seed=int(cfg.seed), seds=OmegaConf.to_container(t.seds, resolve=True),
                          alpha_beta=OmegaConf.to_container(t.alpha_beta, resolve=True),
                          progress=bool(t.get("progress", False)))
    fit_s = time.perf_counter() - t0
    if model.state_representation != JOINT_STATE_REPRESENTATION:
        raise RuntimeError(f"the fitted model has dims {model.dims}, expected the joint-space (6, 7, 9)")
    ckpt = checkpoint_path(cfg, f"{t.name}.pt")
    save_cds(ckpt, model, config=OmegaConf.to_container(cfg, resolve=True),
             extra={"demos": str(src), "n_train": len(train_d), "n_val": len(val_d)})
    metrics: dict[str, Any] = {"n_demos": len(demos), "n_train": len(train_d), "n_val": len(val_d), "fit_s": fit_s}
    for b in ("eye", "arm", "hand"):
        metrics[f"{b}_stable"] = bool(info[b]["stable"])
    for k, v in reproduction_errors(model, train_d).items():
        metrics[f"train_{k}"] = v
    for k, v in (reproduction_errors(model, val_d).items() if val_d else ()):
        metrics[f"val_{k}"] = v
    if t.get("plot", True):
        plot_states(model, val_d or train_d, out / "cds_joint_reproduction.png",
                    titles=("|xi_e| head joints [rad]", "|xi_a| arm joints [rad]", "|xi_h| hand [rad]"),
                    suptitle="joint-space CDS (full couplings): kinematic rollouts from the demonstrations' first states")
    print(f"[cds_joint] {len(train_d)} demos, fit {fit_s:.1f} s -> {ckpt}; arm RMSE {metrics['train_arm_rmse']:.4f} rad")
    return metrics, {"model": model, "checkpoint": ckpt, "info": info}
