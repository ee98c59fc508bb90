"""Evaluation suites of the joint-space controller (Algorithm 2): ``suite=reach_joint``, ``suite=perturb_target_joint``.

The scenarios ARE those of the chapter-3 suites: ``configs/suite/reach_joint.yaml`` pulls ``suite=reach`` in as
``suite.chapter3`` (Hydra defaults entry ``reach@chapter3``; ``perturb_target_joint``: ``perturb_target@chapter3``),
and the trials are drawn and set up by ``reach_eval``'s own ``_sample_scenario`` and ``set_up_trial`` from it (trial i
seeded with ``seed + i``: the same glass, support column, palm start and gaze point; only the start head posture
differs: the babbling's eye/neck split (``vmtorch.sim.fixation``) instead of the gaze IK, the posture family of the
gaze map). They run with :class:`vmtorch.control.joint_controller.JointCDSController` and, in the same run and on
the same scenarios, with the chapter-3 :class:`~vmtorch.control.CDSController` configured exactly as ``suite.chapter3``
(``compare_cartesian: true``; its keys carry the prefix ``cartesian_``). :func:`load_suite` reads such a suite
outside Hydra's compose (inside a running Hydra app, e.g. ``scripts/lesion.py``).
The issue-4 keys (``success_rate``, ``time_to_grasp_s_median``, ``gaze_lead_ms_median``,
``gaze_arm_correlation_median``, ``mga_time_norm_median``, ``hand_reopen_rad_median`` for the perturbation) are
computed by the same :func:`~vmtorch.experiments.reach_eval.trial_summary`; the coordination profiles of both
controllers are plotted side by side (``coordination.png``).

Time per control cycle (``control_ms_median``): the controller's computation in one cycle without vision and
physics -- chapter 3: the five CDS blocks + gaze IK + arm IK every cycle; chapter 4: the five blocks every cycle,
the IMLE maps (and, in ``feedback`` mode, one arm IK refinement) only at the first pass and on perturbations.
``control_ms_mean`` includes those rare cycles. ``gaze_leads_rate`` is computed as in ``reach_eval`` over the trials
where the lead is defined (NaN, i.e. left out of ``metrics.json``, when none); ``gaze_lead_measured_n`` counts them. Also ``map_reach_error_m_median``: the palm distance of the gaze-
arm map's arm target from the grasp position (forward kinematics), the accuracy the open-loop mode relies on.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from vmtorch.utils.config import to_container
from vmtorch.utils.paths import CONFIGS

__all__ = ["evaluate_reach_joint", "evaluate_perturb_target_joint", "run_joint_trials", "lesion_grasp_trials"]



def _build(suite: Mapping[str, Any], lesion: bool = False):
    """Robot, scene and JointCDSController of one worker."""
    from vmtorch.control.joint_controller import JointCDSController
    from vmtorch.experiments.reach_eval import _world
    from vmtorch.models.cds_joint_training import load_joint_cds
    from vmtorch.models.imle_training import GAZE_ARM_KIND, GAZE_KIND, load_map

    ctl_cfg = dict(suite["controller"])
    # the chapter-3 suite's robot, scene and vision (the joint controller's q_torso_deg is the chapter-3 one)
    robot, scene, vision = _world(suite["chapter3"])
    jc = load_joint_cds(suite["ckpt"])
    model = jc.model
    if lesion:
        model = model.with_lesion("arm_hand")
    gaze_map, payload = load_map(suite["gaze_map"], GAZE_KIND)
    gaze_arm_map, _ = load_map(suite["gaze_arm_map"], GAZE_ARM_KIND)
    ctl = JointCDSController(robot, scene, model, gaze_map, gaze_arm_map, vision, config=ctl_cfg,
                             gaze_context=payload["config"]["task"]["context_joints"], hand_target=jc.hand_target,
                             hand_range=jc.hand_range)
    from vmtorch.sim.fixation import Fixator

    vsign = float((payload["config"]["task"].get("kinematic") or {}).get("version_sign", 1.0))  # the map's split rule
    ctl.fixator = Fixator(kinematics=ctl.kin, intrinsics=(robot.intrinsics["left"], robot.intrinsics["right"]),
                          version_sign=vsign)
    # warm-up: the first inverse query of an IMLE map builds its cached factors; keep that out of the cycle timings
    ctl.arm_target(ctl.gaze_target(np.array([-0.3, 0.1, 0.0]), np.radians([-25.0, 0, 0, -15.0, 0, 12.0])))
    return robot, scene, ctl


def _set_up(ctl, robot, scene, sc: Mapping[str, Any], chapter3: Mapping[str, Any], perturb: bool):
    """The chapter-3 suites' start (:func:`vmtorch.experiments.reach_eval.set_up_trial`: glass on the table or its
    support column, palm at the start offset in the start orientation, relaxed hand, perturbation), then the gaze on
    the scenario's gaze point with the gaze map's eye/neck split. Returns ``(glass centre, start IK success)``."""
    from vmtorch.experiments.reach_eval import set_up_trial

    c, start_ok = set_up_trial(ctl, robot, scene, sc, chapter3, perturb)
    # the gaze starts fixating the scenario's gaze point with the eye/neck split of the babbling (the posture family
    # the IMLE gaze map was learned from; the chapter-3 suites use the gaze IK, whose eye-heavy postures the map
    # reports as out of its domain); set_up_trial's gaze IK posture stays if the fixation fails
    fx = ctl.fixator.solve(sc["gaze_point"], robot.joints("torso"))
    if bool(fx.success):
        robot.reset_joints("head", fx.q_head.numpy())
    return c, start_ok


def load_suite(name: str) -> dict:
    """``configs/suite/<name>.yaml`` with its defaults entries ``<suite>@<key>`` (e.g. ``reach@chapter3``) merged
    as Hydra composes them, for callers inside a running Hydra app (no second compose; ``scripts/lesion.py``) and
    the tests. Resolved plain dict."""
    raw = OmegaConf.load(CONFIGS / "suite" / f"{name}.yaml")
    defaults = list(raw.pop("defaults", []) or [])
    base = OmegaConf.create()
    for entry in defaults:
        entry = str(entry)
        if entry == "_self_":
            continue
        opt, _, key = entry.partition("@")
        if not key:
            raise ValueError(f"{name}.yaml: defaults entry {entry!r} is not of the form <suite>@<key>")
        base = OmegaConf.merge(base, {key: load_suite(opt)})
    return to_container(OmegaConf.merge(base, raw))


def _joint_summary(r, dt: float) -> dict:
    from vmtorch.experiments.reach_eval import trial_summary

    s = trial_summary(r, dt)
    tm = r.timings_ms
    if tm and len(tm.get("cds", [])):
        per = np.array(tm["cds"]) + np.array(tm["gaze_map"]) + np.array(tm["arm_map"]) + np.array(tm["arm_ik"])
        s["control_ms_median"] = float(np.median(per))
        s["control_ms_mean"] = float(np.mean(per))
        nz = lambda v: [x for x in v if x > 0] or [np.nan]  # noqa: E731
        s["gaze_map_ms"] = float(np.median(nz(tm["gaze_map"])))
        s["arm_map_ms"] = float(np.median(nz(tm["arm_map"])))
        s["arm_ik_refine_ms"] = float(np.median(nz(tm["arm_ik"])))
        s["vision_cycles_rate"] = float(np.mean([v > 1.0 for v in tm["vision"]]))
    L = r.log
    if len(L.get("reach_err_m", [])):
        s["map_reach_error_m"] = float(L["reach_err_m"][0])  # palm of the gaze-arm map's target vs the target
        s["gaze_target_error_m"] = float(L["gaze_target_err_m"][0])  # fixation point of q_t vs the target
    return s


def _worker(args) -> list[dict]:
    suite, indices, seed, perturb, keep_logs, lesion = args[:6]
    images = bool(args[6]) if len(args) > 6 else True  # external-view frames of the first trial with the logs
    torch.set_num_threads(1)
    from vmtorch.experiments.reach_eval import _reopen, _sample_scenario

    robot, scene, ctl = _build(suite, lesion)
    out = []
    try:
        for i in indices:
            rng = np.random.default_rng(int(seed) + int(i))
            sc = _sample_scenario(rng, suite["chapter3"], perturb)
            c, start_ok = _set_up(ctl, robot, scene, sc, suite["chapter3"], perturb)
            try:
                r = ctl.run_trial(record_images=keep_logs and images and i == indices[0])
            except ValueError as err:
                out.append({"trial": int(i), "outcome": "error", "success": False, "error": str(err),
                            "target": c.tolist(), "time_to_grasp_s": float("nan"),
                            "final_palm_error_m": float("nan"), "lift_m": 0.0})
                continue
            summ = _joint_summary(r, ctl.cfg.dt)
            summ.update({"trial": int(i), "target": c.tolist(), "start_ok": start_ok})
            if perturb:
                pert = scene.perturbations[0]
                summ["perturbation_fired"] = bool(pert.fired)
                summ["jump_alternative_used"], summ["jump_clear"] = int(pert.alternative_used), bool(pert.clear)
                summ.update(_reopen(r, pert, robot.timestep_s, ctl.n_sub))
            if keep_logs:
                summ["log"] = {k: v for k, v in r.log.items()}
                summ["timings_ms"] = r.timings_ms
            out.append(summ)
    finally:
        robot.close()
    return out


def run_joint_trials(suite: Mapping[str, Any], n_trials: int, seed: int, perturb: bool, n_workers: int = 1,
                     keep_logs: bool = False, progress: bool = True, lesion: bool = False,
                     record_images: bool = True) -> list[dict]:
    """``n_trials`` trials of the joint-space controller (``n_workers`` processes); per-trial summaries by trial
    (with ``keep_logs`` their per-cycle logs, and external-view frames of each worker's first trial unless
    ``record_images`` is False)."""
    from tqdm.auto import tqdm

    suite = to_container(suite)
    n_workers = max(1, min(int(n_workers), int(n_trials)))
    if n_workers == 1:
        res = []
        for i in tqdm(range(n_trials), desc="joint-space trials", disable=not progress):
            res += _worker((suite, [i], seed, perturb, keep_logs, lesion, record_images))
    else:
        import multiprocessing as mp

        jobs = [(suite, list(range(k, n_trials, n_workers)), seed, perturb, keep_logs, lesion, record_images)
                for k in range(n_workers)]
        with mp.get_context("spawn").Pool(n_workers) as pool:
            res = [r for part in tqdm(pool.imap_unordered(_worker, jobs), total=len(jobs), desc="workers",
                                      disable=not progress) for r in part]
    return sorted(res, key=lambda r: r["trial"])


def _median(rows, key):
    v = [r[key] for r in rows if key in r and r[key] is not None and np.isfinite(r[key])]
    return float(np.median(v)) if v else float("nan")


def _metrics(rows, perturb: bool, joint: bool) -> dict:
    succ = np.array([r["success"] for r in rows])
    lead = np.array([r.get("gaze_lead_ms", np.nan) for r in rows])
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    m = {"success_rate": float(succ.mean()), "n_trials": len(rows),
         "time_to_grasp_s_median": _median([r for r in rows if r["success"]], "time_to_grasp_s"),
         "final_palm_error_m_median": _median(rows, "final_palm_error_m"),
         "gaze_lead_ms_median": _median(rows, "gaze_lead_ms"),
         # as reach_eval: over the trials where the lead is defined (NaN, i.e. left out, when it is in none)
         "gaze_leads_rate": float(np.mean(lead[np.isfinite(lead)] > 0)) if np.isfinite(lead).any() else float("nan"),
         "gaze_lead_measured_n": int(np.isfinite(lead).sum()),
         "gaze_arm_correlation_median": _median(rows, "gaze_arm_correlation"),
         "mga_time_norm_median": _median(rows, "mga_time_norm"),
         "vision_ms_median": _median(rows, "vision_ms_median"),
         "cds_cycle_ms_median": _median(rows, "cds_cycle_ms_median"),
         "arm_ik_ms_median": _median(rows, "arm_ik_ms_median"),
         **{f"outcome_{k}_n": v for k, v in sorted(outcomes.items())}}
    if joint:
        for k in ("control_ms_median", "control_ms_mean", "gaze_map_ms", "arm_map_ms", "arm_ik_refine_ms",
                  "vision_cycles_rate", "map_reach_error_m", "gaze_target_error_m"):
            m[f"{k}_median" if not k.endswith(("median", "mean")) else k] = _median(rows, k)
    else:
        m["gaze_ik_ms_median"] = _median(rows, "gaze_ik_ms_median")
        m["control_ms_median"] = float(np.nansum([m["cds_cycle_ms_median"], m["gaze_ik_ms_median"],
                                                  m["arm_ik_ms_median"]]))
    if perturb:
        m["perturbation_fired_rate"] = float(np.mean([r.get("perturbation_fired", False) for r in rows]))
        m["jump_alternative_used_n"] = int(sum(r.get("jump_alternative_used", 0) > 0 for r in rows))
        m["hand_reopen_rad_median"] = _median(rows, "hand_reopen_rad")
    return {k: v for k, v in m.items() if not isinstance(v, float) or np.isfinite(v)}  # no NaN in metrics.json


def _evaluate(cfg: DictConfig, perturb: bool) -> tuple[dict, dict]:
    from hydra.utils import to_absolute_path

    from vmtorch.experiments.evaluate import trial_suite_setup

    s = to_container(cfg.suite)
    for key in ("ckpt", "gaze_map", "gaze_arm_map"):
        s[key] = to_absolute_path(str(s[key]))
    if not OmegaConf.is_missing(cfg, "ckpt") and cfg.get("ckpt"):
        s["ckpt"] = to_absolute_path(str(cfg.ckpt))
    out, n = trial_suite_setup(cfg)
    t0 = time.perf_counter()
    rows = run_joint_trials(s, n, int(cfg.seed), perturb, int(s["n_workers"]), keep_logs=bool(s["plot"]),
                            progress=bool(s.get("progress", True)))
    metrics = _metrics(rows, perturb, joint=True)
    metrics["mode"] = str(s["controller"].get("mode", "feedback"))
    metrics["wall_s"] = time.perf_counter() - t0
    cart_rows = None
    if s.get("compare_cartesian", True):
        from vmtorch.experiments.reach_eval import run_trials

        cs = dict(s["chapter3"])  # suite=reach / suite=perturb_target itself, its controller included
        for key in ("n_trials", "n_workers", "plot", "progress"):
            cs[key] = s[key]
        cart_rows = run_trials(cs, to_absolute_path(str(s["cartesian_ckpt"])), n, int(cfg.seed), perturb,
                               n_workers=int(s["n_workers"]), keep_logs=bool(s["plot"]),
                               progress=bool(s.get("progress", True)))
        for k, v in _metrics(cart_rows, perturb, joint=False).items():
            metrics[f"cartesian_{k}"] = v
        if "control_ms_median" in metrics and "cartesian_control_ms_median" in metrics:
            metrics["control_speedup_vs_cartesian"] = (metrics["cartesian_control_ms_median"] /
                                                       max(metrics["control_ms_median"], 1e-9))
    (out / "trials.json").write_text(json.dumps([{k: v for k, v in r.items() if k not in ("log", "timings_ms")}
                                                 for r in rows], indent=1, default=float))
    if s["plot"]:
        _plot_coordination(out / "coordination.png", rows, cart_rows, perturb)
    name = "perturb_target_joint" if perturb else "reach_joint"
    print(f"[{name}] joint-space success {metrics['success_rate']:.2f}"
          + (f", Cartesian {metrics['cartesian_success_rate']:.2f}" if cart_rows else "")
          + f" over {n} trials; control {metrics.get('control_ms_median', float('nan')):.2f} ms/cycle")
    return metrics, {"trials": rows, "cartesian_trials": cart_rows}


def evaluate_reach_joint(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``reach_joint`` (``configs/suite/reach_joint.yaml``)."""
    return _evaluate(cfg, perturb=False)


