"""Speed section ``imle`` of ``scripts/bench_speed.py``: IMLE map latency vs the numerical IK a user would pick.

The arm target of the gaze-arm map (thesis 4.3.2, Eq. 4.7): IMLE gives arm joints from the fixated head joints
``q_t`` in one inverse prediction; the reference solvers get the *exact* palm target position (which IMLE does not
need) and solve position-only IK of the 7 arm joints (torso at zero):

* pybullet ``calculateInverseKinematics`` (C++ damped least squares, one query per call; the non-arm joints are
  frozen by a large joint damping). Every call starts from the same posture (the solver's seed is the current joint
  state, which ``calculateInverseKinematics`` does not change);
* pytorch-kinematics ``PseudoInverseIK`` (batched damped least squares with random restarts) on the arm chain
  (torso_yaw's child link -> r_palm), orientation weight 0.

"Comparable accuracy" is made explicit by sweeping the solvers' effort on the SAME ``n_single`` targets: pybullet's
``maxNumIterations`` (``pybullet_sweep.max_iter``, residual threshold ``pybullet_sweep.residual``) and its
``residualThreshold`` (``pybullet_sweep.residual_m`` at ``pybullet_sweep.residual_max_iter`` iterations), and
pytorch-kinematics' ``max_iterations`` x ``num_retries`` (the grid ``pk_sweep``, the other settings of ``pk``; note that
pk adds up to 10 clamped refinement iterations when a solution leaves the joint limits). Each setting
gives one point (median palm error, median time per query) of an accuracy/time curve. The **matched point** of a
solver is its cheapest setting (lowest median time) whose median palm error is <= IMLE's median palm error on the
same targets; ``imle_vs_pybullet_ik_speedup`` and ``imle_vs_pk_ik_speedup`` are the ratios of median single-query
times at those points (if no setting is as accurate as IMLE, the most accurate setting is used and
``imle_*_matched_found`` is 0). Extra keys: ``imle_vs_pybullet_ik_100it_speedup`` (pybullet at ``pybullet``, its
default accuracy) and ``imle_vs_pk_ik_default_speedup`` (``pk``).

Times are medians over ``repeats`` interleaved repetitions (:func:`_interleaved`: every solver setting runs once per
repetition, so load changes hit all alike) of the ``n_single`` single queries (per-query latency) and of one batch
of ``n_batched`` queries. Palm errors are measured in pybullet. The IMLE query is the gaze-arm suite's
(``refine_steps``) with ``n_candidates`` experts per query (16 by default; the suite uses ``predict_inverse``'s 32,
the same median accuracy on the bench's targets, docs/results/imle.md). Two entry points of the same single-query path are timed: the tensor API
(``predict_inverse(row)`` on a tensor, what the controllers call; ``imle_single_ms`` and the headline keys) and the
numpy API (``predict_inverse(row, as_numpy=True)`` on a numpy row, numpy fields out, as pybullet takes a list and gives a
tuple; ``imle_numpy_single_ms``, ``imle_vs_*_speedup_numpy_api``), the latter also over ``n_candidates_sweep`` (IMLE's
own accuracy/time curve, ``imle_numpy_nc<n>_*``); IMLE's torch path on single queries (``fast_single`` off) too.
The gaze map's latency (``gaze_ckpt``: one inverse with the posture as context, Eq. 4.5) is timed in the same run;
it has no numerical reference here. With ``plot`` the curve goes to ``imle_ik_curve.png`` (and
``imle_ik_curve.json``) in ``out_dir`` (default: the Hydra run directory).

Register in ``scripts/bench_speed.py``: ``from vmtorch.experiments.imle_bench import bench_imle`` and
``SECTIONS["imle"] = bench_imle``; config node ``imle:`` (keys of :data:`DEFAULTS`).
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

__all__ = ["bench_imle", "DEFAULTS", "matched_point"]

DEFAULTS: dict[str, Any] = {
    "ckpt": "checkpoints/imle_gaze_arm.pt",
    "targets": "data/babbling/gaze_arm_share_eval",  # gaze_arm babbling folder (q_head, palm) not used for training
    "n_single": 200,          # targets of the single-query timing AND of every accuracy figure
    "n_batched": 1000,
    "n_candidates": 16,       # experts considered per IMLE inverse query
    "n_candidates_sweep": [4, 8, 12, 16, 24, 32],  # IMLE's own accuracy/time curve (numpy API), same targets
    "refine_steps": 0,        # as the gaze_arm suite
    "gaze_ckpt": "checkpoints/imle_gaze.pt",
    "pybullet": {"max_iter": 100, "residual": 1.0e-4},
    "pybullet_sweep": {"max_iter": [1, 2, 3, 5, 7, 10, 15, 20, 25, 30, 35, 40, 50, 70, 100], "residual": 1.0e-4,
                       "residual_m": [0.05, 0.02, 0.01, 0.005, 0.002], "residual_max_iter": 100},
    "pk": {"max_iterations": 50, "num_retries": 4, "pos_tolerance": 1.0e-3, "lr": 0.5},
    "pk_sweep": {"max_iterations": [1, 2, 5, 10, 50], "num_retries": [1, 4]},  # a grid
    "plot": True,
    "out_dir": None,
}


def _targets(folder: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    from vmtorch.models.imle_training import load_babbling

    d = load_babbling(folder, ["q_head", "palm", "q_torso"], "gaze_arm", allow_incomplete=True)
    if d["q_head"].shape[0] < n:
        raise ValueError(f"{folder} holds {d['q_head'].shape[0]} targets, the benchmark needs {n}")
    return d["q_head"][:n], d["palm"][:n]


def matched_point(curve: list[dict], err_ref: float) -> tuple[dict, bool]:
    """The cheapest point (lowest ``ms``) of ``curve`` (dicts with ``ms``, ``err_m``) whose ``err_m`` <= ``err_ref``;
    if none is that accurate, the most accurate point. Returns (point, found)."""
    if not curve:
        raise ValueError("matched_point needs at least one curve point")
    ok = [c for c in curve if c["err_m"] <= err_ref]
    if ok:
        return min(ok, key=lambda c: c["ms"]), True
    return min(curve, key=lambda c: c["err_m"]), False


def _as_dict(x) -> dict:
    from omegaconf import DictConfig, OmegaConf

    return OmegaConf.to_container(x, resolve=True) if isinstance(x, DictConfig) else dict(x)


def bench_imle(cfg, sc) -> tuple[dict, list[list]]:
    """IMLE gaze-arm inverse (single / batched) vs pybullet IK and pytorch-kinematics PseudoInverseIK, with the
    solvers' accuracy/time curves and the matched points (module docstring)."""
    import pybullet as p
    import pytorch_kinematics as pk

    from vmtorch.models.imle_training import GAZE_ARM_KIND, load_map
    from vmtorch.sim.joints import URDF_JOINTS, limits
    from vmtorch.sim.robot import ICub

    s = {**DEFAULTS, **_as_dict(sc or {})}
    for k in ("pybullet", "pybullet_sweep", "pk", "pk_sweep"):
        s[k] = {**DEFAULTS[k], **_as_dict(s[k] or {})}
    R = int(cfg.repeats)
    n1, nb = int(s["n_single"]), int(s["n_batched"])
    if n1 < 1 or nb < 1 or R < 1:
        raise ValueError(f"imle bench needs n_single, n_batched, repeats >= 1, got {n1}, {nb}, {R}")
    torch.manual_seed(int(cfg.seed))  # pk's random restarts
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
    Qf_np = [Qf[b].numpy().copy() for b in range(len(Qf))]  # the numpy API's inputs (pybullet gets lists)
    nc, rs = int(s["n_candidates"]), int(s["refine_steps"])

    def imle_one(b: int) -> np.ndarray:  # the tensor API (the default call, as the controllers make it)
        inv = model.predict_inverse(Qf_rows[b], n_candidates=nc, refine_steps=rs, with_residual=False)
        return inv.best[0].numpy()

    def imle_np(n_cand: int) -> Callable[[int], np.ndarray]:  # numpy in, numpy out (as_numpy=True)
        def one(b: int) -> np.ndarray:
            return model.predict_inverse(Qf_np[b], n_candidates=n_cand, refine_steps=rs, with_residual=False,
                                         as_numpy=True).best[0]  # fmt: skip

        return one

    imle_np_fns = {int(n): imle_np(int(n)) for n in sorted({nc, *[int(v) for v in s["n_candidates_sweep"]]})}

    def imle_torch_loop() -> None:  # the torch path on single queries (what fast_single replaces)
        model.fast_single = False
        try:
            for b in range(n1):
                model.predict_inverse(Qf_rows[b], n_candidates=nc, refine_steps=rs, with_residual=False)
        finally:
            model.fast_single = True

    def imle_batch(n: int) -> np.ndarray:
        return model.predict_inverse(Qf[:n], n_candidates=nc, refine_steps=rs, with_residual=False).best.numpy()

    # gaze map (Eq. 4.5): one inverse with the posture as context, on gaze samples of its own sampler
    from vmtorch.models.imle_training import GAZE_KIND, sample_gaze_kinematic

    gmodel, gpay = load_map(s["gaze_ckpt"], GAZE_KIND)
    kc = gpay["config"]["task"]["kinematic"]
    gctx = [int(c) for c in gpay["config"]["task"]["context_joints"]]
    gd = sample_gaze_kinematic(max(n1, nb), int(cfg.seed) + 20_000, depth_m=kc["depth_m"], dq_max=kc["dq_max"],
                               eye_share=kc["eye_share"], split_jitter=kc.get("split_jitter", [0, 0]),
                               start=kc.get("start", "random"), version_sign=kc.get("version_sign", 1.0))  # fmt: skip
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

    def pb_solver(max_iter: int, residual: float):
        it, res = int(max_iter), float(residual)

        def one(b: int) -> np.ndarray:
            sol = p.calculateInverseKinematics(robot.id, palm_link, targets[b], jointDamping=damping,
                                               maxNumIterations=it, residualThreshold=res, physicsClientId=robot.client)  # fmt: skip
            return np.asarray(sol)[pos_in_movable]

        return one

    sw = s["pybullet_sweep"]
    pb_settings: dict[str, dict] = {}
    for it in sw["max_iter"]:
        pb_settings[f"it{int(it)}"] = {"max_iter": int(it), "residual": float(sw["residual"]), "family": "max_iter"}
    for r in sw["residual_m"]:
        pb_settings[f"res{float(r):g}"] = {"max_iter": int(sw["residual_max_iter"]), "residual": float(r),
                                            "family": "residual"}  # fmt: skip
    pb_default = {"max_iter": int(s["pybullet"]["max_iter"]), "residual": float(s["pybullet"]["residual"])}
    pb_fns = {k: pb_solver(v["max_iter"], v["residual"]) for k, v in pb_settings.items()}
    pb_fns["default"] = pb_solver(**pb_default)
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

    def pk_ik(max_iterations: int, num_retries: int):
        return pk.PseudoInverseIK(
            chain, max_iterations=int(max_iterations), num_retries=int(num_retries),
            joint_limits=lim, early_stopping_any_converged=True, pos_tolerance=float(pkc["pos_tolerance"]),
            rot_tolerance=1e9, orientation_weight=0.0, lr=float(pkc["lr"]),
        )  # fmt: skip

    P_base = (torch.linalg.inv(T_base) @ torch.cat([torch.as_tensor(palm), torch.ones(len(palm), 1, dtype=torch.float64)], 1).T).T[:, :3]

    def pk_solver(ik):
        def solve(idx: slice) -> np.ndarray:
            P = P_base[idx]
            T = torch.eye(4, dtype=torch.float64).repeat(P.shape[0], 1, 1)
            T[:, :3, 3] = P
            sol = ik.solve(pk.Transform3d(matrix=T, dtype=torch.float64))
            best = sol.err_pos.argmin(1)  # (B,) best restart
            q = sol.solutions[torch.arange(P.shape[0]), best]  # (B, DOF) chain order
            return q[:, order].numpy()

        return solve

    pk_settings = {f"it{int(n)}_r{int(r)}": {"max_iterations": int(n), "num_retries": int(r)}
                   for r in s["pk_sweep"]["num_retries"] for n in s["pk_sweep"]["max_iterations"]}  # fmt: skip
    pk_fns = {k: pk_solver(pk_ik(v["max_iterations"], v["num_retries"])) for k, v in pk_settings.items()}
    pk_fns["default"] = pk_solver(pk_ik(int(pkc["max_iterations"]), int(pkc["num_retries"])))

    # --- timing: every solver setting once per repetition (interleaved), single queries ---------------------------
    ids = list(range(n1))
    single: dict[str, Callable[[], Any]] = {"imle": lambda: [imle_one(b) for b in ids], "imle_torch": imle_torch_loop}
    for n, fn in imle_np_fns.items():
        single[f"imle_np{n}"] = lambda fn=fn: [fn(b) for b in ids]
    for k, fn in pb_fns.items():
        single[f"pb_{k}"] = lambda fn=fn: [fn(b) for b in ids]
    for k, fn in pk_fns.items():
        single[f"pk_{k}"] = lambda fn=fn: [fn(slice(b, b + 1)) for b in ids]
    single["gaze"] = lambda: [gaze_one(b) for b in ids]
    print(f"[imle] timing {len(single)} single-query settings x {n1} targets x {R} repetitions (interleaved)")
    t1_med, t1_min = _interleaved(single, R)
    cpu1 = {k: v / n1 for k, v in _interleaved.cpu.items()}
    ms1 = {k: 1e3 * v / n1 for k, v in t1_med.items()}  # median ms per query
    best1 = {k: 1e3 * v / n1 for k, v in t1_min.items()}

    # --- accuracy of every setting on the same n_single targets ----------------------------------------------------
    e_imle = palm_error(np.stack([imle_one(b) for b in ids]), palm[:n1])
    err_imle = float(np.median(e_imle))
    err_np = {n: float(np.median(palm_error(np.stack([fn(b) for b in ids]), palm[:n1]))) for n, fn in imle_np_fns.items()}
    if abs(err_np[nc] - err_imle) > 1e-9:
        raise RuntimeError(f"the numpy and tensor APIs disagree: {err_np[nc]} vs {err_imle} m")
    errs: dict[str, np.ndarray] = {}
    for k, fn in pb_fns.items():
        pb_reset()
        errs[f"pb_{k}"] = palm_error(np.stack([fn(b) for b in ids]), palm[:n1])
    for k, fn in pk_fns.items():
        errs[f"pk_{k}"] = palm_error(fn(slice(0, n1)), palm[:n1])
    pb_reset()

    def curve(prefix: str, settings: dict) -> list[dict]:
        return [{"key": k, **v, "ms": ms1[f"{prefix}_{k}"], "err_m": float(np.median(errs[f"{prefix}_{k}"]))}
                for k, v in settings.items()]  # fmt: skip

    pb_curve, pk_curve = curve("pb", pb_settings), curve("pk", pk_settings)
    pb_m, pb_found = matched_point(pb_curve, err_imle)
    pk_m, pk_found = matched_point(pk_curve, err_imle)

    # --- batched: IMLE in one call vs the matched and default settings ---------------------------------------------
    pb_match_fn, pk_match_fn = pb_fns[pb_m["key"]], pk_fns[pk_m["key"]]
    pb_def_fn, pk_def_fn = pb_fns["default"], pk_fns["default"]
    batched = {
        "imle": lambda: imle_batch(nb),
        "pb_default": lambda: [pb_def_fn(b) for b in range(nb)],
        "pb_matched": lambda: [pb_match_fn(b) for b in range(nb)],
        "pk_default": lambda: pk_def_fn(slice(0, nb)),
        "pk_matched": lambda: pk_match_fn(slice(0, nb)),
        "gaze": gaze_batch,
    }
    tb_med, tb_min = _interleaved(batched, max(1, R // 2))
    robot.close()

    sp = lambda ref: ms1[ref] / ms1["imle"]  # noqa: E731  single-query speedup over a reference (medians)
    spb = lambda ref: tb_med[ref] / tb_med["imle"]  # noqa: E731
    metrics: dict[str, Any] = {
        "imle_single_ms": ms1["imle"],
        "imle_single_best_ms": best1["imle"],
        "imle_torch_single_ms": ms1["imle_torch"],
        "imle_numpy_single_ms": ms1[f"imle_np{nc}"],
        "imle_numpy_single_best_ms": best1[f"imle_np{nc}"],
        "imle_n_candidates": nc,
        "imle_batched_ms": 1e3 * tb_med["imle"],
        "imle_reach_error_m_median": err_imle,
        "imle_reach_error_m_p90": float(np.quantile(e_imle, 0.9)),
        "imle_n_targets": n1,
        "imle_n_experts": model.K,
        # pybullet at the matched point (the key) and at its default accuracy
        "imle_vs_pybullet_ik_speedup": sp(f"pb_{pb_m['key']}"),
        "imle_vs_pybullet_ik_speedup_best": best1[f"pb_{pb_m['key']}"] / best1["imle"],
        "imle_vs_pybullet_ik_speedup_cpu": cpu1[f"pb_{pb_m['key']}"] / cpu1["imle"],
        "imle_vs_pybullet_ik_speedup_numpy_api": ms1[f"pb_{pb_m['key']}"] / ms1[f"imle_np{nc}"],
        "imle_vs_pybullet_ik_speedup_numpy_api_cpu": cpu1[f"pb_{pb_m['key']}"] / cpu1[f"imle_np{nc}"],
        "imle_pybullet_ik_matched_found": int(pb_found),
        "imle_pybullet_ik_matched_max_iter": pb_m["max_iter"],
        "imle_pybullet_ik_matched_residual_m": pb_m["residual"],
        "imle_pybullet_ik_matched_single_ms": pb_m["ms"],
        "imle_pybullet_ik_matched_reach_error_m_median": pb_m["err_m"],
        "imle_vs_pybullet_ik_100it_speedup": sp("pb_default"),
        "imle_pybullet_ik_100it_single_ms": ms1["pb_default"],
        "imle_pybullet_ik_100it_reach_error_m_median": float(np.median(errs["pb_default"])),
        # pytorch-kinematics likewise
        "imle_vs_pk_ik_speedup": sp(f"pk_{pk_m['key']}"),
        "imle_vs_pk_ik_speedup_cpu": cpu1[f"pk_{pk_m['key']}"] / cpu1["imle"],
        "imle_vs_pk_ik_speedup_numpy_api": ms1[f"pk_{pk_m['key']}"] / ms1[f"imle_np{nc}"],
        "imle_pk_ik_matched_found": int(pk_found),
        "imle_pk_ik_matched_max_iterations": pk_m["max_iterations"],
        "imle_pk_ik_matched_num_retries": pk_m["num_retries"],
        "imle_pk_ik_matched_single_ms": pk_m["ms"],
        "imle_pk_ik_matched_reach_error_m_median": pk_m["err_m"],
        "imle_vs_pk_ik_default_speedup": sp("pk_default"),
        "imle_pk_ik_single_ms": ms1["pk_default"],
        "imle_pk_ik_reach_error_m_median": float(np.median(errs["pk_default"])),
        # batched (n_batched queries)
        "imle_vs_pybullet_ik_batched_speedup": spb("pb_matched"),
        "imle_vs_pybullet_ik_100it_batched_speedup": spb("pb_default"),
        "imle_vs_pk_ik_batched_speedup": spb("pk_matched"),
        "imle_vs_pk_ik_default_batched_speedup": spb("pk_default"),
        "imle_pybullet_ik_100it_batched_ms": 1e3 * tb_med["pb_default"],
        "imle_pk_ik_batched_ms": 1e3 * tb_med["pk_default"],
        "imle_gaze_single_ms": ms1["gaze"],
        "imle_gaze_batched_ms": 1e3 * tb_med["gaze"],
        "imle_gaze_n_experts": gmodel.K,
    }
    for n in imle_np_fns:  # IMLE's own curve: candidates per query (numpy API)
        metrics[f"imle_numpy_nc{n}_single_ms"] = ms1[f"imle_np{n}"]
        metrics[f"imle_numpy_nc{n}_reach_error_m_median"] = err_np[n]
    for c in pb_curve:  # the curves, flat
        metrics[f"imle_pybullet_ik_{c['key'].replace('.', 'p')}_single_ms"] = c["ms"]
        metrics[f"imle_pybullet_ik_{c['key'].replace('.', 'p')}_reach_error_m_median"] = c["err_m"]
    for c in pk_curve:
        metrics[f"imle_pk_ik_{c['key']}_single_ms"] = c["ms"]
        metrics[f"imle_pk_ik_{c['key']}_reach_error_m_median"] = c["err_m"]

    def label(prefix: str, c: dict) -> str:
        if prefix == "pk":
            return f"pk PseudoInverseIK {c['max_iterations']} it., {c['num_retries']} restarts ({100 * c['err_m']:.2f} cm)"
        what = f"{c['max_iter']} it." if c["family"] == "max_iter" else f"residual {1e3 * c['residual']:g} mm"
        return f"pybullet IK {what} ({100 * c['err_m']:.2f} cm)"

    rows = [[f"imle gaze-arm single ({100 * err_imle:.2f} cm) vs its torch path", ms1["imle"], ms1["imle_torch"],
             sp("imle_torch"), best1["imle_torch"] / best1["imle"], "ms/query"]]  # fmt: skip
    for n in imle_np_fns:
        rows.append([f"imle numpy API, {n} candidates ({100 * err_np[n]:.2f} cm) vs the tensor API ({nc})",
                     ms1[f"imle_np{n}"], ms1["imle"], ms1["imle"] / ms1[f"imle_np{n}"],
                     best1["imle"] / best1[f"imle_np{n}"], "ms/query"])  # fmt: skip
    rows.append([f"imle numpy API vs {label('pb', pb_m)}  <- matched", ms1[f"imle_np{nc}"], pb_m["ms"],
                 metrics["imle_vs_pybullet_ik_speedup_numpy_api"], best1[f"pb_{pb_m['key']}"] / best1[f"imle_np{nc}"],
                 "ms/query"])  # fmt: skip
    for prefix, cv, m_ in (("pb", pb_curve, pb_m), ("pk", pk_curve, pk_m)):
        for c in cv:
            tag = "  <- matched" if c is m_ else ""
            rows.append([f"imle vs {label(prefix, c)}{tag}", ms1["imle"], c["ms"], sp(f"{prefix}_{c['key']}"),
                         best1[f"{prefix}_{c['key']}"] / best1["imle"], "ms/query"])  # fmt: skip
    for ref, name in (("pb_default", f"pybullet IK {pb_default['max_iter']} it."), ("pk_default", "pk PseudoInverseIK")):
        rows.append([f"imle vs {name} (default), single", ms1["imle"], ms1[ref], sp(ref), best1[ref] / best1["imle"],
                     "ms/query"])  # fmt: skip
    for ref, name in (("pb_matched", "pybullet IK matched"), ("pb_default", "pybullet IK default"),
                      ("pk_matched", "pk matched"), ("pk_default", "pk default")):  # fmt: skip
        rows.append([f"imle vs {name}, {nb} queries", 1e3 * tb_med["imle"], 1e3 * tb_med[ref], spb(ref),
                     tb_min[ref] / tb_min["imle"], "ms"])  # fmt: skip
    rows.append(["imle gaze map (no reference), single", ms1["gaze"], float("nan"), float("nan"), float("nan"), "ms/query"])
    rows.append([f"imle gaze map (no reference), {nb} queries", 1e3 * tb_med["gaze"], float("nan"), float("nan"),
                 float("nan"), "ms"])  # fmt: skip
    print(f"[imle] IMLE {ms1['imle']:.3f} ms/query, {100 * err_imle:.2f} cm median; matched pybullet: {label('pb', pb_m)}"
          f" {pb_m['ms']:.3f} ms -> {metrics['imle_vs_pybullet_ik_speedup']:.1f}x; matched pk: {label('pk', pk_m)}"
          f" {pk_m['ms']:.3f} ms -> {metrics['imle_vs_pk_ik_speedup']:.1f}x; numpy API {ms1[f'imle_np{nc}']:.3f} ms ->"
          f" {metrics['imle_vs_pybullet_ik_speedup_numpy_api']:.1f}x pybullet")  # fmt: skip
    if s.get("plot", True):
        out = _out_dir(s.get("out_dir"))
        if out is not None:
            np_curve = [{"n_candidates": n, "ms": ms1[f"imle_np{n}"], "err_m": err_np[n]} for n in imle_np_fns]
            _plot_curves(out, pb_curve, pk_curve, pb_m, pk_m, ms1["imle"], err_imle, np_curve)
            (out / "imle_ik_curve.json").write_text(json.dumps(
                {"imle": {"ms": ms1["imle"], "err_m": err_imle, "n_candidates": nc}, "imle_numpy_api": np_curve,
                 "pybullet": pb_curve, "pk": pk_curve,
                 "pybullet_matched": pb_m["key"], "pk_matched": pk_m["key"], "n_targets": n1, "repeats": R}, indent=1))  # fmt: skip
    return metrics, rows


def _out_dir(out_dir) -> Path | None:
    if out_dir:
        return Path(out_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # not under a Hydra app and no out_dir: no plot
        return None


def _plot_curves(out: Path, pb_curve, pk_curve, pb_m, pk_m, imle_ms: float, imle_err: float,
                 np_curve: list[dict] | None = None) -> None:  # fmt: skip
    """Median palm error vs median time per query of every solver setting, IMLE as a point (tensor API) and a curve
    (numpy API over its candidates per query), matched points ringed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    fams = [("pybullet IK, maxNumIterations", [c for c in pb_curve if c["family"] == "max_iter"], "o-",
             lambda c: str(c["max_iter"])),
            ("pybullet IK, residualThreshold (100 it.)", [c for c in pb_curve if c["family"] == "residual"], "s--",
             lambda c: f"{1e3 * c['residual']:g}mm")]  # fmt: skip
    for r in sorted({c["num_retries"] for c in pk_curve}):
        fams.append((f"pytorch-kinematics PseudoInverseIK, max_iterations, {r} restart(s)",
                     [c for c in pk_curve if c["num_retries"] == r], "^-", lambda c: str(c["max_iterations"])))  # fmt: skip
    for name, cv, style, txt in fams:
        if not cv:
            continue
        ax.plot([c["ms"] for c in cv], [max(100 * c["err_m"], 1e-4) for c in cv], style, ms=4, label=name)
        for c in cv:
            ax.annotate(txt(c), (c["ms"], max(100 * c["err_m"], 1e-4)), fontsize=6, xytext=(3, 3), textcoords="offset points")
    for m_ in (pb_m, pk_m):
        ax.plot([m_["ms"]], [max(100 * m_["err_m"], 1e-4)], "o", mfc="none", mec="k", ms=11)
    if np_curve:
        ax.plot([c["ms"] for c in np_curve], [100 * c["err_m"] for c in np_curve], "*-", color="darkred", ms=6, lw=0.8,
                label="IMLE numpy API (as_numpy), candidates per query")  # fmt: skip
        for c in np_curve:
            ax.annotate(str(c["n_candidates"]), (c["ms"], 100 * c["err_m"]), fontsize=6, xytext=(3, -8),
                        textcoords="offset points", color="darkred")  # fmt: skip
    ax.plot([imle_ms], [100 * imle_err], "*", color="r", ms=14,
            label=f"IMLE tensor API ({imle_ms:.3f} ms, {100 * imle_err:.2f} cm)")  # fmt: skip
    ax.axhline(100 * imle_err, color="r", ls=":", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("median time per single query [ms]")
    ax.set_ylabel("median palm error [cm]")
    ax.set_title(f"gaze-arm arm target: IMLE vs IK solvers (ringed: cheapest setting <= IMLE's error)\n"
                 f"IMLE {pb_m['ms'] / imle_ms:.1f}x faster than pybullet, {pk_m['ms'] / imle_ms:.1f}x than pk at matched accuracy",
                 fontsize=8)  # fmt: skip
    ax.legend(fontsize=7)
    ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    fig.savefig(out / "imle_ik_curve.png", dpi=130)
    plt.close(fig)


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
