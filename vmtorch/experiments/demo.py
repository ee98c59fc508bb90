"""The main job (``make demo``): the simulated iCub world end to end.

Builds the robot and the reach scene, moves the head (to fixate the target glass) and the arm (to a pre-reach
posture) through position control (``set_targets`` + ``step``), renders both eyes, segments the scene objects in
150x150 log-polar images (thesis Sec. 3.2.4), triangulates them, compares with the ground truth, runs the
stereo evaluation over random placements (:mod:`vmtorch.experiments.stereo_eval`) and writes a report folder:

* ``eyes.png``: both camera views with the detected blobs (contour, centroid ``+``; true centre ``x``) and the
  log-polar images the segmentation works on;
* ``motion.png``: the robot seen from outside during the motion, and the joint trajectories;
* ``stereo_eval.png``: 3D error vs. eccentricity / distance over the placements;
* ``report.md``: the 3D estimates vs. truth and the stereo numbers; ``metrics.json``.

Ground truth of an object is its centre (``Scene.object_position``). For a cylindrical glass seen from above
that is not exactly the centroid of its silhouette (the top face is visible), so the demo's per-object errors
include that offset; the stereo evaluation uses a sphere, whose centre is well defined, and gives the accuracy of
the vision pipeline.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from vmtorch.experiments.stereo_eval import point_eyes, run_stereo_eval
from vmtorch.sim.camera import CameraIntrinsics, project_np, render
from vmtorch.utils import seed_everything, write_metrics
from vmtorch.vision.segmentation import build_segmenter, color_specs_from_config
from vmtorch.vision.stereo import DegenerateStereoError, triangulate
from vmtorch.utils.config import to_container

__all__ = ["run_demo", "look_at"]

log = logging.getLogger(__name__)



def look_at(eye: Any, target: Any, up: Any = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_root_cam`` (4, 4) of a camera at ``eye`` looking at ``target`` (z forward, x image right, y down)."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction parallel to up")
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T


def _deg(v: Any) -> np.ndarray:
    return np.radians(np.asarray(v, dtype=np.float64))


def _build_world(cfg: Mapping[str, Any]):
    """Robot and scene from the config; returns ``(robot, scene, {name: body id}, table_top_z)``."""
    from hydra.utils import instantiate

    robot = instantiate(cfg["robot"], intrinsics=to_container(cfg.get("camera")))
    try:
        scene = instantiate(cfg["scene"], robot=robot)
    except Exception:
        robot.close()
        raise
    bodies = {name: obj.body_id for name, obj in scene.objects.items()}
    return robot, scene, bodies, float(scene.table_top_z)


def _move(robot: Any, cfg: Mapping[str, Any], targets: Mapping[str, np.ndarray], external: Mapping[str, Any]):
    """Drive the joint groups to ``targets`` ``{group: q}`` with position control (``set_targets`` + ``step``)
    until every joint is within ``tol_rad`` (or ``max_steps``); record the joints every step. Afterwards,
    ``n_frames`` external views evenly spaced over the motion are rendered by replaying the recorded joints
    (kinematic resets), and the final state is put back."""
    for group, q in targets.items():
        robot.set_targets(group, q)
    max_steps = int(cfg["max_steps"])
    tol = float(cfg["tol_rad"])
    traj_t: list[float] = []
    traj: dict[str, list[np.ndarray]] = {g: [] for g in targets}
    done_at = None
    for k in range(max_steps + 1):
        traj_t.append(k * robot.timestep_s)
        dev = 0.0
        for g, q in targets.items():
            traj[g].append(robot.joints(g))
            dev = max(dev, float(np.abs(traj[g][-1] - q).max()))
        if dev < tol:
            done_at = k
            break
        if k < max_steps:
            robot.step()
    out = {"t": np.asarray(traj_t), **{g: np.asarray(v) for g, v in traj.items()}, "settled_step": done_at}
    frames = []
    n_frames = int(cfg["n_frames"])
    if n_frames > 0:
        T_ext = look_at(external["eye"], external["target"])
        intr_ext = CameraIntrinsics.from_config(external["intrinsics"])
        last = len(traj_t) - 1
        for k in np.unique(np.linspace(0, last, n_frames).round().astype(int)):
            for g in targets:
                robot.reset_joints(g, out[g][k])
            frames.append((traj_t[k], render(robot.client, T_ext, intr_ext)))
        for g in targets:  # back to the final state, controllers holding it
            robot.reset_joints(g, out[g][last])
            robot.set_targets(g, targets[g])
    out["frames"] = frames
    return out


def run_demo(cfg: Mapping[str, Any], out_dir: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run the demo (module docstring) and write the report folder into ``out_dir``.

    Returns:
        ``(metrics, objects)``; ``objects`` holds the estimates, the stereo evaluation result and the figure paths.
    """
    from vmtorch.vision.plots import plot_motion, plot_stereo_accuracy, plot_stereo_views

    cfg = to_container(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    seed = int(cfg["seed"])
    seed_everything(seed)
    t_start = time.perf_counter()
    vis = cfg["vision"]
    segmenter = build_segmenter(vis["segmentation"])
    specs = color_specs_from_config(vis["colors"])
    min_angle = float(vis.get("stereo", {}).get("min_ray_angle_rad", 1e-3))

    robot, scene, bodies, table_z = _build_world(cfg)
    metrics: dict[str, Any] = {}
    objects: dict[str, Any] = {}
    try:
        mcfg = cfg["motion"]
        intr = (robot.intrinsics["left"], robot.intrinsics["right"])
        gaze_name = mcfg["fixate"]
        if gaze_name not in bodies:
            raise ValueError(f"motion.fixate={gaze_name!r} is not a scene object; scene has {sorted(bodies)}")
        truth = {name: scene.object_position(name) for name in bodies if name in specs}
        robot.reset_joints("arm", _deg(mcfg["start_arm_deg"]))
        q_head0, q_torso0 = robot.joints("head"), robot.joints("torso")
        q_torso = _deg(mcfg["torso_deg"])
        robot.reset_joints("torso", q_torso)  # fixate from the final torso posture

        def eye_poses(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            robot.reset_joints("head", q)
            return robot.camera_pose("left"), robot.camera_pose("right")

        q_head, ok, err_px = point_eyes(eye_poses, truth[gaze_name], _deg(mcfg["neck_deg"]), intr)
        robot.reset_joints("head", q_head0)  # the motion itself goes through position control below
        robot.reset_joints("torso", q_torso0)
        if not ok:
            raise RuntimeError(
                f"cannot fixate {gaze_name} at {truth[gaze_name]} with neck {mcfg['neck_deg']} deg "
                f"(eye joints out of range; error {err_px:.1f} px): change motion.neck_deg"
            )
        q_arm = _deg(mcfg["arm_target_deg"])
        deg = [np.round(np.degrees(q), 1).tolist() for q in (q_torso, q_head, q_arm)]
        log.info("moving: torso %s, head %s, arm %s deg", *deg)
        motion = _move(robot, mcfg, {"torso": q_torso, "head": q_head, "arm": q_arm}, cfg["external_view"])
        objects["motion"] = motion

        # --- one stereo pair of the scene -----------------------------------------------------------------
        imgs = (robot.render("left"), robot.render("right"))
        T_l, T_r = robot.camera_pose("left"), robot.camera_pose("right")
        scene_specs = {n: specs[n] for n in truth}
        missing = sorted(set(bodies) - set(specs))
        if missing:
            raise ValueError(f"scene objects {missing} have no colour spec in vision.colors ({sorted(specs)})")
        blobs = [segmenter.segment_all(img, scene_specs) for img in imgs]
        truth_px = [
            {n: project_np(x, T, robot.intrinsics[s])[0] for n, x in truth.items()}
            for T, s in ((T_l, "left"), (T_r, "right"))
        ]
        estimates = {}
        for name in truth:
            b_l, b_r = blobs[0][name], blobs[1][name]
            row: dict[str, Any] = {"found_left": b_l.found, "found_right": b_r.found, "truth": truth.get(name)}
            if b_l.found and b_r.found:
                try:
                    st = triangulate(b_l.uv, b_r.uv, T_l, T_r, intr[0], intr[1], min_angle)
                    row.update(estimate=st.point_root, reprojection_px=float(st.reprojection_error_px))
                    if row["truth"] is not None:
                        row["error_m"] = float(np.linalg.norm(st.point_root - row["truth"]))
                        # horizontal part (what a reach on the table needs); the vertical part holds the
                        # silhouette-vs-centre offset of a glass seen from above
                        row["error_xy_m"] = float(np.linalg.norm((st.point_root - row["truth"])[:2]))
                except DegenerateStereoError as exc:
                    row["failure"] = str(exc)
            estimates[name] = row
            pre = f"scene_{name}"
            metrics[f"{pre}_detected_both"] = bool(b_l.found and b_r.found)
            if "error_m" in row:
                metrics[f"{pre}_error_m"] = row["error_m"]
                metrics[f"{pre}_error_xy_m"] = row["error_xy_m"]
                metrics[f"{pre}_reprojection_error_px"] = row["reprojection_px"]
            for side, b in (("left", b_l), ("right", b_r)):
                if b.found and name in truth_px[0]:
                    t = truth_px[0 if side == "left" else 1][name]
                    metrics[f"{pre}_{side}_centroid_offset_px"] = float(np.linalg.norm(b.uv - t))
        objects["estimates"] = estimates
        for n_, r_ in estimates.items():
            log.info("%s: estimate %s, truth %s, error %s", n_, _fmt_vec(r_.get("estimate")), _fmt_vec(r_["truth"]),
                     f"{1e3 * r_['error_m']:.1f} mm" if "error_m" in r_ else "-")  # fmt: skip
        err_txt = ", ".join(
            f"{n}: {1e3 * r['error_m']:.1f} mm" if "error_m" in r else f"{n}: not triangulated"
            for n, r in estimates.items()
        )
        figs = {
            "eyes": plot_stereo_views(
                out_dir / "eyes.png", imgs, blobs, truth_px, segmenter,
                title=f"After the motion: fixating the {gaze_name}.  3D error (vs. object centre): {err_txt}",
            ),  # fmt: skip
            "motion": plot_motion(out_dir / "motion.png", motion),
        }
        metrics["motion_settled"] = motion["settled_step"] is not None
        if motion["settled_step"] is not None:
            metrics["motion_settled_s"] = float(motion["settled_step"] * robot.timestep_s)
        else:
            log.warning("the motion did not settle within motion.max_steps=%d", mcfg["max_steps"])
        for g, q in (("torso", q_torso), ("head", q_head), ("arm", q_arm)):
            metrics[f"motion_final_{g}_error_rad"] = float(np.abs(motion[g][-1] - q).max())

        # --- stereo evaluation over random placements ----------------------------------------------------
        ecfg = cfg["stereo_eval"]
        hide = list(bodies.values()) if ecfg.get("hide_scene_objects", True) else []
        obj = ecfg["object_color"]
        if obj not in specs:
            raise ValueError(f"stereo_eval.object_color={obj!r} has no colour spec in vision.colors ({sorted(specs)})")
        segmenters = {"main": segmenter}
        if ecfg.get("compare_full_image", False):
            from vmtorch.vision.segmentation import FullImageSegmenter

            segmenters["full_image"] = FullImageSegmenter(
                segmenter.open_kernel_px, segmenter.close_kernel_px, segmenter.min_area_px
            )
        log.info("stereo evaluation: %d placements, segmenters %s", ecfg["n_placements"], list(segmenters))
        m_eval, results = run_stereo_eval(
            robot, ecfg, segmenters, specs[obj], seed=seed, hide_bodies=hide,
            table_top_z_m=table_z, progress=bool(cfg.get("progress", True)),
        )  # fmt: skip
        metrics.update(m_eval)
        res = results["main"]
        objects["stereo_eval"] = results
        ref = (results["full_image"].error_m, "full image (reference)") if "full_image" in results else None
        figs["stereo_eval"] = plot_stereo_accuracy(
            out_dir / "stereo_eval.png", res.error_m,
            np.array([pl.eccentricity_rad for pl in res.placements]),
            np.array([pl.distance_m for pl in res.placements]), res.found,
            label=f"{type(segmenter).__name__}", reference=ref, occluded=res.occluded,
        )  # fmt: skip
        rcfg = cfg.get("reach")
        if rcfg is not None and rcfg.get("enabled", False):
            metrics.update(_run_reach(rcfg, out_dir, seed, bool(cfg.get("progress", True)), figs))
        metrics.update(_run_extras(cfg.get("extras") or {}, out_dir, figs))
        objects["figures"] = figs
        metrics["demo_wall_s"] = time.perf_counter() - t_start
        write_metrics(out_dir, metrics)
        _write_report(out_dir / "report.md", cfg, estimates, metrics, figs)
    finally:
        robot.close()
    return metrics, objects


def _fmt_vec(x: Any) -> str:
    return "-" if x is None else "(" + ", ".join(f"{v:+.4f}" for v in np.asarray(x)) + ")"


def _write_report(path: Path, cfg: Mapping[str, Any], estimates: Mapping[str, Any], m: Mapping[str, Any], figs) -> None:
    lines = [
        "# vmtorch demo: the simulated iCub world end to end",
        "",
        f"Seed {cfg['seed']}, segmentation `{cfg['vision']['segmentation']['method']}` "
        f"(log-polar {cfg['vision']['segmentation'].get('logpolar_size')}), scene objects triangulated from both eyes.",
        "",
        "## 3D estimates vs. truth (root frame, metres; truth = object centre)",
        "",
        "| object | found L/R | estimate | truth | error [mm] | horizontal error [mm] | reprojection [px] |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in estimates.items():
        err = f"{1e3 * r['error_m']:.1f}" if "error_m" in r else "-"
        err_xy = f"{1e3 * r['error_xy_m']:.1f}" if "error_xy_m" in r else "-"
        rep = f"{r['reprojection_px']:.2f}" if "reprojection_px" in r else "-"
        lines.append(
            f"| {name} | {'Y' if r['found_left'] else 'n'}/{'Y' if r['found_right'] else 'n'} | "
            f"{_fmt_vec(r.get('estimate'))} | {_fmt_vec(r.get('truth'))} | {err} | {err_xy} | {rep} |"
        )
    lines += [
        "",
        "The truth is the object's centre. The blob centroid of an upright cylinder seen from above is the centroid",
        "of its silhouette (side and top face), which lies above the centre, so most of the error of a glass is",
        "vertical; the sphere evaluation below measures the vision pipeline itself.",
    ]
    e = cfg["stereo_eval"]
    lines += [
        "",
        f"## Stereo evaluation ({m['n_placements']} placements, seed {cfg['seed']})",
        "",
        f"A sphere of radius {e['object_radius_m']} m at {e['distance_range_m'][0]}-{e['distance_range_m'][1]} m "
        f"from the eyes, gaze offset up to {e['max_eccentricity_deg']} deg from the object.",
        "",
        "| metric | value |",
        "|---|---|",
    ]
    for k in sorted(m):
        shown = ("triangulation", "stereo", "render", "detection", "n_", "centroid", "full_image", "reprojection",
                 "foveal", "peripheral")  # fmt: skip
        if k.startswith(shown):
            v = m[k]
            lines.append(f"| `{k}` | {v:.4g} |" if isinstance(v, float) else f"| `{k}` | {v} |")
    reach_keys = sorted(k for k in m if k.startswith("reach_"))
    if reach_keys:
        lines += ["", "## Look-reach-grasp (CDS controller, chapter 3)", "", "| metric | value |", "|---|---|"]
        lines += [f"| `{k}` | {m[k]:.4g} |" if isinstance(m[k], float) else f"| `{k}` | {m[k]} |" for k in reach_keys]
    for name, sec in (cfg.get("extras") or {}).items():
        keys = sorted(k for k in m if k.startswith(f"{name}_"))
        if not dict(sec).get("enabled", True) or not keys:
            continue
        lines += ["", f"## {name} (`{dict(sec)['fn']}`)", "", "| metric | value |", "|---|---|"]
        lines += [f"| `{k}` | {m[k]:.4g} |" if isinstance(m[k], float) else f"| `{k}` | {m[k]} |" for k in keys]
    lines += ["", "Figures: " + ", ".join(f"[{k}]({Path(v).relative_to(path.parent)})" for k, v in figs.items()), ""]
    path.write_text("\n".join(lines))


def _run_extras(ecfg: Mapping[str, Any], out_dir: Path, figs: dict) -> dict:
    """The later chapters' demo functions (``extras:`` in ``configs/demo.yaml``): each section names a function
    ``fn(out_dir=..., **kwargs)`` that writes its figures into ``<out_dir>/<section>`` and returns metrics (flat, or
    ``{part: metrics}``); numbers and flags come back prefixed with the section name, the figures are linked."""
    import re

    from hydra.utils import get_method

    out: dict[str, Any] = {}
    for name, sec in ecfg.items():
        sec = dict(sec)
        if not sec.pop("enabled", True):
            continue
        fn = get_method(sec.pop("fn"))
        sub = Path(out_dir) / name
        t0 = time.perf_counter()
        log.info("demo extra %s: %s", name, fn.__name__)
        res = _outside_hydra(fn, out_dir=str(sub), **sec) or {}
        flat: dict[str, Any] = {}
        for k, v in res.items():
            for k2, v2 in (v.items() if isinstance(v, Mapping) else [(None, v)]):
                key = "_".join(x for x in (None if str(k).startswith(f"{name}_") else name, k, k2) if x)
                key = re.sub(r"[^a-z0-9_]", "_", key.lower())
                if isinstance(v2, (bool, np.bool_)):
                    flat[key] = bool(v2)
                elif isinstance(v2, (int, float, np.integer, np.floating)) and np.isfinite(v2):
                    flat[key] = v2.item() if hasattr(v2, "item") else v2
                elif isinstance(v2, (int, float, np.integer, np.floating)):
                    log.warning("demo extra %s: %s is not finite (%s); not in metrics.json", name, key, v2)
        flat[f"{name}_wall_s"] = time.perf_counter() - t0
        out.update(flat)
        for png in sorted([*sub.rglob("*.png"), *sub.rglob("*.gif")]):
            figs[f"{name}/{png.relative_to(sub).with_suffix('')}"] = png
    return out


def _outside_hydra(fn, **kwargs):
    """Call ``fn`` with the running Hydra app's global state set aside (a demo function may compose its own
    configs with ``initialize_config_dir``, which refuses to run inside an app), restored afterwards."""
    from hydra.core.global_hydra import GlobalHydra

    saved = GlobalHydra.instance().hydra
    GlobalHydra.instance().clear()
    try:
        return fn(**kwargs)
    finally:
        GlobalHydra.instance().clear()
        if saved is not None:
            GlobalHydra.instance().initialize(saved)


def _run_reach(rcfg, out_dir: Path, seed: int, progress: bool, figs: dict) -> dict:
    """Look-reach-grasp with the learned CDS controller (issue 4): ``n_trials`` closed-loop trials of the ``reach``
    suite (``configs/suite/reach.yaml``) from the checkpoint ``rcfg.ckpt``; writes ``reach_states.png`` (the three
    states over time and the palm paths), ``reach_targets.png`` and ``reach_trial.gif`` (first trial)."""
    import shutil

    from omegaconf import OmegaConf

    from vmtorch.experiments.reach_eval import CONFIGS, _plots, run_trials

    suite = OmegaConf.load(CONFIGS / "suite" / "reach.yaml")
    n = int(rcfg.get("n_trials", 1))
    ckpt = str(rcfg["ckpt"])
    log.info("look-reach-grasp: %d trial(s) with %s", n, ckpt)
    rows = run_trials(suite, ckpt, n, seed, perturb=False, keep_logs=True, progress=progress)
    tmp = Path(out_dir) / "_reach"
    tmp.mkdir(exist_ok=True)
    # the GIF shows the first trial with frames: put a successful trial first if there is one (the metrics and
    # the log report every trial)
    shown = sorted(rows, key=lambda r: not r["success"])
    _plots(shown, tmp, False)
    log.info("reach_trial.gif shows trial %d (%s)", shown[0]["trial"], shown[0]["outcome"])
    for name in ("states.png", "targets.png", "trial.gif"):
        if (tmp / name).exists():
            shutil.move(str(tmp / name), str(Path(out_dir) / f"reach_{name}"))
            figs[f"reach_{name.split('.')[0]}"] = Path(out_dir) / f"reach_{name}"
    shutil.rmtree(tmp, ignore_errors=True)
    ok = [r for r in rows if r["success"]]
    out = {"reach_n_trials": n, "reach_success_rate": len(ok) / n}
    if ok:
        out["reach_time_to_grasp_s_median"] = float(np.median([r["time_to_grasp_s"] for r in ok]))
    for r in rows:
        log.info("reach trial %d: %s (palm error %.1f mm)", r["trial"], r["outcome"], 1e3 * r["final_palm_error_m"])
    return out

