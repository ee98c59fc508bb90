"""Evaluation suites ``gaze`` and ``gaze_arm`` of the IMLE reference-frame maps (thesis 4.3.2), in the simulator.

``suite=gaze``: for every target (a ``gaze`` babbling folder: posture ``q_c``, target position; or targets drawn by
:func:`vmtorch.models.imle_training.sample_gaze_kinematic`), the biretinal error ``xi`` is measured in pybullet
(camera poses of :class:`vmtorch.sim.robot.ICub`, exact pinhole projection with the robot's intrinsics), the map
gives ``q_t = q_c - f_g^-1(xi; q_c)`` (Eqs. 4.5-4.6), the head is set to ``q_t`` in ONE open-loop move (no visual
feedback; joints outside the limits saturate at the limit, counted in ``out_of_limits_rate``), and the residual
retinal error is the distance of the target's projection from the principal point in each eye (px).
``fixation_error_px_median`` is the median over targets and eyes. Kinematic targets come from the map's own
sampler settings (the checkpoint's ``task.kinematic``; for the shipped map ``start=fixation``: every saccade starts
from a fixation posture, the thesis' protocol) with seed ``KINEMATIC_SEED_OFFSET + seed``; a ``gaze`` babbling
folder gives saccades from random head postures (``in_domain_rate`` says how many the map considers learned).

``suite=gaze_arm``: for every target (a ``gaze_arm`` babbling folder: head joints ``q_t`` fixating a palm position
that the arm can reach), the map gives the arm joints ``x_t = f_ga(q_t)`` (Eq. 4.7, best branch), the arm is set
to them in pybullet and ``reach_error_m`` is the distance of the palm centre (``r_palm``) from the fixated target.

Both suites check nothing with the torch kinematics the maps were trained or sampled with: pybullet is the
reference.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from vmtorch.sim.camera import CameraIntrinsics, project_np
from vmtorch.sim.joints import limits

__all__ = ["evaluate_gaze", "evaluate_gaze_arm", "adapt_gaze", "saccade_errors_px", "load_gaze_targets", "demo_gaze_saccades"]


def _intr_pair(camera_cfg: Any | None) -> tuple[CameraIntrinsics, CameraIntrinsics]:
    c = {} if camera_cfg is None else (OmegaConf.to_container(camera_cfg, resolve=True)
                                       if isinstance(camera_cfg, DictConfig) else dict(camera_cfg))  # fmt: skip
    return CameraIntrinsics.from_config(c.get("left")), CameraIntrinsics.from_config(c.get("right"))


def _output_dir(cfg: DictConfig) -> Path:
    if cfg.get("out_dir"):
        return Path(cfg.out_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:
        return Path("outputs") / "evaluate"


KINEMATIC_SEED_OFFSET = 10_000  # kinematic evaluation targets never share a random stream with training data


def load_gaze_targets(source: str, n: int, seed: int, intr=None, sampler: dict | None = None) -> dict[str, np.ndarray]:
    """``q_c`` (n, 6) and ``target`` (n, 3) from a ``gaze`` babbling folder (first n) or ``kinematic``: drawn with
    seed ``KINEMATIC_SEED_OFFSET + seed`` and the training sampler's settings ``sampler`` (the checkpoint's
    ``task.kinematic``: depth_m, dq_max, eye_share, split_jitter)."""
    if str(source) == "kinematic":
        from vmtorch.models.imle_training import sample_gaze_kinematic

        kw = {k: sampler[k] for k in ("depth_m", "dq_max", "eye_share", "split_jitter", "start", "version_sign") if sampler and k in sampler}
        d = sample_gaze_kinematic(n, KINEMATIC_SEED_OFFSET + seed, intr=intr, **kw)
        return {"q_c": d["q_c"], "target": d["target"]}
    from vmtorch.data.shards import load_arrays

    arrays, manifest = load_arrays(source, names=["q_c", "target", "q_torso"])
    if manifest["dataset"] != "gaze":
        raise ValueError(f"{source} holds the {manifest['dataset']!r} data set, expected 'gaze'")
    if np.abs(arrays["q_torso"]).max() > 0:
        raise ValueError(f"{source}: the gaze map is evaluated with the torso at zero")
    if arrays["q_c"].shape[0] < n:
        raise ValueError(f"{source} holds {arrays['q_c'].shape[0]} targets, the suite asks for n_targets={n}")
    return {"q_c": arrays["q_c"][:n], "target": arrays["target"][:n]}


def _pixels(robot, target: np.ndarray, intr) -> tuple[np.ndarray, np.ndarray]:
    """(2, 2) pixels of the target in the left, right camera of the pybullet robot, and (2,) depths."""
    uv, z = np.zeros((2, 2)), np.zeros(2)
    for k, side in enumerate(("left", "right")):
        u, d, _ = project_np(target, robot.camera_pose(side), intr[k])
        uv[k], z[k] = u, d
    return uv, z


def saccade_errors_px(
    model, q_c: np.ndarray, target: np.ndarray, intr, refine_steps: int = 0, robot=None, context=(0, 2, 3, 4, 5)
) -> dict:
    """One open-loop saccade per target (module docstring). Returns arrays ``err_px (n, 2)``, ``xi (n, 4)``,
    ``q_t (n, 6)``, ``out_of_limits (n,)``, ``in_domain (n,)``, ``visible (n,)`` (target in front of both eyes at q_c)."""
    from vmtorch.models.imle_training import gaze_inverse
    from vmtorch.sim.robot import ICub

    own = robot is None
    robot = robot or ICub()
    try:
        n = q_c.shape[0]
        c = np.array([[i.cx, i.cy] for i in intr])  # (2, 2) principal points
        xi = np.zeros((n, 4))
        for b in range(n):
            robot.reset_joints("head", q_c[b])
            uv, _ = _pixels(robot, target[b], intr)
            xi[b] = (c - uv).reshape(4)  # Eq. 4.3 (left u, v, right u, v)
        with torch.no_grad():
            _, q_t, inv = gaze_inverse(model, torch.as_tensor(xi), torch.as_tensor(q_c), refine_steps, context)
        q_t = q_t.numpy()
        lo, hi = limits("head")
        oob = ((q_t < lo) | (q_t > hi)).any(1)
        q_cmd = np.clip(q_t, lo, hi)  # the position controller saturates at the joint limits (counted)
        q_cmd[:, 1] = 0.0
        err = np.zeros((n, 2))
        for b in range(n):
            robot.reset_joints("head", q_cmd[b])
            uv, z = _pixels(robot, target[b], intr)
            e = np.linalg.norm(uv - c, axis=1)
            err[b] = np.where(z > 0, e, np.inf)
        return {"err_px": err, "xi": xi, "q_c": q_c, "q_t": q_t, "out_of_limits": oob,
                "in_domain": inv.in_domain.numpy()}  # fmt: skip
    finally:
        if own:
            robot.close()


def evaluate_gaze(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``gaze`` (module docstring): ``cfg.ckpt`` an ``imle_gaze`` checkpoint, ``cfg.suite`` the settings."""
    from vmtorch.models.imle_training import GAZE_KIND, load_map

    s = cfg.suite
    model, payload = load_map(cfg.ckpt, GAZE_KIND)
    intr = _intr_pair(s.get("camera"))
    sampler = payload["config"]["task"].get("kinematic")
    tg = load_gaze_targets(str(s.targets), int(s.n_targets), int(cfg.seed), intr, sampler)
    ctx = [int(c) for c in payload["config"]["task"]["context_joints"]]
    r = saccade_errors_px(model, tg["q_c"], tg["target"], intr, int(s.refine_steps), context=ctx)
    e = r["err_px"]
    finite = np.isfinite(e)
    metrics = {
        "fixation_error_px_median": float(np.median(e)),
        "fixation_error_px_mean": float(np.mean(np.where(finite, e, np.nan)[finite])),
        "fixation_error_px_p90": float(np.quantile(e, 0.9)),
        "fixation_error_left_px_median": float(np.median(e[:, 0])),
        "fixation_error_right_px_median": float(np.median(e[:, 1])),
        "fixation_under_2px_rate": float((e.max(1) < 2.0).mean()),
        "initial_error_px_median": float(np.median(np.linalg.norm(r["xi"].reshape(-1, 2, 2), axis=2))),
        "out_of_limits_rate": float(r["out_of_limits"].mean()),
        "in_domain_rate": float(r["in_domain"].mean()),
        "behind_camera_rate": float((~finite).any(1).mean()),
        "n_targets": int(e.shape[0]),
        "n_experts": model.K,
    }
    out = _output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    if s.get("plot", True):
        _hist(out / "gaze_errors.png", e, "residual retinal error after one saccade [px]", 2.0)
    return metrics, {"model": model, "result": r}


