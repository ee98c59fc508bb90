"""Evaluation suites of the CDS controller: ``python scripts/evaluate.py suite=reach`` / ``suite=perturb_target``.

``reach`` (thesis 3.3.2, "the most demanding experiment"): in every trial the glass is placed at a random position
in the workspace box in front of the robot, the palm starts from a random posture behind and to the right of it
(the start region of the demonstrations) with the gaze on a random point 5-12 cm from the glass, and the closed
loop of :class:`vmtorch.control.CDSController` runs until the glass is lifted and held (success), or a timeout.

``perturb_target`` (Fig. 3.5, 3.7): the same, and the glass jumps by 5-10 cm (horizontal, random direction away
from the approaching hand, kept inside the workspace box) when the palm comes within a trigger distance of it; the hand must re-open as the target
moves away (``hand_reopen_rad_median``: largest increase of the desired hand distance from the grasp
configuration after the jump).

Coordination (per trial, then the median): ``gaze_lead_ms`` = time at which the palm distance ``|xi_a|`` falls
below 10 % of its start minus the time the retinal error ``|xi_e|`` does (> 0: the gaze leads);
``gaze_arm_correlation`` = Pearson correlation of ``|xi_e|(t)`` and ``|xi_a|(t)`` up to the grasp (the human
study reports a median of 0.85); ``mga_time_norm`` = time of the largest desired grip aperture in the
normalised transport time. Latency: ``control_step_ms_median`` is one step of the five blocks (``FrozenCDS.step``,
one scene, no vision, no physics, 1 thread); ``batched_scene_steps_per_s`` is the kinematic rollout of
``batch_scenes`` scenes at once; ``vision_ms_median`` is rendering + segmenting both cameras + triangulating.

Trials run in ``n_workers`` processes (each its own pybullet client); trial i uses the seed ``seed + i`` whatever
the number of workers, so results do not depend on it.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from vmtorch.utils.config import to_container
from vmtorch.utils.paths import CONFIGS

__all__ = ["evaluate_reach", "evaluate_perturb_target", "run_trials", "trial_summary", "cds_latency"]



def _sample_scenario(rng: np.random.Generator, s: Mapping[str, Any], perturb: bool) -> dict:
    c, size = np.asarray(s["workspace"]["center"], float), np.asarray(s["workspace"]["size"], float)
    target = c + (rng.random(3) - 0.5) * size
    off = np.array([rng.uniform(*s["start_offset_m"][k]) for k in "xyz"])
    ang = rng.uniform(0, 2 * np.pi)
    gaze = target + rng.uniform(*s["gaze_start_offset_m"]) * np.array([np.cos(ang), np.sin(ang), 0.0])
    out = {"target": target, "start_offset": off, "gaze_point": gaze}
    if perturb:
        p = s["perturbation"]
        lo, hi = c - size / 2, c + size / 2
        # horizontal jump in a random direction that stays in the workspace box and does not point at the
        # approaching hand (it starts behind and to the right of the glass): the angle between the jump and the
        # glass->hand direction is at least max_angle_to_hand_deg... i.e. cos <= max_cos_to_hand (a jump onto the
        # hand would put the glass inside it, which the scene refuses). Sideways, forward, backward-left jumps all occur.
        v = off[:2] / np.linalg.norm(off[:2])
        max_cos = float(p.get("max_cos_to_hand", 0.5))

        def draw_jump():
            for _ in range(2000):
                a, d = rng.uniform(0, 2 * np.pi), rng.uniform(*p["jump_m"])
                u = np.array([np.cos(a), np.sin(a)])
                cand = target + d * np.array([u[0], u[1], 0.0])
                if np.all(cand[:2] >= lo[:2] - 1e-9) and np.all(cand[:2] <= hi[:2] + 1e-9) and u @ v <= max_cos:
                    return cand, float(u @ v)
            raise ValueError(f"no jump of {p['jump_m']} m keeps the target inside the workspace {c.tolist()}, "
                             f"{size.tolist()} without pointing at the hand (max_cos_to_hand {max_cos})")

        out["new_target"], out["jump_cos_to_hand"] = draw_jump()
        out["trigger_m"] = rng.uniform(*p["trigger_distance_m"])
        # jump_clearance: the jump is checked against the hand's actual position when it fires (the direction rule
        # above only knows the start); alternatives drawn with the same rule, AFTER every other draw of the
        # scenario, so the trial is the same draw as without them until a jump would land within min_clearance_m
        # of a robot link ("pre_jump": closer than the glass was; the fingers reach 6-8 cm beyond the palm, which the
        # trigger distance measures)
        out["jump_clearance_m"] = p.get("jump_clearance")
        out["jump_alternatives"] = ([draw_jump()[0] for _ in range(int(p.get("n_alternatives", 8)))]
                                    if out["jump_clearance_m"] is not None else [])
    return out


def _place_target(scene, name: str, target: np.ndarray, support: Mapping[str, Any] | None) -> np.ndarray:
    """Put the glass centre at ``target`` (3,): on the table when its height is that of a glass standing there,
    else on a thin static support column (a pedestal standing on the table, ``support`` config, low-saturation
    grey so that the target segmentation ignores it). Returns the glass centre."""
    if "support" in scene.objects:
        scene.remove_object("support")
    obj = scene.objects[name]
    z_table = scene.table_top_z + obj.half_height
    h = float(target[2] - z_table)
    if h < -1e-6:
        raise ValueError(f"target height {target[2]:.3f} is below a glass standing on the table ({z_table:.3f})")
    if h < 2e-3 or not support:
        return scene.move_object(name, target[:2])
    c = scene.move_object(name, [target[0], target[1], z_table + h])
    scene.add_object("support", shape="cylinder", size=[float(support["radius_m"]), h],
                     position=[target[0], target[1], scene.table_top_z + h / 2], rgba=list(support["rgba"]),
                     mass_kg=0.0, friction=1.0)
    return c


def set_up_trial(ctl, robot, scene, sc: Mapping[str, Any], suite: Mapping[str, Any], perturb: bool):
    """Start of a trial: glass (on the table or a support), palm at the start offset from the grasp pose (arm IK
    with the controller's torso joints), relaxed hand, gaze on the start point; the perturbation. Returns
    ``(glass centre, start IK success)``."""
    from vmtorch.data.demos import HAND_REST, grasp_frame

    scene.perturbations.clear()
    robot.reset_home()
    robot.reset_joints("torso", ctl.q_torso)
    c = _place_target(scene, ctl.cfg.target, np.asarray(sc["target"], float), suite.get("support"))
    g, R = grasp_frame(c, 0.0)
    # start posture: the palm at the start offset; with start_orientation "free" a relaxed hand orientation (arm IK
    # on the position only, near the rest posture) that the controller turns into the grasp orientation on the way
    R0 = None if suite.get("start_orientation", "grasp") == "free" else R
    ik = ctl.arm.solve(g + sc["start_offset"], R0, ctl.q_torso, ctl.arm.q_rest, max_iter=300, q_torso_rest=ctl.q_torso)
    robot.reset_joints("torso", ik.q_torso)
    robot.reset_joints("arm", ik.q_arm)
    robot.reset_joints("hand", HAND_REST)
    gz = ctl.gaze.solve(sc["gaze_point"], ik.q_torso, np.radians([-25.0, 0, 0, -15.0, 0, 12.0]), max_iter=30)
    robot.reset_joints("head", gz.q_head)
    if perturb:
        scene.add_perturbation(ctl.cfg.target, sc["trigger_m"], sc["new_target"],
                               alternatives=sc.get("jump_alternatives", ()), clearance_m=sc.get("jump_clearance_m"))
    return c, bool(ik.success)


def _world(suite: Mapping[str, Any]):
    """A fresh robot (torso at the controller's ``q_torso_deg``), the suite's scene and its vision config."""
    from hydra.utils import instantiate

    from vmtorch.experiments.evaluate import suite_robot

    robot = suite_robot(suite)
    robot.reset_joints("torso", np.radians(dict(suite["controller"]).get("q_torso_deg", [15.0, 0.0, 0.0])))
    scene = instantiate(OmegaConf.load(CONFIGS / "scene" / f"{suite['scene']}.yaml"), robot=robot)
    vision = to_container(OmegaConf.load(CONFIGS / "vision" / f"{suite['vision']}.yaml"))
    return robot, scene, vision


def _worker(args) -> list[dict]:
    """Run trials ``indices`` in one process (own robot, scene, controller)."""
    suite, ckpt, indices, seed, perturb, keep_logs = args
    torch.set_num_threads(1)
    from vmtorch.control import CDSController
    from vmtorch.models.cds import load_cds

    robot, scene, vision = _world(suite)
    ctl = CDSController(robot, scene, load_cds(ckpt), vision, config=dict(suite["controller"]))
    out = []
    try:
        for i in indices:
            rng = np.random.default_rng(int(seed) + int(i))
            sc = _sample_scenario(rng, suite, perturb)
            c, start_ok = set_up_trial(ctl, robot, scene, sc, suite, perturb)
            d0 = float(np.linalg.norm(robot.palm_pose()[0] - c))
            try:
                r = ctl.run_trial(record_images=keep_logs and i == indices[0])
            except ValueError as err:  # e.g. a perturbation that would put the glass inside the robot
                out.append({"trial": int(i), "outcome": "error", "success": False, "error": str(err),
                            "target": c.tolist(), "time_to_grasp_s": float("nan"),
                            "final_palm_error_m": float("nan"), "lift_m": 0.0})
                continue
            summ = trial_summary(r, ctl.cfg.dt)
            summ.update({"trial": int(i), "target": c.tolist(), "start_ok": start_ok, "start_distance_m": d0})
            if perturb:
                pert = scene.perturbations[0]
                summ["perturbation_fired"] = bool(pert.fired)
                summ.update(_reopen(r, pert, robot.timestep_s, ctl.n_sub))
                summ["jump_cos_to_hand"] = sc["jump_cos_to_hand"]
                summ["jump_alternative_used"], summ["jump_clear"] = int(pert.alternative_used), bool(pert.clear)
            if keep_logs:
                summ["log"] = {k: v for k, v in r.log.items()}
            out.append(summ)
    finally:
        robot.close()
    return out


def _reopen(r, pert, timestep_s: float, n_sub: int) -> dict:
    """Increase of the desired hand distance from the grasp configuration after the jump."""
    h = np.linalg.norm(r.log["xi_h_des"], axis=1) if len(r.log.get("xi_h_des", [])) else np.zeros(0)
    moved = np.asarray(r.log.get("target_moved", []), bool)
    if not pert.fired or len(h) == 0 or not moved.any():
        return {"hand_reopen_rad": float("nan")}
    # the cycle in whose physics the target jumped (the scene's step counter runs over all trials of a worker,
    # so it is not used: regression, the previous version read the jump cycle from it)
    k = int(np.argmax(moved))
    a = np.linalg.norm(r.log["xi_a"], axis=1)
    return {"hand_reopen_rad": float(h[k:].max() - h[k]), "jump_cycle": k,
            "trigger_palm_distance_m": float(np.linalg.norm(r.log["palm"][k] - r.log["target_true"][k])),
            "xi_a_at_jump_m": float(a[k])}


def trial_summary(r, dt: float, frac: float = 0.1) -> dict:
    """Scalar summary of a :class:`~vmtorch.control.TrialResult` (see the module docstring)."""
    s = {"outcome": r.outcome, "success": bool(r.success), "time_to_grasp_s": r.time_to_grasp_s,
         "final_palm_error_m": r.final_palm_error_m, "lift_m": r.lift_m}
    L = r.log
    if len(L.get("xi_e", [])) > 2:
        e, a = np.linalg.norm(L["xi_e"], axis=1), np.linalg.norm(L["xi_a"], axis=1)
        t = L["t"]
        te = t[np.argmax(e <= frac * e[0])] if np.any(e <= frac * e[0]) else np.nan
        ta = t[np.argmax(a <= frac * a[0])] if np.any(a <= frac * a[0]) else np.nan
        s["gaze_lead_ms"] = float(1000 * (ta - te))
        s["gaze_arm_correlation"] = float(np.corrcoef(e, a)[0, 1]) if e.std() > 0 and a.std() > 0 else float("nan")
        hd = np.linalg.norm(L["xi_h_des"], axis=1)
        moving = np.flatnonzero(a < a[0] - 1e-3)
        if len(moving):
            i0 = moving[0]
            s["mga_time_norm"] = float((np.argmax(hd[i0:]) ) / max(len(hd) - 1 - i0, 1))
        s["vision_ms_median"] = float(np.median([v for v in r.timings_ms["vision"] if v > 1.0] or [np.nan]))
        s["cds_cycle_ms_median"] = float(np.median(r.timings_ms["cds"]))
        s["gaze_ik_ms_median"] = float(np.median(r.timings_ms["gaze_ik"]))
        s["arm_ik_ms_median"] = float(np.median(r.timings_ms["arm_ik"]))
    return s


def run_trials(suite: Mapping[str, Any], ckpt: str, n_trials: int, seed: int, perturb: bool, n_workers: int = 1,
               keep_logs: bool = False, progress: bool = True) -> list[dict]:
    """Run ``n_trials`` trials (in ``n_workers`` processes); returns per-trial summaries sorted by trial."""
    from tqdm.auto import tqdm

    suite = to_container(suite)
    n_workers = max(1, min(int(n_workers), int(n_trials)))
    chunks = [list(range(k, n_trials, n_workers)) for k in range(n_workers)]
    jobs = [(suite, str(ckpt), ch, seed, perturb, keep_logs) for ch in chunks if ch]
    if n_workers == 1:
        res = []
        for i in tqdm(range(n_trials), desc="trials", disable=not progress):
            res += _worker((suite, str(ckpt), [i], seed, perturb, keep_logs))
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(n_workers) as pool:
            res = [r for part in tqdm(pool.imap_unordered(_worker, jobs), total=len(jobs), desc="workers",
                                      disable=not progress) for r in part]
    return sorted(res, key=lambda r: r["trial"])


def cds_latency(model, n_calls: int = 2000, batch_scenes: int = 10000, batch_steps: int = 20, seed: int = 0) -> dict:
    """Single-scene step latency (ms, median over ``n_calls``) and batched kinematic throughput (scene-steps/s)."""
    torch.manual_seed(seed)
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        fz = model.frozen()
        dt = model.dtype
        e, a, h = torch.randn(1, 2, dtype=dt) * 30, torch.randn(1, 3, dtype=dt) * 0.05, torch.randn(1, 9, dtype=dt)
        times = []
        for _ in range(n_calls):
            t0 = time.perf_counter()
            fz.step(e, a, h, 0.04, check=False)
            times.append(time.perf_counter() - t0)
        E, A, H = (torch.randn(batch_scenes, d, dtype=dt) * s for d, s in ((2, 30.0), (3, 0.05), (9, 1.0)))
        fz.rollout(E[:10], A[:10], H[:10], 0.04, 2)  # warm-up
        t0 = time.perf_counter()
        fz.rollout(E, A, H, 0.04, batch_steps)
        el = time.perf_counter() - t0
    finally:
        torch.set_num_threads(prev)
    return {"control_step_ms_median": 1000 * float(np.median(times)),
            "batched_scene_steps_per_s": batch_scenes * batch_steps / el, "batch_scenes": batch_scenes}


def _ckpt_path(cfg: DictConfig) -> str:
    from hydra.utils import to_absolute_path

    if not OmegaConf.is_missing(cfg, "ckpt") and cfg.get("ckpt"):
        return to_absolute_path(str(cfg.ckpt))
    return to_absolute_path(str(Path(cfg.suite.ckpt_dir) / "cds.pt"))


def _median(rows, key):
    v = [r[key] for r in rows if key in r and r[key] is not None and np.isfinite(r[key])]
    return float(np.median(v)) if v else float("nan")


def _evaluate(cfg: DictConfig, perturb: bool) -> tuple[dict, dict]:
    from vmtorch.experiments.evaluate import trial_suite_setup
    from vmtorch.models.cds import load_cds

    s = cfg.suite
    ckpt = _ckpt_path(cfg)
    model = load_cds(ckpt)  # fails early with a clear message for a wrong checkpoint
    out, n = trial_suite_setup(cfg)
    t0 = time.perf_counter()
    rows = run_trials(s, ckpt, n, int(cfg.seed), perturb, n_workers=int(s.n_workers), keep_logs=bool(s.plot),
                      progress=bool(s.get("progress", True)))
    wall = time.perf_counter() - t0
    succ = np.array([r["success"] for r in rows])
    outcomes = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    lead = np.array([r.get("gaze_lead_ms", np.nan) for r in rows])
    metrics = {
        "success_rate": float(succ.mean()), "n_trials": n,
        "time_to_grasp_s_median": _median([r for r in rows if r["success"]], "time_to_grasp_s"),
        "final_palm_error_m_median": _median(rows, "final_palm_error_m"),
        "gaze_lead_ms_median": _median(rows, "gaze_lead_ms"),
        "gaze_leads_rate": float(np.mean(lead[np.isfinite(lead)] > 0)) if np.isfinite(lead).any() else float("nan"),
        "gaze_arm_correlation_median": _median(rows, "gaze_arm_correlation"),
        "mga_time_norm_median": _median(rows, "mga_time_norm"),
        "vision_ms_median": _median(rows, "vision_ms_median"),
        "cds_cycle_ms_median": _median(rows, "cds_cycle_ms_median"),
        "gaze_ik_ms_median": _median(rows, "gaze_ik_ms_median"),
        "arm_ik_ms_median": _median(rows, "arm_ik_ms_median"),
        "wall_s": wall,
        **{f"outcome_{k}_n": v for k, v in sorted(outcomes.items())},
        **cds_latency(model, batch_scenes=int(s.batch_scenes)),
    }
    if perturb:
        reo = np.array([r.get("hand_reopen_rad", np.nan) for r in rows], float)
        fin = np.isfinite(reo)
        metrics["hand_reopen_rate"] = float(np.mean(reo[fin] > 0.1)) if fin.any() else float("nan")
        metrics["trigger_palm_distance_m_median"] = _median(rows, "trigger_palm_distance_m")
        metrics["perturbation_fired_rate"] = float(np.mean([r.get("perturbation_fired", False) for r in rows]))
        metrics["jump_alternative_used_n"] = int(sum(r.get("jump_alternative_used", 0) > 0 for r in rows))
        metrics["hand_reopen_rad_median"] = _median(rows, "hand_reopen_rad")
    metrics["start_distance_m_median"] = _median(rows, "start_distance_m")
    dropped = sorted(k for k, v in metrics.items() if isinstance(v, float) and not np.isfinite(v))
    if dropped:  # e.g. no trial succeeded: no time to grasp
        print(f"metrics left out (no finite value over the trials): {dropped}")
        metrics = {k: v for k, v in metrics.items() if k not in dropped}
    import json

    (out / "trials.json").write_text(json.dumps([{k: v for k, v in r.items() if k != "log"} for r in rows], indent=1))
    if s.plot:
        _plots(rows, out, perturb)
    print(f"[{'perturb_target' if perturb else 'reach'}] success {metrics['success_rate']:.2f} over {n} trials, "
          f"outcomes {outcomes}, {wall:.0f} s")
    return metrics, {"trials": rows, "checkpoint": ckpt}


def evaluate_reach(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``reach`` (``configs/suite/reach.yaml``)."""
    return _evaluate(cfg, perturb=False)


def evaluate_perturb_target(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``perturb_target`` (``configs/suite/perturb_target.yaml``)."""
    return _evaluate(cfg, perturb=True)


def _plots(rows, out: Path, perturb: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    for r in rows[:8]:
        L = r.get("log")
        if not L or len(L.get("t", [])) < 2:
            continue
        t = L["t"]
        c = "C0" if r["success"] else "C3"
        for ax, key, norm in ((axes[0], "xi_e", True), (axes[1], "xi_a", True), (axes[2], "xi_h", False)):
            v = np.linalg.norm(L[key], axis=1)
            ax.plot(t, v / (v[0] if norm and v[0] > 0 else 1.0), c, lw=1)
        axes[3].plot(L["palm"][:, 1], L["palm"][:, 0], c, lw=1)
        axes[3].plot(L["target_true"][:, 1], L["target_true"][:, 0], "k.", ms=2)
    for ax, title in zip(axes, ("|xi_e| / start (gaze)", "|xi_a| / start (arm)", "|xi_h| [rad] (hand)",
                                "palm path, top view (y, x) [m]")):
        ax.set_title(title)
    for ax in axes[:3]:
        ax.set_xlabel("t [s]")
    fig.suptitle(("perturb_target" if perturb else "reach") + ": blue = success, red = failure")
    fig.tight_layout()
    fig.savefig(out / "states.png", dpi=80)
    plt.close(fig)
    tg = np.array([r["target"] for r in rows])
    fig, ax = plt.subplots(figsize=(4.5, 4))
    ok = np.array([r["success"] for r in rows])
    ax.scatter(tg[ok, 1], tg[ok, 0], c="C0", label="success")
    ax.scatter(tg[~ok, 1], tg[~ok, 0], c="C3", marker="x", label="failure")
    ax.set_xlabel("y [m]")
    ax.set_ylabel("x [m]")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "targets.png", dpi=80)
    plt.close(fig)
    frames = next((r["log"].get("frames") for r in rows if r.get("log") and len(r["log"].get("frames", []))), None)
    if frames is not None and len(frames):
        from PIL import Image

        imgs = [Image.fromarray(np.asarray(f)) for f in frames]
        imgs[0].save(out / "trial.gif", save_all=True, append_images=imgs[1:], duration=200, loop=0)


def workspace_feasibility(cfg: DictConfig) -> tuple[dict, dict]:
    """Which glass positions the robot can grasp, lift and fixate at all (``CDSController.choose_yaw``: grasp pose,
    the pose ``lift_m`` above it, fixation from the grasp torso), on an ``n`` x ``n`` grid over the suite's
    workspace in x and y (corners included) at each height of ``z_m``, for each lift of ``lift_m``. No physics and
    no control: this is the limit of the iCub's arm and head, before the controller is involved.
    Returns ``(metrics, {"feasible": {lift: (n, n, len(z)) bool}})``; ``feasible_lift<cm>_z<mm>`` keys per level."""
    from hydra.utils import to_absolute_path
    from tqdm.auto import tqdm

    from vmtorch.control import CDSController
    from vmtorch.models.cds import load_cds

    suite = to_container(OmegaConf.load(CONFIGS / "suite" / f"{cfg.suite}.yaml"))
    c, size = np.asarray(suite["workspace"]["center"], float), np.asarray(suite["workspace"]["size"], float)
    n = int(cfg.n)
    if n < 2:
        raise ValueError(f"n must be >= 2 (grid points per axis), got {n}")
    xs = np.linspace(c[0] - size[0] / 2, c[0] + size[0] / 2, n)
    ys = np.linspace(c[1] - size[1] / 2, c[1] + size[1] / 2, n)
    zs = np.asarray(cfg.z_m, float)
    robot, scene, vision = _world(suite)
    out, grids = {}, {}
    try:
        model = load_cds(to_absolute_path(str(cfg.ckpt or Path(cfg.ckpt_dir) / "cds.pt")))
        for lift in cfg.lift_m:
            ctl_cfg = dict(suite["controller"], lift_m=float(lift))
            ctl = CDSController(robot, scene, model, vision, config=ctl_cfg)
            robot.reset_home()
            robot.reset_joints("torso", ctl.q_torso)
            ok = np.zeros((n, n, len(zs)), bool)
            for i, j, k in tqdm(list(np.ndindex(ok.shape)), desc=f"lift {lift} m", disable=not cfg.progress):
                ok[i, j, k] = ctl.choose_yaw(np.array([xs[i], ys[j], zs[k]])) is not None
            grids[float(lift)] = ok
            for k, z in enumerate(zs):
                out[f"feasible_lift{round(100 * lift)}cm_z{round(1000 * z)}mm"] = float(ok[:, :, k].mean())
    finally:
        robot.close()
    out["n_grid"] = n
    return out, {"feasible": grids}
