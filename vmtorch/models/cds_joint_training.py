"""The joint-space CDS of thesis 4.3.3 (Algorithm 2) learned from the demonstrations; task ``cds_joint``.

    python scripts/demos.py                          # data/demos (the same demonstrations as task=cds)
    python scripts/train.py task=cds_joint threads=1 # -> checkpoints/cds_joint.pt

States (:data:`vmtorch.models.cds.JOINT_STATE_REPRESENTATION`), all with the attractor at 0, from the joints that
:mod:`vmtorch.data.demos` records with every demonstration:

* ``xi_e = q_c - q_t`` (6): head joints minus the head joints at the end of the demonstration (the gaze fixates
  the target there: the gaze target in head-joint coordinates, Eq. 4.6) [rad];
* ``xi_a = x_c - x_t`` (7): arm joints minus the arm joints at the grasp [rad];
* ``xi_h = h_c - h_t`` (9): hand motors minus the hand attractor ``h_t`` [rad], chosen by ``task.hand_attractor``:

  - ``"mga"`` (the shipped ``cds_joint.pt``): the demonstration's hand at its maximum grip aperture (the pre-grasp
    aperture, just before the closing starts), the hand states after it held there (``xi_h = 0``, velocity 0). The
    hand DS is then the OPENING of the grip, from the start posture to the preshape, paced by the arm through the
    arm-hand coupling; the closing on the object is the controllers' scripted grasp reflex (which the
    chapter-3 and the joint-space controllers run anyway). This is what thesis Fig. 4.4 normalises (0 % = start
    posture, 100 % = maximum grip aperture): with the coupling removed the hand DS opens on its own, earlier.
  - ``"grasp"`` (the model before 2026-12-13): the power-grasp configuration, as in chapter 3 (the hand DS opens
    only through the coupling and the lesioned hand only closes, see ``docs/chapter4.md``).

  The segmentation is of the training states only; ``data/demos`` is unchanged. The sample of the maximum
  aperture is the one farthest from the power grasp in hand-joint space (:func:`mga_index`; in the shipped demos
  it is the sample of the largest thumb-index distance too, ``tests/test_cds_joint.py``). The runtime attractor
  is the mean of the training demonstrations' ``h_t``, stored in the checkpoint (``extra.hand_target``, read by
  :func:`load_joint_cds`); the state-representation tag is unchanged (``xi_h`` is relative to the checkpoint's
  hand target, the power grasp in the old checkpoints).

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
from typing import Any, NamedTuple, Sequence

import numpy as np
from omegaconf import DictConfig, OmegaConf

from vmtorch.data.demos import Demo, load_demos
from vmtorch.models.cds import JOINT_STATE_REPRESENTATION, save_cds

__all__ = ["HAND_ATTRACTORS", "JointCDS", "joint_space_demos", "load_joint_cds", "mga_index", "train_cds_joint"]

HAND_ATTRACTORS = ("grasp", "mga")


def mga_index(xi_h: np.ndarray) -> int:
    """Sample of the maximum grip aperture of a demonstration: the hand state farthest from the grasp
    configuration (``xi_h`` (T, 9) = hand motors minus the power grasp)."""
    xi_h = np.asarray(xi_h, float)
    if xi_h.ndim != 2 or xi_h.shape[1] != 9 or len(xi_h) == 0:
        raise ValueError(f"xi_h must be (T, 9) hand states, got shape {xi_h.shape}")
    return int(np.argmax(np.linalg.norm(xi_h, axis=1)))


class JointCDS(NamedTuple):
    """:func:`load_joint_cds`: the model, its hand attractor (9,) [rad], the attractor kind (:data:`HAND_ATTRACTORS`)
    and the range of the training demonstrations' hand states ``(lo (9,), hi (9,))`` (None in old checkpoints)."""

    model: Any
    hand_target: np.ndarray
    hand_attractor: str
    hand_range: tuple | None


def load_joint_cds(path) -> JointCDS:
    """The joint-space CDS of :func:`train_cds_joint` with its hand attractor (:class:`JointCDS`). Checkpoints
    without ``extra.hand_target`` (before 2026-12-13) have the power grasp (``"grasp"``) and no hand range."""
    from vmtorch.models.cds import load_cds
    from vmtorch.sim.hand import hand_posture
    from vmtorch.utils import load_checkpoint

    model = load_cds(path, expect_representation=JOINT_STATE_REPRESENTATION)
    extra = load_checkpoint(path).get("extra") or {}
    kind = str(extra.get("hand_attractor", "grasp"))
    if kind not in HAND_ATTRACTORS:
        raise ValueError(f"checkpoint {path}: unknown hand_attractor {kind!r}; expected one of {HAND_ATTRACTORS}")
    h_t = np.asarray(extra["hand_target"], float) if "hand_target" in extra else hand_posture("power_grasp")
    if h_t.shape != (9,) or not np.all(np.isfinite(h_t)):
        raise ValueError(f"checkpoint {path}: hand_target must be 9 finite motor angles, got {h_t}")
    rng = None
    if "hand_range" in extra:
        lo, hi = (np.asarray(v, float) for v in extra["hand_range"])
        if lo.shape != (9,) or hi.shape != (9,) or np.any(lo > hi):
            raise ValueError(f"checkpoint {path}: hand_range must be (lo (9,), hi (9,)) with lo <= hi")
        rng = (lo, hi)
    return JointCDS(model, h_t, kind, rng)


