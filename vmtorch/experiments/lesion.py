"""Virtual lesion of the arm-hand coupling (thesis 4.4.2, Figure 4.4, Rand et al. 2000); ``scripts/lesion.py``.

The arm-hand coupling block of the joint-space CDS (``checkpoints/cds_joint.pt``, Algorithm 2; the dentate-
interpositus of the thesis' model) is removed (:meth:`vmtorch.models.cds.CDS.with_lesion`): its desired hand state
is 0, so the hand DS evolves on its own from the start of the movement, as if arm and hand were independent.

**Kinematics** (``kinematic`` section): for every demonstration's start state (the held-out ones and the training
ones, each listed), the coupled and the lesioned CDS are rolled out (kinematic plant, ``dt`` in ``substeps``); the
hand motors ``h_t + xi_h`` (``h_t`` each demo's own hand attractor, of the kind the checkpoint was trained with:
the pre-grasp aperture of the shipped model, :func:`vmtorch.models.cds_joint_training.load_joint_cds`) are set on
the simulated hand (pybullet, no physics) and the **grip aperture** is the distance between the tips of the thumb
and the index finger (the demonstrations: their recorded hand, opening and closing). Time is normalised by the
arm's transport time (the same arm trajectory in both conditions: the arm is the hand's master): ``t_norm = t / T``
with ``T`` the time at which ``|xi_a|`` falls below ``transport_frac`` of its start. The aperture is normalised per
trial to 0 (start posture) .. 100 % (maximum grip aperture), as thesis Fig. 4.4. ``mga_time_*`` are the medians
over trials of the normalised time at which the aperture FIRST comes within ``mga_threshold`` (5 %) of its maximum
opening over the transport; ``mga_time_argmax_*`` those of the maximum itself (the definition before 2026-12-13:
ill-posed for a DS that converges exponentially to an open attractor, whose aperture creeps up to the end of the
window). ``mga_shift_fraction = mga_time_coupled - mga_time_lesioned`` (in units of the movement time: Rand et al.
report ~0.2 earlier in cerebellar patients), ``mga_shift_fraction_argmax`` the same for the argmax times;
``mga_shift_relative`` divides the shift by the coupled time.

**Grasps** (``grasp`` section, optional): closed-loop reach-and-grasp trials on pybullet with the joint-space
controller (:mod:`vmtorch.control.joint_controller`), coupled and lesioned on the same targets:
``success_rate_coupled``, ``success_rate_lesioned``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from omegaconf import DictConfig

__all__ = ["GripAperture", "grip_profiles", "mga_statistics", "run_lesion"]


class GripAperture:
    """Thumb-index tip distance [m] of 9 hand motor postures on the simulated iCub hand (kinematic resets)."""

    def __init__(self, robot=None):
        if robot is None:
            from vmtorch.sim.robot import ICub

            robot = ICub()
            self._own = True
        else:
            self._own = False
        self.robot = robot

    def _tip(self, link: str) -> np.ndarray:
        import pybullet as p

        s = p.getLinkState(self.robot.id, self.robot.link_index(link), computeForwardKinematics=True,
                           physicsClientId=self.robot.client)
        # the distal segment is a box from its link origin to its tip with the centre of mass in the middle
        return 2.0 * np.asarray(s[0]) - np.asarray(s[4])

    def __call__(self, q_hand: np.ndarray) -> np.ndarray:
        """q_hand (T, 9) motor angles -> (T,) apertures."""
        from vmtorch.sim import joints as J

        lo, hi = J.limits("hand")
        out = np.empty(len(q_hand))
        for i, q in enumerate(np.asarray(q_hand, float)):
            self.robot.reset_joints("hand", np.clip(q, lo, hi))
            out[i] = np.linalg.norm(self._tip("r_thumb_3") - self._tip("r_index_3"))
        return out

    def close(self) -> None:
        if self._own:
            self.robot.close()


def grip_profiles(model, demos: Sequence, q_grasp: np.ndarray | None, aperture: GripAperture, dt: float = 0.04,
                  substeps: int = 4, duration_s: float = 3.0, transport_frac: float = 0.05,
                  mga_threshold: float = 0.05) -> list[dict]:
    """Coupled vs lesioned kinematic rollouts from the demos' start states (module docstring): per demo the time
    (s), the normalised time, the arm state norm, the aperture (m) and the 0-100 % aperture of both conditions.

    ``q_grasp``: the hand attractor the model's ``xi_h`` is relative to; None: each demo's own ``extra["h_t"]``
    (:func:`vmtorch.models.cds_joint_training.joint_space_demos`). The demonstration's aperture is measured on its
    recorded hand motors (``extra["q_hand"]``, opening AND closing) when present."""
    if not 0.0 <= mga_threshold < 1.0:
        raise ValueError(f"mga_threshold must be in [0, 1), got {mga_threshold}")
    lesioned = model.with_lesion("arm_hand")
    fz = {"coupled": model.frozen(), "lesioned": lesioned.frozen()}
    h = dt / max(1, int(substeps))
    n = int(np.ceil(duration_s / h))
    x0 = [torch.as_tensor(np.stack([getattr(d, k)[0] for d in demos]), dtype=model.dtype)
          for k in ("xi_e", "xi_a", "xi_h")]
    rolls = {c: f.rollout(*x0, h, n) for c, f in fz.items()}
    t = np.arange(n + 1) * h
    rows = []
    for i in range(len(demos)):
        a = rolls["coupled"].xi_a[i].norm(dim=1).numpy()
        below = np.flatnonzero(a <= transport_frac * a[0])
        T = t[below[0]] if len(below) else t[-1]
        row: dict[str, Any] = {"t": t, "t_norm": t / T, "transport_s": float(T), "arm": a}
        d = demos[i]
        h_t = np.asarray(d.extra["h_t"] if q_grasp is None else q_grasp, float)
        for c, r in rolls.items():
            row.update(_aperture_stats(c, aperture(h_t + r.xi_h[i].numpy()), t, T, mga_threshold))
        # the demonstration itself, measured the same way (reference for the coupled model)
        ad = np.linalg.norm(d.xi_a, axis=1)
        below = np.flatnonzero(ad <= transport_frac * ad[0])
        Td = d.t[below[0]] if len(below) else d.t[-1]
        row["t_norm_demo"] = d.t / Td
        q_demo = d.extra["q_hand"] if "q_hand" in d.extra else h_t + d.xi_h
        row.update(_aperture_stats("demo", aperture(q_demo), d.t, Td, mga_threshold))
        rows.append(row)
    return rows


def _aperture_stats(c: str, ap: np.ndarray, t: np.ndarray, T: float, mga_threshold: float = 0.05,
                    min_opening_m: float = 1e-3) -> dict:
    """Aperture (m), its 0-100 % normalisation over the transport and the normalised MGA time of one condition.

    Two MGA times (both over ``t <= T``, the transport; module docstring): ``mga_time_*`` the FIRST time the
    aperture is within ``mga_threshold`` of its maximum opening (``ap >= ap0 + (1 - thr) (max - ap0)``; a DS that
    converges exponentially to an open attractor creeps up for ever, so its argmax is the end of the window, not
    the end of the opening), and ``mga_time_argmax_*`` the time of the maximum itself (the definition before
    2026-12-13; the same as the threshold one for ``mga_threshold=0``). A hand that never opens more than
    ``min_opening_m`` beyond its start has its maximum at the start (MGA times 0, ``opened_*`` False) and a
    profile in % of its start aperture minus 100 (it only closes)."""
    m = t <= T  # the grip closes on the object at the end of the transport; Rand et al. normalise the reach
    i = int(np.argmax(ap[m]))
    opening = float(ap[m].max() - ap[0])
    opened = opening > min_opening_m
    pct = 100.0 * (ap - ap[0]) / opening if opened else 100.0 * ap / max(ap[0], 1e-9) - 100.0
    j = int(np.argmax(ap[m] >= ap[0] + (1.0 - mga_threshold) * opening)) if opened else 0
    return {f"aperture_{c}": ap, f"aperture_pct_{c}": pct, f"mga_time_{c}": float(t[m][j] / T) if opened else 0.0,
            f"mga_time_argmax_{c}": float(t[m][i] / T) if opened else 0.0,
            f"opened_{c}": bool(opened), f"max_opening_m_{c}": max(opening, 0.0)}


def mga_statistics(rows: Sequence[dict]) -> dict[str, float]:
    """Medians of the normalised MGA times over trials and the shift (module docstring)."""
    c = np.array([r["mga_time_coupled"] for r in rows])
    lz = np.array([r["mga_time_lesioned"] for r in rows])
    mc, ml = float(np.median(c)), float(np.median(lz))
    out = {"mga_time_coupled": mc, "mga_time_lesioned": ml, "mga_shift_fraction": mc - ml,
           "mga_shift_relative": (mc - ml) / mc if mc > 0 else 0.0,
           "mga_earlier_in_lesioned_rate": float(np.mean(lz < c)), "n_profiles": len(rows)}
    if "mga_time_argmax_coupled" in rows[0]:
        ca = float(np.median([r["mga_time_argmax_coupled"] for r in rows]))
        la = float(np.median([r["mga_time_argmax_lesioned"] for r in rows]))
        out.update({"mga_time_argmax_coupled": ca, "mga_time_argmax_lesioned": la, "mga_shift_fraction_argmax": ca - la})
    for k in ("coupled", "lesioned", "demo"):
        if f"opened_{k}" in rows[0]:
            out[f"opening_rate_{k}"] = float(np.mean([r[f"opened_{k}"] for r in rows]))
            out[f"max_opening_m_{k}_median"] = float(np.median([r[f"max_opening_m_{k}"] for r in rows]))
    if "mga_time_demo" in rows[0]:
        out["mga_time_demo"] = float(np.median([r["mga_time_demo"] for r in rows]))
        if "mga_time_argmax_demo" in rows[0]:
            out["mga_time_argmax_demo"] = float(np.median([r["mga_time_argmax_demo"] for r in rows]))
    return out


def _plot(path: Path, rows: Sequence[dict], stats: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.linspace(0.0, 1.0, 101)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for c, col, lab in (("demo", "0.5", "demonstrations"), ("coupled", "C0", "coupled arm-hand"),
                        ("lesioned", "C3", "lesioned (no arm-hand coupling)")):
        tn = "t_norm_demo" if c == "demo" else "t_norm"
        prof = np.stack([np.interp(grid, r[tn], r[f"aperture_pct_{c}"]) for r in rows])
        for p_ in prof:
            axes[0].plot(100 * grid, p_, color=col, lw=0.5, alpha=0.25)
        axes[0].plot(100 * grid, np.median(prof, 0), color=col, lw=2.5, label=lab)
        axes[0].axvline(100 * np.median([r[f"mga_time_{c}"] for r in rows]), color=col, ls="--", lw=1)
        axes[1].hist([100 * r[f"mga_time_{c}"] for r in rows], bins=np.linspace(0, 100, 21), color=col, alpha=0.6,
                     label=lab)
    axes[0].set_xlabel("normalised time [% of the transport]")
    axes[0].set_ylabel("grip aperture [% of maximum opening]\n(a hand that never opens: % change from its start)")
    axes[0].set_ylim(-60, 110)
    axes[0].legend(fontsize=8)
    thr = 100 * stats.get("mga_threshold", 0.0)
    axes[0].set_title(f"MGA (first within {thr:.0f} % of the max. opening) at {100 * stats['mga_time_coupled']:.0f} % "
                      f"(coupled) vs {100 * stats['mga_time_lesioned']:.0f} % (lesioned)", fontsize=9)
    axes[1].set_xlabel("time of maximum grip aperture [% of the transport]; dashed: medians")
    axes[1].set_ylabel("trials")
    axes[1].legend(fontsize=8)
    fig.suptitle("virtual lesion of the arm-hand coupling (thesis Fig. 4.4; Rand et al. 2000: ~20 % earlier)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_lesion(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Entry point of ``scripts/lesion.py`` (``configs/lesion.yaml``); module docstring."""
    from hydra.utils import to_absolute_path

    from vmtorch.data.demos import ensure_default_demos, load_demos
    from vmtorch.models.cds_joint_training import joint_space_demos, load_joint_cds
    from vmtorch.utils.runs import run_output_dir

    jc = load_joint_cds(to_absolute_path(str(cfg.ckpt)))
    model, hand_attractor = jc.model, jc.hand_attractor
    # the demos' states relative to the same kind of hand attractor as the model's (each demo its own h_t)
    demos = joint_space_demos(load_demos(ensure_default_demos(to_absolute_path(str(cfg.demos)))),
                              hand_attractor=hand_attractor)
    k = cfg.kinematic
    ap = GripAperture()
    try:
        rows = grip_profiles(model, demos, None, ap, dt=float(k.dt), substeps=int(k.substeps),
                             duration_s=float(k.duration_s), transport_frac=float(k.transport_frac),
                             mga_threshold=float(k.get("mga_threshold", 0.05)))
    finally:
        ap.close()
    metrics: dict[str, Any] = dict(mga_statistics(rows))
    metrics["mga_threshold"] = float(k.get("mga_threshold", 0.05))
    n_val = int(cfg.n_val)
    if n_val > 0:
        for key, v in mga_statistics(rows[-n_val:]).items():
            metrics[f"heldout_{key}"] = v
    out = run_output_dir(cfg, "lesion")
    out.mkdir(parents=True, exist_ok=True)
    if cfg.get("plot", True):
        _plot(out / "grip_aperture.png", rows, metrics)
    objects: dict[str, Any] = {"rows": rows, "out_dir": out}
    g = cfg.get("grasp")
    if g is not None and int(g.n_trials) > 0:
        from vmtorch.experiments.joint_eval import lesion_grasp_trials

        res = lesion_grasp_trials(cfg, model)
        metrics.update(res["metrics"])
        objects["grasp"] = res
    print(f"[lesion] MGA {metrics['mga_time_coupled']:.2f} (coupled) vs {metrics['mga_time_lesioned']:.2f} (lesioned) "
          f"of the transport; shift {metrics['mga_shift_fraction']:+.2f}")
    return metrics, objects
