"""Human-like reach-and-grasp demonstrations executed on the simulated iCub (thesis 2.2.5, 3.2.2, 3.3.1).

There is no human motion-capture data to ship, so :func:`generate_demos` synthesises demonstrations with the
features of the human study and executes them on the simulated robot (kinematically, like kinesthetic
teaching), recording the robot's own states at 25 Hz (the thesis resamples every signal at 25 Hz, 2.2.4):

* **gaze leads**: a saccade (minimum-jerk, 100-180 ms) brings the target near the fovea before the arm starts
  moving (the arm starts 150-300 ms after the saccade onset); the remaining retinal error (10-16 px, a
  corrective refinement, at most half of the initial error) is removed while the hand travels (fixation refinement), so the gaze error keeps decreasing with the hand
  distance (the eye-arm coupling of Fig. 3.3 b);
* **bell-shaped transport**: the palm moves along minimum-jerk profiles in the target frame; the lateral
  component (the approach direction of the side grasp) finishes last, so the hand closes in on the glass
  from the side; the speed profile is single-peaked;
* **grip aperture**: from a relaxed hand the fingers open to the maximum aperture (thumb opposed, fingers
  extended, thumb in the palm plane) by 60-72 % of the transport time and close on the object as the palm
  comes within 1.5-2.5 cm of the grasp position (the thumb opposes while closing) by the end of the transport (grip
  aperture coupled to the hand-target distance, Haggard & Wing 1991);
* **variability** (seeded): target placement in the workspace box, start posture of the palm and of the gaze,
  timing (duration, lead, saccade duration, time of the maximum aperture) and the residual fraction ``rho``.

States (thesis 3.2.2, all with the attractor at 0):

* ``xi_e`` (2): retinal error of the target centre in the RIGHT camera, ``(u, v) - (cx, cy)`` [px];
* ``xi_a`` (3): palm position minus the grasp position, in the target frame [m]. The target frame has its
  origin at the grasp position of the palm and its axes rotated by the approach yaw about the vertical
  (``xi_a = R_yaw^T (p_palm - p_grasp)``);
* ``xi_h`` (9): the 9 hand motors minus the grasp configuration [rad].

Recorded columns (:data:`DEMO_COLUMNS`): ``t``, the three states and their time derivatives
(``xi_e_dot_*`` ...), the head, arm and hand joints and the head/arm joint velocities, and per-demo constants
``target_*`` (target centre, root frame) and ``yaw`` (approach yaw). Files: ``demos.npz`` (one named array per
column, the demonstrations concatenated, a ``demo`` index column), ``manifest.json`` (configuration, seed,
column list, per-demo lengths and rejected draws) -- written by :func:`save_demos`.

Your own recordings: :func:`load_demos` reads a ``demos.npz`` / a CSV with a header row / a folder with a
manifest. The minimum is the columns ``demo`` (integer id of the demonstration), ``t`` [s] and the state
columns ``xi_e_0..1``, ``xi_a_0..2``, ``xi_h_0..8`` (the same units and frames as above); velocities are computed
by finite differences when the ``*_dot_*`` columns are absent. Rows of one demo must be consecutive, sampled at
a constant rate and free of NaN (a clear error otherwise; nothing is interpolated or dropped).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from tqdm.auto import tqdm

from vmtorch.sim import joints as J
from vmtorch.utils.paths import REPO_ROOT

__all__ = [
    "GRASP_IN_PALM", "HAND_REST", "STATE_DIMS", "DEMO_COLUMNS", "Demo", "grasp_frame", "arm_state",
    "minimum_jerk", "generate_demos", "save_demos", "load_demos", "demos_to_arrays",
]

GRASP_IN_PALM = np.array([0.005, 0.0, 0.021])  # glass axis in the r_palm frame at the grasp: 1 mm from the palm surface
HAND_REST_DEG = (40.0, 10.0, 10.0, 20.0, 15.0, 25.0, 15.0, 25.0, 40.0)  # relaxed hand, fingers slightly flexed
HAND_REST = np.radians(HAND_REST_DEG)
STATE_DIMS = {"xi_e": 2, "xi_a": 3, "xi_h": 9}


def _cols(prefix: str, n: int) -> list[str]:
    return [f"{prefix}_{i}" for i in range(n)]


DEMO_COLUMNS: list[str] = (
    ["demo", "t"]
    + [c for k, n in STATE_DIMS.items() for c in _cols(k, n)]
    + [c for k, n in STATE_DIMS.items() for c in _cols(f"{k}_dot", n)]
    + _cols("q_head", 6) + _cols("q_arm", 7) + _cols("q_hand", 9) + _cols("dq_head", 6) + _cols("dq_arm", 7)
    + _cols("target", 3) + ["yaw"]
)


@dataclass
class Demo:
    """One demonstration; every array has T rows (sampled at ``rate_hz``)."""

    t: np.ndarray  # (T,) s
    xi_e: np.ndarray  # (T, 2) px
    xi_a: np.ndarray  # (T, 3) m, target frame
    xi_h: np.ndarray  # (T, 9) rad
    xi_e_dot: np.ndarray  # (T, 2)
    xi_a_dot: np.ndarray  # (T, 3)
    xi_h_dot: np.ndarray  # (T, 9)
    extra: dict  # q_head (T, 6), q_arm (T, 7), q_hand (T, 9), dq_head, dq_arm, target (3,), yaw ()

    @property
    def n(self) -> int:
        return len(self.t)


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk position profile ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` on [0, 1], clipped outside."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def grasp_frame(target: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Grasp palm position (3,) and palm rotation (3, 3) for an upright glass centred at ``target``.

    The palm orientation is ``vmtorch.sim.hand.side_grasp_rotation(yaw)``; the glass axis sits at
    :data:`GRASP_IN_PALM` in the palm frame. The target frame (``xi_a``) has this origin and axes ``Rz(yaw)``.
    """
    from vmtorch.sim.hand import side_grasp_rotation

    R = side_grasp_rotation(yaw)
    return np.asarray(target, float) - R @ GRASP_IN_PALM, R


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def arm_state(palm: np.ndarray, target: np.ndarray, yaw: float) -> np.ndarray:
    """``xi_a = Rz(yaw)^T (palm - grasp(target))``; palm (..., 3) -> (..., 3)."""
    g, _ = grasp_frame(target, yaw)
    return (np.asarray(palm) - g) @ _rz(yaw)


