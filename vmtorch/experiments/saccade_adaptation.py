"""Double-step saccade adaptation with the IMLE gaze map (thesis 4.4.3, Figure 4.5); ``scripts/saccade_adaptation.py``.

Kinematic experiment (exact pinhole projection through ``ICubKinematics``, torso at zero like the gaze map; no
rendering). Every trial:

1. the head fixates a start point (a posture of the babbling's eye/neck split rule, drawn from ``start``); a target
   appears at a random position of the ``targets`` box (visible to both eyes); its biretinal error ``xi*``
   (Eq. 4.3, ``p_c - p_t``, left u, v, right u, v) is measured;
2. **primary saccade**: ``q_t = q_c - f_g^-1(xi*; q_c)`` (Eqs. 4.5-4.6), executed OPEN LOOP by the joint-space gaze
   DS (the eye block of ``checkpoints/cds_joint.pt``: ``xi_e = q_c - q_t`` integrated until it has converged; no
   vision in flight); ``gaze_ds: null`` puts the head at ``q_t`` at once;
3. right after the saccade starts the target **jumps**: by a fixed displacement (``step.mode: fixed``, the thesis'
   2.5 cm along y and z) or by a fraction of the saccade vector (``step.mode: percent``: ``p2 = p1 + f (p1 - p_s)``,
   f = -0.3 backward / +0.3 forward as in Straube et al. 1997);
4. the primary **landing error** is the retinal error of the jumped target at the landing posture (px, mean of the
   two eyes); the **gain** is the primary saccade's amplitude over the amplitude of the first target step (angles
   at the cyclopean eye of the start posture between the start fixation point, the target and the landing point);
5. **corrective saccades** (the same map, from the updated biretinal error at each fixation) until the jumped target
   is fixated within ``corrective_tol_px`` (at most ``max_corrective``). The map alone does not fixate better than
   ~1-2 px (its own accuracy), so with ``fixation_refine: true`` the last corrective saccade is completed by the
   fixation behaviour that produced the map's babbling data (``vmtorch.sim.fixation``, "another gaze module",
   thesis 4.3.2) started from the landing posture: the map then learns from exact fixations. With ``false`` it
   learns from its own corrective landings (and their residuals);
6. the map is **updated** (``IMLE.update``) with the displacement from before the first to after the last saccade,
   ``dq~ = q_before_1st - q_after_corrective`` (Eq. 4.6's sign), paired with the biretinal error ``xi*`` that was
   seen at the start and the start posture as context.

Outputs: per-trial landing error and gain (``trials.csv``), the adaptation curve with an exponential fit
``y(n) = y_inf + (y_0 - y_inf) exp(-n / tau)`` (``tau``: rate constant in saccades; fitted to the gain when the
step is along the saccade, i.e. ``percent``, else to the landing error), Figure-4.5-like snapshots of the two image
planes for the first and the last trial, and metrics: ``final_error_px_median`` (last 100 trials),
``rate_constant_saccades``, ``gain_change_rate`` (asymptotic fractional gain change of the fit,
``(g_inf - g_0) / g_0``; Straube et al. 1997: -0.231 for 30 % backward steps, +0.233 forward; with the fixed
2.5 cm step, which is not along the saccade, the gain is a weak measure), ``initial_error_px_median`` (first 10
trials). The fits use an 11-trial running median of the series.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from tqdm.auto import tqdm

from vmtorch.sim.camera import CameraIntrinsics
from vmtorch.sim.joints import limits

__all__ = ["biretinal_error", "split_rule_posture", "fit_exponential", "run_saccade_adaptation", "GazeSaccade",
           "STRAUBE_1997"]

# Straube, Fuchs, Usher & Robinson, J Neurophysiol 1997 (monkeys, 30 % intra-saccadic steps)
STRAUBE_1997 = {"backward": {"gain_change": -0.231, "rate_constant_saccades": 368.0},
                "forward": {"gain_change": 0.233, "rate_constant_saccades": 1178.0}}


def biretinal_error(kin, target: torch.Tensor, q_head: torch.Tensor, intr=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Biretinal error ``xi = p_c - p_t`` (B, 4: left u, v, right u, v; Eq. 4.3) of targets (B, 3) at head joints
    (B, 6), torso at zero, and the (B, 2) depths of the target in the left, right camera."""
    intr = intr or (CameraIntrinsics(), CameraIntrinsics())
    B = target.shape[0]
    zeros = torch.zeros(B, 3, dtype=kin.dtype)
    xi, depth = [], []
    for side, ii in zip(("left", "right"), intr):
        uv, z = kin.project(target[:, None].to(kin.dtype), zeros, q_head.to(kin.dtype), side, ii, return_depth=True)
        xi.append(torch.tensor([ii.cx, ii.cy], dtype=kin.dtype) - uv[:, 0])
        depth.append(z[:, 0])
    return torch.cat(xi, 1), torch.stack(depth, 1)


