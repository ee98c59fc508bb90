"""Attended vision in the closed loop (thesis 5.3.2): the CDS controller reaching with its target estimate from the
:class:`~vmtorch.vision.attention_tracker.AttentionTracker` instead of full-image colour segmentation.

``python scripts/evaluate.py suite=attention_loop``

Same scenes as ``suite=attention`` (textured red glass, green obstacle, same-colour distractors outside the reachable
space), but here **the controller sees the distractors**. Per trial and scenario two controllers run from the same
start: the unchanged :class:`vmtorch.control.CDSController` (segmentation of the whole image, biggest blob) and
:class:`AttendedController`, a subclass that only replaces ``perceive``: the tracker's target pixels in both images
(histogram windows: peripersonal attention for the first detection, then the landscape of the palm path that the
CDS predicts from the current state, ``FrozenCDS.rollout``), refined by the colour centroid near the cluster of
positive windows, triangulated; before the first estimate the first left/right pair whose point the arm can reach,
then the pair nearest to the last estimate. The target estimate then goes through the
controller's usual smoothing. Metrics: ``success_rate_<full|attended>``, ``target_error_m_median_<...>`` (distance of
the estimate at the end of the approach from the true glass), ``vision_ms_median_attended`` (tracker pass, both
cameras), ``motor_rate_attended`` (cycles with motor plans attention).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from vmtorch.utils.config import to_container

__all__ = ["evaluate_attention_loop", "make_attended_controller_class"]

SIDES = ("left", "right")



def make_attended_controller_class():
    """:class:`AttendedController` (defined lazily: the controller module imports the simulator)."""
    from vmtorch.control import CDSController

    class AttendedController(CDSController):
        """CDSController whose ``perceive`` uses an :class:`AttentionTracker` (module docstring).

        Extra args: tracker; plan {dt, n_steps, n_points} of the mentally simulated palm path; refine_px: the
        estimate of a cluster of positive windows is refined by the target colour's centroid within this distance
        (None: the windows' mean); refine_iters: that many times, each crop centred on the last centroid (a mean
        shift: one crop around a cluster centre off the glass' middle cuts the glass and biases the centroid
        towards the centre). The occlusion gate of the base class applies to the refined areas."""

        def __init__(self, *a, tracker=None, plan: dict | None = None, refine_px: float | None = 45.0,
                     hand_point: str = "grasp", bootstrap_looks: int = 1, refine_iters: int = 1,
                     refine_component: bool = False, **kw):  # fmt: skip
            super().__init__(*a, **kw)
            if int(refine_iters) < 1:
                raise ValueError(f"refine_iters must be >= 1, got {refine_iters}")
            self.refine_iters = int(refine_iters)
            self.refine_component = bool(refine_component)
            if tracker is None:
                raise ValueError("AttendedController needs an AttentionTracker (tracker=...)")
            if hand_point not in ("grasp", "palm"):
                raise ValueError(f"hand_point must be 'grasp' or 'palm', got {hand_point!r}")
            if int(bootstrap_looks) < 1:
                raise ValueError(f"bootstrap_looks must be >= 1, got {bootstrap_looks}")
            self.tracker, self.plan = tracker, dict(plan or {"dt": 0.01, "n_steps": 200, "n_points": 50})
            self.refine_px = None if refine_px is None else float(refine_px)
            self.hand_point, self.bootstrap_looks = hand_point, int(bootstrap_looks)
            self.reset_attention()

        def refine(self, img: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, float]:
            """Centroid and area of the target colour's pixels within ``refine_px`` of a cluster centre (the colour
            classification of the controller's segmentation, on that crop only), ``refine_iters`` times from the
            last centroid (stops when it moves < 0.5 px); the centre itself if too few."""
            if self.refine_px is None:
                return uv, float("nan")
            c, area = self._refine_once(img, uv)
            for _ in range(self.refine_iters - 1):
                if area == 0.0:
                    break  # too few pixels of the colour: the cluster centre itself
                c_new, a_new = self._refine_once(img, c)
                if a_new == 0.0:
                    break
                moved = float(np.linalg.norm(c_new - c))
                c, area = c_new, a_new
                if moved < 0.5:
                    break
            return c, area

        def _refine_once(self, img: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, float]:
            import cv2

            H, W = img.shape[:2]
            r = self.refine_px
            u0, v0 = max(0, int(uv[0] - r)), max(0, int(uv[1] - r))
            u1, v1 = min(W, int(uv[0] + r) + 1), min(H, int(uv[1] + r) + 1)
            hsv = cv2.cvtColor(np.ascontiguousarray(img[v0:v1, u0:u1]), cv2.COLOR_RGB2HSV)
            m = np.zeros(hsv.shape[:2], bool)
            for lo, hi in self.spec.hsv_ranges:
                m |= cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8)) > 0
            if m.sum() < 4:
                return uv, 0.0
            if self.refine_component:  # only the connected blob nearest the centre (not an adjacent distractor)
                n, lab, _, cen = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
                if n > 2:
                    d = np.linalg.norm(cen[1:] - (np.asarray(uv, float) - [u0, v0]), axis=1)
                    m = lab == 1 + int(np.argmin(d))
            vs, us = np.nonzero(m)
            return np.array([us.mean() + u0, vs.mean() + v0]), float(m.sum())

        def reset_attention(self) -> None:
            self.tracker.reset()
            self._est, self._yaw, self.modes, self.pass_ms = None, None, [], []

        def choose_yaw(self, c, *args, **kw):
            self._yaw = super().choose_yaw(c, *args, **kw)
            return self._yaw

        def planned_path(self) -> np.ndarray | None:
            """Palm positions (P, 3) of the CDS rollout from the current state (None before the first estimate)."""
            from vmtorch.data.demos import _rz, arm_state, grasp_frame
            from vmtorch.vision.attention_tracker import hand_plan

            if self._est is None or self._yaw is None:
                return None
            est, yaw, robot = self._est, self._yaw, self.robot
            q_head = robot.joints("head")
            intr = robot.intrinsics["right"]
            q_torso = robot.joints("torso")  # measured: the arm IK may lean the torso (ControllerConfig.torso_dofs)
            xi_e = self.gaze.pixels(est, q_torso, q_head)[0][0] - np.array([intr.cx, intr.cy])
            xi_a = arm_state(robot.palm_pose()[0], est, yaw)
            xi_h = robot.joints("hand") - self.q_grasp
            t = lambda x: torch.as_tensor(np.asarray(x, float)[None], dtype=self.model.dtype)  # noqa: E731
            p = self.plan
            roll = self.fz.rollout(t(xi_e), t(xi_a), t(xi_h), float(p["dt"]), int(p["n_steps"]))
            idx = np.linspace(0, int(p["n_steps"]), int(p["n_points"])).round().astype(int)
            g, _ = grasp_frame(est, yaw)
            palm = g + roll.xi_a[0, idx].numpy() @ _rz(yaw).T
            return palm if self.hand_point == "palm" else hand_plan(palm, yaw)

        def perceive(self):
            """One attended look per control cycle; before the first estimate (the robot has not moved yet) up to
            ``bootstrap_looks`` peripersonal looks, each with newly sampled windows."""
            n = self.bootstrap_looks if self._est is None else 1
            for _ in range(n):
                out = self._perceive_once()
                if out[0] is not None:
                    break
            return out

        def _perceive_once(self):
            from vmtorch.vision.stereo import DegenerateStereoError, triangulate

            imgs = np.stack([self.robot.render(s) for s in SIDES])
            q_proj = np.r_[self.robot.joints("torso"), self.robot.joints("head")]  # measured (the torso may lean)
            res = self.tracker.step(imgs, q_proj, self.planned_path())
            self.modes.append(res.kind)
            self.pass_ms.append(res.total_s * 1e3)
            cand = self.tracker.target_candidates(res)
            if not (cand[0] and cand[1]):
                return None, cand[1][0][0] if cand[1] else None
            # every left x right cluster pair, biggest first; before the first estimate the first pair whose point
            # the arm can reach (peripersonal bootstrap), then the pair closest to the last estimate
            pairs = sorted(((a, b) for a in cand[0] for b in cand[1]), key=lambda ab: -(ab[0][1] + ab[1][1]))
            pts = []
            for (ul, _), (ur, _) in pairs:
                (ul, al), (ur, ar) = self.refine(imgs[0], ul), self.refine(imgs[1], ur)
                try:
                    est = triangulate(ul, ur, self.robot.camera_pose("left"), self.robot.camera_pose("right"),
                                      self.robot.intrinsics["left"], self.robot.intrinsics["right"],
                                      min_ray_angle_rad=self.min_ray_angle)  # fmt: skip
                except DegenerateStereoError:
                    continue
                pts.append((np.asarray(est.point_root, float), ur, np.array([al, ar])))
            if not pts:
                return None, None
            if self._est is None:
                from vmtorch.control.cds_controller import CDSController as _Base

                pick = next((pu for pu in pts if _Base.choose_yaw(self, pu[0]) is not None), None)
                if pick is None:
                    return None, None
            else:
                pick = min(pts, key=lambda pu: float(np.linalg.norm(pu[0] - self._est)))
            # the controller's occlusion gate on the refined areas (the hand hides the glass near the grasp)
            if not self.occlusion.accept(pick[2], gate=self.refine_px is not None):
                return None, None
            self._est = pick[0]  # the plan of the next cycle starts from it
            return pick[0], pick[1]

    return AttendedController


def evaluate_attention_loop(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``attention_loop`` (module docstring)."""
    import cv2
    from tqdm.auto import tqdm

    from vmtorch.control import CDSController
    from vmtorch.experiments.attention_eval import build_detectors, get_frames
    from vmtorch.experiments.attention_record import setup_world, start_trial
    from vmtorch.models.attention import load_attention
    from vmtorch.models.projection import load_projection
    from vmtorch.vision.attention_tracker import AttentionPipeline, AttentionTracker

    s = to_container(cfg.suite)
    seed = int(cfg.seed)
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    frames = get_frames(s, seed, bool(s.get("progress", True)))  # for the detector templates (frame 0)
    hist, kp = build_detectors(frames, s["detectors"], int(s.get("template_frame", 0)))
    pipe = AttentionPipeline(load_attention(s["attention_ckpt"]), load_projection(s["projection_ckpt"]), hist, kp,
                             s["attention"], seed=seed)  # fmt: skip
    tracker = AttentionTracker(pipe, "histogram", "target", robust_px=s.get("robust_px"))
    res: dict[str, list] = {m: [] for m in ("full", "attended")}
    extra: dict[str, list] = {"vision_ms": [], "motor_rate": []}
    for i in tqdm(range(int(s["n_trials"])), desc="closed-loop trials", disable=not s.get("progress", True)):
        # fresh worlds per trial: state left by a trial (a lifted or dropped glass) must not reach the next one
        worlds = {
            "full": setup_world(s["record"], s["cds_ckpt"], CDSController, hide_distractors=False),
            "attended": setup_world(s["record"], s["cds_ckpt"], make_attended_controller_class(),
                                    hide_distractors=False, tracker=tracker, plan=s["record"]["plan"],
                                    refine_px=s.get("refine_px"), refine_iters=int(s.get("refine_iters", 1)),
                                    refine_component=bool(s.get("refine_component", False)),
                                    hand_point=str(dict(s.get("plans") or {}).get("hand_point", "grasp")),
                                    bootstrap_looks=int(s.get("bootstrap_looks", 1))),
        }  # fmt: skip
        try:
            for mode, w in worlds.items():
                start_trial(w, int(s.get("first_trial", 0)) + i, seed)
                if mode == "attended":
                    w.ctl.reset_attention()
                c0 = w.scene.object_position(w.ctl.cfg.target)  # the glass before the reach
                r = w.ctl.run_trial()
                est = np.asarray(r.log.get("target_est", np.full(3, np.nan)), float).reshape(-1, 3)[-1]
                err = float(np.linalg.norm(est - c0))  # last estimate (end of the approach, or the one rejected)
                res[mode].append({"outcome": r.outcome, "success": bool(r.success), "target_error_m": err})
                if mode == "attended":
                    extra["vision_ms"] += w.ctl.pass_ms
                    extra["motor_rate"].append(float(np.mean([m == "motor" for m in w.ctl.modes]))
                                               if w.ctl.modes else 0.0)  # fmt: skip
        finally:
            for w in worlds.values():
                w.close()
    m: dict[str, Any] = {"n_trials": int(s["n_trials"])}
    for mode, rows in res.items():
        m[f"success_rate_{mode}"] = float(np.mean([r["success"] for r in rows]))
        errs = [r["target_error_m"] for r in rows if np.isfinite(r["target_error_m"])]
        m[f"target_error_m_median_{mode}"] = float(np.median(errs)) if errs else None
        m[f"outcomes_{mode}"] = ",".join(r["outcome"] for r in rows)
    m["vision_ms_median_attended"] = float(np.median(extra["vision_ms"])) if extra["vision_ms"] else None
    m["motor_rate_attended"] = float(np.mean(extra["motor_rate"])) if extra["motor_rate"] else None
    return m, {"trials": res}