def _uniform(rng, lo_hi) -> float:
    lo, hi = lo_hi
    return float(rng.uniform(lo, hi))


def generate_demos(
    n_demos: int = 20,
    seed: int = 0,
    rate_hz: float = 25.0,
    workspace: Mapping[str, Any] | None = None,
    q_torso_deg: Sequence[float] = (15.0, 0.0, 0.0),
    start_offset_m: Mapping[str, Sequence[float]] | None = None,
    timing: Mapping[str, Sequence[float]] | None = None,
    gaze_start_offset_m: Sequence[float] = (0.05, 0.12),
    yaw_candidates_deg: Sequence[float] = (0.0, -20.0, 20.0),
    hold_s: float = 0.4,
    max_draws: int | None = None,
    robot=None,
    robot_config: str = "icub",
    progress: bool = True,
) -> tuple[list[Demo], dict]:
    """Synthesise ``n_demos`` human-like demonstrations and execute them on the simulated iCub (module docstring).

    Args:
        workspace: ``{center: [x, y, z], size: [sx, sy, sz]}`` box of target centres (root frame, m).
        q_torso_deg: torso posture (the torso does not move during the demonstrations).
        start_offset_m: ranges of the palm start offset from the grasp position in the target frame
            ``{x: [lo, hi], y: [...], z: [...]}`` (x backward, y towards the approach side, z up).
        timing: ranges ``{duration_s, lead_s, saccade_s, mga_tau, residual_px, lateral_lag, close_distance_m}``.
        gaze_start_offset_m: the gaze starts fixating a point this far (range) from the target, random direction.
        yaw_candidates_deg: approach yaws tried in order; the first whose grasp and start poses the arm IK reaches
            is used.
        hold_s: recording continues this long after the transport (the states rest at 0).
        max_draws: give up (RuntimeError) after this many rejected draws (default 10 n_demos).
        robot: an existing ``ICub`` to use (default: a new one, closed afterwards).
        robot_config: the new robot's config (:func:`vmtorch.sim.robot.robot_from_config`: a name in
            ``configs/robot/`` or a YAML path).

    Returns:
        (demos, info) where info holds the number of draws rejected and why.
    """
    from vmtorch.control.arm_ik import ArmIK
    from vmtorch.control.gaze_ik import GazeIK
    from vmtorch.sim.camera import project_np
    from vmtorch.sim.hand import hand_posture
    from vmtorch.sim.kinematics import ICubKinematics

    if n_demos < 1:
        raise ValueError(f"n_demos must be >= 1, got {n_demos}")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    ws = {"center": (-0.285, 0.095, 0.0), "size": (0.10, 0.15, 0.0)}
    ws.update(dict(workspace or {}))
    center, size = np.asarray(ws["center"], float), np.asarray(ws["size"], float)
    so = {"x": (0.03, 0.08), "y": (0.07, 0.12), "z": (0.03, 0.07)}
    so.update(dict(start_offset_m or {}))
    tm = {"duration_s": (0.9, 1.3), "lead_s": (0.15, 0.3), "saccade_s": (0.10, 0.18), "mga_tau": (0.6, 0.72),
          "residual_px": (10.0, 16.0), "lateral_lag": (0.7, 0.85),
          "close_distance_m": (0.015, 0.025)}
    tm.update(dict(timing or {}))
    rng = np.random.default_rng(seed)
    kin = ICubKinematics(dtype=__import__("torch").float64)
    arm_ik, gaze_ik = ArmIK(kinematics=kin, max_iter=60), GazeIK(kinematics=kin, max_iter=30)
    q_torso = np.radians(np.asarray(q_torso_deg, float))
    # maximum aperture: fingers extended, thumb still in the palm plane (an opposed thumb would stick out of the
    # palm and hit the glass during the lateral approach); the thumb opposes while the hand closes
    q_open, q_grasp = hand_posture("open"), hand_posture("power_grasp")
    own = robot is None
    if own:
        from vmtorch.sim.robot import robot_from_config

        robot = robot_from_config(robot_config)
    robot.reset_joints("torso", q_torso)
    intr_r = robot.intrinsics["right"]
    dt = 1.0 / rate_hz
    demos: list[Demo] = []
    rejected: dict[str, int] = {}
    max_draws = 10 * n_demos if max_draws is None else int(max_draws)
    draws = 0
    bar = tqdm(total=n_demos, desc="demonstrations", disable=not progress, leave=False)
    try:
        while len(demos) < n_demos:
            draws += 1
            if draws > max_draws:
                raise RuntimeError(f"{draws - 1} draws gave only {len(demos)} demonstrations (rejected: {rejected}); "
                                   "the workspace or the start offsets are out of the robot's reach")
            target = center + (rng.random(3) - 0.5) * size
            off = np.array([_uniform(rng, so[k]) for k in "xyz"])
            T_s = _uniform(rng, tm["duration_s"])
            lead, sacc = _uniform(rng, tm["lead_s"]), _uniform(rng, tm["saccade_s"])
            mga, res_px, lag = _uniform(rng, tm["mga_tau"]), _uniform(rng, tm["residual_px"]), _uniform(rng, tm["lateral_lag"])
            gaze_off = _uniform(rng, gaze_start_offset_m)
            d_close = _uniform(rng, tm["close_distance_m"])
            ang = rng.uniform(0, 2 * np.pi)
            gaze_pt0 = target + gaze_off * np.array([np.cos(ang), np.sin(ang), 0.0])
            hand0 = np.clip(HAND_REST + rng.normal(0.0, np.radians(4.0), 9), *J.limits("hand"))
            # maximum aperture varies too (up to 12 deg per motor, into the motor range), so the hand data span
            # all 9 dimensions (a GMM over exactly collinear postures would be singular)
            lo_h, hi_h = J.limits("hand")
            inward = np.where(q_open - lo_h < hi_h - q_open, 1.0, -1.0)
            q_open_d = q_open + inward * rng.uniform(0.0, np.radians(12.0), 9)
            # --- approach yaw and start posture reachable by the arm
            chosen = None
            for yaw_deg in yaw_candidates_deg:
                yaw = np.radians(yaw_deg)
                g, R = grasp_frame(target, yaw)
                ik_g = arm_ik.solve(g, R, q_torso, arm_ik.q_rest, max_iter=200)
                p0 = g + _rz(yaw) @ off
                ik_0 = arm_ik.solve(p0, R, q_torso, ik_g.q_arm, max_iter=200)
                if ik_g.success and ik_0.success:
                    chosen = (yaw, g, R, p0, ik_0.q_arm)
                    break
            if chosen is None:
                rejected["unreachable"] = rejected.get("unreachable", 0) + 1
                continue
            yaw, g, R, p0, q_arm0 = chosen
            # --- gaze postures: start fixating gaze_pt0, end fixating the target
            g0 = gaze_ik.solve(gaze_pt0, q_torso, np.radians([-25.0, 0, 0, -15.0, 0, 12.0]))
            g1 = gaze_ik.solve(target, q_torso, g0.q_head)
            uv0, z0 = gaze_ik.pixels(target, q_torso, g0.q_head)
            inside = np.all((uv0 > 10) & (uv0 < np.array([intr_r.width, intr_r.height]) - 10)) and np.all(z0 > 0)
            if not (g0.success and g1.success and inside):
                rejected["gaze"] = rejected.get("gaze", 0) + 1
                continue
            # --- time profiles; the saccade leaves a residual retinal error of res_px (a fixed amplitude, so that
            # the eye velocity is a function of the eye state across demonstrations), removed during the transport
            e0 = float(np.linalg.norm(uv0[0] - np.array([intr_r.cx, intr_r.cy])))
            rho = min(res_px / max(e0, 1e-9), 0.5)
            t_arm0 = lead
            t_end = t_arm0 + T_s
            n = int(np.ceil((t_end + hold_s) / dt)) + 1
            t = np.arange(n) * dt
            tau = (t - t_arm0) / T_s  # normalised transport time
            s_sacc = minimum_jerk(t / sacc)
            s_arm = minimum_jerk(tau)
            s_gaze = (1.0 - rho) * s_sacc + rho * s_arm
            s_xz = minimum_jerk(tau / lag)  # backward/vertical components finish first ...
            s_y = s_arm  # ... the lateral approach last
            xi_a_cmd = np.stack([off[0] * (1 - s_xz), off[1] * (1 - s_y), off[2] * (1 - s_xz)], 1)  # (n, 3)
            open_w = minimum_jerk(tau / mga)  # relaxed -> maximum aperture by mga (normalised time)
            # closing is coupled to the hand-target distance (Haggard & Wing): it starts when the palm is d_close
            # from the grasp position and ends there
            dist = np.linalg.norm(xi_a_cmd, axis=1)
            close_w = minimum_jerk(1.0 - dist / d_close) * (tau > 0)
            q_hand = (hand0 + (q_open_d - hand0) * open_w[:, None]) * (1 - close_w[:, None]) + q_grasp * close_w[:, None]
            # --- execute on the robot and record its own states
            rec = {k: np.empty((n, d)) for k, d in (("xi_e", 2), ("xi_a", 3), ("q_head", 6), ("q_arm", 7),
                                                     ("q_hand", 9))}
            q_arm = q_arm0
            ok = True
            for i in range(n):
                q_head = g0.q_head + (g1.q_head - g0.q_head) * s_gaze[i]
                palm_cmd = g + _rz(yaw) @ xi_a_cmd[i]
                ik = arm_ik.solve(palm_cmd, R, q_torso, q_arm)
                if not ik.success:
                    ok = False
                    break
                q_arm = ik.q_arm
                robot.reset_joints("head", q_head)
                robot.reset_joints("arm", q_arm)
                robot.reset_joints("hand", q_hand[i])
                uv, _, _ = project_np(target[None], robot.camera_pose("right"), intr_r)
                rec["xi_e"][i] = uv[0] - np.array([intr_r.cx, intr_r.cy])
                rec["xi_a"][i] = arm_state(robot.palm_pose()[0], target, yaw)
                rec["q_head"][i], rec["q_arm"][i], rec["q_hand"][i] = robot.joints("head"), robot.joints("arm"), robot.joints("hand")
            if not ok:
                rejected["path_unreachable"] = rejected.get("path_unreachable", 0) + 1
                continue
            xi_h = rec["q_hand"] - q_grasp
            grad = lambda x: np.gradient(x, dt, axis=0)  # noqa: E731
            demos.append(Demo(
                t=t, xi_e=rec["xi_e"], xi_a=rec["xi_a"], xi_h=xi_h,
                xi_e_dot=grad(rec["xi_e"]), xi_a_dot=grad(rec["xi_a"]), xi_h_dot=grad(xi_h),
                extra={"q_head": rec["q_head"], "q_arm": rec["q_arm"], "q_hand": rec["q_hand"],
                       "dq_head": grad(rec["q_head"]), "dq_arm": grad(rec["q_arm"]), "target": target, "yaw": yaw,
                       "t_arm_onset_s": t_arm0, "transport_s": T_s, "mga_tau": mga},
            ))
            bar.update(1)
    finally:
        bar.close()
        if own:
            robot.close()
    info = {"n_draws": draws, "rejected": rejected, "rate_hz": rate_hz, "seed": seed,
            "workspace": {"center": center.tolist(), "size": size.tolist()}, "q_torso_deg": list(map(float, q_torso_deg)),
            "grasp_configuration": q_grasp.tolist(), "hand_open": q_open.tolist()}
    return demos, info


