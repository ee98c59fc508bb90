"""Speed section ``imle`` of ``scripts/bench_speed.py``: IMLE map latency vs the numerical IK a user would pick.

The arm target of the gaze-arm map (thesis 4.3.2, Eq. 4.7): IMLE gives arm joints from the fixated head joints
``q_t`` in one inverse prediction; the reference solvers get the *exact* palm target position (which IMLE does not
need) and solve position-only IK of the 7 arm joints (torso at zero):

* pybullet ``calculateInverseKinematics`` (C++ damped least squares, one query per call; the non-arm joints are
  frozen by a large joint damping), ``max_iter`` / ``residual`` from the section config;
* pytorch-kinematics ``PseudoInverseIK`` (batched damped least squares with random restarts) on the arm chain
  (torso_yaw's child link -> r_palm), orientation weight 0.

Times are medians over ``repeats`` interleaved repetitions (``bench_speed._median_times`` style) of ``n_single``
single queries (per-query latency) and of one batch of ``n_batched`` queries. Accuracy of every solver is the palm
error measured in pybullet on the same targets (so "comparable accuracy" can be checked in the same table).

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
    "pybullet": {"max_iter": 100, "residual": 1.0e-4},
    "pk": {"max_iterations": 50, "num_retries": 4, "pos_tolerance": 1.0e-3, "lr": 0.5},
}


def _median_time(fn: Callable[[], Any], repeats: int) -> tuple[float, float]:
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts)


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
    Qh = torch.as_tensor(q_head)
    nc = int(s["n_candidates"])

    def imle_one(b: int) -> np.ndarray:
        inv = model.predict_inverse(Qh[b : b + 1, [0, 2, 3, 4, 5]], n_candidates=nc, with_residual=False)
        return inv.best[0].numpy()

    def imle_batch() -> np.ndarray:
        return model.predict_inverse(Qh[:nb, [0, 2, 3, 4, 5]], n_candidates=nc, with_residual=False).best.numpy()

    # --- pybullet --------------------------------------------------------------------------------------------
    pb = s["pybullet"]
    robot.reset_joints("arm", np.clip(np.zeros(7), lo, hi))
    rest = [p.getJointState(robot.id, i, physicsClientId=robot.client)[0] for i in movable]

    def pb_one(b: int) -> np.ndarray:
        for i, v in zip(movable, rest):  # every query starts from the same posture
            p.resetJointState(robot.id, i, v, physicsClientId=robot.client)
        sol = p.calculateInverseKinematics(
            robot.id, palm_link, list(map(float, palm[b])), jointDamping=damping,
            maxNumIterations=int(pb["max_iter"]), residualThreshold=float(pb["residual"]),
            physicsClientId=robot.client,
        )  # fmt: skip
        return np.asarray(sol)[pos_in_movable]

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

    # --- timing (interleaved) --------------------------------------------------------------------------------
    ids = list(range(n1))
    fns = {
        "imle_single": lambda: [imle_one(b) for b in ids],
        "pybullet_single": lambda: [pb_one(b) for b in ids],
        "pk_single": lambda: [pk_solve(slice(b, b + 1)) for b in ids],
        "imle_batched": imle_batch,
        "pybullet_batched": lambda: [pb_one(b) for b in range(nb)],
        "pk_batched": lambda: pk_solve(slice(0, nb)),
    }
    t = {}
    for k, fn in fns.items():
        reps = R if "single" in k or k == "imle_batched" else max(1, R // 3)
        med, best = _median_time(fn, reps)
        per = n1 if "single" in k else 1
        t[k] = (med / per, best / per)
    # --- accuracy on the batched targets ---------------------------------------------------------------------
    e_imle = palm_error(imle_batch(), palm[:nb])
    e_pb = palm_error(np.stack([pb_one(b) for b in range(nb)]), palm[:nb])
    e_pk = palm_error(pk_solve(slice(0, nb)), palm[:nb])
    robot.close()
    ms = lambda v: v * 1e3  # noqa: E731
    metrics = {
        "imle_single_ms": ms(t["imle_single"][0]),
        "imle_batched_ms": ms(t["imle_batched"][0]),
        "imle_pybullet_ik_single_ms": ms(t["pybullet_single"][0]),
        "imle_pybullet_ik_batched_ms": ms(t["pybullet_batched"][0]),
        "imle_pk_ik_single_ms": ms(t["pk_single"][0]),
        "imle_pk_ik_batched_ms": ms(t["pk_batched"][0]),
        "imle_vs_pybullet_ik_speedup": t["pybullet_single"][0] / t["imle_single"][0],
        "imle_vs_pk_ik_speedup": t["pk_single"][0] / t["imle_single"][0],
        "imle_vs_pybullet_ik_batched_speedup": t["pybullet_batched"][0] / t["imle_batched"][0],
        "imle_vs_pk_ik_batched_speedup": t["pk_batched"][0] / t["imle_batched"][0],
        "imle_reach_error_m_median": float(np.median(e_imle)),
        "imle_pybullet_ik_reach_error_m_median": float(np.median(e_pb)),
        "imle_pk_ik_reach_error_m_median": float(np.median(e_pk)),
        "imle_n_experts": model.K,
    }
    rows = [
        ["imle gaze-arm vs pybullet IK, single", ms(t["imle_single"][0]), ms(t["pybullet_single"][0]),
         t["pybullet_single"][0] / t["imle_single"][0], t["pybullet_single"][1] / t["imle_single"][1], "ms/query"],
        ["imle gaze-arm vs pk PseudoInverseIK, single", ms(t["imle_single"][0]), ms(t["pk_single"][0]),
         t["pk_single"][0] / t["imle_single"][0], t["pk_single"][1] / t["imle_single"][1], "ms/query"],
        [f"imle vs pybullet IK, {nb} queries", ms(t["imle_batched"][0]), ms(t["pybullet_batched"][0]),
         t["pybullet_batched"][0] / t["imle_batched"][0], t["pybullet_batched"][1] / t["imle_batched"][1], "ms"],
        [f"imle vs pk PseudoInverseIK, {nb} queries", ms(t["imle_batched"][0]), ms(t["pk_batched"][0]),
         t["pk_batched"][0] / t["imle_batched"][0], t["pk_batched"][1] / t["imle_batched"][1], "ms"],
    ]  # fmt: skip
    return metrics, rows
