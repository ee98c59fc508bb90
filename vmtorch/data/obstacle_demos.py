"""Obstacle-avoidance demonstrations on the simulated iCub: the eight-position protocol of thesis 2.2.1-2.2.2.

Human protocol (2.2.1-2.2.2): the hand start, the obstacle and the target on a line parallel to the coronal plane
(hand -> obstacle 25 cm, obstacle -> target 20 cm); the obstacle moved along the sagittal direction in eight
positions, 4 cm apart, obs1 (nearest the body) 12 cm behind the line, obs4 on it, obs8 16 cm in front of it.
Scaled for the iCub (:func:`protocol_positions`): the offsets from the line are halved (+6, +4, +2, 0, -2, -4,
-6, -8 cm; + = towards the body), the hand -> obstacle -> target distances are scaled by ``lateral_scale`` (0.4
by default: with 0.5 the palm start, 22.5 cm to the right of the target, is outside the reach of the iCub's right
arm with the side grasp).

There is no human motion capture to ship, so the demonstrations are synthesised with what the human study
reports and executed on the robot kinematically (like kinesthetic teaching): the obstacle is avoided at positions
1-6 (fixated in 100, 100, 100, 100, 80, 20 % of the human trials; here the tagging rule of
:mod:`vmtorch.control.planning` applied to the straight hand path decides), anteriorly when it stands behind the
line (obs1-4) and posteriorly in front of it (obs5-8), through a via-point ``d_safety`` from it (0.142 m / 2);
the palm follows minimum-jerk profiles start -> via-point -> grasp. The *teacher* of the arm posture: at every
sample the arm IK (position only while passing, the grasp orientation for the final third) is solved from a small
set of candidate rest postures and the one with the largest clearance (pybullet closest points, any arm link vs
the obstacle and vs the table) is kept; this supplies the favourable postures that humans' demonstrations encode (thesis 3.2.3).
The hand passes the obstacle in a preshape with the fingers flexed and the thumb in the palm plane
(:data:`PASSING_HAND_DEG`, with seeded variability): the subjects' hand configurations are not available, and
the open iCub hand reaches as far beyond the palm centre as ``d_safety`` minus the obstacle radius.

Recorded per sample: ``q`` (5) torso pitch, torso yaw, shoulder roll, shoulder pitch, elbow [rad]; ``x`` (3) palm [m];
``hand`` (9) [rad]; ``demo`` index; per demo the position index, target, obstacle and side.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from tqdm.auto import tqdm

from vmtorch.sim import joints as J
from vmtorch.utils.paths import CONFIGS

__all__ = ["protocol_positions", "generate_obstacle_demos", "save_obstacle_demos", "load_obstacle_demos",
           "PASSING_HAND_DEG", "HUMAN_OFFSETS_M"]

HUMAN_OFFSETS_M = np.array([0.12, 0.08, 0.04, 0.0, -0.04, -0.08, -0.12, -0.16])  # obs1..8 from the line, + = body
# passing preshape: fingers flexed into the palm, thumb in the palm plane (the open iCub hand reaches ~7 cm beyond the
# palm centre, as far as d_safety minus the obstacle radius: extended fingers touch an obstacle passed at d_safety)
PASSING_HAND_DEG = (20.0, 12.0, 20.0, 40.0, 85.0, 170.0, 85.0, 170.0, 250.0)


def protocol_positions(target_xy, lateral_scale: float = 0.4, offset_scale: float = 0.5,
                       hand_to_obstacle_m: float = 0.25, obstacle_to_target_m: float = 0.20) -> dict:
    """Hand start (x, y), the line direction and the eight obstacle positions (8, 2) for a target at (x, y).

    The line runs along +y (to the robot's right) from the target to the hand start, parallel to the coronal
    plane; offsets along +x (towards the body) are ``offset_scale`` times the human ones."""
    t = np.asarray(target_xy, float)
    if t.shape != (2,):
        raise ValueError(f"target_xy must be (x, y), got {t.shape}")
    if not (0 < lateral_scale <= 1 and 0 < offset_scale <= 1):
        raise ValueError(f"scales must be in (0, 1], got {lateral_scale}, {offset_scale}")
    d_ot, d_ho = lateral_scale * obstacle_to_target_m, lateral_scale * hand_to_obstacle_m
    obs = np.stack([t + np.array([offset_scale * o, d_ot]) for o in HUMAN_OFFSETS_M])
    return {"hand_start": t + np.array([0.0, d_ot + d_ho]), "obstacles": obs,
            "offsets_m": offset_scale * HUMAN_OFFSETS_M}


def _min_jerk(a, b, n):
    from vmtorch.data.demos import minimum_jerk

    s = minimum_jerk(np.linspace(0.0, 1.0, n))[:, None]
    return a[None] + s * (b - a)[None]


def generate_obstacle_demos(cfg: Mapping[str, Any], seed: int = 0, progress: bool = True) -> dict:
    """Run the protocol demonstrations (module docstring). ``cfg``: ``targets`` (list of (x, y)),
    ``repeats``, ``samples_per_segment``, ``start_offset_m`` (palm start minus grasp, (3,) at the line),
    ``jitter_m``, ``lateral_scale``, ``q_torso_deg``, ``candidates`` {shoulder_pitch_deg, shoulder_roll_deg},
    ``planner`` (PlannerConfig fields), ``hand_noise_deg``, ``scene`` (configs/scene name), ``robot`` (configs/robot
    name or YAML path, default ``icub``: :func:`vmtorch.sim.robot.robot_from_config`)."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from vmtorch.control.arm_ik import ArmIK
    from vmtorch.control.planning import Cylinder, PlannerConfig, tag_obstacle, via_point
    from vmtorch.data.demos import grasp_frame
    from vmtorch.sim.robot import robot_from_config

    rng = np.random.default_rng(seed)
    pcfg = PlannerConfig(**dict(cfg.get("planner") or {}))
    robot = robot_from_config(cfg.get("robot") or "icub")
    qt = np.radians(np.asarray(cfg["q_torso_deg"], float))
    robot.reset_joints("torso", qt)
    scene_cfg = OmegaConf.load(CONFIGS / "scene" / f"{cfg['scene']}.yaml")
    scene = instantiate(scene_cfg, robot=robot)
    ik = ArmIK(max_iter=80)
    cands = [np.radians([p, r, e]) for p in cfg["candidates"]["shoulder_pitch_deg"]
             for r in cfg["candidates"]["shoulder_roll_deg"] for e in cfg["candidates"]["elbow_deg"]]
    r_o, h_o = scene._get("obstacle").size[:2]
    rows = {k: [] for k in ("q", "x", "hand", "demo")}
    meta, closest_hands = [], []
    jobs = [(tuple(t), j, rep) for t in cfg["targets"] for j in range(8) for rep in range(int(cfg["repeats"]))]
    try:
        for di, (t, j, rep) in enumerate(tqdm(jobs, desc="obstacle demos", disable=not progress)):
            jit = rng.uniform(-1, 1, 2) * float(cfg["jitter_m"])
            pp = protocol_positions(np.asarray(t, float) + jit, lateral_scale=float(cfg["lateral_scale"]))
            robot.reset_home()  # out of the way of the objects
            robot.reset_joints("torso", qt)
            scene.move_object("target", np.asarray(t, float) + jit)
            c = scene.object_position("target")
            scene.move_object("obstacle", pp["obstacles"][j])
            o = scene.object_position("obstacle")
            g, R = grasp_frame(c, 0.0)
            start = np.array([pp["hand_start"][0], pp["hand_start"][1], g[2]]) + np.asarray(cfg["start_offset_m"], float)
            cyl = Cylinder.from_center(o, r_o, h_o)
            line = _min_jerk(start, g, 20)
            tag = tag_obstacle(line, cyl, pcfg.margin_m, pcfg.coronal_x_m, pcfg.likely)
            n = int(cfg["samples_per_segment"])
            if tag.tagged:
                side = "anterior" if pp["offsets_m"][j] > 0 or (tag.kind == "certain" and tag.side == "anterior") \
                    else "posterior"
                if pp["offsets_m"][j] == 0:
                    side = tag.side
                z = float(tag.closest_point[2])
                z = max(z, cyl.enlarged(pcfg.margin_m).z_top) if side == "anterior" else z
                v = via_point(cyl, side, pcfg.d_safety_m, z)
                path = np.vstack([_min_jerk(start, v, n), _min_jerk(v, g, n)[1:]])
                i_pass = n - 1
            else:
                side, v = None, None
                path = _min_jerk(start, g, 2 * n - 1)
                i_pass = int(np.argmin(np.linalg.norm(path[:, :2] - o[None, :2], axis=1)))
            hand_pass = np.clip(np.radians(np.asarray(PASSING_HAND_DEG) + rng.normal(0, float(cfg["hand_noise_deg"]), 9)),
                                *J.limits("hand"))
            q_arm = ik.solve(start, R, qt, ik.q_rest, max_iter=200).q_arm
            n_fin = len(path) // 3
            robot.reset_joints("hand", hand_pass)  # the clearance of the teacher counts the preshaped fingers
            for i, x in enumerate(path):
                rot = R if i >= len(path) - n_fin else None
                best, best_d = None, -np.inf
                for sp, sr, el in cands:
                    qr = ik.q_rest.copy()
                    qr[0], qr[1], qr[3] = sp, sr, el
                    r = ik.solve(x, rot, qt, q_arm, q_rest=qr)
                    if r.position_error_m > 0.005:
                        continue
                    robot.reset_joints("arm", r.q_arm)
                    # clearance from the obstacle and from the table (a forearm on the table stops the reach)
                    cl = {**scene.robot_contacts("obstacle", 0.3), **{f"t{k}": v for k, v in
                                                                     scene.robot_contacts("table", 0.3).items()}}
                    d = min(cl.values()) if cl else 0.3
                    if d > best_d:
                        best, best_d = r.q_arm, d
                if best is None:
                    continue
                q_arm = best
                rows["q"].append([qt[0], qt[2], best[1], best[0], best[3]])
                rows["x"].append(x)
                rows["hand"].append(hand_pass if (v is not None and abs(i - i_pass) <= 1) else np.full(9, np.nan))
                rows["demo"].append(di)
            if v is not None:
                closest_hands.append(hand_pass)
            meta.append({"demo": di, "position": j + 1, "target": c.tolist(), "obstacle": o.tolist(),
                         "tag": tag.kind, "side": side})
    finally:
        robot.close()
    out = {k: np.asarray(v, float) for k, v in rows.items()}
    out["demo"] = out["demo"].astype(int)
    out["passing_hand"] = np.mean(closest_hands, 0) if closest_hands else np.radians(PASSING_HAND_DEG)
    out["meta"] = meta
    return out


def save_obstacle_demos(path, demos: dict) -> None:
    import json
    from pathlib import Path

    path = Path(path)
    np.savez(path, **{k: v for k, v in demos.items() if k != "meta"})
    path.with_suffix(".json").write_text(json.dumps(demos.get("meta", []), indent=1))


def load_obstacle_demos(path) -> dict:
    """Read :func:`save_obstacle_demos` output (arrays ``q`` (N, 5), ``x`` (N, 3), ``demo`` (N,), ``passing_hand``)."""
    with np.load(path, allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    for k, d in (("q", 5), ("x", 3)):
        if k not in out or out[k].ndim != 2 or out[k].shape[1] != d or not np.all(np.isfinite(out[k])):
            raise ValueError(f"{path}: {k!r} must be a finite (N, {d}) array")
    return out