def joint_space_demos(demos: Sequence[Demo], neck_roll_jitter: float = 0.0, seed: int = 0,
                      hand_attractor: str = "grasp") -> list[Demo]:
    """Demonstrations in the joint-space states (module docstring); the head and arm target joints are each demo's
    last sample, the hand attractor ``extra["h_t"]`` its power grasp (``hand_attractor="grasp"``) or its hand at
    the maximum grip aperture (``"mga"``, the hand states after that sample held there).

    Raises ValueError when a demonstration lacks the ``q_head``/``q_arm`` joint columns or for an unknown
    ``hand_attractor``."""
    if hand_attractor not in HAND_ATTRACTORS:
        raise ValueError(f"hand_attractor must be one of {HAND_ATTRACTORS}, got {hand_attractor!r}")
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
        q_hand = np.asarray(d.extra["q_hand"], float) if "q_hand" in d.extra else None
        h_grasp = (q_hand[-1] - d.xi_h[-1]) if q_hand is not None else None
        xi_h, xi_h_dot = d.xi_h, d.xi_h_dot
        if hand_attractor == "mga":
            i_m = mga_index(d.xi_h)
            h_rel = d.xi_h[i_m].copy()  # the MGA hand relative to the grasp configuration
            xi_h = d.xi_h[np.minimum(np.arange(len(d.t)), i_m)] - h_rel
            xi_h_dot = np.gradient(xi_h, dt, axis=0)
            xi_h_dot[i_m:] = 0.0  # held at the attractor (the closing is the grasp reflex's)
            extra["mga_index"] = i_m
            extra["h_t"] = None if h_grasp is None else h_grasp + h_rel
        else:
            extra["h_t"] = h_grasp
        extra["hand_attractor"] = hand_attractor
        out.append(Demo(t=d.t, xi_e=xi_e, xi_a=xi_a, xi_h=xi_h, xi_e_dot=np.asarray(dq_head),
                        xi_a_dot=np.asarray(dq_arm), xi_h_dot=xi_h_dot, extra=extra))
    return out


def train_cds_joint(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Task ``cds_joint`` (``configs/task/cds_joint.yaml``): the five joint-space blocks -> ``<ckpt_dir>/cds_joint.pt``,
    reproduction errors on the training and held-out demonstrations (rad)."""
    from hydra.utils import to_absolute_path

    from vmtorch.models.cds_training import fit_cds, plot_states, reproduction_errors, split_validation
    from vmtorch.models.training import checkpoint_path, output_dir

    t = cfg.task
    data = None if OmegaConf.is_missing(cfg, "data") else cfg.get("data")
    src = to_absolute_path(str(data if data else t.demos))
    hand_attractor = str(t.get("hand_attractor", "grasp"))
    demos = joint_space_demos(load_demos(src), float(t.neck_roll_jitter), int(cfg.seed), hand_attractor)
    train_d, val_d = split_validation(demos, int(t.get("n_val", 0)))
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model, info = fit_cds(train_d, OmegaConf.to_container(t.n_components, resolve=True), psi_e=str(t.psi_e),
                          psi_a=str(t.psi_a), seed=int(cfg.seed), seds=OmegaConf.to_container(t.seds, resolve=True),
                          alpha_beta=OmegaConf.to_container(t.alpha_beta, resolve=True),
                          progress=bool(t.get("progress", False)))
    hold = int(t.get("hand_fit_hold_samples", 3))
    if hand_attractor == "mga" and hold >= 0:
        # the hand DS learns the opening only (up to the MGA and `hold` samples at the attractor): the held tail
        # (xi_h = 0 for ~40 % of every demo) would otherwise pile up at the origin and make the SEDS covariances
        # near-singular (its stability certificate then fails on round-off); the arm-hand coupling keeps every sample
        from vmtorch.models.seds import fit_seds, stability_certificate

        cut = [d.extra["mga_index"] + 1 + hold for d in train_d]
        opts = OmegaConf.to_container(t.seds, resolve=True)
        eps = opts.pop("eps")
        eps_h = float(eps["hand"] if isinstance(eps, dict) else eps)
        hand, _ = fit_seds(np.concatenate([d.xi_h[:c] for d, c in zip(train_d, cut)]),
                           np.concatenate([d.xi_h_dot[:c] for d, c in zip(train_d, cut)]),
                           int(t.n_components.hand), seed=int(cfg.seed), progress=bool(t.get("progress", False)),
                           eps=eps_h, **opts)
        model.hand = hand  # float64 like the other blocks (fit_seds default)
        info["hand"]["stable"] = stability_certificate(hand)["stable"]
        info["hand"]["fit_samples"] = int(sum(cut))
    fit_s = time.perf_counter() - t0
    if model.state_representation != JOINT_STATE_REPRESENTATION:
        raise RuntimeError(f"the fitted model has dims {model.dims}, expected the joint-space (6, 7, 9)")
    ckpt = checkpoint_path(cfg, f"{t.name}.pt")
    h_ts = [d.extra["h_t"] for d in train_d]
    if any(h is None for h in h_ts):
        raise ValueError(f"the demonstrations in {src} have no q_hand columns: the hand attractor needs the recorded "
                         "hand motors (write demonstrations with scripts/demos.py)")
    hand_target = np.mean(np.stack(h_ts), axis=0)  # the runtime attractor (each demo has its own)
    hands = np.concatenate([d.extra["h_t"] + d.xi_h for d in train_d])  # the demonstrated hand postures
    hand_range = [hands.min(0).tolist(), hands.max(0).tolist()]
    save_cds(ckpt, model, config=OmegaConf.to_container(cfg, resolve=True),
             extra={"demos": str(src), "n_train": len(train_d), "n_val": len(val_d), "hand_attractor": hand_attractor,
                    "hand_target": hand_target.tolist(), "hand_range": hand_range})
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