def demos_to_arrays(demos: Sequence[Demo]) -> dict[str, np.ndarray]:
    """Flat, column-named arrays (:data:`DEMO_COLUMNS`) of concatenated demonstrations. The optional columns
    (joints, target, yaw) are written only when every demonstration has them (e.g. loaded user recordings may not)."""
    optional = {"q_head", "q_arm", "q_hand", "dq_head", "dq_arm", "target", "yaw"}
    have = {k for k in optional if all(k in d.extra for d in demos)}
    cols = [c for c in DEMO_COLUMNS if not any(c == k or c.startswith(k + "_") for k in optional - have)]
    out: dict[str, list] = {c: [] for c in DEMO_COLUMNS}
    for k, d in enumerate(demos):
        n = d.n
        out["demo"].append(np.full(n, k))
        out["t"].append(d.t)
        for name in ("xi_e", "xi_a", "xi_h", "xi_e_dot", "xi_a_dot", "xi_h_dot"):
            arr = getattr(d, name)
            for i in range(arr.shape[1]):
                out[f"{name}_{i}"].append(arr[:, i])
        for name in ("q_head", "q_arm", "q_hand", "dq_head", "dq_arm"):
            if name in have:
                arr = d.extra[name]
                for i in range(arr.shape[1]):
                    out[f"{name}_{i}"].append(arr[:, i])
        if "target" in have:
            for i in range(3):
                out[f"target_{i}"].append(np.full(n, d.extra["target"][i]))
        if "yaw" in have:
            out["yaw"].append(np.full(n, d.extra["yaw"]))
    return {c: np.concatenate(out[c]) for c in cols}