def split_rule_posture(pitch, yaw, vergence, eye_share: float = 0.3, version_sign: float = 1.0) -> np.ndarray:
    """Head joints (..., 6) of the babbling's eye/neck split (``imle_training.sample_gaze_kinematic``): eyes tilt =
    k * neck pitch, version = version_sign * k * neck yaw, k = eye_share / (1 - eye_share); neck roll 0. Use the
    gaze map's own ``version_sign`` (its checkpoint's ``task.kinematic``; see ``sample_gaze_kinematic``)."""
    k = eye_share / (1.0 - eye_share)
    pitch, yaw, vergence = np.broadcast_arrays(*(np.asarray(a, float) for a in (pitch, yaw, vergence)))
    return np.stack([pitch, np.zeros_like(pitch), yaw, k * pitch, float(version_sign) * k * yaw, vergence], -1)


def running_median(y: np.ndarray, window: int) -> np.ndarray:
    """Centred running median (the window shrinks at the ends)."""
    y = np.asarray(y, float)
    h = max(0, int(window) // 2)
    return np.array([np.median(y[max(0, i - h):i + h + 1]) for i in range(len(y))])


def fit_exponential(y: np.ndarray, smooth: int = 1) -> dict[str, float]:
    """Least-squares fit of ``y(n) = y_inf + (y_0 - y_inf) exp(-n / tau)`` to a per-trial series (n = 0, 1, ...),
    after a running median of ``smooth`` trials (single outlying saccades would dominate a least-squares fit).
    Returns ``{y0, y_inf, tau, ok}``; ``ok`` is False when the fit did not converge (then tau = n_trials, the
    series shows no resolvable exponential change) or when tau exceeds 5 n_trials (the curvature is not resolved
    within the data, e.g. a straight line: the extrapolated ``y_inf`` means nothing)."""
    from scipy.optimize import curve_fit

    y = running_median(y, smooth) if smooth > 1 else np.asarray(y, float)
    n = np.arange(len(y), dtype=float)
    f = lambda n, y0, yi, tau: yi + (y0 - yi) * np.exp(-n / tau)  # noqa: E731
    k = max(1, len(y) // 10)
    p0 = (float(np.median(y[:k])), float(np.median(y[-k:])), len(y) / 5.0)
    try:
        p, _ = curve_fit(f, n, y, p0=p0, bounds=([-np.inf, -np.inf, 1.0], [np.inf, np.inf, 50.0 * len(y)]),
                         maxfev=20000)
        return {"y0": float(p[0]), "y_inf": float(p[1]), "tau": float(p[2]), "ok": bool(p[2] <= 5.0 * len(y))}
    except (RuntimeError, ValueError):
        return {"y0": p0[0], "y_inf": p0[1], "tau": float(len(y)), "ok": False}


class GazeSaccade:
    """Open-loop saccade by the joint-space gaze DS (the eye SEDS of a joint-space CDS, Algorithm 2):
    ``xi_e = q_c - q_t`` is integrated (Euler, ``dt``) until ``|xi_e| < tol_rad`` or ``max_steps``; no visual
    feedback in flight. Neck roll is not commanded (the gaze maps keep it at 0). ``model=None``: the head is put at
    ``q_t`` at once."""

    def __init__(self, model=None, dt: float = 0.01, tol_rad: float = 1e-4, max_steps: int = 400):
        self.plan = model.frozen().plans["eye"] if model is not None else None
        self.dtype = model.dtype if model is not None else torch.float64
        self.dt, self.tol, self.max_steps = float(dt), float(tol_rad), int(max_steps)

    def __call__(self, q_c: np.ndarray, q_t: np.ndarray) -> tuple[np.ndarray, int]:
        """Landing posture (6,) and the number of DS steps of one saccade from q_c to q_t."""
        if self.plan is None:
            return q_t.copy(), 0
        xi = torch.as_tensor((q_c - q_t)[None], dtype=self.dtype)
        n = 0
        while float(xi.norm()) > self.tol and n < self.max_steps:
            xi = xi + self.plan(xi, check=False) * self.dt
            xi[:, 1] = 0.0
            n += 1
        q = q_t + xi[0].numpy()
        q[1] = 0.0
        return q, n


def _angle(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    u, v = a - o, b - o
    return float(np.arctan2(np.linalg.norm(np.cross(u, v)), np.dot(u, v)))


def _cyclopean(kin, q_head: np.ndarray) -> np.ndarray:
    z = torch.zeros(1, 3, dtype=torch.float64)
    T_l, T_r = kin.cameras(z, torch.as_tensor(q_head[None], dtype=torch.float64))
    return (0.5 * (T_l[0, :3, 3] + T_r[0, :3, 3])).numpy()


def _fixation(kin, q_head: np.ndarray) -> np.ndarray:
    z = torch.zeros(1, 3, dtype=torch.float64)
    return kin.fixation_point(z, torch.as_tensor(q_head[None], dtype=torch.float64), on_parallel="nan")[0].numpy()


def run_saccade_adaptation(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Entry point of ``scripts/saccade_adaptation.py`` (``configs/saccade_adaptation.yaml``); module docstring."""
    from vmtorch.models.imle_training import GAZE_KIND, gaze_inverse, gaze_io, load_map
    from vmtorch.sim.kinematics import ICubKinematics
    from vmtorch.utils.runs import run_output_dir

    s = cfg
    n_trials = int(s.n_trials)
    if n_trials < 10:
        raise ValueError(f"n_trials={n_trials}: an adaptation curve needs at least 10 trials")
    mode = str(s.step.mode)
    if mode not in ("fixed", "percent"):
        raise ValueError(f"step.mode must be 'fixed' or 'percent', got {mode!r}")
    disp = np.asarray(list(s.step.displacement_m), float)
    if disp.shape != (3,):
        raise ValueError(f"step.displacement_m must give 3 coordinates (root frame, m), got {list(s.step.displacement_m)}")
    frac = float(s.step.percent) / 100.0
    model, payload = load_map(s.ckpt, GAZE_KIND)
    if s.get("adapt_alpha") is not None:
        model.alpha = float(s.adapt_alpha)
    ctx = [int(c) for c in payload["config"]["task"]["context_joints"]]
    vsign = float((payload["config"]["task"].get("kinematic") or {}).get("version_sign", 1.0))  # the map's split rule
    saccade = GazeSaccade(None)
    if s.get("gaze_ds"):
        from vmtorch.models.cds import JOINT_STATE_REPRESENTATION, load_cds

        saccade = GazeSaccade(load_cds(s.gaze_ds, expect_representation=JOINT_STATE_REPRESENTATION),
                              dt=float(s.ds.dt), tol_rad=float(s.ds.tol_rad), max_steps=int(s.ds.max_steps))
    kin = ICubKinematics(dtype=torch.float64)
    intr = (CameraIntrinsics(), CameraIntrinsics())
    fixator = None
    if s.get("fixation_refine", False):
        from vmtorch.sim.fixation import Fixator

        fixator = Fixator(kinematics=kin, intrinsics=intr, eye_share=float(s.start.eye_share), version_sign=vsign)
    rng = np.random.default_rng(int(s.seed))
    lo, hi = limits("head")
    st = s.start
    box_c, box_s = np.asarray(list(s.targets.center), float), np.asarray(list(s.targets.size), float)
    margin = float(s.margin_px)
    T = lambda x: torch.as_tensor(np.asarray(x, float)[None])  # noqa: E731

    def visible(p: np.ndarray, q: np.ndarray) -> bool:
        xi, z = biretinal_error(kin, T(p), T(q), intr)
        uv = np.array([intr[0].cx, intr[0].cy, intr[1].cx, intr[1].cy]) - xi[0].numpy()
        w = np.array([intr[0].width, intr[0].height, intr[1].width, intr[1].height])
        return bool((z > 0.05).all() and np.all(uv >= margin) and np.all(uv <= w - 1 - margin))

    def err_px(p: np.ndarray, q: np.ndarray) -> tuple[float, np.ndarray]:
        xi = biretinal_error(kin, T(p), T(q), intr)[0][0].numpy()
        return float(0.5 * (np.linalg.norm(xi[:2]) + np.linalg.norm(xi[2:]))), xi

    def saccade_to(xi: np.ndarray, q_c: np.ndarray) -> np.ndarray:
        _, q_t, _ = gaze_inverse(model, T(xi), T(q_c), 0, ctx)
        q_t = np.clip(q_t[0].numpy(), lo, hi)
        q_t[1] = 0.0
        return np.clip(saccade(q_c, q_t)[0], lo, hi)  # the DS lands within tol_rad of q_t; joints stop at limits

    rows, snaps = [], {}
    rejected = 0
    snap_at = {0, n_trials - 1}
    for i in tqdm(range(n_trials), desc="double-step trials", disable=not bool(s.progress)):
        for _ in range(1000):  # draw a start fixation and a target visible to both eyes before and after the jump
            q_s = split_rule_posture(np.radians(rng.uniform(*st.pitch_deg)), np.radians(rng.uniform(*st.yaw_deg)),
                                     np.radians(rng.uniform(*st.vergence_deg)), float(st.eye_share), vsign)
            p_s = _fixation(kin, q_s)
            p1 = box_c + (rng.random(3) - 0.5) * box_s
            p2 = p1 + (disp if mode == "fixed" else frac * (p1 - p_s))
            if np.all(np.isfinite(p_s)) and visible(p1, q_s) and visible(p2, q_s):
                break
            rejected += 1
        else:
            raise RuntimeError("1000 draws gave no visible target: the start/targets boxes do not fit the cameras")
        e_seen, xi1 = err_px(p1, q_s)
        q_land = saccade_to(xi1, q_s)  # primary saccade, open loop; the target jumped when it started
        e_land, _ = err_px(p2, q_land)
        e_land_p1, _ = err_px(p1, q_land)
        cyc = _cyclopean(kin, q_s)
        p_land = _fixation(kin, q_land)
        gain = _angle(cyc, p_s, p_land) / max(_angle(cyc, p_s, p1), 1e-9)
        q = q_land
        n_corr, e = 0, e_land
        while e > float(s.corrective_tol_px) and n_corr < int(s.max_corrective):
            q = saccade_to(err_px(p2, q)[1], q)  # corrective saccade from the biretinal error at the fixation
            e, n_corr = err_px(p2, q)[0], n_corr + 1
        if fixator is not None and e > 0.05:
            res = fixator.solve(p2, np.zeros(3), q)
            if bool(res.success):
                q = res.q_head.numpy()
                e = err_px(p2, q)[0]
        updated = e <= float(s.corrective_tol_px)
        if updated:  # dq~ = q_before_1st - q_after_corrective, paired with the error seen before the 1st saccade
            Z, X = gaze_io(T(q_s - q), T(q_s), T(xi1), ctx)
            model.update(Z, X)
        rows.append({"trial": i, "landing_error_px": e_land, "landing_error_to_first_target_px": e_land_p1,
                     "initial_error_px": e_seen, "gain": gain, "n_corrective": n_corr, "final_error_px": e,
                     "updated": int(updated)})
        if i in snap_at:
            snaps[i] = {"q_s": q_s, "q_land": q_land, "q_end": q, "p1": p1, "p2": p2}
    metrics, fits = _summarise(rows, mode, frac, rejected)
    out = run_output_dir(cfg, "saccade_adaptation")
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    if s.get("plot", True):
        _plot_curve(out / "adaptation_curve.png", rows, fits, mode, frac, disp)
        _plot_snapshots(out / "snapshots.png", kin, intr, snaps)
    print(f"[saccade_adaptation] {n_trials} trials ({mode}): landing error {metrics['initial_error_px_median']:.1f} "
          f"-> {metrics['final_error_px_median']:.2f} px, tau {metrics['rate_constant_saccades']:.0f} saccades, "
          f"gain change {100 * metrics['gain_change_observed']:+.1f} % observed"
          + (f", {100 * metrics['gain_change_rate']:+.1f} % fit" if metrics["gain_fit_ok"] else ", no gain fit"))
    return metrics, {"rows": rows, "fits": fits, "model": model, "out_dir": out}


def _summarise(rows, mode: str, frac: float, rejected: int) -> tuple[dict[str, Any], dict]:
    err = np.array([r["landing_error_px"] for r in rows])
    gain = np.array([r["gain"] for r in rows])
    fe, fg = fit_exponential(err, smooth=11), fit_exponential(gain, smooth=11)
    k = min(100, len(rows))
    k0 = min(10, len(rows))  # the map adapts within tens of saccades: "initial" is the first 10
    g0 = float(np.median(gain[:k0]))
    along = mode == "percent"
    tau = fg["tau"] if along else fe["tau"]
    metrics = {
        "n_trials": len(rows), "step_mode": mode, "step_percent": 100.0 * frac if along else 0.0,
        "initial_error_px_median": float(np.median(err[:k0])), "final_error_px_median": float(np.median(err[-k:])),
        "final_error_px_p90": float(np.quantile(err[-k:], 0.9)),
        "rate_constant_saccades": float(tau), "rate_constant_fit_ok": bool(fg["ok"] if along else fe["ok"]),
        "error_rate_constant_saccades": fe["tau"], "gain_rate_constant_saccades": fg["tau"],
        "gain_initial_median": g0, "gain_final_median": float(np.median(gain[-k:])),
        "gain_change_rate": float((fg["y_inf"] - fg["y0"]) / fg["y0"]) if fg["y0"] else 0.0,
        "gain_fit_ok": bool(fg["ok"]),  # False: the gain fit is a straight line, gain_change_rate is meaningless
        "gain_change_observed": float((np.median(gain[-k:]) - g0) / g0) if g0 else 0.0,
        "corrective_saccades_mean": float(np.mean([r["n_corrective"] for r in rows])),
        "update_rate": float(np.mean([r["updated"] for r in rows])), "rejected_draws": int(rejected),
    }
    if along:
        ref = STRAUBE_1997["backward" if frac < 0 else "forward"]
        metrics["straube_gain_change"] = ref["gain_change"]
        metrics["straube_rate_constant_saccades"] = ref["rate_constant_saccades"]
    return metrics, {"error": fe, "gain": fg}


def _plot_curve(path: Path, rows, fits, mode, frac, disp) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = np.arange(len(rows))
    err = np.array([r["landing_error_px"] for r in rows])
    gain = np.array([r["gain"] for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, y, key, lab in ((axes[0], err, "error", "primary landing error to the jumped target [px]"),
                            (axes[1], gain, "gain", "primary saccade gain")):
        ax.plot(n, y, ".", ms=2, alpha=0.4, color="C0", label="trials")
        w = max(5, len(y) // 50)
        run = np.array([np.median(y[max(0, i - w):i + 1]) for i in range(len(y))])
        ax.plot(n, run, "C0-", lw=1.2, label=f"running median ({w})")
        f = fits[key]
        ax.plot(n, f["y_inf"] + (f["y0"] - f["y_inf"]) * np.exp(-n / f["tau"]), "C3--", lw=1.5,
                label=f"exp fit, tau = {f['tau']:.0f} saccades")
        ax.set_xlabel("trial (saccade)")
        ax.set_ylabel(lab)
        ax.legend(fontsize=8)
    axes[0].axhline(2.0, color="k", ls=":", lw=0.8)
    title = (f"target step {100 * frac:+.0f} % of the saccade" if mode == "percent"
             else f"target step {np.round(disp * 100, 1).tolist()} cm")
    fig.suptitle(f"double-step saccade adaptation of the IMLE gaze map ({title})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_snapshots(path: Path, kin, intr, snaps: dict) -> None:
    """Figure 4.5-like: per snapshot trial (rows), the right/left image planes before the saccade, after the primary
    saccade (the target has jumped) and after the corrective saccade(s)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted(snaps)
    fig, axes = plt.subplots(len(keys), 3, figsize=(11, 3.0 * len(keys)), squeeze=False)
    T = lambda x: torch.as_tensor(np.asarray(x, float)[None])  # noqa: E731
    for r, k in enumerate(keys):
        sn = snaps[k]
        for c, (qk, title) in enumerate((("q_s", "before the saccade"), ("q_land", "after the primary saccade"),
                                         ("q_end", "after the corrective saccade(s)"))):
            ax = axes[r, c]
            for p, col, lab in ((sn["p1"], "C0", "first target"), (sn["p2"], "C3", "jumped target")):
                if qk == "q_s" and col == "C3":
                    continue
                xi = biretinal_error(kin, T(p), T(sn[qk]), intr)[0][0].numpy()
                for e, (mk, eye) in enumerate((("o", "left"), ("s", "right"))):
                    ii = intr[e]
                    u, v = ii.cx - xi[2 * e], ii.cy - xi[2 * e + 1]
                    ax.plot(u, v, mk, color=col, mfc="none" if eye == "left" else col, ms=8,
                            label=f"{lab} ({eye} eye)")
            if qk == "q_land":
                ax.annotate("", xy=_uv(kin, intr, sn["p2"], sn[qk]), xytext=_uv(kin, intr, sn["p1"], sn[qk]),
                            arrowprops={"arrowstyle": "->", "color": "C3"})
            ax.plot(intr[1].cx, intr[1].cy, "k+", ms=14)
            ax.set_xlim(0, intr[1].width)
            ax.set_ylim(intr[1].height, 0)
            ax.set_aspect("equal")
            ax.set_title(f"trial {k}: {title}", fontsize=9)
            if r == 0 and c == 1:
                ax.legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _uv(kin, intr, p, q) -> tuple[float, float]:
    xi = biretinal_error(kin, torch.as_tensor(p[None]), torch.as_tensor(q[None]), intr)[0][0].numpy()
    return float(intr[1].cx - xi[2]), float(intr[1].cy - xi[3])
