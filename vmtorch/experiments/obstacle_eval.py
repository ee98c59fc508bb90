"""Obstacle-avoidance suites (thesis 3.2.3, 3.3.2; human study 2.2.5): ``python scripts/evaluate.py suite=<name>``.

* ``obstacle``: the glass at a random position of the workspace box, the palm starting 13-17 cm to its right
  (behind and above, like the demonstrations' start region but farther, so that an obstacle fits in between) and
  the obstacle on or near the straight palm-glass path (a random fraction of the way, a random offset across it).
* ``perturb_obstacle``: the same, and the obstacle jumps (random horizontal direction, kept on the table and
  clear of the glass) when the palm comes within a trigger distance of it.
* ``human_protocol``: the eight obstacle positions of the human study (2.2.2; scaled,
  :func:`vmtorch.data.obstacle_demos.protocol_positions`); per position whether the obstacle was tagged and
  fixated, the side of avoidance, the minimum palm-obstacle distance and the palm speed profile, plotted next
  to the human results of Figures 2.3 and 2.4 (numbers from the thesis text, :data:`HUMAN`).

Per trial: success (grasped, lifted, held, AND no robot-obstacle contact), ``grasp_success`` (the same without
the contact condition), contact (pybullet closest points, any link, every cycle and after the lift; an obstacle
displaced without a scripted perturbation counts too), the minimum horizontal palm-obstacle-axis distance, the
minimum robot-obstacle surface distance, the time to grasp, the planning time per cycle (forward planning +
tagging). Failures are split into ``obstacle_related`` (contact, ``blocked``, ``target_blocked``) and
``reach_related`` (timeout / dropped without contact: the underlying CDS reach).

Trials run in ``n_workers`` processes; trial i uses the seed ``seed + i`` whatever the number of workers.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from vmtorch.utils.config import to_container
from vmtorch.utils.paths import CONFIGS, REPO_ROOT

__all__ = ["evaluate_obstacle", "evaluate_perturb_obstacle", "evaluate_human_protocol", "run_obstacle_trials",
           "sample_scenario", "HUMAN", "speed_profile", "has_local_minimum", "demo_obstacle_trial", "suite_config"]

# Human results of the eight-position study, from the thesis text (2.2.5, Figure 2.3 and footnote 2):
HUMAN = {
    # Fig. 2.3 a: anterior for obs1-4 (obs4: 5 of 8 subjects anterior, 3 posterior), posterior for obs5-8
    "anterior_fraction": [1.0, 1.0, 1.0, 5 / 8, 0.0, 0.0, 0.0, 0.0],
    # Fig. 2.3 b: obstacle fixated in 100 % of the trials at obs1-4, 80 % at obs5, 20 % at obs6, 0 at obs7-8
    "fixated_fraction": [1.0, 1.0, 1.0, 1.0, 0.8, 0.2, 0.0, 0.0],
    # Fig. 2.3 c / 3.2.3: safety distance 0.142 +- 0.01 m kept for obs1-6 (larger, not given, for obs7-8)
    "safety_distance_m": 0.142, "safety_distance_sd_m": 0.01,
    # footnote 2: without avoidance the hand always collided at obs2-4, in 6 of 8 trials at obs1 and obs5, never at 6-8
    "collision_without_avoidance": [6 / 8, 1.0, 1.0, 1.0, 6 / 8, 0.0, 0.0, 0.0],
}



# ---------------------------------------------------------------------------------------------------- scenarios
def sample_scenario(rng: np.random.Generator, s: Mapping[str, Any], kind: str, index: int = 0) -> dict:
    """One scene: target centre (x, y), palm start offset from the grasp position (3,), obstacle (x, y), gaze
    start point; ``perturb`` adds the obstacle's jump and trigger distance; ``protocol`` places the obstacle at
    position ``index % 8`` of the eight-position protocol."""
    from vmtorch.data.obstacle_demos import protocol_positions

    if kind == "protocol":
        p = s["protocol"]
        t = np.asarray(p["target"], float)
        pp = protocol_positions(t, lateral_scale=float(p["lateral_scale"]))
        j = index % 8
        off = np.asarray(p["start_offset_m"], float) + np.array([0.0, pp["hand_start"][1] - t[1], 0.0])
        obs = pp["obstacles"][j]
        out = {"target": t, "start_offset": off, "obstacle": obs, "position": j + 1,
               "line_offset_m": float(pp["offsets_m"][j])}
    else:
        c, size = np.asarray(s["workspace"]["center"], float), np.asarray(s["workspace"]["size"], float)
        t = (c + (rng.random(3) - 0.5) * size)[:2]
        off = np.array([rng.uniform(*s["start_offset_m"][k]) for k in "xyz"])
        o = s["obstacle_placement"]
        # straight path of the palm in the table plane: from the start to the glass axis
        start_xy = t + np.array([0.0, 0.021]) + off[:2]  # the grasp position is ~2.1 cm right of the axis
        d = start_xy - t
        u = d / np.linalg.norm(d)
        nrm = np.array([-u[1], u[0]])
        f = rng.uniform(*o["fraction"])
        obs = t + f * d + rng.uniform(*o["offset_m"]) * nrm
        out = {"target": t, "start_offset": off, "obstacle": obs}
    ang = rng.uniform(0, 2 * np.pi)
    out["gaze_point"] = np.r_[out["target"], 0.0] + rng.uniform(*s["gaze_start_offset_m"]) * np.array(
        [np.cos(ang), np.sin(ang), 0.0])
    if kind == "perturb":
        p = s["perturbation"]
        for _ in range(1000):
            a = rng.uniform(0, 2 * np.pi)
            new = out["obstacle"] + rng.uniform(*p["jump_m"]) * np.array([np.cos(a), np.sin(a)])
            if np.linalg.norm(new - out["target"]) >= p["min_target_distance_m"]:
                break
        out["new_obstacle"] = new
        # one draw either way (the scene stream is the same for both triggers): the trigger distance [m], or with
        # trigger: horizontal_fraction the fraction of the palm's horizontal start distance from the obstacle axis
        if p.get("trigger", "distance") == "horizontal_fraction":
            out["trigger_fraction"] = rng.uniform(*p["trigger_fraction"])
        else:
            out["trigger_m"] = rng.uniform(*p["trigger_distance_m"])
        # fall-back jump targets (same distribution), in order, for a first one that lies inside the robot when the
        # jump fires (an obstacle cannot be put into the arm); drawn after the scene, so the scene is unchanged
        alt = []
        for _ in range(int(p.get("n_alternatives", 0))):
            for _ in range(1000):
                a = rng.uniform(0, 2 * np.pi)
                cand = out["obstacle"] + rng.uniform(*p["jump_m"]) * np.array([np.cos(a), np.sin(a)])
                if np.linalg.norm(cand - out["target"]) >= p["min_target_distance_m"]:
                    break
            alt.append(cand)
        out["new_obstacle_alternatives"] = alt
    return out


def _worker(args) -> list[dict]:
    """Run trials ``indices`` in one process (own robot, scene, controller)."""
    suite, ckpts, indices, seed, kind, keep_logs = args
    torch.set_num_threads(1)
    from vmtorch.control.obstacle_controller import ObstacleController
    from vmtorch.data.demos import HAND_REST, grasp_frame
    from vmtorch.experiments.reach_eval import _world
    from vmtorch.models.cds import load_cds
    from vmtorch.models.rest_posture import load_rest_posture

    robot, scene, vision = _world(suite)  # the suite's robot config, torso at q_torso_deg, scene, vision
    ctl_cfg = dict(suite["controller"])
    rest = load_rest_posture(ckpts["rest_posture"]) if ckpts.get("rest_posture") else None
    oc = ObstacleController(robot, scene, load_cds(ckpts["cds"]), vision, config=ctl_cfg,
                            planner=suite["planner"], obstacle=suite["obstacle_controller"], rest_posture=rest)
    ctl = oc.ctl
    out = []
    try:
        for i in indices:
            rng = np.random.default_rng(int(seed) + int(i))
            row, ik = {"trial": int(i)}, None
            for attempt in range(int(suite.get("max_resample", 20))):
                sc = sample_scenario(rng, suite, kind, index=int(i))
                scene.perturbations.clear()
                robot.reset_home()
                robot.reset_joints("torso", ctl.q_torso)
                try:
                    scene.move_object(ctl.cfg.target, sc["target"])
                    scene.move_object("obstacle", sc["obstacle"])
                except ValueError as err:  # e.g. the obstacle overlaps the glass in pybullet
                    row["placement_error"] = str(err)
                    continue
                c = scene.object_position(ctl.cfg.target)
                g, R = grasp_frame(c, 0.0)
                ik = ctl.arm.solve(g + sc["start_offset"], R, ctl.q_torso, ctl.arm.q_rest, max_iter=200)
                if ik.success:
                    break
            row["resampled"] = attempt
            if ik is None:  # every draw collided with the glass or the robot in pybullet: a clear error row
                row.update({"outcome": "error", "success": False, "grasp_success": False, "contact": False,
                            "error": row.get("placement_error", "no valid scene")})
                out.append(row)
                continue
            robot.reset_joints("arm", ik.q_arm)
            robot.reset_joints("hand", HAND_REST)
            if oc.ocfg.second_arm is not None:  # the left arm at its ready posture
                oc.place_second_arm()
            if scene.robot_contacts("obstacle", 0.0):  # the start posture touches the obstacle: another draw
                row["start_contact"] = True
            gz = ctl.gaze.solve(sc["gaze_point"], ctl.q_torso, np.radians([-25.0, 0, 0, -15.0, 0, 12.0]), max_iter=30)
            robot.reset_joints("head", gz.q_head)
            perturbed = ()
            if kind == "perturb":
                trigger = "distance"
                if "trigger_fraction" in sc:  # a fraction of the palm's HORIZONTAL start distance from the axis
                    d0 = float(np.hypot(*(robot.palm_pose()[0][:2] - scene.object_position("obstacle")[:2])))
                    sc["trigger_m"], trigger = sc["trigger_fraction"] * d0, "horizontal"
                # fall-back jump targets for a first one that lies inside the robot when the jump fires (the scene
                # takes the next valid one, Perturbation.alternative_used); those off the table are left out
                lo, hi = scene.table_bounds
                r_o = scene._get("obstacle").footprint_radius
                alts = [a for a in sc.get("new_obstacle_alternatives", [])
                        if np.all(np.asarray(a)[:2] - r_o >= lo[:2]) and np.all(np.asarray(a)[:2] + r_o <= hi[:2])]
                pert = scene.add_perturbation("obstacle", sc["trigger_m"], sc["new_obstacle"], alternatives=alts,
                                              trigger=trigger)
                perturbed = ("obstacle",)
            n_steps0 = scene.n_steps
            try:
                r = oc.run_trial(record_images=keep_logs and i == indices[0], perturbed=perturbed)
            except ValueError as err:  # e.g. a perturbation that would put the obstacle inside the robot
                row.update({"outcome": "error", "success": False, "grasp_success": False, "error": str(err),
                            "contact": False, "target": c.tolist()})
                out.append(row)
                continue
            row.update(trial_summary(r, sc, scene.object_position("obstacle")))
            row.update({"target": c.tolist(), "obstacle_start": np.asarray(sc["obstacle"]).tolist(),
                        "start_ok": bool(ik.success),  # the start pose within the arm IK's tolerance (1 mm,
                        # 1.1 deg); the protocol's start, 18 cm right of the glass, is at the edge of the side grasp's
                        # reach: 3-6 mm and 4-8 deg off, the trial starts from the IK's closest posture
                        "start_error_m": float(ik.position_error_m),
                        "start_error_deg": float(np.degrees(ik.rotation_error_rad))})
            if "position" in sc:
                row["position"], row["line_offset_m"] = sc["position"], sc["line_offset_m"]
            if kind == "perturb":
                pert = scene.perturbations[0]
                row["perturbation_fired"] = bool(pert.fired)
                row["new_obstacle"] = np.asarray(pert.new_position[:2]).tolist()
                row["jump_alternative_used"] = int(getattr(pert, "alternative_used", 0))
                row["trigger_m"] = float(sc["trigger_m"])
                row["fired_at_cycle"] = (None if pert.fired_at_step is None else
                                         int((pert.fired_at_step - n_steps0) // max(1, ctl.n_sub)))
            if keep_logs:
                row["log"] = {k: v for k, v in r.log.items()}
                row["plans"] = r.plans
            out.append(row)
    finally:
        oc.close()
        robot.close()
    return out


def speed_profile(speed: np.ndarray, n_bins: int = 10) -> np.ndarray:
    """Palm speed averaged in ``n_bins`` bins of the normalised movement time (the thesis' 10 time bins)."""
    v = np.asarray(speed, float)
    if len(v) < n_bins:
        return np.full(n_bins, np.nan)
    return np.array([b.mean() for b in np.array_split(v, n_bins)])


def has_local_minimum(profile: np.ndarray, depth: float = 0.15) -> bool:
    """An interior local minimum at least ``depth`` (fraction of the peak) below the maxima on both sides."""
    p = np.asarray(profile, float)
    if len(p) < 3 or not np.all(np.isfinite(p)) or p.max() <= 0:
        return False
    for i in range(1, len(p) - 1):
        left, right = p[:i].max(), p[i + 1:].max()
        if p[i] <= min(left, right) - depth * p.max():
            return True
    return False


def trial_summary(r, sc: dict, obstacle_end: np.ndarray) -> dict:
    """Scalar summary of an :class:`~vmtorch.control.obstacle_controller.ObstacleTrial`."""
    res = r.result
    s = {"outcome": r.outcome, "success": bool(res.success), "grasp_success": r.outcome == "success",
         "contact": bool(r.contact), "contact_links": r.contact_links, "time_to_grasp_s": res.time_to_grasp_s,
         "min_palm_obstacle_m": r.min_palm_obstacle_m, "min_robot_obstacle_m": r.min_robot_obstacle_m,
         "planning_ms_median": float(np.median(r.planning_ms)) if r.planning_ms else float("nan"),
         "first_tag": (r.first_tag.get("obstacle") or (None, None))[0],
         "first_side": (r.first_tag.get("obstacle") or (None, None))[1],
         "fixated": bool(r.fixated.get("obstacle", False)),
         "vias": [(p.get("obstacle"), p.get("kind"), p.get("side")) for p in r.plans if p.get("via") is not None],
         "via_clearance_m": [p.get("clearance_m") for p in r.plans if p.get("via") is not None],
         "via_replanned": [bool(p.get("replanned", False)) for p in r.plans if p.get("via") is not None],
         "via_yaw_deg": [p.get("yaw_deg") for p in r.plans if p.get("via") is not None],
         "occluded_jumps_rejected": int(getattr(r, "occluded_jumps_rejected", 0)),
         "reyawed": [list(x) for x in getattr(r, "reyawed", [])],
         "retreats": [list(x) for x in getattr(r, "retreats", [])],
         "torso_fallbacks": [list(x) for x in getattr(r, "torso_fallbacks", [])],
         "clearance_check_ms": [float(x) for x in r.clearance_check_ms],
         "yaw_deg": r.yaw_deg, "yaw_scores": {f"{k:g}": v for k, v in r.yaw_scores.items()},
         "arm": getattr(r, "arm", "right"), "second_arm": getattr(r, "second_arm", None),
         "first_contact": (lambda k: None if k is None else [int(k), r.contact_cycles[k][0], r.contact_cycles[k][1]])(
             min(r.contact_cycles) if r.contact_cycles else None)}
    L = r.log
    if len(L.get("palm", [])) > 2:
        palm = L["palm"]
        # executed side: where the palm was (x) relative to the obstacle axis when horizontally closest to it
        obs = L["obstacle_est"][:, 0] if len(L.get("obstacle_est", [])) else None
        o_true = np.asarray(sc["obstacle"], float)
        d = np.linalg.norm(palm[:, :2] - o_true[None], axis=1)
        k = int(np.argmin(d))
        s["executed_side"] = "anterior" if palm[k, 0] < o_true[0] else "posterior"
        reach_end = len(palm)
        prof = speed_profile(L["speed"][:reach_end])
        s["speed_profile"] = prof.tolist()
        s["speed_local_min"] = has_local_minimum(prof)
        if obs is not None and np.isfinite(obs).all():
            s["obstacle_est_error_m"] = float(np.linalg.norm(obs[0, :2] - o_true))
    return s


def run_obstacle_trials(suite, ckpts: dict, n_trials: int, seed: int, kind: str, n_workers: int = 1,
                        keep_logs: bool = False, progress: bool = True) -> list[dict]:
    from tqdm.auto import tqdm

    suite = to_container(suite)
    n_workers = max(1, min(int(n_workers), int(n_trials)))
    if n_workers == 1:
        res = []
        for i in tqdm(range(n_trials), desc=f"{kind} trials", disable=not progress):
            res += _worker((suite, ckpts, [i], seed, kind, keep_logs))
    else:
        import multiprocessing as mp

        jobs = [(suite, ckpts, list(range(k, n_trials, n_workers)), seed, kind, keep_logs) for k in range(n_workers)]
        with mp.get_context("spawn").Pool(n_workers) as pool:
            res = [r for part in tqdm(pool.imap_unordered(_worker, jobs), total=len(jobs), desc="workers",
                                      disable=not progress) for r in part]
    return sorted(res, key=lambda r: r["trial"])


def _median(rows, key):
    v = [r[key] for r in rows if r.get(key) is not None and np.isfinite(r[key])]
    return float(np.median(v)) if v else None


def _ckpts(cfg: DictConfig) -> dict:
    from hydra.utils import to_absolute_path

    s = cfg.suite
    d = Path(s.ckpt_dir)
    cds = cfg.ckpt if (not OmegaConf.is_missing(cfg, "ckpt") and cfg.get("ckpt")) else d / "cds.pt"
    rp = s.get("rest_posture_ckpt", "rest_posture.pt")
    return {"cds": to_absolute_path(str(cds)), "rest_posture": to_absolute_path(str(d / rp)) if rp else None}


def _metrics(rows: list[dict], n: int) -> dict:
    succ = np.array([r["success"] for r in rows])
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    contact = np.array([r.get("contact", False) for r in rows])
    obstacle_fail = [r for r in rows if not r["success"] and (r.get("contact") or r["outcome"] in
                                                             ("blocked", "target_blocked"))]
    reach_fail = [r for r in rows if not r["success"] and r not in obstacle_fail]
    m = {"success_rate": float(succ.mean()), "n_trials": int(n),
         "grasp_success_rate": float(np.mean([r.get("grasp_success", False) for r in rows])),
         "contact_rate": float(contact.mean()),
         "min_obstacle_distance_m_median": _median(rows, "min_palm_obstacle_m"),
         "min_robot_obstacle_distance_m_median": _median(rows, "min_robot_obstacle_m"),
         "planning_ms_median": _median(rows, "planning_ms_median"),
         "clearance_check_ms_median": (lambda v: float(np.median(v)) if v else None)(
             [x for r in rows for x in r.get("clearance_check_ms", [])]),
         "clearance_checks_per_trial_mean": float(np.mean([len(r.get("clearance_check_ms", [])) for r in rows])),
         "time_to_grasp_s_median": _median([r for r in rows if r["success"]], "time_to_grasp_s"),
         "tagged_rate": float(np.mean([r.get("first_tag") is not None for r in rows])),
         "failures_obstacle_related_n": len(obstacle_fail), "failures_reach_related_n": len(reach_fail),
         "resampled_scenes_n": int(sum(r.get("resampled", 0) for r in rows)),
         "second_arm_switched_n": int(sum(bool((r.get("second_arm") or {}).get("switched")) for r in rows)),
         "second_arm_success_n": int(sum(bool(r["success"] and r.get("arm") == "left") for r in rows)),
         **{f"outcome_{k}_n": v for k, v in sorted(outcomes.items())}}
    return {k: v for k, v in m.items() if v is not None}


def _evaluate(cfg: DictConfig, kind: str) -> tuple[dict, dict]:
    from vmtorch.control.planning import benchmark_planning
    from vmtorch.experiments.evaluate import trial_suite_setup
    from vmtorch.models.cds import load_cds

    s = cfg.suite
    ckpts = _ckpts(cfg)
    model = load_cds(ckpts["cds"])  # fails early with a clear message for a wrong checkpoint
    if ckpts["rest_posture"]:
        from vmtorch.models.rest_posture import load_rest_posture

        load_rest_posture(ckpts["rest_posture"])
    out, n = trial_suite_setup(cfg)
    t0 = time.perf_counter()
    rows = run_obstacle_trials(s, ckpts, n, int(cfg.seed), kind, n_workers=int(s.n_workers), keep_logs=bool(s.plot),
                               progress=bool(s.get("progress", True)))
    metrics = _metrics(rows, n)
    metrics["wall_s"] = time.perf_counter() - t0
    bench = benchmark_planning(model, n_obstacles=1, n_calls=int(s.get("bench_calls", 300)), seed=int(cfg.seed),
                               config=to_container(s.planner))
    metrics["planning_bench_ms_median"] = bench["planning_ms_median"]
    metrics["planning_bench_ms_p90"] = bench["planning_ms_p90"]
    metrics["planning_bench_torch_rollout_ms_median"] = bench["torch_rollout_ms_median"]
    if kind == "perturb":
        metrics["perturbation_fired_rate"] = float(np.mean([r.get("perturbation_fired", False) for r in rows]))
    extra = {}
    if kind == "protocol":
        table = protocol_table(rows)
        extra["table"] = table
        for t in table:
            j = t["position"]
            for k in ("tagged_rate", "fixated_rate", "anterior_rate", "min_distance_m", "speed_local_min_rate",
                      "success_rate", "contact_rate"):
                if t.get(k) is not None:
                    metrics[f"pos{j}_{k}"] = t[k]
        (out / "protocol_table.md").write_text(_table_md(table))
    (out / "trials.json").write_text(json.dumps([{k: v for k, v in r.items() if k not in ("log", "plans")}
                                                for r in rows], indent=1, default=str))
    if s.plot:
        plot_paths(rows, out / "paths.png", title=str(s.get("name", kind)), sizes=plot_sizes(s))
        if kind == "protocol":
            plot_protocol(rows, extra["table"], out / "human_protocol.png")
        _gif(rows, out)
    print(f"[{kind}] success {metrics['success_rate']:.2f} (grasp {metrics['grasp_success_rate']:.2f}, contact "
          f"{metrics['contact_rate']:.2f}) over {n} trials, {metrics['wall_s']:.0f} s")
    return metrics, {"trials": rows, **extra}


def evaluate_obstacle(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``obstacle`` (``configs/suite/obstacle.yaml``)."""
    return _evaluate(cfg, "random")


def evaluate_perturb_obstacle(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``perturb_obstacle`` (``configs/suite/perturb_obstacle.yaml``)."""
    return _evaluate(cfg, "perturb")


def evaluate_human_protocol(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``human_protocol`` (``configs/suite/human_protocol.yaml``): ``n_trials`` = 8 x repeats."""
    return _evaluate(cfg, "protocol")


# ---------------------------------------------------------------------------------------------------- tables, plots
def protocol_table(rows: list[dict]) -> list[dict]:
    """Per obstacle position: rates over the trials at that position, with the human numbers next to them."""
    table = []
    for j in range(1, 9):
        R = [r for r in rows if r.get("position") == j and "executed_side" in r]
        if not R:
            continue
        tag = [r.get("first_tag") is not None for r in R]
        table.append({
            "position": j, "n": len(R), "line_offset_m": R[0]["line_offset_m"],
            "tagged_rate": float(np.mean(tag)), "first_tag": R[0].get("first_tag"),
            "fixated_rate": float(np.mean([r["fixated"] for r in R])),
            "anterior_rate": float(np.mean([r["executed_side"] == "anterior" for r in R])),
            "min_distance_m": float(np.median([r["min_palm_obstacle_m"] for r in R])),
            "speed_local_min_rate": float(np.mean([r["speed_local_min"] for r in R])),
            "success_rate": float(np.mean([r["success"] for r in R])),
            "contact_rate": float(np.mean([r["contact"] for r in R])),
            "human_anterior": HUMAN["anterior_fraction"][j - 1], "human_fixated": HUMAN["fixated_fraction"][j - 1],
        })
    return table


def _table_md(table: list[dict]) -> str:
    head = ("| pos | offset from line [m] | tagged | fixated (human) | anterior (human) | min palm-obstacle [m] "
            "(x2 for human scale) | speed dip | success | contact |\n|---|---|---|---|---|---|---|---|---|\n")
    lines = [f"| {t['position']} | {t['line_offset_m']:+.2f} | {t['first_tag'] or 'ignored'} | "
             f"{t['fixated_rate']:.2f} ({t['human_fixated']:.2f}) | {t['anterior_rate']:.2f} ({t['human_anterior']:.2f}) | "
             f"{t['min_distance_m']:.3f} ({2 * t['min_distance_m']:.3f}) | {t['speed_local_min_rate']:.2f} | "
             f"{t['success_rate']:.2f} | {t['contact_rate']:.2f} |" for t in table]
    return ("Eight-position protocol (thesis 2.2.2, scaled). Human: thesis 2.2.5 and Figure 2.3 (safety distance "
            "0.142 +- 0.01 m for obs1-6).\n\n" + head + "\n".join(lines) + "\n")


def plot_sizes(suite: Mapping[str, Any]) -> dict:
    """Radii [m] drawn by :func:`plot_paths`: the glass and the obstacle of the suite's scene
    (``configs/scene/<scene>.yaml``, objects ``target`` and ``obstacle``) and the planner's margin."""
    from vmtorch.control.planning import PlannerConfig

    objs = OmegaConf.load(CONFIGS / "scene" / f"{suite.get('scene', 'obstacle')}.yaml").objects
    return {"glass": float(objs.target.size[0]), "obstacle": float(objs.obstacle.size[0]),
            "margin": float(PlannerConfig(**dict(suite.get("planner") or {})).margin_m)}


def plot_paths(rows: list[dict], path: Path, title: str = "", n: int = 6, sizes: Mapping | None = None) -> None:
    """Top view (y, x) of predicted (dashed, first plan and every re-plan with a via-point) and executed palm
    paths, the obstacle (its cylinder and the one enlarged by the margin), via-points and the glass (like Figures
    3.4, 3.5); ``sizes``: the radii of :func:`plot_sizes` (default: the ``obstacle`` scene's)."""
    sz = dict(sizes or plot_sizes({}))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    R = [r for r in rows if r.get("log") is not None and len(r["log"].get("palm", [])) > 2][:n]
    if not R:
        return
    cols = min(3, len(R))
    nr = int(np.ceil(len(R) / cols))
    fig, axes = plt.subplots(nr, cols, figsize=(4.2 * cols, 4.0 * nr), squeeze=False)
    for ax, r in zip(axes.flat, R):
        L = r["log"]
        for p in r.get("plans", []):
            P = np.asarray(p["path"])
            ax.plot(P[:, 1], P[:, 0], "--", color="C1", lw=1.2)
            if p.get("via") is not None:
                ax.plot(p["via"][1], p["via"][0], "*", color="navy", ms=12)
        ax.plot(L["palm"][:, 1], L["palm"][:, 0], "-", color="C4", lw=1.8)
        o0 = r["obstacle_start"]
        ax.add_patch(Circle((o0[1], o0[0]), sz["obstacle"], color="navy", alpha=0.6))
        ax.add_patch(Circle((o0[1], o0[0]), sz["obstacle"] + sz["margin"], color="navy", fill=False, ls=":"))
        if r.get("new_obstacle") is not None and r.get("perturbation_fired"):
            o1 = r["new_obstacle"]
            ax.add_patch(Circle((o1[1], o1[0]), sz["obstacle"], color="teal", alpha=0.6))
        t = r["target"]
        ax.add_patch(Circle((t[1], t[0]), sz["glass"], color="C3", alpha=0.6))
        ax.set_aspect("equal")
        ax.invert_xaxis()  # the robot's right (+y) on the left of the plot, as seen from above facing the robot
        ok = "success" if r["success"] else f"{r['outcome']}{' + contact' if r.get('contact') else ''}"
        ax.set_title(f"trial {r['trial']}: {r.get('first_tag') or 'ignored'} {r.get('first_side') or ''} -> {ok}",
                     fontsize=9)
        ax.set_xlabel("y [m] (<- robot's right)")  # +y is the robot's right, drawn on the left (inverted axis)
        ax.set_ylabel("x [m] (body ->)")
    from matplotlib.lines import Line2D

    proxies = [Line2D([], [], ls="--", color="C1", label="predicted"), Line2D([], [], color="C4", label="executed"),
               Line2D([], [], ls="", marker="*", color="navy", ms=10, label="via-point"),
               Line2D([], [], ls="", marker="o", color="C3", alpha=0.6, ms=9, label="glass"),
               Line2D([], [], ls="", marker="o", color="navy", alpha=0.6, ms=7, label="obstacle (start)"),
               Line2D([], [], ls="", marker="o", color="navy", fillstyle="none", ms=12, label="+ margin (start)")]
    if any(r.get("perturbation_fired") for r in R):
        proxies.append(Line2D([], [], ls="", marker="o", color="teal", alpha=0.6, ms=7, label="obstacle (moved)"))
    ncol = 4 if cols > 1 else 2
    fig.legend(handles=proxies, fontsize=8, loc="lower center", ncol=ncol, frameon=False)
    legend_h = 0.22 * int(np.ceil(len(proxies) / ncol)) / fig.get_figheight()  # legend rows of ~0.22 in
    for ax in list(axes.flat)[len(R):]:
        ax.axis("off")
    sep = "\n" if cols < 2 else " "  # a one-column figure is too narrow for the title on one line
    fig.suptitle(f"{title}:{sep}predicted (dashed) and executed palm paths,{sep}via-points (stars)", fontsize=10)
    fig.tight_layout(rect=(0, legend_h, 1, 1))  # room for the legend below the panels
    fig.savefig(path, dpi=80)
    plt.close(fig)


DISTANCE_BINS_M = (0.07, 0.085, 0.10)  # obstacle axis - glass axis bins of plot_success_by_distance


def success_by_distance(rows: Sequence[dict], bins: Sequence[float] = DISTANCE_BINS_M) -> list[tuple[int, int]]:
    """(successes, trials) per bin of the horizontal distance obstacle axis - glass axis at the start (bins: the
    edges between them, one more bin than edges). Rows are ``trials.json`` rows (``target``, ``obstacle_start``)."""
    out = [[0, 0] for _ in range(len(bins) + 1)]
    for r in rows:
        if "target" not in r or "obstacle_start" not in r:
            continue
        d = float(np.hypot(*(np.asarray(r["target"][:2]) - np.asarray(r["obstacle_start"][:2]))))
        b = int(np.searchsorted(np.asarray(bins), d, side="right"))
        out[b][0] += int(bool(r["success"]))
        out[b][1] += 1
    return [tuple(x) for x in out]


def plot_success_by_distance(runs: Mapping[str, Sequence], path, bins: Sequence[float] = DISTANCE_BINS_M) -> None:
    """Bar chart of the success rate by the obstacle's start distance from the glass axis, one bar group per run
    (label -> ``trials.json`` paths of its chunks), the counts on the bars (docs/img/obstacle_by_distance.png)::

        python -c "from vmtorch.experiments.obstacle_eval import plot_success_by_distance as p; p({'session 5':
            ['outputs/obstacle_v5/obstacle_s0/trials.json', 'outputs/obstacle_v5/obstacle_s25/trials.json']},
            'docs/img/obstacle_by_distance.png')"
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    edges = [100 * b for b in bins]
    names = [f"< {edges[0]:g}"] + [f"{a:g}-{b:g}" for a, b in zip(edges[:-1], edges[1:])] + [f">= {edges[-1]:g}"]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    w = 0.8 / max(1, len(runs))
    for j, (label, files) in enumerate(runs.items()):
        rows = [r for f in files for r in json.loads(Path(f).read_text())]
        counts = success_by_distance(rows, bins)
        x = np.arange(len(counts)) + (j - (len(runs) - 1) / 2) * w
        rate = [k / n if n else 0.0 for k, n in counts]
        ax.bar(x, rate, w, label=f"{label} ({sum(k for k, _ in counts)}/{sum(n for _, n in counts)})")
        for xi, ri, (k, n) in zip(x, rate, counts):
            ax.text(xi, ri + 0.02, f"{k}/{n}", ha="center", fontsize=7)
    ax.set_xticks(np.arange(len(names)), names)
    ax.set_xlabel("obstacle axis - glass axis at the start [cm]")
    ax.set_ylabel("success (grasped, held, no contact)")
    ax.set_ylim(0, 1.15)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_protocol(rows: list[dict], table: list[dict], path: Path) -> None:
    """The human-protocol figure: side, fixation and minimum distance per position, robot vs human (Fig. 2.3),
    and the time-normalised palm speed profiles of avoided vs ignored obstacles (Fig. 2.4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = np.arange(1, 9)
    fig, ax = plt.subplots(1, 4, figsize=(18, 3.8))
    val = lambda key: [next((t[key] for t in table if t["position"] == j), np.nan) for j in pos]  # noqa: E731
    w = 0.38
    ax[0].bar(pos - w / 2, HUMAN["anterior_fraction"], w, label="human (2.2.5)", color="0.6")
    ax[0].bar(pos + w / 2, val("anterior_rate"), w, label="iCub", color="C0")
    ax[0].set_title("(a) fraction avoided on the anterior side")
    ax[1].bar(pos - w / 2, HUMAN["fixated_fraction"], w, label="human (Fig. 2.3 b)", color="0.6")
    ax[1].bar(pos + w / 2, val("fixated_rate"), w, label="iCub", color="C0")
    ax[1].set_title("(b) obstacle fixated")
    md = np.array(val("min_distance_m"))
    ax[2].plot(pos, 2 * md, "o-", color="C0", label="iCub x2 (human scale)")
    ax[2].axhspan(HUMAN["safety_distance_m"] - HUMAN["safety_distance_sd_m"],
                  HUMAN["safety_distance_m"] + HUMAN["safety_distance_sd_m"], color="0.8",
                  label="human 0.142 +- 0.01 m (obs1-6)")
    ax[2].set_title("(c) min palm-obstacle distance [m]")
    for a in ax[:3]:
        a.set_xticks(pos)
        a.set_xlabel("obstacle position (1 = nearest the body)")
        a.legend(fontsize=7)
    for key, c, lab in ((True, "C3", "obstacle fixated (avoided)"), (False, "C2", "not fixated (ignored)")):
        P = [r["speed_profile"] for r in rows if r.get("fixated") == key and r.get("speed_profile")]
        if P:
            P = np.asarray(P)
            x = (np.arange(P.shape[1]) + 0.5) / P.shape[1]
            ax[3].plot(x, P.mean(0), "o-", color=c, label=f"{lab}, n={len(P)}")
    ax[3].set_title("(d) palm speed, normalised time (cf. Fig. 2.4)")
    ax[3].set_xlabel("normalised time")
    ax[3].set_ylabel("m/s")
    ax[3].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _gif(rows, out: Path) -> None:
    frames = next((r["log"].get("frames") for r in rows if r.get("log") and len(r["log"].get("frames", []))), None)
    if frames is not None and len(frames):
        from PIL import Image

        imgs = [Image.fromarray(np.asarray(f)) for f in frames]
        imgs[0].save(out / "trial.gif", save_all=True, append_images=imgs[1:], duration=200, loop=0)


def suite_config(name: str) -> dict:
    """A suite config as a plain dict, its ``defaults`` (other suites, e.g. ``obstacle``) merged underneath: the
    same result as composing ``suite=<name>``, usable inside another Hydra app (``make demo``)."""
    cfg = OmegaConf.load(CONFIGS / "suite" / f"{name}.yaml")
    base = OmegaConf.create()
    for d in cfg.get("defaults", []):
        if d != "_self_":
            base = OmegaConf.merge(base, OmegaConf.create(suite_config(str(d))))
    cfg = OmegaConf.merge(base, {k: v for k, v in cfg.items() if k != "defaults"})
    return OmegaConf.to_container(cfg, resolve=True)


def demo_obstacle_trial(out_dir, seed: int = 0, suite: str = "human_protocol", position: int = 5) -> dict:
    """One obstacle trial for ``make demo`` (~21 s CPU on the loaded machine): the protocol scene with the obstacle
    at ``position`` (default obs5, 2 cm in front of the hand-target line: tagged, passed over through a via-point,
    grasped without contact in the measured run, like 6 of the 7 other positions; obs8 ended as target_blocked
    there, see docs/obstacle.md); writes ``obstacle_paths.png`` (predicted vs executed path) and
    ``obstacle_trial.gif``; returns its summary."""
    s = suite_config(suite)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_dir = REPO_ROOT / s["ckpt_dir"]
    ckpts = {"cds": str(ckpt_dir / "cds.pt"), "rest_posture": str(ckpt_dir / s["rest_posture_ckpt"])}
    rows = _worker((s, ckpts, [position - 1], seed, "protocol", True))
    plot_paths(rows, out / "obstacle_paths.png", title=f"obstacle position {position}", sizes=plot_sizes(s))
    frames = rows[0].get("log", {}).get("frames")
    if frames is not None and len(frames):
        from PIL import Image

        imgs = [Image.fromarray(np.asarray(f)) for f in frames]
        imgs[0].save(out / "obstacle_trial.gif", save_all=True, append_images=imgs[1:], duration=200, loop=0)
    return {k: v for k, v in rows[0].items() if k not in ("log", "plans")}
