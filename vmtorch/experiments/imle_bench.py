"""Speed section ``imle`` of ``scripts/bench_speed.py``: IMLE map latency vs the numerical IK a user would pick.

The arm target of the gaze-arm map (thesis 4.3.2, Eq. 4.7): IMLE gives arm joints from the fixated head joints
``q_t`` in one inverse prediction; the reference solvers get the *exact* palm target position (which IMLE does not
need) and solve position-only IK of the 7 arm joints (torso at zero):

* pybullet ``calculateInverseKinematics`` (C++ damped least squares, one query per call; the non-arm joints are
  frozen by a large joint damping), ``max_iter`` / ``residual`` from the section config (``pybullet``: its default
  accuracy, a few mm; ``pybullet_matched``: fewer iterations, stopped at about IMLE's accuracy, the fair
  "comparable accuracy" reference). Every call starts from the same posture (the solver's seed is the current joint
  state, which ``calculateInverseKinematics`` does not change);
* pytorch-kinematics ``PseudoInverseIK`` (batched damped least squares with random restarts) on the arm chain
  (torso_yaw's child link -> r_palm), orientation weight 0.

Times are medians over ``repeats`` interleaved repetitions (``bench_speed._median_times``) of ``n_single``
single queries (per-query latency) and of one batch of ``n_batched`` queries. Accuracy of every solver is the palm
error measured in pybullet on the same targets (so "comparable accuracy" can be checked in the same table). The
IMLE query is the gaze-arm suite's (``refine_steps``). The gaze map's latency (``gaze_ckpt``: one inverse with the
posture as context, Eq. 4.5) is timed in the same run; it has no numerical reference here.

Register in ``scripts/bench_speed.py``: ``from vmtorch.experiments.imle_bench import bench_imle`` and
``SECTIONS["imle"] = bench_imle``; config node ``imle:`` (keys of :data:`DEFAULTS`).
"""

from __future__ import annotations

import statistics
import time
from typing import Any, Callable

import numpy as np
import torch

__all__ = ["bench_imle", "DEFAULTS"]

DEFAULTS: dict[str, Any] = {
    "ckpt": "checkpoints/imle_gaze_arm.pt",
    "targets": "data/babbling/gaze_arm_eval",  # gaze_arm babbling folder (q_head, palm) not used for training
    "n_single": 50,
    "n_batched": 1000,
    "n_candidates": 16,       # experts considered per IMLE inverse query
    "refine_steps": 0,        # as the gaze_arm suite
    "gaze_ckpt": "checkpoints/imle_gaze.pt",
    "pybullet": {"max_iter": 100, "residual": 1.0e-4},
    "pybullet_matched": {"max_iter": 10, "residual": 1.0e-4},
    "pk": {"max_iterations": 50, "num_retries": 4, "pos_tolerance": 1.0e-3, "lr": 0.5},
}


