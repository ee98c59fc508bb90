"""Closed-loop CDS eye-arm-hand controller on the simulated iCub (thesis Algorithm 1, 3.2.2-3.2.4).

Every control cycle (``dt`` = 40 ms, 25 Hz like the demonstrations):

1. **vision**: render both eye cameras, segment the target colour (``vmtorch.vision.segmentation``) and
   triangulate the two centroids (``vmtorch.vision.stereo.triangulate``) -> target estimate ``c``. When the target
   is not found in an image, or vision is switched off for the cycle (a drop-out), the last estimate is kept;
2. **states** in the target frame: ``xi_e`` = projection of the target estimate into the right image minus the
   principal point (the raw centroid jitters when the hand occludes the glass), ``xi_a`` = measured palm minus the grasp
   position of ``c`` (``vmtorch.data.demos.arm_state``), ``xi_h`` = commanded hand state (the fingers are
   position controlled and blocked by the object in a grasp, so the hand state is the CDS' own integrated
   state, as in Algorithm 1);
3. **CDS step** (``FrozenCDS.step``): eye DS, eye-arm coupling, arm DS, arm-hand coupling, hand DS;
4. **commands**: the next retinal error goes through the gaze IK (``GazeIK``: the target is moved to
   ``c0 + xi_e'`` in the right image and its left-image error shrinks by the same factor); the next arm state
   gives the palm target ``grasp(c) + R_yaw xi_a'`` for the arm IK with the rest-posture secondary task
   (``ArmIK``), sent as position targets; the next hand state ``q_grasp + xi_h'`` goes to the 9 motors;
5. physics for ``dt`` (``Scene.step``: perturbations fire there).

The target estimate is smoothed (changes below ``jump_m``), frozen while the palm is within ``near_m`` (the hand
occludes the target and biases the centroids) except for jumps, which are taken at once (a moved target).
Because the states are expressed relative to the current target estimate, a target that moves is followed at
once. The grasp is declared when ``|xi_a| <= grasp_tol_m`` and the arm-hand coupling asks for a closing hand
(``|xi_h~| <= hand_tol_rad``); then a grasp reflex (the recipe of ``tests/test_grasp.py``) finishes it: fingers
re-open, the palm completes the last millimetres, the thumb opposes and the hand closes to the power grasp (the
fingers stop on the object). This reflex is scripted, not learned: with the CDS hand closing on its own the
fingers touched the glass 0.5-1 cm before the palm arrived (vision error of the occluded target ~5 mm) and pushed
it away. The palm then lifts by ``lift_m`` (arm IK waypoints) and holds. The trial succeeds when the object is ``success_lift_m`` above its
start height at the end of the hold and still in the hand. Before moving, a target that is not seen in both
images ends the trial as ``"not_visible"``, one that the arm IK cannot reach with any approach yaw as
``"unreachable"``: the robot does not move.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from vmtorch.data.demos import arm_state, grasp_frame, _rz
from vmtorch.models.cds import CDS, FrozenCDS
from vmtorch.sim import joints as J
from vmtorch.sim.hand import hand_posture

__all__ = ["CDSController", "ControllerConfig", "TrialResult"]


@dataclass
class ControllerConfig:
    """Settings of :class:`CDSController` (all from ``configs/suite/*.yaml`` ``controller:``)."""

    dt: float = 0.04  # control period [s]
    q_torso_deg: Sequence[float] = (15.0, 0.0, 0.0)
    grasp_tol_m: float = 0.008  # |xi_a| at which the grasp may be declared
    hand_tol_rad: float = 2.0  # |xi_h~| (desired hand state of the arm-hand coupling) at which the hand closes
    close_extra_s: float = 0.6  # after the grasp: close (and finish the approach) this long before lifting
    lift_m: float = 0.08
    lift_s: float = 1.0
    hold_s: float = 1.0
    success_lift_m: float = 0.05
    timeout_s: float = 8.0
    yaw_candidates_deg: Sequence[float] = (0.0, -20.0, 20.0)
    target: str = "target"  # scene object and colour spec name
    head_kinematic: bool = True  # eye/neck commands reset kinematically (saccade speed; config/robot comment)
    vision_every: int = 1  # run vision every n-th cycle (others keep the last estimate, like drop-outs)
    gaze_iters: int = 3
    cds_substeps: int = 4  # Euler substeps of the CDS per control cycle (the hand DS has fast modes)
    smoothing: float = 0.3  # estimate <- estimate + smoothing (measurement - estimate) for changes below jump_m
    jump_m: float = 0.015  # a larger change of the estimate (the target moved) is taken at once
    near_m: float = 0.06  # palm closer than this to the estimate: only jumps update it (the hand occludes the target)
    occlusion_frac: float = 0.8  # blob area ratio below which a detection counts as occluded (see perceive)
    occlusion_max_cycles: int = 12
    arm_iters: int = 15


@dataclass
class TrialResult:
    outcome: str  # success | dropped | timeout | not_visible | unreachable | lost
    success: bool
    time_to_grasp_s: float  # NaN if never grasped
    final_palm_error_m: float  # |xi_a| when the grasp was declared (or at the end)
    lift_m: float
    log: dict = field(default_factory=dict)  # per-cycle arrays: t, xi_e, xi_a, xi_h, xi_a_des, ..., target_est
    timings_ms: dict = field(default_factory=dict)  # per-cycle: vision, cds, gaze_ik, arm_ik


class CDSController:
    """Algorithm 1 on pybullet (module docstring).

    Args:
        robot: ``ICub``; scene: ``Scene`` with the target object; model: trained :class:`CDS`.
        vision: ``{segmentation: {...}, stereo: {...}, colors: {...}}`` (``configs/vision/*.yaml``).
        config: :class:`ControllerConfig` or a mapping of its fields.
        kinematics: shared ``ICubKinematics`` (float64) for the IK solvers.
    """

    def __init__(self, robot, scene, model: CDS, vision: Mapping[str, Any], config=None, kinematics=None):
        from vmtorch.control.arm_ik import ArmIK
        from vmtorch.control.gaze_ik import GazeIK
        from vmtorch.vision.segmentation import build_segmenter, color_specs_from_config

        self.robot, self.scene = robot, scene
        self.cfg = config if isinstance(config, ControllerConfig) else ControllerConfig(**dict(config or {}))
        if kinematics is None:
            from vmtorch.sim.kinematics import ICubKinematics

            kinematics = ICubKinematics(dtype=torch.float64)
        self.kin = kinematics
        self.model = model
        self.fz: FrozenCDS = model.frozen()
        vision = dict(vision)
        self.segmenter = build_segmenter(dict(vision["segmentation"]))
        specs = color_specs_from_config(dict(vision["colors"]))
        if self.cfg.target not in specs:
            raise ValueError(f"no colour spec for the target {self.cfg.target!r} (have {sorted(specs)})")
        self.spec = specs[self.cfg.target]
        self.min_ray_angle = float(dict(vision.get("stereo") or {}).get("min_ray_angle_rad", 1e-3))
        self.gaze = GazeIK(kinematics=kinematics, intrinsics=(robot.intrinsics["left"], robot.intrinsics["right"]),
                           max_iter=self.cfg.gaze_iters, tol_px=0.05)
        self.arm = ArmIK(kinematics=kinematics, max_iter=self.cfg.arm_iters)
        self.q_torso = np.radians(np.asarray(self.cfg.q_torso_deg, float))
        self.q_grasp = hand_posture("power_grasp")
        self.n_sub = max(1, int(round(self.cfg.dt / robot.timestep_s)))
        self.view = {"distance": 0.7}  # external camera of the recorded frames (vmtorch.sim.scene.external_view)

    # ------------------------------------------------------------------ perception
    def perceive(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Segment the target in both cameras and triangulate: (target estimate (3,), right centroid (2,)) or
        None where not available."""
        from vmtorch.vision.stereo import DegenerateStereoError, triangulate

        blobs, poses = {}, {}
        for side in ("left", "right"):
            poses[side] = self.robot.camera_pose(side)
            blobs[side] = self.segmenter.segment(self.robot.render(side), self.spec)
        uv_r = blobs["right"].uv if blobs["right"].found else None
        if not (blobs["left"].found and blobs["right"].found):
            return None, uv_r
        # occlusion gate: a blob that shrank below occlusion_frac of its area at the last accepted detection is
        # partly hidden (by the hand, near the grasp) and its centroid is biased: keep the last estimate. After
        # occlusion_max_cycles rejections in a row the detection is accepted again (the object really changed).
        areas = np.array([blobs["left"].area_px, blobs["right"].area_px])
        ref = self._ref_area
        if ref is not None and np.any(areas < self.cfg.occlusion_frac * ref) and \
                self._n_occluded < self.cfg.occlusion_max_cycles:
            self._n_occluded += 1
            return None, None
        self._ref_area, self._n_occluded = areas, 0
        try:
            est = triangulate(blobs["left"].uv, blobs["right"].uv, poses["left"], poses["right"],
                              self.robot.intrinsics["left"], self.robot.intrinsics["right"],
                              min_ray_angle_rad=self.min_ray_angle)
        except DegenerateStereoError:
            return None, uv_r
        return np.asarray(est.point_root, float), uv_r

    def choose_yaw(self, c: np.ndarray) -> float | None:
        """First approach yaw whose grasp pose the arm IK reaches (None: unreachable)."""
        for yaw_deg in self.cfg.yaw_candidates_deg:
            g, R = grasp_frame(c, np.radians(yaw_deg))
            if self.arm.solve(g, R, self.q_torso, self.arm.q_rest, max_iter=200).success:
                return float(np.radians(yaw_deg))
        return None

    # ------------------------------------------------------------------ one trial
    def run_trial(self, dropout_cycles: Sequence[int] = (), record_images: bool = False) -> TrialResult:
        """Run Algorithm 1 from the robot's current posture until the object is lifted and held, or a timeout.

        Args:
            dropout_cycles: cycle indices during which vision is switched off (the last estimate is kept).
            record_images: keep an external-view frame every 5 cycles in ``log["frames"]`` (for a GIF).
        """
        cfg, robot, scene = self.cfg, self.robot, self.scene
        intr_r = robot.intrinsics["right"]
        c0 = np.array([intr_r.cx, intr_r.cy])
        obj_z0 = float(scene.object_position(cfg.target)[2])
        self._ref_area, self._n_occluded = None, 0
        est, uv_r = self.perceive()
        if est is None:
            return TrialResult("not_visible", False, float("nan"), float("nan"), 0.0)
        yaw = self.choose_yaw(est)
        if yaw is None:
            return TrialResult("unreachable", False, float("nan"), float("nan"), 0.0, log={"target_est": est})
        dt_t = self.model.dtype
        tens = lambda x: torch.as_tensor(np.asarray(x, float)[None], dtype=dt_t)  # noqa: E731
        xi_h = robot.joints("hand") - self.q_grasp
        q_arm_cmd = robot.joints("arm")
        log: dict[str, list] = {k: [] for k in ("t", "xi_e", "xi_a", "xi_h", "xi_a_des", "xi_h_des", "target_est",
                                               "target_true", "palm", "vision_ok", "gaze_dist_m", "q_hand_cmd")}
        tm: dict[str, list] = {"vision": [], "cds": [], "gaze_ik": [], "arm_ik": []}
        frames = []
        n_max = int(np.ceil(cfg.timeout_s / cfg.dt))
        grasp_cycle = None
        outcome = "timeout"
        dropouts = set(int(i) for i in dropout_cycles)
        xi_a = arm_state(robot.palm_pose()[0], est, yaw)
        for k in range(n_max):
            # 1. vision
            t0 = time.perf_counter()
            ok = False
            if k > 0 and k not in dropouts and k % max(1, cfg.vision_every) == 0:
                new, uv_r = self.perceive()
                if new is not None:
                    # small changes are smoothed (occlusion jitter of the centroids), jumps are taken at once
                    # near the target the hand occludes it and biases the centroids: then only jumps are taken
                    jump = float(np.linalg.norm(new - est)) > cfg.jump_m
                    near = float(np.linalg.norm(robot.palm_pose()[0] - est)) < cfg.near_m
                    if jump:
                        est = new
                    elif not near:
                        est = est + cfg.smoothing * (new - est)
                    ok = True
            elif k == 0:
                ok = True
            else:
                uv_r = None
            tm["vision"].append(1000 * (time.perf_counter() - t0))
            # 2. states
            # retinal error of the (stereo) target estimate in the right camera: the raw blob centroid jitters by
            # ~0.5 px as the hand occludes the glass, which the steep eye-arm coupling would turn into mm of arm
            # error; the triangulated estimate is what the arm uses too, so both states refer to the same target
            q_head = robot.joints("head")
            xi_e = self.gaze.pixels(est, self.q_torso, q_head)[0][0] - c0
            palm = robot.palm_pose()[0]
            xi_a = arm_state(palm, est, yaw)
            # 3. CDS
            t0 = time.perf_counter()
            e_, a_, h_ = tens(xi_e), tens(xi_a), tens(xi_h)
            for _ in range(cfg.cds_substeps):  # explicit Euler of Algorithm 1 in substeps (stiff hand DS)
                out = self.fz.step(e_, a_, h_, cfg.dt / cfg.cds_substeps, check=False)
                e_, a_, h_ = out["xi_e"], out["xi_a"], out["xi_h"]
            tm["cds"].append(1000 * (time.perf_counter() - t0))
            xi_e_n, xi_a_n, xi_h = (out[n][0].numpy() for n in ("xi_e", "xi_a", "xi_h"))
            # 4. gaze command
            t0 = time.perf_counter()
            # the right image error becomes xi_e'; the left image error shrinks by the same factor (vergence follows)
            uv_now = self.gaze.pixels(est, self.q_torso, q_head)[0]  # (2, 2) right, left
            shrink = float(np.linalg.norm(xi_e_n) / max(np.linalg.norm(xi_e), 1e-9))
            il = robot.intrinsics["left"]
            cl = np.array([il.cx, il.cy])
            uv_l_des = cl + (uv_now[1] - cl) * min(shrink, 1.0)
            g = self.gaze.solve(est, self.q_torso, q_head, uv_right=c0 + xi_e_n, uv_left=uv_l_des)
            (robot.reset_joints if cfg.head_kinematic else robot.set_targets)("head", g.q_head)
            tm["gaze_ik"].append(1000 * (time.perf_counter() - t0))
            # arm command
            t0 = time.perf_counter()
            gpos, R = grasp_frame(est, yaw)
            ik = self.arm.solve(gpos + _rz(yaw) @ xi_a_n, R, self.q_torso, q_arm_cmd)
            q_arm_cmd = ik.q_arm
            robot.set_targets("arm", q_arm_cmd)
            tm["arm_ik"].append(1000 * (time.perf_counter() - t0))
            # hand command (limits are physical: the command is saturated there, reported in the log)
            lo, hi = J.limits("hand")
            q_hand_cmd = np.clip(self.q_grasp + xi_h, lo, hi)
            xi_h = q_hand_cmd - self.q_grasp
            robot.set_targets("hand", q_hand_cmd)
            # log
            true_c = scene.object_position(cfg.target)
            fix = self._gaze_point(q_head)
            for key, v in (("t", k * cfg.dt), ("xi_e", xi_e), ("xi_a", xi_a), ("xi_h", xi_h),
                           ("xi_a_des", out["xi_a_des"][0].numpy()), ("xi_h_des", out["xi_h_des"][0].numpy()),
                           ("target_est", est), ("target_true", true_c), ("palm", palm), ("vision_ok", ok),
                           ("gaze_dist_m", float(np.linalg.norm(fix - true_c)) if fix is not None else np.nan),
                           ("q_hand_cmd", q_hand_cmd)):
                log[key].append(v)
            if record_images and k % 5 == 0:
                from vmtorch.sim.scene import external_view

                frames.append(external_view(robot.client, 320, 240, target=true_c.tolist(), **self.view))
            # 5. physics
            scene.step(self.n_sub)
            if np.linalg.norm(xi_a) <= cfg.grasp_tol_m and np.linalg.norm(out["xi_h_des"][0].numpy()) <= cfg.hand_tol_rad:
                grasp_cycle = k
                break
        lift = 0.0
        if grasp_cycle is not None:
            # keep closing, then lift along a vertical line and hold
            # grasp reflex (the recipe of tests/test_grasp.py), triggered by the CDS: the fingers re-open (thumb in the
            # palm plane), the palm completes its approach (xi_a -> 0), the thumb opposes (pre-grasp), the hand
            # closes to the power grasp (the fingers stop on the object)
            gpos, R = grasp_frame(est, yaw)
            robot.set_targets("hand", hand_posture("open"))
            scene.step(int(round(0.2 / robot.timestep_s)))
            n_app = max(1, int(round(0.5 * cfg.close_extra_s / cfg.dt)))
            palm_now = robot.palm_pose()[0]
            for i in range(1, n_app + 1):
                ik = self.arm.solve(palm_now + (i / n_app) * (gpos - palm_now), R, self.q_torso, q_arm_cmd)
                q_arm_cmd = ik.q_arm
                robot.set_targets("arm", q_arm_cmd)
                scene.step(self.n_sub)
            robot.move_to("hand", hand_posture("pre_grasp"), max_steps=int(round(0.6 / robot.timestep_s)))
            robot.set_targets("hand", hand_posture("power_grasp"))
            scene.step(int(round(0.5 * cfg.close_extra_s / robot.timestep_s)))
            palm0 = robot.palm_pose()[0]
            n_lift = max(1, int(round(cfg.lift_s / cfg.dt)))
            for i in range(1, n_lift + 1):
                ik = self.arm.solve(palm0 + np.array([0.0, 0.0, cfg.lift_m * i / n_lift]), R, self.q_torso, q_arm_cmd)
                q_arm_cmd = ik.q_arm
                robot.set_targets("arm", q_arm_cmd)
                scene.step(self.n_sub)
            scene.step(int(round(cfg.hold_s / robot.timestep_s)))
            c_end = scene.object_position(cfg.target)
            lift = float(c_end[2] - obj_z0)
            in_hand = np.linalg.norm(arm_state(robot.palm_pose()[0], c_end, yaw)) < 0.04
            outcome = "success" if (lift >= cfg.success_lift_m and in_hand) else "dropped"
        arrays = {k: np.asarray(v) for k, v in log.items()}
        if record_images:
            arrays["frames"] = frames
        ttg = grasp_cycle * cfg.dt if grasp_cycle is not None else float("nan")
        fe = float(np.linalg.norm(arrays["xi_a"][-1])) if len(arrays["xi_a"]) else float("nan")
        return TrialResult(outcome, outcome == "success", ttg, fe, lift, log=arrays, timings_ms=tm)

    def _gaze_point(self, q_head: np.ndarray) -> np.ndarray | None:
        """Fixation point of the two optical axes (None when they are parallel/divergent)."""
        with torch.no_grad():
            pt, valid = self.kin.fixation_point(torch.as_tensor(self.q_torso[None]), torch.as_tensor(q_head[None]),
                                                on_parallel="nan", return_valid=True)
        return pt[0].numpy() if bool(valid[0]) else None
