"""Virtual lesion of the arm-hand coupling (thesis 4.4.2, Figure 4.4, Rand et al. 2000); ``scripts/lesion.py``.

The arm-hand coupling block of the joint-space CDS (``checkpoints/cds_joint.pt``, Algorithm 2; the dentate-
interpositus of the thesis' model) is removed (:meth:`vmtorch.models.cds.CDS.with_lesion`): its desired hand state
is 0, so the hand DS evolves on its own from the start of the movement, as if arm and hand were independent.

**Kinematics** (``kinematic`` section): for every demonstration's start state (the held-out ones and the training
ones, each listed), the coupled and the lesioned CDS are rolled out (kinematic plant, ``dt`` in ``substeps``); the
hand motors ``h_t + xi_h`` (``h_t`` each demo's own hand attractor, of the kind the checkpoint was trained with:
the pre-grasp aperture of the shipped model, :func:`vmtorch.models.cds_joint_training.load_joint_cds`) are set on
the simulated hand (pybullet, no physics) and the **grip aperture** is the distance between the tips of the thumb
and the index finger (the demonstrations: their recorded hand, opening and closing). The arm trajectory is the same
in both conditions (the arm is the hand's master). **Normalised time**, two time bases (``kinematic.time_base``
picks the one of the unsuffixed keys; both are always reported, keys ``*_palm_speed`` / ``*_arm_error``):

* ``palm_speed`` (default): movement onset .. offset where the palm's tangential speed crosses
  ``palm_speed_frac`` (5 %) of its peak (or the fixed ``palm_speed_abs_m_s``), the palm by the forward kinematics
  of the arm joints (:class:`PalmFK`, torso ``q_torso_deg``; :func:`movement_window`). This is the convention of the
  human reach-to-grasp kinematics the thesis compares with (Rand et al. 2000 and Jeannerod's tradition: a wrist
  marker, movement onset/offset by a wrist-speed threshold, MGA time in % of that movement time); it is the
  default for that reason (the exact threshold of Rand et al. 2000 is not in the sources available here).
* ``arm_error``: ``t / T`` with ``T`` the time at which ``|xi_a|`` (the joint-space arm error) falls below
  ``transport_frac`` of its start (the definition before 2026-12-13; on a DS that converges exponentially its slow
  tail and t = 0 before the arm starts both stretch the window).

The aperture is normalised per trial to 0 (start posture) .. 100 % (maximum grip aperture in the movement), as
thesis Fig. 4.4. ``mga_time_*`` are the medians over trials of the normalised time at which the aperture FIRST
comes within ``mga_threshold`` (5 %) of its maximum opening over the movement; ``mga_time_argmax_*`` those of the
maximum itself (the human studies' definition, and the one here before 2026-12-13: ill-posed for a DS that
converges exponentially to an open attractor, whose aperture creeps up to the end of the window).
``mga_shift_fraction = mga_time_coupled - mga_time_lesioned`` (in units of the movement time: Rand et al.
report ~0.2 earlier in cerebellar patients), ``mga_shift_fraction_argmax`` the same for the argmax times;
``mga_shift_relative`` divides the shift by the coupled time. ``mga_time_desired*``: the same for the aperture of
the arm-hand coupling's desired hand state in the coupled rollout (what the coupled hand DS tracks), ``mga_time_demo*``
for the demonstrations themselves (their own palm speed / arm error).

**Grasps** (``grasp`` section, optional): closed-loop reach-and-grasp trials on pybullet with the joint-space
controller (:mod:`vmtorch.control.joint_controller`), coupled and lesioned on the same targets:
``success_rate_coupled``, ``success_rate_lesioned``; and their grip timing over the CDS phase of each trial (start ..
the grasp declaration, :func:`closed_loop_profiles`) in both time bases, from the measured palm: ``closed_loop_*``
on the aperture of the commanded hand posture, ``closed_loop_measured_*`` on the measured fingertips.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from omegaconf import DictConfig

__all__ = ["GripAperture", "PalmFK", "TIME_BASES", "closed_loop_profiles", "closed_loop_statistics", "grip_profiles",
           "mga_statistics", "movement_window", "run_lesion"]


class GripAperture:
    """Thumb-index tip distance [m] of 9 hand motor postures on the simulated iCub hand (kinematic resets)."""

    def __init__(self, robot=None):
        if robot is None:
            from vmtorch.sim.robot import ICub

            robot = ICub()
            self._own = True
        else:
            self._own = False
        self.robot = robot

    def __call__(self, q_hand: np.ndarray) -> np.ndarray:
        """q_hand (T, 9) motor angles -> (T,) apertures."""
        from vmtorch.control.joint_controller import thumb_index_aperture
        from vmtorch.sim import joints as J

        lo, hi = J.limits("hand")
        out = np.empty(len(q_hand))
        for i, q in enumerate(np.asarray(q_hand, float)):
            self.robot.reset_joints("hand", np.clip(q, lo, hi))
            out[i] = thumb_index_aperture(self.robot)
        return out

    def close(self) -> None:
        if self._own:
            self.robot.close()


TIME_BASES = ("palm_speed", "arm_error")


def movement_window(t: np.ndarray, P: np.ndarray, frac: float = 0.05, abs_m_s: float | None = None
                    ) -> dict[str, Any]:
    """Movement onset and offset of a palm (wrist) path by its tangential speed, as kinematics studies of reaching
    and grasping define them (a Cartesian marker's speed against a threshold): the speed ``|dP/dt|`` between samples
    (at the interval midpoints), its peak, the threshold ``frac`` x peak (or ``abs_m_s`` m/s when given); onset =
    the first time the speed reaches the threshold, offset = the last time it falls below it (from then on the palm
    stays slower: the end of the whole movement, corrective sub-movements included; for a single bell-shaped profile
    the first crossing after the peak); both linearly interpolated between samples. A speed still above the
    threshold at the end gives the end as offset and ``offset_found`` False; one above it at the first sample gives
    ``t[0]`` as onset (``onset_found`` False: moving from the start).

    Returns ``{"onset_s", "offset_s", "peak_s", "peak_m_s", "threshold_m_s", "onset_found", "offset_found",
    "t_speed", "speed"}``. Raises ValueError for a path that does not move above the threshold."""
    t, P = np.asarray(t, float), np.asarray(P, float)
    if P.ndim != 2 or len(P) != len(t) or len(t) < 3:
        raise ValueError(f"movement_window needs a (T, d) path with T >= 3 matching t, got {P.shape} and {t.shape}")
    if abs_m_s is None and not 0.0 < frac < 1.0:
        raise ValueError(f"palm_speed_frac must be in (0, 1), got {frac}")
    v = np.linalg.norm(np.diff(P, axis=0), axis=1) / np.diff(t)
    tv = 0.5 * (t[1:] + t[:-1])
    i = int(np.argmax(v))
    peak = float(v[i])
    thr = float(abs_m_s) if abs_m_s is not None else frac * peak
    if not 0.0 < thr < peak:
        raise ValueError(f"speed threshold {thr:.4g} m/s must be in (0, peak {peak:.4g} m/s): the path does not move "
                         "above the threshold")

    def cross(j0: int, j1: int) -> float:  # the threshold crossing between speed samples j0 and j1 (linear)
        return float(tv[j0] + (thr - v[j0]) * (tv[j1] - tv[j0]) / (v[j1] - v[j0]))

    above = np.flatnonzero(v >= thr)
    first, last = int(above[0]), int(above[-1])
    on = cross(first - 1, first) if first > 0 else float(t[0])
    off = cross(last, last + 1) if last < len(v) - 1 else float(t[-1])
    return {"onset_s": on, "offset_s": off, "peak_s": float(tv[i]), "peak_m_s": peak, "threshold_m_s": thr,
            "onset_found": first > 0, "offset_found": last < len(v) - 1, "t_speed": tv, "speed": v}


def _windows(t: np.ndarray, arm_err: np.ndarray, palm: np.ndarray, transport_frac: float, palm_speed_frac: float,
             palm_speed_abs_m_s: float | None) -> dict[str, tuple[float, float]]:
    """The movement window ``(t0, T)`` of both time bases: ``arm_error`` (0 .. the time ``|xi_a|`` falls below
    ``transport_frac`` of its start, the end if never) and ``palm_speed`` (:func:`movement_window`)."""
    below = np.flatnonzero(arm_err <= transport_frac * arm_err[0])
    T = float(t[below[0]]) if len(below) else float(t[-1])
    w = movement_window(t, palm, palm_speed_frac, palm_speed_abs_m_s)
    return {"arm_error": (float(t[0]), T), "palm_speed": (w["onset_s"], w["offset_s"]), "_speed": w}


class PalmFK:
    """Palm positions of arm joint paths by the iCub forward kinematics (:class:`vmtorch.sim.kinematics.
    ICubKinematics`, pytorch-kinematics; the fixed torso ``q_torso_deg``, the demonstrations')."""

    def __init__(self, q_torso_deg: Sequence[float] = (15.0, 0.0, 0.0)):
        from vmtorch.sim.kinematics import ICubKinematics

        self.kin = ICubKinematics(dtype=torch.float64)
        self.q_torso = torch.as_tensor(np.radians(np.asarray(q_torso_deg, float)), dtype=torch.float64)
        if self.q_torso.shape != (3,):
            raise ValueError(f"q_torso_deg must give the 3 torso joints, got {list(q_torso_deg)}")

    def __call__(self, q_arm: np.ndarray) -> np.ndarray:
        q = torch.as_tensor(np.asarray(q_arm, float), dtype=torch.float64)
        with torch.no_grad():
            return self.kin.palm(self.q_torso.expand(q.shape[0], 3), q)[:, :3, 3].numpy()


def grip_profiles(model, demos: Sequence, q_grasp: np.ndarray | None, aperture: GripAperture, dt: float = 0.04,
                  substeps: int = 4, duration_s: float = 3.0, transport_frac: float = 0.05,
                  mga_threshold: float = 0.05, time_base: str = "palm_speed", palm_speed_frac: float = 0.05,
                  palm_speed_abs_m_s: float | None = None, palm_fk: "PalmFK | None" = None) -> list[dict]:
    """Coupled vs lesioned kinematic rollouts from the demos' start states (module docstring): per demo the time
    (s), the arm state norm, the palm path (forward kinematics), the aperture (m) and, for each time base
    (:data:`TIME_BASES`), the normalised time, the 0-100 % aperture and the MGA times of both conditions and of the
    demonstration (keys suffixed ``_<base>``; ``time_base``'s also without the suffix).

    ``q_grasp``: the hand attractor the model's ``xi_h`` is relative to; None: each demo's own ``extra["h_t"]``
    (:func:`vmtorch.models.cds_joint_training.joint_space_demos`). The demonstration's aperture is measured on its
    recorded hand motors (``extra["q_hand"]``, opening AND closing) when present, its palm by the same forward
    kinematics from its recorded arm joints (``extra["q_arm"]``)."""
    if not 0.0 <= mga_threshold < 1.0:
        raise ValueError(f"mga_threshold must be in [0, 1), got {mga_threshold}")
    if time_base not in TIME_BASES:
        raise ValueError(f"kinematic.time_base must be one of {TIME_BASES}, got {time_base!r}")
    fk = palm_fk or PalmFK()
    lesioned = model.with_lesion("arm_hand")
    fz = {"coupled": model.frozen(), "lesioned": lesioned.frozen()}
    h = dt / max(1, int(substeps))
    n = int(np.ceil(duration_s / h))
    x0 = [torch.as_tensor(np.stack([getattr(d, k)[0] for d in demos]), dtype=model.dtype)
          for k in ("xi_e", "xi_a", "xi_h")]
    rolls = {c: f.rollout(*x0, h, n) for c, f in fz.items()}
    t = np.arange(n + 1) * h
    rows = []
    for i in range(len(demos)):
        d = demos[i]
        a = rolls["coupled"].xi_a[i].norm(dim=1).numpy()  # the arm is the same in both conditions
        palm = fk(np.asarray(d.extra["x_t"], float) + rolls["coupled"].xi_a[i].numpy())
        win = _windows(t, a, palm, transport_frac, palm_speed_frac, palm_speed_abs_m_s)
        row: dict[str, Any] = {"t": t, "arm": a, "palm": palm, "t_speed": win["_speed"]["t_speed"],
                               "palm_speed": win["_speed"]["speed"], "transport_s": win["arm_error"][1],
                               "onset_s": win["palm_speed"][0], "offset_s": win["palm_speed"][1],
                               "offset_found": win["_speed"]["offset_found"],
                               "palm_peak_speed_m_s": win["_speed"]["peak_m_s"]}
        h_t = np.asarray(d.extra["h_t"] if q_grasp is None else q_grasp, float)
        aps = {c: aperture(h_t + r.xi_h[i].numpy()) for c, r in rolls.items()}
        # the arm-hand coupling's DESIRED hand of the coupled model (what the hand DS tracks, one step ahead of it)
        xd = rolls["coupled"].xi_h_des[i].numpy()
        aps["desired"] = aperture(h_t + np.concatenate([xd[:1], xd]))
        # the demonstration itself, measured the same way (reference for the coupled model)
        ad = np.linalg.norm(d.xi_a, axis=1)
        palm_d = fk(d.extra["q_arm"]) if "q_arm" in d.extra else fk(d.extra["x_t"] + d.xi_a)
        win_d = _windows(d.t, ad, palm_d, transport_frac, palm_speed_frac, palm_speed_abs_m_s)
        q_demo = d.extra["q_hand"] if "q_hand" in d.extra else h_t + d.xi_h
        ap_d = aperture(q_demo)
        row.update({"t_demo": d.t, "palm_demo": palm_d, "t_speed_demo": win_d["_speed"]["t_speed"],
                    "palm_speed_demo": win_d["_speed"]["speed"], "onset_s_demo": win_d["palm_speed"][0],
                    "offset_s_demo": win_d["palm_speed"][1], "transport_s_demo": win_d["arm_error"][1]})
        for base in TIME_BASES:
            t0, T = win[base]
            row[f"t_norm_{base}"] = (t - t0) / (T - t0)
            for c, ap in aps.items():
                row.update(_aperture_stats(f"{c}_{base}", ap, t, T, mga_threshold, t0=t0))
            t0d, Td = win_d[base]
            row[f"t_norm_demo_{base}"] = (d.t - t0d) / (Td - t0d)
            row.update(_aperture_stats(f"demo_{base}", ap_d, d.t, Td, mga_threshold, t0=t0d))
        _alias(row, time_base)
        rows.append(row)
    return rows


def _alias(row: dict, base: str) -> None:
    """The keys of one time base also without their ``_<base>`` suffix (the default's: ``mga_time_coupled``, ...)."""
    sfx = f"_{base}"
    for k in [k for k in row if k.endswith(sfx)]:
        row[k[: -len(sfx)]] = row[k]
    row["time_base"] = base


def _aperture_stats(c: str, ap: np.ndarray, t: np.ndarray, T: float, mga_threshold: float = 0.05,
                    min_opening_m: float = 1e-3, t0: float = 0.0) -> dict:
    """Aperture (m), its 0-100 % normalisation over the movement and the normalised MGA time of one condition.

    The movement is ``t0 <= t <= T`` (onset .. offset of the time base), the normalised time ``(t - t0) / (T -
    t0)``; 0 % is the aperture at ``t[0]`` (the starting hand posture, thesis Fig. 4.4), 100 % the maximum over the
    movement. Two MGA times (module docstring): ``mga_time_*`` the FIRST time in the movement the aperture is
    within ``mga_threshold`` of its maximum opening (``ap >= ap0 + (1 - thr) (max - ap0)``; a DS that converges
    exponentially to an open attractor creeps up for ever, so its argmax is the end of the window, not the end of
    the opening), and ``mga_time_argmax_*`` the time of the maximum itself (the definition of the human studies, and
    the one here before 2026-12-13; the same as the threshold one for ``mga_threshold=0``). A hand that never opens
    more than ``min_opening_m`` beyond its start has its maximum at the onset (MGA times 0, ``opened_*`` False) and a
    profile in % of its start aperture minus 100 (it only closes)."""
    if not T > t0:
        raise ValueError(f"movement window must have offset > onset, got {t0} .. {T}")
    m = (t >= t0) & (t <= T)  # the grip closes on the object at the end of the transport; Rand et al. normalise the reach
    if not m.any():
        raise ValueError(f"no sample in the movement window {t0} .. {T}")
    tm = (t[m] - t0) / (T - t0)
    i = int(np.argmax(ap[m]))
    opening = float(ap[m].max() - ap[0])
    opened = opening > min_opening_m
    pct = 100.0 * (ap - ap[0]) / opening if opened else 100.0 * ap / max(ap[0], 1e-9) - 100.0
    j = int(np.argmax(ap[m] >= ap[0] + (1.0 - mga_threshold) * opening)) if opened else 0
    return {f"aperture_{c}": ap, f"aperture_pct_{c}": pct, f"mga_time_{c}": float(tm[j]) if opened else 0.0,
            f"mga_time_argmax_{c}": float(tm[i]) if opened else 0.0,
            f"opened_{c}": bool(opened), f"max_opening_m_{c}": max(opening, 0.0)}


def mga_statistics(rows: Sequence[dict], base: str | None = None) -> dict[str, float]:
    """Medians of the normalised MGA times over trials and the shift (module docstring); ``base``: those of one
    time base (row keys and returned keys suffixed ``_<base>``), None: the rows' unsuffixed (default) ones."""
    x = f"_{base}" if base else ""
    c = np.array([r[f"mga_time_coupled{x}"] for r in rows])
    lz = np.array([r[f"mga_time_lesioned{x}"] for r in rows])
    mc, ml = float(np.median(c)), float(np.median(lz))
    out = {"mga_time_coupled": mc, "mga_time_lesioned": ml, "mga_shift_fraction": mc - ml,
           "mga_shift_relative": (mc - ml) / mc if mc > 0 else 0.0,
           "mga_earlier_in_lesioned_rate": float(np.mean(lz < c))}
    if f"mga_time_argmax_coupled{x}" in rows[0]:
        ca = np.array([r[f"mga_time_argmax_coupled{x}"] for r in rows])
        la = np.array([r[f"mga_time_argmax_lesioned{x}"] for r in rows])
        out.update({"mga_time_argmax_coupled": float(np.median(ca)), "mga_time_argmax_lesioned": float(np.median(la)),
                    "mga_shift_fraction_argmax": float(np.median(ca) - np.median(la)),
                    "mga_earlier_in_lesioned_argmax_rate": float(np.mean(la < ca))})
    for k in ("coupled", "lesioned", "demo"):
        if f"opened_{k}{x}" in rows[0]:
            out[f"opening_rate_{k}"] = float(np.mean([r[f"opened_{k}{x}"] for r in rows]))
            out[f"max_opening_m_{k}_median"] = float(np.median([r[f"max_opening_m_{k}{x}"] for r in rows]))
    if f"mga_time_desired{x}" in rows[0]:
        out["mga_time_desired"] = float(np.median([r[f"mga_time_desired{x}"] for r in rows]))
        out["mga_time_argmax_desired"] = float(np.median([r[f"mga_time_argmax_desired{x}"] for r in rows]))
    if f"mga_time_demo{x}" in rows[0]:
        out["mga_time_demo"] = float(np.median([r[f"mga_time_demo{x}"] for r in rows]))
        if f"mga_time_argmax_demo{x}" in rows[0]:
            out["mga_time_argmax_demo"] = float(np.median([r[f"mga_time_argmax_demo{x}"] for r in rows]))
    out = {f"{k}{x}": v for k, v in out.items()}
    out["n_profiles"] = len(rows)
    return out


def closed_loop_profiles(trials: Sequence[dict], transport_frac: float = 0.05, mga_threshold: float = 0.05,
                         time_base: str = "palm_speed", palm_speed_frac: float = 0.05,
                         palm_speed_abs_m_s: float | None = None, aperture_key: str = "grip_aperture_m"
                         ) -> list[dict]:
    """The grip timing of closed-loop trials on pybullet (:func:`vmtorch.experiments.joint_eval.lesion_grasp_trials`
    with logs): per trial whose reach ended in the grasp reflex (outcome ``success`` or ``dropped``), the aperture
    of log ``aperture_key`` (``grip_aperture_m``: MEASURED thumb-index tips of the simulated fingers, contacts and
    finger dynamics included; ``run_lesion`` adds ``grip_aperture_cmd_m``: the aperture of the commanded hand
    posture ``q_hand_cmd``), the measured palm (log ``palm``) and the joint-space arm error (log ``xi_a_q``), over
    the CDS phase of the trial (cycle 0 .. the cycle the grasp was declared; the scripted grasp reflex after it
    opens the hand to the same fixed posture in both conditions and is not logged), analysed as
    :func:`grip_profiles` does (both time bases). Trials without the log keys raise ValueError."""
    rows = []
    for tr in trials:
        if tr.get("outcome") not in ("success", "dropped"):
            continue
        L = tr.get("log")
        if not L or aperture_key not in L:
            raise ValueError(f"closed-loop trials need their logs with {aperture_key} (JointCDSController)")
        t = np.asarray(L["t"], float)
        if len(t) < 4:
            continue
        arm = np.linalg.norm(np.asarray(L["xi_a_q"], float), axis=1)
        palm = np.asarray(L["palm"], float)
        ap = np.asarray(L[aperture_key], float)
        try:
            win = _windows(t, arm, palm, transport_frac, palm_speed_frac, palm_speed_abs_m_s)
        except ValueError:
            continue  # the palm never moved above the speed threshold (e.g. grasped at once)
        row: dict[str, Any] = {"trial": int(tr["trial"]), "t": t, "aperture": ap, "palm": palm,
                               "t_speed": win["_speed"]["t_speed"], "palm_speed": win["_speed"]["speed"],
                               "onset_s": win["palm_speed"][0], "offset_s": win["palm_speed"][1],
                               "offset_found": win["_speed"]["offset_found"], "transport_s": win["arm_error"][1],
                               "grasp_s": float(t[-1])}
        for base in TIME_BASES:
            t0, T = win[base]
            row[f"t_norm_{base}"] = (t - t0) / (T - t0)
            row.update(_aperture_stats(base, ap, t, T, mga_threshold, t0=t0))
        rows.append(row)
    return rows


def closed_loop_statistics(coupled: Sequence[dict], lesioned: Sequence[dict], prefix: str = "closed_loop"
                           ) -> dict[str, float]:
    """``<prefix>_*`` keys: medians of the closed-loop MGA times per condition and time base, their difference
    (``closed_loop_mga_shift_fraction_<base>``) and the paired rate of trials (same scenario) where the lesioned
    MGA comes earlier; the number of trials analysed and how often the palm-speed offset was found."""
    out: dict[str, float] = {"n_coupled": len(coupled), "n_lesioned": len(lesioned)}
    if not coupled or not lesioned:
        return {f"{prefix}_{k}": v for k, v in out.items()}
    for base in TIME_BASES:
        for kind in ("mga_time", "mga_time_argmax"):
            mc = float(np.median([r[f"{kind}_{base}"] for r in coupled]))
            ml = float(np.median([r[f"{kind}_{base}"] for r in lesioned]))
            tag = "" if kind == "mga_time" else "_argmax"
            out[f"mga_time{tag}_coupled_{base}"] = mc
            out[f"mga_time{tag}_lesioned_{base}"] = ml
            out[f"mga_shift_fraction{tag}_{base}"] = mc - ml
            lz = {r["trial"]: r[f"{kind}_{base}"] for r in lesioned}
            pairs = [(r[f"{kind}_{base}"], lz[r["trial"]]) for r in coupled if r["trial"] in lz]
            if pairs:
                out[f"mga_earlier_in_lesioned{tag}_rate_{base}"] = float(np.mean([b < a for a, b in pairs]))
    for c, rows in (("coupled", coupled), ("lesioned", lesioned)):
        out[f"palm_offset_found_rate_{c}"] = float(np.mean([r["offset_found"] for r in rows]))
        out[f"max_opening_m_{c}_median"] = float(np.median([r["max_opening_m_palm_speed"] for r in rows]))
        out[f"grasp_s_{c}_median"] = float(np.median([r["grasp_s"] for r in rows]))
    return {f"{prefix}_{k}": v for k, v in out.items()}


def _plot(path: Path, rows: Sequence[dict], stats: dict) -> None:
    """Thesis Fig. 4.4 in both time bases (median 0-100 % grip profiles of the demonstrations, the coupled and the
    lesioned model, thin lines per start state, dashed the median MGA times) and the palm speed profiles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.linspace(0.0, 1.0, 101)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.4))
    labels = {"palm_speed": f"palm speed {100 * stats.get('palm_speed_frac', 0.05):.0f} % of peak (onset .. offset)",
              "arm_error": f"|xi_a| below {100 * stats.get('transport_frac', 0.05):.0f} % of its start"}
    thr = 100 * stats.get("mga_threshold", 0.0)
    for ax, base in zip(axes[:2], ("palm_speed", "arm_error")):
        for c, col, lab, ls in (("demo", "0.5", "demonstrations", "-"), ("coupled", "C0", "coupled arm-hand", "-"),
                                ("desired", "C0", "coupled: the coupling's desired hand", ":"),
                                ("lesioned", "C3", "lesioned (no arm-hand coupling)", "-")):
            tn = f"t_norm_demo_{base}" if c == "demo" else f"t_norm_{base}"
            prof = np.stack([np.interp(grid, r[tn], r[f"aperture_pct_{c}_{base}"]) for r in rows])
            if ls == "-":
                for p_ in prof:
                    ax.plot(100 * grid, p_, color=col, lw=0.5, alpha=0.25)
            ax.plot(100 * grid, np.median(prof, 0), color=col, lw=2.5 if ls == "-" else 1.8, ls=ls, label=lab)
            if ls == "-":
                ax.axvline(100 * np.median([r[f"mga_time_{c}_{base}"] for r in rows]), color=col, ls="--", lw=1)
        ax.set_xlabel(f"normalised time [% of the movement]\n(time base: {labels[base]})", fontsize=8)
        ax.set_ylabel("grip aperture [% of maximum opening]")
        ax.set_ylim(-60, 110)
        ax.legend(fontsize=7, loc="lower right")
        ax.set_title(f"{base}{' (default)' if base == stats.get('time_base') else ''}: MGA (first within {thr:.0f} %) "
                     f"{100 * stats[f'mga_time_coupled_{base}']:.0f} % coupled vs "
                     f"{100 * stats[f'mga_time_lesioned_{base}']:.0f} % lesioned", fontsize=8)
    ax = axes[2]
    for c, col, ts, vs, on, off in (("model (both conditions)", "C0", "t_speed", "palm_speed", "onset_s", "offset_s"),
                                    ("demonstrations", "0.5", "t_speed_demo", "palm_speed_demo", "onset_s_demo",
                                     "offset_s_demo")):
        for j, r in enumerate(rows):
            ax.plot(r[ts], r[vs], color=col, lw=0.8, alpha=0.5, label=c if j == 0 else None)
            ax.plot([r[on], r[off]], [0, 0], "|", color=col, ms=8)
    ax.set_xlabel("t [s] (ticks: palm-speed onset / offset)")
    ax.set_ylabel("palm speed [m/s] (forward kinematics)")
    ax.legend(fontsize=7)
    fig.suptitle("virtual lesion of the arm-hand coupling (thesis Fig. 4.4; Rand et al. 2000: MGA ~20 % earlier "
                 "in cerebellar patients)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_closed_loop(path: Path, cl: dict, stats: dict) -> None:
    """Closed-loop grip profiles (pybullet) per time base, coupled vs lesioned: the commanded hand posture's
    aperture (top) and the measured fingertips' (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.linspace(0.0, 1.0, 101)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    for row_axes, (kind, prefix, what) in zip(axes, (("commanded", "closed_loop", "commanded hand posture"),
                                                     ("measured", "closed_loop_measured", "measured fingertips"))):
        for ax, base in zip(row_axes, TIME_BASES):
            for c, col in (("coupled", "C0"), ("lesioned", "C3")):
                rows = cl.get((kind, c)) or []
                if not rows:
                    continue
                prof = np.stack([np.interp(grid, r[f"t_norm_{base}"], r[f"aperture_pct_{base}"]) for r in rows])
                for p_ in prof:
                    ax.plot(100 * grid, p_, color=col, lw=0.5, alpha=0.3)
                ax.plot(100 * grid, np.median(prof, 0), color=col, lw=2.5, label=f"{c} ({len(rows)} trials)")
                key = f"{prefix}_mga_time_{c}_{base}"
                if key in stats:
                    ax.axvline(100 * stats[key], color=col, ls="--", lw=1)
            ax.set_ylim(-110, 110)
            ax.set_xlabel(f"normalised time [% of the movement], time base {base}", fontsize=8)
            ax.set_ylabel(f"aperture of the {what}\n[% of max. opening]", fontsize=8)
            ax.legend(fontsize=7)
    fig.suptitle("closed loop on pybullet (joint-space controller, reach_joint scenarios): grip aperture until the "
                 "grasp reflex; dashed: median threshold MGA", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_lesion(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Entry point of ``scripts/lesion.py`` (``configs/lesion.yaml``); module docstring."""
    from hydra.utils import to_absolute_path

    from vmtorch.data.demos import ensure_default_demos, load_demos
    from vmtorch.models.cds_joint_training import joint_space_demos, load_joint_cds
    from vmtorch.utils.runs import run_output_dir

    jc = load_joint_cds(to_absolute_path(str(cfg.ckpt)))
    model, hand_attractor = jc.model, jc.hand_attractor
    # the demos' states relative to the same kind of hand attractor as the model's (each demo its own h_t)
    demos = joint_space_demos(load_demos(ensure_default_demos(to_absolute_path(str(cfg.demos)))),
                              hand_attractor=hand_attractor)
    k = cfg.kinematic
    base = str(k.get("time_base", "arm_error"))
    opts = {"transport_frac": float(k.transport_frac), "mga_threshold": float(k.get("mga_threshold", 0.05)),
            "palm_speed_frac": float(k.get("palm_speed_frac", 0.05)),
            "palm_speed_abs_m_s": None if k.get("palm_speed_abs_m_s") is None else float(k.palm_speed_abs_m_s)}
    ap = GripAperture()
    try:
        rows = grip_profiles(model, demos, None, ap, dt=float(k.dt), substeps=int(k.substeps),
                             duration_s=float(k.duration_s), time_base=base,
                             palm_fk=PalmFK(list(k.get("q_torso_deg", (15.0, 0.0, 0.0)))), **opts)
    finally:
        ap.close()
    metrics: dict[str, Any] = dict(mga_statistics(rows))
    for b in TIME_BASES:
        metrics.update(mga_statistics(rows, b))
    metrics.update({"time_base": base, **{k_: v for k_, v in opts.items() if v is not None},
                    "transport_s_median": float(np.median([r["transport_s"] for r in rows])),
                    "movement_onset_s_median": float(np.median([r["onset_s"] for r in rows])),
                    "movement_offset_s_median": float(np.median([r["offset_s"] for r in rows])),
                    "palm_offset_found_rate": float(np.mean([r["offset_found"] for r in rows])),
                    "demo_transport_s_median": float(np.median([r["transport_s_demo"] for r in rows])),
                    "demo_movement_onset_s_median": float(np.median([r["onset_s_demo"] for r in rows])),
                    "demo_movement_offset_s_median": float(np.median([r["offset_s_demo"] for r in rows]))})
    n_val = int(cfg.n_val)
    if n_val > 0:
        for b in (None, *TIME_BASES):
            for key, v in mga_statistics(rows[-n_val:], b).items():
                metrics[f"heldout_{key}"] = v
    out = run_output_dir(cfg, "lesion")
    out.mkdir(parents=True, exist_ok=True)
    if cfg.get("plot", True):
        _plot(out / "grip_aperture.png", rows, metrics)
    objects: dict[str, Any] = {"rows": rows, "out_dir": out}
    g = cfg.get("grasp")
    if g is not None and int(g.n_trials) > 0:
        from vmtorch.experiments.joint_eval import lesion_grasp_trials

        res = lesion_grasp_trials(cfg, model)
        metrics.update(res["metrics"])
        ap = GripAperture()
        try:  # the aperture of the commanded hand posture, cycle by cycle
            for c in ("coupled", "lesioned"):
                for tr in res["trials"][c]:
                    if tr.get("log") and len(tr["log"].get("q_hand_cmd", [])):
                        tr["log"]["grip_aperture_cmd_m"] = ap(tr["log"]["q_hand_cmd"])
        finally:
            ap.close()
        for c in ("coupled", "lesioned"):  # how far the simulated fingers are from their commands (finger dynamics)
            d = [np.sqrt(np.mean((tr["log"]["grip_aperture_m"] - tr["log"]["grip_aperture_cmd_m"]) ** 2))
                 for tr in res["trials"][c] if tr.get("log") and "grip_aperture_cmd_m" in tr["log"]]
            if d:
                metrics[f"closed_loop_measured_minus_commanded_rms_m_{c}_median"] = float(np.median(d))
        cl = {}
        for kind, key, prefix in (("commanded", "grip_aperture_cmd_m", "closed_loop"),
                                  ("measured", "grip_aperture_m", "closed_loop_measured")):
            for c in ("coupled", "lesioned"):
                cl[(kind, c)] = closed_loop_profiles(res["trials"][c], time_base=base, aperture_key=key, **opts)
            metrics.update(closed_loop_statistics(cl[(kind, "coupled")], cl[(kind, "lesioned")], prefix))
        if cfg.get("plot", True):
            _plot_closed_loop(out / "closed_loop_grip_aperture.png", cl, metrics)
        for c in ("coupled", "lesioned"):  # the logs are large: keep the summaries
            for tr in res["trials"][c]:
                tr.pop("log", None)
        objects["grasp"], objects["closed_loop"] = res, cl
    print(f"[lesion] time base {base}: MGA {metrics['mga_time_coupled']:.2f} (coupled) vs "
          f"{metrics['mga_time_lesioned']:.2f} (lesioned) of the movement; shift {metrics['mga_shift_fraction']:+.2f}"
          + "".join(f"; {b}: {metrics[f'mga_time_coupled_{b}']:.2f} vs {metrics[f'mga_time_lesioned_{b}']:.2f}"
                    for b in TIME_BASES))
    return metrics, objects