def save_demos(out_dir, demos: Sequence[Demo], info: Mapping[str, Any], config: Mapping[str, Any] | None = None) -> Path:
    """Write ``demos.npz`` (named columns), ``demos.csv`` (same, with a header) and ``manifest.json``; returns the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arrays = demos_to_arrays(demos)
    np.savez(out / "demos.npz", **arrays)
    cols = list(arrays)
    np.savetxt(out / "demos.csv", np.stack([arrays[c] for c in cols], 1), delimiter=",",
               header=",".join(cols), comments="", fmt="%.9g")
    manifest = {
        "format": "vmtorch-demos", "version": 1, "n_demos": len(demos), "columns": cols,
        "lengths": [d.n for d in demos], "files": {"npz": "demos.npz", "csv": "demos.csv"},
        "units": {"t": "s", "xi_e": "px (right camera, minus principal point)", "xi_a": "m (target frame)",
                  "xi_h": "rad (9 motors minus grasp configuration)", "q_*": "rad", "dq_*": "rad/s", "target": "m"},
        "info": dict(info), "config": dict(config or {}),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return out


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    suffix = path.suffix.lower()
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            return {k: np.asarray(z[k], dtype=np.float64) for k in z.keys()}
    if suffix == ".csv":
        with open(path) as f:
            header = [h.strip() for h in f.readline().strip().split(",")]
        try:
            [float(h) for h in header]
            raise ValueError(f"{path}: the first row must be a header with column names (demo, t, xi_e_0, ...)")
        except ValueError as e:
            if "header" in str(e):
                raise
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        if data.shape[1] != len(header):
            raise ValueError(f"{path}: {data.shape[1]} values per row but {len(header)} header names")
        return {h: data[:, i] for i, h in enumerate(header)}
    raise ValueError(f"unsupported demonstration file {path} (expected .npz, .csv or a folder with manifest.json)")


def load_demos(path, rate_tol: float = 1e-3) -> list[Demo]:
    """Read demonstrations written by :func:`save_demos` or the user's own recordings (module docstring).

    Args:
        path: a folder with ``manifest.json`` (its ``demos.npz`` is read), a ``.npz`` or a ``.csv`` file.
        rate_tol: relative tolerance on the constancy of the sampling interval within a demo.
    Raises:
        FileNotFoundError, ValueError (missing columns, NaN/inf, non-consecutive or unevenly sampled demos,
        demos shorter than 3 samples).
    """
    path = Path(path)
    if path.is_dir():
        man = path / "manifest.json"
        if not man.is_file():
            raise FileNotFoundError(f"{path} has no manifest.json (write it with scripts/demos.py)")
        manifest = json.loads(man.read_text())
        path = path / manifest["files"]["npz"]
    if not path.is_file():
        raise FileNotFoundError(f"demonstration file not found: {path}")
    cols = _read_columns(path)
    need = ["demo", "t"] + [c for k, n in STATE_DIMS.items() for c in _cols(k, n)]
    missing = [c for c in need if c not in cols]
    if missing:
        raise ValueError(f"{path} lacks the columns {missing} (needed: demo, t, xi_e_0..1, xi_a_0..2, xi_h_0..8)")
    n_rows = len(cols["t"])
    for c, v in cols.items():
        if v.shape != (n_rows,):
            raise ValueError(f"{path}: column {c!r} has shape {v.shape}, expected ({n_rows},) like 't'")
        if not np.all(np.isfinite(v)):
            bad = np.flatnonzero(~np.isfinite(v))
            raise ValueError(f"{path}: column {c!r} has NaN/inf in {len(bad)} rows (first row {bad[0]}); "
                             "clean or interpolate the recording first (nothing is dropped silently)")
    ids = cols["demo"]
    change = np.flatnonzero(np.diff(ids) != 0) + 1
    starts, ends = np.r_[0, change], np.r_[change, n_rows]
    seen = ids[starts]
    if len(set(seen.tolist())) != len(seen):
        raise ValueError(f"{path}: the rows of a demonstration must be consecutive (demo ids {seen.tolist()[:10]}...)")
    demos = []
    for a, b in zip(starts, ends):
        t = cols["t"][a:b]
        if b - a < 3:
            raise ValueError(f"{path}: demo {int(ids[a])} has {b - a} samples; at least 3 are needed")
        d = np.diff(t)
        if np.any(d <= 0) or np.max(np.abs(d - d.mean())) > rate_tol * d.mean():
            raise ValueError(f"{path}: demo {int(ids[a])} is not sampled at a constant rate "
                             f"(intervals {d.min():.4g}..{d.max():.4g} s); resample it first")
        st = {k: np.stack([cols[c][a:b] for c in _cols(k, n)], 1) for k, n in STATE_DIMS.items()}
        dots = {}
        for k, n in STATE_DIMS.items():
            names = _cols(f"{k}_dot", n)
            dots[k] = (np.stack([cols[c][a:b] for c in names], 1) if all(c in cols for c in names)
                       else np.gradient(st[k], d.mean(), axis=0))
        extra: dict[str, Any] = {}
        for name, n in (("q_head", 6), ("q_arm", 7), ("q_hand", 9), ("dq_head", 6), ("dq_arm", 7)):
            names = _cols(name, n)
            if all(c in cols for c in names):
                extra[name] = np.stack([cols[c][a:b] for c in names], 1)
        if all(f"target_{i}" in cols for i in range(3)):
            extra["target"] = np.array([cols[f"target_{i}"][a] for i in range(3)])
        if "yaw" in cols:
            extra["yaw"] = float(cols["yaw"][a])
        demos.append(Demo(t=t - t[0], xi_e=st["xi_e"], xi_a=st["xi_a"], xi_h=st["xi_h"], xi_e_dot=dots["xi_e"],
                          xi_a_dot=dots["xi_a"], xi_h_dot=dots["xi_h"], extra=extra))
    return demos


def demo_statistics(demos: Sequence[Demo], frac: float = 0.1) -> dict[str, float]:
    """Coordination statistics of demonstrations: gaze lead (time the gaze error falls below ``frac`` of its start
    minus the time the palm distance does) [ms], per-demo correlation of gaze error and palm distance, normalised
    time of the maximum grip aperture (largest hand distance from the grasp configuration)."""
    lead, corr, mga = [], [], []
    for d in demos:
        e, a = np.linalg.norm(d.xi_e, axis=1), np.linalg.norm(d.xi_a, axis=1)
        te = d.t[np.argmax(e <= frac * e[0])]
        ta = d.t[np.argmax(a <= frac * a[0])]
        lead.append(1000.0 * (ta - te))
        corr.append(float(np.corrcoef(e, a)[0, 1]))
        ap = np.linalg.norm(d.xi_h[:, 4:8], axis=1)  # finger flexion distance from the grasp: largest when open
        moving = np.flatnonzero(a < a[0] - 1e-3)
        if len(moving):
            i0 = moving[0]
            i1 = i0 + int(np.argmax(a[i0:] < 1e-3)) if np.any(a[i0:] < 1e-3) else len(a) - 1
            mga.append(float((d.t[int(np.argmax(ap))] - d.t[i0]) / max(d.t[i1] - d.t[i0], 1e-9)))
    return {"gaze_lead_ms_median": float(np.median(lead)), "gaze_arm_correlation_median": float(np.median(corr)),
            "mga_time_norm_median": float(np.median(mga)) if mga else float("nan")}


def _generate_and_save(plain: Mapping[str, Any], out_dir) -> tuple[list[Demo], dict, Path]:
    demos, info = generate_demos(
        n_demos=int(plain["n_demos"]), seed=int(plain["seed"]), rate_hz=float(plain["rate_hz"]),
        workspace=plain["workspace"], q_torso_deg=plain["q_torso_deg"], start_offset_m=plain["start_offset_m"],
        timing=plain["timing"], gaze_start_offset_m=plain["gaze_start_offset_m"],
        yaw_candidates_deg=plain["yaw_candidates_deg"], hold_s=float(plain["hold_s"]), progress=bool(plain["progress"]),
        robot_config=str(plain.get("robot") or "icub"),
    )
    return demos, info, save_demos(out_dir, demos, info, config=plain)


DEFAULT_DEMOS_DIR = REPO_ROOT / "data" / "demos"  # out_dir of configs/demos.yaml, relative to the repository


def ensure_default_demos(path) -> Path:
    """``path`` when it exists. When it is the default folder ``data/demos`` and missing (a fresh clone), the default
    demonstrations of ``configs/demos.yaml`` (the ones the shipped CDS checkpoints learned from; seeded, so
    regenerating gives the same arrays) are generated there first (~30 s, logged). Any other missing path is a
    ``FileNotFoundError``."""
    import logging

    from omegaconf import OmegaConf

    p = Path(path).resolve()
    if p.exists():
        return p
    if p != DEFAULT_DEMOS_DIR.resolve():
        raise FileNotFoundError(f"demonstration file not found: {path} (write it with scripts/demos.py out_dir=...)")
    logging.getLogger(__name__).warning("%s is missing: generating the default demonstrations of configs/demos.yaml "
                                        "(python scripts/demos.py) there", p)
    plain = OmegaConf.to_container(OmegaConf.load(REPO_ROOT / "configs" / "demos.yaml"), resolve=True)
    plain["progress"] = False
    _generate_and_save(plain, p)
    return p


def run_demos(cfg) -> tuple[dict, dict]:
    """Entry point of ``scripts/demos.py``: generate, save (``cfg.out_dir``), write metrics into the run dir."""
    from hydra.utils import to_absolute_path
    from omegaconf import OmegaConf

    from vmtorch.utils import write_metrics

    plain = OmegaConf.to_container(cfg, resolve=True)
    demos, info, out = _generate_and_save(plain, to_absolute_path(str(cfg.out_dir)))
    metrics = {"n_demos": len(demos), "n_draws": info["n_draws"], "n_samples": int(sum(d.n for d in demos)),
               **demo_statistics(demos)}
    try:
        from hydra.core.hydra_config import HydraConfig

        run_dir = Path(HydraConfig.get().runtime.output_dir)
    except ValueError:
        run_dir = out
    write_metrics(run_dir, metrics)
    print(f"[demos] {len(demos)} demonstrations -> {out} ({metrics})")
    return metrics, {"demos": demos, "out_dir": out}