def evaluate_gaze_arm(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``gaze_arm`` (module docstring): ``cfg.ckpt`` an ``imle_gaze_arm`` checkpoint."""
    from vmtorch.data.shards import load_arrays
    from vmtorch.models.imle_training import GAZE_ARM_KIND, gaze_arm_inverse, load_map
    from vmtorch.sim.robot import ICub

    s = cfg.suite
    model, payload = load_map(cfg.ckpt, GAZE_ARM_KIND)
    arrays, manifest = load_arrays(str(s.targets), names=["q_head", "palm", "q_torso"])
    if manifest["dataset"] != "gaze_arm":
        raise ValueError(f"{s.targets} holds the {manifest['dataset']!r} data set, expected 'gaze_arm'")
    n = int(s.n_targets)
    if arrays["q_head"].shape[0] < n:
        raise ValueError(f"{s.targets} holds {arrays['q_head'].shape[0]} targets, the suite asks for n_targets={n}")
    q_t, palm = arrays["q_head"][:n], arrays["palm"][:n]
    with torch.no_grad():
        x_t, inv = gaze_arm_inverse(model, torch.as_tensor(q_t), int(s.refine_steps))
    x_t = x_t.numpy()
    lo, hi = limits("arm")
    oob = ((x_t < lo) | (x_t > hi)).any(1)
    x_cmd = np.clip(x_t, lo, hi)
    err = np.zeros(n)
    with ICub() as robot:
        for b in range(n):
            robot.reset_joints("arm", x_cmd[b])
            err[b] = np.linalg.norm(robot.palm_pose()[0] - palm[b])
    objects: dict[str, Any] = {}
    chained = {}
    if s.get("chained"):
        chained, objects["chained"] = _chained_reach(model, s.chained, palm, q_t, int(cfg.seed))
    metrics = {
        **chained,
        "reach_error_m_median": float(np.median(err)),
        "reach_error_m_mean": float(err.mean()),
        "reach_error_m_p90": float(np.quantile(err, 0.9)),
        "reach_under_1p5cm_rate": float((err < 0.015).mean()),
        "out_of_limits_rate": float(oob.mean()),
        "in_domain_rate": float(inv.in_domain.double().mean()),
        "n_solutions_mean": float(inv.n_solutions.double().mean()),
        "n_targets": n,
        "n_experts": model.K,
    }
    out = _output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    if s.get("plot", True):
        _hist(out / "gaze_arm_errors.png", err[:, None] * 100.0, "palm error [cm]", 1.5)
        if "chained" in objects:
            _hist(out / "gaze_arm_chained_errors.png", objects["chained"]["err_m"][:, None] * 100.0,
                  "palm error, gaze map -> gaze-arm map, extrafoveal targets [cm]", 1.5)  # fmt: skip
    return metrics, {"model": model, "err_m": err, "x_t": x_t, **objects}


def _chained_reach(arm_model, c, palm: np.ndarray, q_fix: np.ndarray, seed: int) -> tuple[dict, dict]:
    """Both maps chained, as the controller uses them for an object outside the fovea (4.3.2): the target (a palm
    position of the gaze-arm suite) is seen from a start posture ``q_c`` of the gaze strategy (a fixation posture of
    the gaze map's own sampler, ``c.n_pool`` drawn with ``seed``) from which it is extrafoveal (worse eye's retinal
    error in ``c.xi_px``, inside both images by ``c.margin_px``; one such posture per target, drawn at random), the
    gaze map gives the saccade target ``q_t`` (one open-loop saccade, pybullet), and the gaze-arm map the arm joints
    for ``q_t``; error = palm (pybullet) vs the target. Targets without such a start posture are counted
    (``chained_no_start_rate``), not evaluated. ``*_on_rule``: the targets whose own fixation ``q_fix`` (the
    gaze-arm data's) lies on the gaze map's split rule, i.e. that the gaze map can fixate within the joint limits."""
    from vmtorch.models.imle_training import GAZE_KIND, gaze_arm_inverse, load_map
    from vmtorch.sim.kinematics import ICubKinematics
    from vmtorch.sim.robot import ICub

    gmodel, gpay = load_map(c.gaze_ckpt, GAZE_KIND)
    ctx = [int(j) for j in gpay["config"]["task"]["context_joints"]]
    intr = (CameraIntrinsics(), CameraIntrinsics())
    pool = load_gaze_targets("kinematic", int(c.n_pool), seed + 7, intr, gpay["config"]["task"].get("kinematic"))
    Qc = torch.as_tensor(pool["q_c"])  # (P, 6) fixation postures of the gaze strategy
    kin = ICubKinematics(dtype=torch.float64)
    P, N = Qc.shape[0], palm.shape[0]
    T = torch.as_tensor(palm, dtype=torch.float64)[None].expand(P, N, 3)
    zeros = torch.zeros(P, 3, dtype=torch.float64)
    lo_px, hi_px = (float(v) for v in c.xi_px)
    mg = float(c.margin_px)
    ok = torch.ones(P, N, dtype=torch.bool)
    worst = torch.zeros(P, N, dtype=torch.float64)
    for side, ii in zip(("left", "right"), intr):
        uv, z = kin.project(T, zeros, Qc, side, ii, return_depth=True)  # (P, N, 2), (P, N)
        ok &= (z > ii.near) & (uv[..., 0] >= mg) & (uv[..., 0] <= ii.width - 1 - mg)
        ok &= (uv[..., 1] >= mg) & (uv[..., 1] <= ii.height - 1 - mg)
        worst = torch.maximum(worst, (uv - torch.tensor([ii.cx, ii.cy], dtype=torch.float64)).norm(dim=-1))
    ok &= (worst >= lo_px) & (worst <= hi_px)
    rng = np.random.default_rng(seed + 11)
    okn = ok.numpy()
    pick = np.full(N, -1)
    for b in range(N):
        cand = np.flatnonzero(okn[:, b])
        if cand.size:
            pick[b] = rng.choice(cand)
    has = pick >= 0
    if not has.any():
        raise ValueError(f"chained reach: no start posture sees any target extrafoveally ({c.xi_px} px); raise n_pool")
    q_c, target = pool["q_c"][pick[has]], palm[has]
    kc = gpay["config"]["task"].get("kinematic") or {}
    k = float(kc.get("eye_share", 0.3)) / (1.0 - float(kc.get("eye_share", 0.3)))
    kv = float(kc.get("version_sign", 1.0)) * k
    qf = q_fix[has]
    on_rule = (np.abs(qf[:, 3] - k * qf[:, 0]) < 1e-4) & (np.abs(qf[:, 4] - kv * qf[:, 2]) < 1e-4)
    with ICub() as robot:
        r = saccade_errors_px(gmodel, q_c, target, intr, 0, robot=robot, context=ctx)
        lo, hi = limits("head")
        q_reached = np.clip(r["q_t"], lo, hi)  # the joints the saccade reaches (saturated at the limits)
        q_reached[:, 1] = 0.0
        with torch.no_grad():
            x_t, inv = gaze_arm_inverse(arm_model, torch.as_tensor(q_reached), 0)
        alo, ahi = limits("arm")
        x_cmd = np.clip(x_t.numpy(), alo, ahi)
        err = np.zeros(len(target))
        for b in range(len(target)):
            robot.reset_joints("arm", x_cmd[b])
            err[b] = np.linalg.norm(robot.palm_pose()[0] - target[b])
    e_px = r["err_px"]
    metrics = {
        "chained_reach_error_m_median": float(np.median(err)),
        "chained_reach_error_m_p90": float(np.quantile(err, 0.9)),
        "chained_reach_under_1p5cm_rate": float((err < 0.015).mean()),
        "chained_fixation_error_px_median": float(np.median(e_px)),
        "chained_initial_error_px_median": float(np.median(np.linalg.norm(r["xi"].reshape(-1, 2, 2), axis=2))),
        "chained_gaze_in_domain_rate": float(r["in_domain"].mean()),
        "chained_gaze_out_of_limits_rate": float(r["out_of_limits"].mean()),
        "chained_arm_in_domain_rate": float(inv.in_domain.double().mean()),
        "chained_no_start_rate": float((~has).mean()),
        "chained_n_targets": int(has.sum()),
        "chained_on_rule_rate": float(on_rule.mean()),
    }
    if on_rule.any():
        metrics["chained_reach_error_m_median_on_rule"] = float(np.median(err[on_rule]))
        metrics["chained_fixation_error_px_median_on_rule"] = float(np.median(e_px[on_rule]))
    if (~on_rule).any():
        metrics["chained_reach_error_m_median_off_rule"] = float(np.median(err[~on_rule]))
    return metrics, {"err_m": err, "err_px": e_px, "q_c": q_c, "q_t": r["q_t"], "target_index": np.flatnonzero(has)}


def _hist(path: Path, e: np.ndarray, xlabel: str, goal: float) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    v = e[np.isfinite(e)].flatten()
    ax.hist(v, bins=np.logspace(np.log10(max(v.min(), 1e-3)), np.log10(v.max() + 1e-9), 40))
    ax.axvline(goal, color="k", ls=":", label=f"goal {goal}")
    ax.axvline(np.median(v), color="r", label=f"median {np.median(v):.3g}")
    ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------------------------------------------
# adaptation to a different robot
# --------------------------------------------------------------------------------------------------------------
def _changed_robot_samples(n: int, seed: int, intr, offsets: np.ndarray, sampler: dict | None = None) -> dict:
    """Gaze samples of a robot whose cameras have ``intr`` and whose head encoders read ``q_true - offsets``:
    the map only sees encoder readings (``q_c``, ``q_t``); ``dq`` is unchanged by constant offsets. ``sampler``:
    the training sampler's settings (checkpoint ``task.kinematic``); seeds are offset from the training streams."""
    from vmtorch.models.imle_training import sample_gaze_kinematic

    kw = {k: sampler[k] for k in ("depth_m", "dq_max", "eye_share", "split_jitter", "start", "version_sign") if sampler and k in sampler}
    d = sample_gaze_kinematic(n, KINEMATIC_SEED_OFFSET + seed, intr=intr, **kw)
    d["q_c_true"] = d["q_c"]
    d["q_c"] = d["q_c"] - offsets
    d["q_t"] = d["q_t"] - offsets
    return d


def _kin_error(model, kin, d: dict, intr, offsets: np.ndarray, context) -> float:
    """Median retinal error (px, both eyes) after one saccade on the changed robot (torch kinematics; agrees with
    pybullet to ~1e-3 px, ``tests/test_gaze_maps.py``)."""
    from vmtorch.models.imle_training import gaze_inverse, retinal_error_px

    with torch.no_grad():
        _, q_t, _ = gaze_inverse(model, torch.as_tensor(d["xi"]), torch.as_tensor(d["q_c"]), 0, context)
    lo, hi = limits("head")
    q_true = np.clip(q_t.numpy() + offsets, lo, hi)  # the joints the robot really reaches
    q_true[:, 1] = 0.0
    e = retinal_error_px(kin, torch.as_tensor(d["target"]), torch.as_tensor(q_true), intr)
    return float(e.median())


def adapt_gaze(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``gaze_adapt``: a map trained on the simulator meets a robot with other camera intrinsics (e.g. the
    calibrated real iCub of ``shared/icub-facts.md``) and head-encoder offsets; online ``update()`` with samples
    of the changed robot (after ``IMLE.forget(suite.forget)``, 1 = none), against a model trained from scratch on
    the same samples. Error = median residual retinal error after one saccade on held-out targets of the changed
    robot."""
    import copy

    from vmtorch.models.imle import IMLE
    from vmtorch.models.imle_training import GAZE_KIND, gaze_io, load_map
    from vmtorch.sim.kinematics import ICubKinematics

    s = cfg.suite
    base, payload = load_map(cfg.ckpt, GAZE_KIND)
    ctx = [int(c) for c in payload["config"]["task"]["context_joints"]]
    intr = _intr_pair(s.camera)
    offsets = np.radians(np.asarray(list(s.joint_offsets_deg), dtype=float))
    if offsets.shape != (6,) or offsets[1] != 0.0:
        raise ValueError(f"joint_offsets_deg must give 6 head offsets with neck roll 0, got {list(s.joint_offsets_deg)}")
    kin = ICubKinematics(dtype=torch.float64)
    seed = int(cfg.seed)
    sampler = payload["config"]["task"].get("kinematic")
    test = _changed_robot_samples(int(s.n_test), seed + 1000, intr, offsets, sampler)
    grid = sorted(int(n) for n in s.eval_at)
    stream = _changed_robot_samples(max(grid), seed + 3000, intr, offsets, sampler)
    Z, X = gaze_io(stream["dq"], stream["q_c"], stream["xi"], ctx)
    sim_test = _changed_robot_samples(int(s.n_test), seed + 2000, (CameraIntrinsics(),) * 2, np.zeros(6), sampler)
    metrics: dict[str, Any] = {"sim_robot_error_px_median": _kin_error(base, kin, sim_test, (CameraIntrinsics(),) * 2,
                                                                        np.zeros(6), ctx)}  # fmt: skip
    adapted = copy.deepcopy(base)
    adapted.alpha = float(s.adapt_alpha)  # forgetting factor while adapting
    if float(s.get("forget", 1.0)) < 1.0:  # the robot is known to have changed: discount the old statistics once
        adapted.forget(float(s.forget))
    curve = []
    seen = 0
    bs = int(s.batch_size)
    for n in grid:
        while seen < n:
            adapted.update(Z[seen : min(n, seen + bs)], X[seen : min(n, seen + bs)])
            seen = min(n, seen + bs)
        row = {"n": n, "adapted_px": _kin_error(adapted, kin, test, intr, offsets, ctx)}
        if n > 0:
            scratch = IMLE(**payload["config"]["model"])
            for name in ("z_mean", "z_std", "x_mean", "x_std", "normalized"):  # same standardisation as the map
                getattr(scratch, name).copy_(getattr(base, name))
            scratch.fit(Z[:n], X[:n], batch_size=bs)
            row["scratch_px"] = _kin_error(scratch, kin, test, intr, offsets, ctx)
        curve.append(row)
        metrics[f"adapted_error_px_at_{n}"] = row["adapted_px"]
        if "scratch_px" in row:
            metrics[f"scratch_error_px_at_{n}"] = row["scratch_px"]
    goal = float(s.goal_px)
    hit = [r["n"] for r in curve if r["adapted_px"] < goal]
    if hit:
        metrics["adapted_samples_to_goal"] = hit[0]
    hit = [r["n"] for r in curve if r.get("scratch_px", np.inf) < goal]
    if hit:
        metrics["scratch_samples_to_goal"] = hit[0]
    out = _output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    if s.get("plot", True):
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.plot([max(r["n"], 1) for r in curve], [r["adapted_px"] for r in curve], "o-", label="adapted (update)")
        sc = [r for r in curve if "scratch_px" in r]
        ax.plot([r["n"] for r in sc], [r["scratch_px"] for r in sc], "s--", label="from scratch")
        ax.axhline(metrics["sim_robot_error_px_median"], color="g", ls=":", label="map on its own robot")
        ax.axhline(goal, color="k", ls=":", lw=0.8, label=f"goal {goal} px")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("samples of the changed robot")
        ax.set_ylabel("retinal error after saccade [px]")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "gaze_adaptation.png", dpi=120)
        plt.close(fig)
    return metrics, {"curve": curve, "model": adapted}



def demo_gaze_saccades(out_dir: str | Path = "outputs/demo", n_targets: int = 30, seed: int = 0,
                       ckpt: str | Path = "checkpoints/imle_gaze.pt", plot: bool = True) -> dict:  # fmt: skip
    """For ``make demo``: ``n_targets`` one-saccade fixations with the shipped gaze map (suite ``gaze`` on kinematic
    targets of the map's own sampler, measured in pybullet; no data folder needed, a few seconds). Returns flat
    metrics (``imle_demo_*``) and writes ``imle_saccades.png`` (retinal error before vs after) into ``out_dir``."""
    from vmtorch.models.imle_training import GAZE_KIND, load_map

    model, payload = load_map(ckpt, GAZE_KIND)
    intr = (CameraIntrinsics(), CameraIntrinsics())
    task = payload["config"]["task"]
    tg = load_gaze_targets("kinematic", int(n_targets), int(seed), intr, task.get("kinematic"))
    r = saccade_errors_px(model, tg["q_c"], tg["target"], intr, 0, context=[int(c) for c in task["context_joints"]])
    e = r["err_px"]
    before = np.linalg.norm(r["xi"].reshape(-1, 2, 2), axis=2)  # (n, 2) px
    metrics = {
        "imle_demo_fixation_error_px_median": float(np.median(e)),
        "imle_demo_initial_error_px_median": float(np.median(before)),
        "imle_demo_in_domain_rate": float(r["in_domain"].mean()),
        "imle_demo_n_targets": int(e.shape[0]),
    }
    if plot:
        import matplotlib.pyplot as plt

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        fig, ax = plt.subplots(figsize=(4.5, 3.4))
        for k, (side, mk) in enumerate((("left", "o"), ("right", "s"))):
            ax.scatter(before[:, k], e[:, k], s=14, marker=mk, label=f"{side} eye")
        ax.axhline(2.0, color="k", ls=":", lw=0.8, label="2 px")
        ax.set_yscale("log")
        ax.set_xlabel("retinal error before the saccade [px]")
        ax.set_ylabel("after ONE open-loop saccade [px]")
        ax.set_title(f"IMLE gaze map, median {metrics['imle_demo_fixation_error_px_median']:.2f} px", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "imle_saccades.png", dpi=110)
        plt.close(fig)
    return metrics