def _targets(folder: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    from vmtorch.models.imle_training import load_babbling

    d = load_babbling(folder, ["q_head", "palm", "q_torso"], "gaze_arm", allow_incomplete=True)
    if d["q_head"].shape[0] < n:
        raise ValueError(f"{folder} holds {d['q_head'].shape[0]} targets, the benchmark needs {n}")
    return d["q_head"][:n], d["palm"][:n]


def bench_imle(cfg, sc) -> tuple[dict, list[list]]:
    """IMLE gaze-arm inverse (single / batched) vs pybullet IK and pytorch-kinematics PseudoInverseIK."""
    import pybullet as p
    import pytorch_kinematics as pk

    from vmtorch.models.imle_training import GAZE_ARM_KIND, load_map
    from vmtorch.sim.joints import URDF_JOINTS, limits
    from vmtorch.sim.robot import ICub

    s = {**DEFAULTS, **{k: v for k, v in dict(sc or {}).items()}}
    R = int(cfg.repeats)
    n1, nb = int(s["n_single"]), int(s["n_batched"])
    model, _ = load_map(s["ckpt"], GAZE_ARM_KIND)
    q_head, palm = _targets(str(s["targets"]), max(n1, nb))
    lo, hi = limits("arm")
    robot = ICub()
    arm_idx = [robot.joint_index(n) for n in URDF_JOINTS["arm"] if n]
    palm_link = robot.link_index("r_palm")
    movable = [i for i in range(p.getNumJoints(robot.id, physicsClientId=robot.client))
               if p.getJointInfo(robot.id, i, physicsClientId=robot.client)[2] != p.JOINT_FIXED]  # fmt: skip
    pos_in_movable = [movable.index(i) for i in arm_idx]
    damping = [0.1 if i in arm_idx else 1.0e4 for i in movable]

    def palm_error(q_arm: np.ndarray, target: np.ndarray) -> np.ndarray:
        e = np.zeros(len(q_arm))
        for b in range(len(q_arm)):
            robot.reset_joints("arm", np.clip(q_arm[b], lo, hi))
            e[b] = np.linalg.norm(robot.palm_pose()[0] - target[b])
        return e

    # --- IMLE ---------------------------------------------------------------------------------------------
    Qf = torch.as_tensor(q_head)[:, [0, 2, 3, 4, 5]].contiguous()  # the map's inputs (neck roll is not learned)
    Qf_rows = [Qf[b] for b in range(len(Qf))]
    nc, rs = int(s["n_candidates"]), int(s["refine_steps"])

    def imle_one(b: int) -> np.ndarray:
        inv = model.predict_inverse(Qf_rows[b], n_candidates=nc, refine_steps=rs, with_residual=False)
        return inv.best[0].numpy()

    def imle_batch() -> np.ndarray:
        return model.predict_inverse(Qf[:nb], n_candidates=nc, refine_steps=rs, with_residual=False).best.numpy()

    # gaze map (Eq. 4.5): one inverse with the posture as context, on gaze samples of its own sampler
    from vmtorch.models.imle_training import GAZE_KIND, sample_gaze_kinematic

    gmodel, gpay = load_map(s["gaze_ckpt"], GAZE_KIND)
    kc = gpay["config"]["task"]["kinematic"]
    gctx = [int(c) for c in gpay["config"]["task"]["context_joints"]]
    gd = sample_gaze_kinematic(max(n1, nb), int(cfg.seed) + 20_000, depth_m=kc["depth_m"], dq_max=kc["dq_max"],
                               eye_share=kc["eye_share"], split_jitter=kc.get("split_jitter", [0, 0]),
                               start=kc.get("start", "random"))  # fmt: skip
    G_xi, G_c = torch.as_tensor(gd["xi"]), torch.as_tensor(gd["q_c"][:, gctx]).contiguous()
    G_rows = [(G_xi[b], G_c[b]) for b in range(n1)]

    def gaze_one(b: int) -> np.ndarray:
        return gmodel.predict_inverse(G_rows[b][0], context=G_rows[b][1], with_residual=False).best[0].numpy()

    def gaze_batch() -> np.ndarray:
        return gmodel.predict_inverse(G_xi[:nb], context=G_c[:nb], with_residual=False).best.numpy()

    # --- pybullet --------------------------------------------------------------------------------------------
    robot.reset_joints("arm", np.clip(np.zeros(7), lo, hi))
    rest = [p.getJointState(robot.id, i, physicsClientId=robot.client)[0] for i in movable]

    def pb_reset() -> None:  # the seed posture of every query (calculateInverseKinematics does not move joints)
        for i, v in zip(movable, rest):
            p.resetJointState(robot.id, i, v, physicsClientId=robot.client)

    targets = [list(map(float, x)) for x in palm]

    def pb_solver(pb):
        it, res = int(pb["max_iter"]), float(pb["residual"])

        def one(b: int) -> np.ndarray:
            sol = p.calculateInverseKinematics(robot.id, palm_link, targets[b], jointDamping=damping,
                                               maxNumIterations=it, residualThreshold=res, physicsClientId=robot.client)  # fmt: skip
            return np.asarray(sol)[pos_in_movable]

        return one

    pb_one, pbm_one = pb_solver(s["pybullet"]), pb_solver(s["pybullet_matched"])
    pb_reset()

    # --- pytorch-kinematics ----------------------------------------------------------------------------------
    tree = pk.build_chain_from_urdf(robot.urdf_path.read_bytes())
    torso_yaw = URDF_JOINTS["torso"][-1]
    base = p.getJointInfo(robot.id, robot.joint_index(torso_yaw), physicsClientId=robot.client)[12].decode()
    chain = pk.SerialChain(tree, "r_palm", base).to(dtype=torch.float64)
    names = list(chain.get_joint_parameter_names())
    order = [names.index(n) for n in URDF_JOINTS["arm"]]  # chain columns in our arm order
    T_base = torch.as_tensor(robot.link_pose(base), dtype=torch.float64)
    pkc = s["pk"]
    lim = torch.as_tensor(np.stack([lo, hi], 1))[torch.as_tensor([URDF_JOINTS["arm"].index(n) for n in names])]
    ik = pk.PseudoInverseIK(
        chain, max_iterations=int(pkc["max_iterations"]), num_retries=int(pkc["num_retries"]),
        joint_limits=lim, early_stopping_any_converged=True, pos_tolerance=float(pkc["pos_tolerance"]),
        rot_tolerance=1e9, orientation_weight=0.0, lr=float(pkc["lr"]),
    )  # fmt: skip
    P_base = (torch.linalg.inv(T_base) @ torch.cat([torch.as_tensor(palm), torch.ones(len(palm), 1, dtype=torch.float64)], 1).T).T[:, :3]

    def pk_solve(idx: slice) -> np.ndarray:
        P = P_base[idx]
        T = torch.eye(4, dtype=torch.float64).repeat(P.shape[0], 1, 1)
        T[:, :3, 3] = P
        sol = ik.solve(pk.Transform3d(matrix=T, dtype=torch.float64))
        err = sol.err_pos  # (B, M)
        best = err.argmin(1)
        q = sol.solutions[torch.arange(P.shape[0]), best]  # (B, DOF) chain order
        return q[:, order].numpy()

    # --- timing (interleaved: one call of each per repetition, so load changes hit all alike) --------------------
    ids = list(range(n1))
    single = {
        "imle": lambda: [imle_one(b) for b in ids],
        "pybullet": lambda: [pb_one(b) for b in ids],
        "pybullet_matched": lambda: [pbm_one(b) for b in ids],
        "pk": lambda: [pk_solve(slice(b, b + 1)) for b in ids],
        "gaze": lambda: [gaze_one(b) for b in ids],
    }
    batched = {
        "imle": imle_batch,
        "pybullet": lambda: [pb_one(b) for b in range(nb)],
        "pybullet_matched": lambda: [pbm_one(b) for b in range(nb)],
        "pk": lambda: pk_solve(slice(0, nb)),
        "gaze": gaze_batch,
    }
    t1_med, t1_min = _interleaved(single, R)
    cpu1 = {k: v / n1 for k, v in _interleaved.cpu.items()}
    tb_med, tb_min = _interleaved(batched, max(1, R // 2))
    t = {f"{k}_single": (t1_med[k] / n1, t1_min[k] / n1) for k in single}
    t.update({f"{k}_batched": (tb_med[k], tb_min[k]) for k in batched})
    # --- accuracy on the batched targets ---------------------------------------------------------------------
    e_imle = palm_error(imle_batch(), palm[:nb])
    pb_reset()
    sol_pb = np.stack([pb_one(b) for b in range(nb)])
    sol_pbm = np.stack([pbm_one(b) for b in range(nb)])
    e_pb, e_pbm = palm_error(sol_pb, palm[:nb]), palm_error(sol_pbm, palm[:nb])
    e_pk = palm_error(pk_solve(slice(0, nb)), palm[:nb])
    robot.close()
    ms = lambda v: v * 1e3  # noqa: E731
    sp = lambda ref, k="imle", i=0: t[f"{ref}_{k}"][i] / t[f"imle_{k}"][i]  # noqa: E731  speedup over a reference
    metrics = {
        "imle_single_ms": ms(t["imle_single"][0]),
        "imle_batched_ms": ms(t["imle_batched"][0]),
        "imle_pybullet_ik_single_ms": ms(t["pybullet_single"][0]),
        "imle_pybullet_ik_batched_ms": ms(t["pybullet_batched"][0]),
        "imle_pybullet_ik_matched_single_ms": ms(t["pybullet_matched_single"][0]),
        "imle_pk_ik_single_ms": ms(t["pk_single"][0]),
        "imle_pk_ik_batched_ms": ms(t["pk_batched"][0]),
        "imle_vs_pybullet_ik_speedup": sp("pybullet", "single"),
        "imle_vs_pybullet_ik_matched_speedup": sp("pybullet_matched", "single"),
        "imle_vs_pk_ik_speedup": sp("pk", "single"),
        "imle_vs_pybullet_ik_batched_speedup": sp("pybullet", "batched"),
        "imle_vs_pybullet_ik_matched_batched_speedup": sp("pybullet_matched", "batched"),
        "imle_vs_pk_ik_batched_speedup": sp("pk", "batched"),
        "imle_reach_error_m_median": float(np.median(e_imle)),
        "imle_pybullet_ik_reach_error_m_median": float(np.median(e_pb)),
        "imle_pybullet_ik_matched_reach_error_m_median": float(np.median(e_pbm)),
        "imle_pk_ik_reach_error_m_median": float(np.median(e_pk)),
        "imle_n_experts": model.K,
        "imle_single_cpu_ms": ms(cpu1["imle"]),
        "imle_pybullet_ik_single_cpu_ms": ms(cpu1["pybullet"]),
        "imle_vs_pybullet_ik_speedup_cpu": cpu1["pybullet"] / cpu1["imle"],
        "imle_vs_pybullet_ik_matched_speedup_cpu": cpu1["pybullet_matched"] / cpu1["imle"],
        "imle_vs_pk_ik_speedup_cpu": cpu1["pk"] / cpu1["imle"],
        "imle_gaze_single_ms": ms(t["gaze_single"][0]),
        "imle_gaze_batched_ms": ms(t["gaze_batched"][0]),
        "imle_gaze_n_experts": gmodel.K,
    }
    it_m = int(s["pybullet_matched"]["max_iter"])
    rows = []
    for k, unit in (("single", "ms/query"), ("batched", "ms")):
        what = "single" if k == "single" else f"{nb} queries"
        for ref, name in (("pybullet", "pybullet IK"), ("pybullet_matched", f"pybullet IK {it_m} it. (~IMLE accuracy)"),
                          ("pk", "pk PseudoInverseIK")):  # fmt: skip
            rows.append([f"imle gaze-arm vs {name}, {what}", ms(t[f"imle_{k}"][0]), ms(t[f"{ref}_{k}"][0]),
                         sp(ref, k), sp(ref, k, 1), unit])  # fmt: skip
        g = t[f"gaze_{k}"]
        rows.append([f"imle gaze map (no reference), {what}", ms(g[0]), float("nan"), float("nan"), float("nan"), unit])
    return metrics, rows


def _interleaved(fns: dict[str, Callable[[], Any]], repeats: int) -> tuple[dict[str, float], dict[str, float]]:
    """Median and minimum wall time (s) of each function over ``repeats`` interleaved repetitions, after one
    warm-up call each (as ``scripts/bench_speed.py``'s ``_median_times``). The median CPU time of this process
    (s) lands in ``_interleaved.cpu`` (every solver here is single-threaded: on a machine shared with other jobs
    it is the load-independent figure; the wall time stays the headline)."""
    for fn in fns.values():
        fn()
    ts: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            ts[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    _interleaved.cpu = {k: statistics.median(v) for k, v in cpu.items()}
    return {k: statistics.median(v) for k, v in ts.items()}, {k: min(v) for k, v in ts.items()}