def evaluate_perturb_target_joint(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``perturb_target_joint`` (``configs/suite/perturb_target_joint.yaml``)."""
    return _evaluate(cfg, perturb=True)


def _plot_coordination(path: Path, rows, cart_rows, perturb: bool) -> None:
    """Normalised gaze error, palm distance and grip (desired hand distance) over time, both controllers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = [("joint space (Alg. 2)", rows, "C0")] + ([("Cartesian (Alg. 1)", cart_rows, "C1")] if cart_rows else [])
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    for lab, rs, col in sets:
        first = True
        for r in rs[:8]:
            L = r.get("log")
            if not L or len(L.get("t", [])) < 2:
                continue
            t = L["t"]
            for ax, key in zip(axes, ("xi_e", "xi_a", "xi_h")):
                v = np.linalg.norm(L[key], axis=1)
                ax.plot(t, v / (v[0] if key != "xi_h" and v[0] > 0 else 1.0), col, lw=1, alpha=0.7,
                        label=lab if first and key == "xi_e" else None)
            first = False
    for ax, title in zip(axes, ("|retinal error| / start", "|palm - grasp| / start", "|xi_h| [rad] (hand)")):
        ax.set_title(title)
        ax.set_xlabel("t [s]")
    axes[0].legend(fontsize=8)
    fig.suptitle(("perturb_target" if perturb else "reach") + ": coordination profiles, same scenarios")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def lesion_grasp_trials(cfg: DictConfig, model=None) -> dict:
    """Closed-loop grasps (suite ``reach_joint``'s scenarios) with the coupled and the arm-hand-lesioned joint-space
    CDS: ``success_rate_coupled``, ``success_rate_lesioned`` (``scripts/lesion.py``, ``grasp`` section)."""
    from hydra.utils import to_absolute_path

    s = load_suite("reach_joint")  # (called inside a Hydra app: no compose)
    s["ckpt"] = to_absolute_path(str(cfg.ckpt))
    for key in ("gaze_map", "gaze_arm_map"):
        s[key] = to_absolute_path(str(s[key]))
    s["controller"]["mode"] = str(cfg.grasp.mode)
    n = int(cfg.grasp.n_trials)
    res = {}
    for cond, les in (("coupled", False), ("lesioned", True)):
        rows = run_joint_trials(s, n, int(cfg.seed), False, int(cfg.grasp.get("n_workers", 1)), progress=False,
                                lesion=les, keep_logs=True, record_images=False)  # logs: the closed-loop grip timing
        res[cond] = rows
    metrics = {f"success_rate_{c}": float(np.mean([r["success"] for r in rows])) for c, rows in res.items()}
    for c, rows in res.items():
        for o in sorted({r["outcome"] for r in rows}):
            metrics[f"outcome_{c}_{o}_n"] = int(sum(r["outcome"] == o for r in rows))
    metrics["grasp_n_trials"] = n
    return {"metrics": metrics, "trials": res}
