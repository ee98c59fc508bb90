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

API for other controllers: :meth:`CDSController.begin_trial` (perceive, choose the approach) returns a
:class:`TrialState`; :meth:`CDSController.cycle` is one control cycle towards the attractors of a :class:`Segment`
(gaze point, palm pose, hand posture, arm IK rest posture; each a value or a per-cycle callable, the defaults are
the grasp of the target); :meth:`CDSController.grasp_and_lift` finishes a grasp segment; :meth:`run_trial` runs a
list of segments (e.g. start -> via-point with the gaze on an obstacle, then via-point -> grasp). Options (all off
by default): ``torso_dofs`` lets the arm IK lean the torso, ``orient_near_m`` couples the palm orientation to
``|xi_a|`` (a relaxed start orientation turns into the grasp orientation), ``touch_approach_m`` completes the
approach of the grasp reflex by touch, ``jump_near_m`` raises the jump threshold of the estimate near the target.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from vmtorch.data.demos import arm_state, grasp_frame, _rz
from vmtorch.models.cds import CDS, FrozenCDS
from vmtorch.sim import joints as J
from vmtorch.sim.hand import hand_posture

__all__ = ["CDSController", "ControllerConfig", "TrialResult", "TrialState", "Segment", "ResolvedSegment", "LOG_KEYS",
           "OcclusionGate"]

LOG_KEYS = ("t", "xi_e", "xi_a", "xi_h", "xi_a_des", "xi_h_des", "target_est", "target_true", "palm", "vision_ok",
            "gaze_dist_m", "q_hand_cmd", "gaze_point", "segment", "target_moved", "touch", "gaze_limit_px")


HAND_LINKS = frozenset({"r_hand", "r_palm"} | {f"r_{f}_{i}" for f in ("index", "ring", "little", "thumb") for i in range(4)}
                       | {f"r_middle_{i}" for i in (1, 2, 3)})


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
    yaw_choice: str = "first"  # first feasible candidate, or "margin": the feasible one farthest from the arm limits
    target: str = "target"  # scene object and colour spec name
    head_kinematic: bool = True  # eye/neck commands reset kinematically (saccade speed; config/robot comment)
    vision_every: int = 1  # run vision every n-th cycle (others keep the last estimate, like drop-outs)
    gaze_iters: int = 3
    gaze_center_eyes: float = 0.0  # GazeIK secondary task: re-centre the eyes, the neck taking over (0: off)
    gaze_limit_release: bool = False  # a gaze point beyond the head's joint limits: the eye state is its retinal
    # error from the nearest fixation the head can reach (not from the image centre), so the eye DS converges there
    # and the eye-arm coupling lets the arm go on; off: the arm waits for an eye that cannot converge (a stall).
    # Logged per cycle as ``gaze_limit_px`` (0 when the gaze point is within reach)
    cds_substeps: int = 4  # Euler substeps of the CDS per control cycle (the hand DS has fast modes)
    smoothing: float = 0.3  # estimate <- estimate + smoothing (measurement - estimate) for changes below jump_m
    jump_m: float = 0.015  # a larger change of the estimate (the target moved) is taken at once
    near_m: float = 0.06  # palm closer than this to the estimate: only jumps update it (the hand occludes the target)
    jump_near_m: float | None = None  # a jump while near must exceed this (None: jump_m); the occluding hand shifts
    # the centroids by 1.5-2 cm, the perturbations move the glass by 5-10 cm
    occlusion_frac: float = 0.8  # blob area ratio below which a detection counts as occluded (see perceive)
    track_blob_px: float | None = None  # each camera takes the target-coloured blob nearest the target's centroid
    # of the last accepted estimate, within this many pixels (none within: not seen this cycle), instead of the
    # biggest blob: with a same-coloured distractor in view, the biggest blob is the distractor whenever the hand
    # hides enough of the glass. A target jump farther than this in the image is then not followed (static
    # targets only). None: the biggest blob (the thesis' segmentation)
    occlusion_max_cycles: int = 12
    arm_iters: int = 15
    torso_dofs: Sequence[int] = ()  # torso joints the arm IK may move too (0 = pitch): a lean towards near/far targets
    torso_cost: float = 4.0  # cost of torso motion relative to an arm joint's in the arm IK
    torso_range_deg: Sequence[Sequence[float]] | None = None  # [lo, hi] per torso dof (None: the joint limits)
    check_lift: bool = True  # an approach yaw must also reach the lifted pose (grasp + lift_m up)
    touch_approach_m: float = 0.0  # grasp reflex: after the approach, continue along the approach direction until
    # the palm touches the object (pybullet contact, the iCub's palm skin) or this far (0: off)
    touch_trigger_m: float | None = None  # grasp segment: a touch of the target by the hand (palm or a finger link,
    # pybullet contact: the iCub's skin and fingertip sensors) while |xi_a| <= this starts the grasp reflex at once
    # (None: off). Without it the closing thumb pushed raised glasses off their support on the last 1-2 cm
    orient_near_m: float | None = None  # palm orientation coupled to the arm state (None: the attractor's orientation
    # throughout): slerp from the start orientation (|xi_a| >= its start value) to the attractor's (|xi_a| <= this)
    thumb_first_s: float = 0.0  # grasp reflex: after the thumb opposes, its two flexion motors close for this long
    # before the fingers (0: the whole hand closes at once). Closing at once, only the distal finger links reach
    # a 4 cm glass and push it along the palm towards its heel, where it slides out during the lift
    # (perturb_target_joint trial 26, docs/reach.md); the thumb pressing first holds it against the palm


@dataclass
class TrialResult:
    outcome: str  # success | dropped | timeout | not_visible | unreachable | lost
    success: bool
    time_to_grasp_s: float  # NaN if never grasped
    final_palm_error_m: float  # |xi_a| when the grasp was declared (or at the end)
    lift_m: float
    log: dict = field(default_factory=dict)  # per-cycle arrays: t, xi_e, xi_a, xi_h, xi_a_des, ..., target_est
    timings_ms: dict = field(default_factory=dict)  # per-cycle: vision, cds, gaze_ik, arm_ik


@dataclass
class Segment:
    """Attractors of one reach segment (what :meth:`CDSController.cycle` drives the three states to).

    Every field is a value, ``None`` (the default below) or a callable ``f(controller, state) -> value``
    evaluated every cycle (e.g. a rest posture from a GMR, a via-point that follows the target estimate).

    Fields:
        gaze_point: (3,) root-frame point the eyes fixate; ``xi_e`` is its retinal error. Default: the target
            estimate ``state.est``.
        palm_position, palm_rotation: (3,), (3, 3) arm attractor (palm pose at ``xi_a = 0``). Default: the grasp
            frame of the target estimate (``grasp_frame(state.est, yaw)``).
        yaw: rotation about the vertical of the frame ``xi_a`` is expressed in. Default: the trial's approach yaw.
        hand_posture: (9,) hand attractor (``xi_h = q_hand - hand_posture``). Default: the power grasp.
        q_rest: (7,) rest posture of the arm IK secondary task. Default: ``ArmIK.q_rest``.
        grasp: reaching this segment starts the grasp reflex, lift and hold (``reached`` then also needs the
            arm-hand coupling to ask for a closing hand). ``False``: a via-point segment.
        tol_m: ``|xi_a|`` at which the segment is reached. Default: ``ControllerConfig.grasp_tol_m``.
    """

    gaze_point: Any = None
    palm_position: Any = None
    palm_rotation: Any = None
    yaw: Any = None
    hand_posture: Any = None
    q_rest: Any = None
    grasp: bool = True
    tol_m: float | None = None


@dataclass
class ResolvedSegment:
    """A :class:`Segment` with every attractor evaluated for one cycle (numpy arrays)."""

    gaze_point: np.ndarray
    palm_position: np.ndarray
    palm_rotation: np.ndarray
    hand_posture: np.ndarray
    q_rest: np.ndarray
    yaw: float
    grasp: bool
    tol_m: float


@dataclass
class TrialState:
    """The closed loop's state between cycles (:meth:`CDSController.begin_trial`, :meth:`CDSController.cycle`)."""

    k: int  # next cycle index
    est: np.ndarray  # (3,) target estimate (root frame)
    uv_r: np.ndarray | None  # right-image centroid of the last detection
    yaw: float  # approach yaw of the grasp
    q_hand_cmd: np.ndarray  # (9,) last hand command
    q_arm_cmd: np.ndarray  # (7,) last arm command
    q_torso_cmd: np.ndarray  # (3,) last torso command (moves only in ControllerConfig.torso_dofs)
    c0: np.ndarray  # (2,) right principal point
    obj_z0: float  # target height at the start
    dropouts: set
    record_images: bool
    log: dict
    timings: dict
    frames: list = field(default_factory=list)
    segment_index: int = 0
    palm_rotation0: np.ndarray | None = None  # (3, 3) palm orientation at the start (orientation coupling)
    xi_a0_norm: float = float("nan")  # |xi_a| at the first cycle
    gaze_saturated: bool = False  # the last gaze command was not reached with a head joint at its limit


def _check_vec(name: str, v, n: int) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"segment {name} must be a finite ({n},) vector, got {a.tolist()}")
    return a


class OcclusionGate:
    """Occlusion gate of a tracked blob pair: a detection whose blob area shrank below ``frac`` of the area at the
    last accepted detection (in either image) is partly hidden -- by the hand, near the grasp -- and its centroid
    is biased, so it is rejected; after ``max_cycles`` rejections in a row a detection is accepted again (the
    object really changed). Used for the target (:meth:`CDSController.perceive`), the obstacles
    (``ObstacleController``) and the attended target (``attention_loop``)."""

    def __init__(self, frac: float, max_cycles: int):
        self.frac, self.max_cycles = float(frac), int(max_cycles)
        self.reset()

    def reset(self) -> None:
        self.ref, self.n_rejected = None, 0

    def accept(self, areas, gate: bool = True) -> bool:
        """True: the detection with blob ``areas`` is taken (and becomes the reference); False: rejected as
        occluded. ``gate=False`` takes it without the test (the reference is still updated)."""
        areas = np.asarray(areas)
        if gate and self.ref is not None and np.any(areas < self.frac * self.ref) and self.n_rejected < self.max_cycles:
            self.n_rejected += 1
            return False
        self.ref, self.n_rejected = areas, 0
        return True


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
        if not (np.isfinite(self.cfg.thumb_first_s) and self.cfg.thumb_first_s >= 0):
            raise ValueError(f"thumb_first_s must be a finite time >= 0 s, got {self.cfg.thumb_first_s}")
        self.min_ray_angle = float(dict(vision.get("stereo") or {}).get("min_ray_angle_rad", 1e-3))
        self.gaze = GazeIK(kinematics=kinematics, intrinsics=(robot.intrinsics["left"], robot.intrinsics["right"]),
                           max_iter=self.cfg.gaze_iters, tol_px=0.05, center_eyes=self.cfg.gaze_center_eyes)
        self.arm = ArmIK(kinematics=kinematics, max_iter=self.cfg.arm_iters, torso_dofs=self.cfg.torso_dofs,
                         torso_cost=self.cfg.torso_cost,
                         torso_range=None if self.cfg.torso_range_deg is None else np.radians(self.cfg.torso_range_deg))
        self.q_torso = np.radians(np.asarray(self.cfg.q_torso_deg, float))
        self.q_grasp = hand_posture("power_grasp")
        self.n_sub = max(1, int(round(self.cfg.dt / robot.timestep_s)))
        self.occlusion = OcclusionGate(self.cfg.occlusion_frac, self.cfg.occlusion_max_cycles)  # the target's
        self._track_uv: dict[str, np.ndarray] = {}
        self.view = {"distance": 0.7}  # external camera of the recorded frames (vmtorch.sim.scene.external_view)

    # ------------------------------------------------------------------ perception
    def perceive(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Segment the target in both cameras and triangulate: (target estimate (3,), right centroid (2,)) or
        None where not available."""
        from vmtorch.vision.stereo import DegenerateStereoError, triangulate

        blobs, poses = {}, {}
        track = self.cfg.track_blob_px
        for side in ("left", "right"):
            poses[side] = self.robot.camera_pose(side)
            near = self._track_uv.get(side) if track is not None else None
            blobs[side] = self.segmenter.segment(self.robot.render(side), self.spec, near_uv=near,
                                                 max_px=None if near is None else track)
        uv_r = blobs["right"].uv if blobs["right"].found else None
        if not (blobs["left"].found and blobs["right"].found):
            return None, uv_r
        # occlusion gate (OcclusionGate): a partly hidden glass keeps the last estimate
        if not self.occlusion.accept([blobs["left"].area_px, blobs["right"].area_px]):
            return None, None
        try:
            est = triangulate(blobs["left"].uv, blobs["right"].uv, poses["left"], poses["right"],
                              self.robot.intrinsics["left"], self.robot.intrinsics["right"],
                              min_ray_angle_rad=self.min_ray_angle)
        except DegenerateStereoError:
            return None, uv_r
        self._track_uv = {side: blobs[side].uv for side in ("left", "right")}
        return np.asarray(est.point_root, float), uv_r

    def choose_yaw(self, c: np.ndarray, q_torso: np.ndarray | None = None) -> float | None:
        """Approach yaw whose grasp pose (and, with ``check_lift``, the pose ``lift_m`` above it) the arm IK
        reaches from the torso ``q_torso`` (default the configured one) and, where the torso moves
        (``torso_dofs``), from whose torso the eyes can fixate the glass; None: unreachable.
        ``yaw_choice: first`` takes the first feasible candidate in ``yaw_candidates_deg``; ``margin`` the feasible
        one whose grasp posture keeps the largest distance from the arm joint limits (relative to their range)."""
        qt = self.q_torso if q_torso is None else np.asarray(q_torso, float)
        if self.cfg.yaw_choice not in ("first", "margin"):
            raise ValueError(f"yaw_choice must be 'first' or 'margin', got {self.cfg.yaw_choice!r}")
        lo, hi = J.limits("arm")
        best, best_margin = None, -np.inf
        for yaw_deg in self.cfg.yaw_candidates_deg:
            g, R = grasp_frame(c, np.radians(yaw_deg))
            r = self.arm.solve(g, R, qt, self.arm.q_rest, max_iter=200, q_torso_rest=self.q_torso)
            q_grasp = r.q_arm
            if r.success and self.cfg.check_lift:
                r = self.arm.solve(g + np.array([0.0, 0.0, self.cfg.lift_m]), R, r.q_torso, r.q_arm, max_iter=200,
                                   q_torso_rest=self.q_torso)
            if r.success and self.cfg.torso_dofs:
                # the torso of the grasp posture must still let the eyes fixate the glass (leaning back, the head
                # cannot look down at a glass close to the body: neck pitch and eye tilt at their limits)
                gz = self.gaze.solve(c, r.q_torso, self.robot.joints("head"), max_iter=30)
                r.success = bool(gz.success)
            if not r.success:
                continue
            if self.cfg.yaw_choice == "first":
                return float(np.radians(yaw_deg))
            margin = float(np.min(np.minimum(q_grasp - lo, hi - q_grasp) / (hi - lo)))
            if margin > best_margin:
                best, best_margin = float(np.radians(yaw_deg)), margin
        return best

    # ------------------------------------------------------------------ segments
    def resolve_segment(self, segment: "Segment | None", state: "TrialState") -> "ResolvedSegment":
        """The attractors of ``segment`` for this cycle (defaults: grasp of the target estimate, see :class:`Segment`)."""
        seg = segment if segment is not None else Segment()

        def val(v):
            return v(self, state) if callable(v) else v

        yaw = val(seg.yaw)
        yaw = state.yaw if yaw is None else float(yaw)
        g_pos, g_rot = grasp_frame(state.est, yaw)
        gaze = val(seg.gaze_point)
        pos, rot, hand, q_rest = val(seg.palm_position), val(seg.palm_rotation), val(seg.hand_posture), val(seg.q_rest)
        out = ResolvedSegment(
            gaze_point=state.est.copy() if gaze is None else _check_vec("gaze_point", gaze, 3),
            palm_position=g_pos if pos is None else _check_vec("palm_position", pos, 3),
            palm_rotation=g_rot if rot is None else np.asarray(rot, float),
            hand_posture=self.q_grasp if hand is None else _check_vec("hand_posture", hand, 9),
            q_rest=self.arm.q_rest if q_rest is None else _check_vec("q_rest", q_rest, 7),
            yaw=yaw, grasp=bool(seg.grasp),
            tol_m=float(self.cfg.grasp_tol_m if seg.tol_m is None else seg.tol_m))
        if out.palm_rotation.shape != (3, 3):
            raise ValueError(f"palm_rotation must be (3, 3), got {out.palm_rotation.shape}")
        return out

    # ------------------------------------------------------------------ one trial
    def begin_trial(self, dropout_cycles: Sequence[int] = (), record_images: bool = False) -> "TrialState | TrialResult":
        """Perceive the target and choose the approach yaw from the robot's current posture.

        Returns the :class:`TrialState` of the closed loop, or a :class:`TrialResult` (``"not_visible"`` /
        ``"unreachable"``, the robot has not moved)."""
        cfg, robot, scene = self.cfg, self.robot, self.scene
        intr_r = robot.intrinsics["right"]
        self.occlusion.reset()
        self._track_uv = {}  # track_blob_px: the target's centroids of the last accepted estimate
        obj_z0 = float(scene.object_position(cfg.target)[2])
        est, uv_r = self.perceive()
        if est is None:
            return TrialResult("not_visible", False, float("nan"), float("nan"), 0.0)
        q_torso = robot.joints("torso") if self.cfg.torso_dofs else self.q_torso
        yaw = self.choose_yaw(est, q_torso)
        if yaw is None:
            return TrialResult("unreachable", False, float("nan"), float("nan"), 0.0, log={"target_est": est})
        log: dict[str, list] = {k: [] for k in LOG_KEYS}
        return TrialState(k=0, est=est, uv_r=uv_r, yaw=yaw, q_hand_cmd=robot.joints("hand"),
                          q_arm_cmd=robot.joints("arm"), q_torso_cmd=np.array(q_torso, float), c0=np.array([intr_r.cx, intr_r.cy]), obj_z0=obj_z0,
                          dropouts=set(int(i) for i in dropout_cycles), record_images=bool(record_images), log=log,
                          timings={"vision": [], "cds": [], "gaze_ik": [], "arm_ik": []},
                          palm_rotation0=(Rotation.from_quat(robot.palm_pose()[1]).as_matrix()
                                          if self.cfg.orient_near_m is not None else None))

    def cycle(self, state: "TrialState", segment: "Segment | None" = None) -> dict:
        """One control cycle of Algorithm 1 (vision, states, five CDS blocks, gaze/arm/hand commands, physics for
        ``dt``) towards the attractors of ``segment`` (default :class:`Segment`: grasp the target). Updates
        ``state`` (``state.k`` += 1, the log) and returns ``{"reached": bool, "segment": ResolvedSegment,
        "xi_e", "xi_a", "xi_h", "xi_a_des", "xi_h_des"}``; ``reached``: ``|xi_a| <= tol_m`` (and, for a grasp
        segment, the arm-hand coupling asks for a closing hand, ``|xi_h~| <= hand_tol_rad``)."""
        cfg, robot, scene = self.cfg, self.robot, self.scene
        k, c0, tm = state.k, state.c0, state.timings
        dt_t = self.model.dtype
        # 1. vision
        t0 = time.perf_counter()
        ok = False
        if k > 0 and k not in state.dropouts and k % max(1, cfg.vision_every) == 0:
            new, state.uv_r = self.perceive()
            if new is not None:
                # small changes are smoothed (occlusion jitter of the centroids), jumps are taken at once
                # near the target the hand occludes it and biases the centroids: then only jumps are taken
                near = float(np.linalg.norm(robot.palm_pose()[0] - state.est)) < cfg.near_m
                jump_m = cfg.jump_m if (cfg.jump_near_m is None or not near) else cfg.jump_near_m
                jump = float(np.linalg.norm(new - state.est)) > jump_m
                if jump:
                    state.est = new
                elif not near:
                    state.est = state.est + cfg.smoothing * (new - state.est)
                ok = True
        elif k == 0:
            ok = True
        else:
            state.uv_r = None
        tm["vision"].append(1000 * (time.perf_counter() - t0))
        seg = self.resolve_segment(segment, state)
        # 2. states
        # retinal error of the (stereo) target estimate in the right camera: the raw blob centroid jitters by
        # ~0.5 px as the hand occludes the glass, which the steep eye-arm coupling would turn into mm of arm
        # error; the triangulated estimate is what the arm uses too, so both states refer to the same target
        q_head = robot.joints("head")
        qt = state.q_torso_cmd
        uv_now = self.gaze.pixels(seg.gaze_point, qt, q_head)[0]  # (2, 2) right, left
        il = robot.intrinsics["left"]
        c_eye, cl = c0, np.array([il.cx, il.cy])  # the eye DS's attractor in the right image, the left one's
        if cfg.gaze_limit_release and state.gaze_saturated:  # the nearest fixation the head can reach
            best = self.gaze.solve(seg.gaze_point, qt, q_head, max_iter=30)
            if not best.success:
                c_eye, cl = self.gaze.pixels(seg.gaze_point, qt, best.q_head)[0]
        xi_e = uv_now[0] - c_eye
        palm = robot.palm_pose()[0]
        Rz = _rz(seg.yaw)
        xi_a = (palm - seg.palm_position) @ Rz
        xi_h = state.q_hand_cmd - seg.hand_posture
        # 3. CDS
        t0 = time.perf_counter()
        e_, a_, h_ = (torch.as_tensor(np.asarray(x, float)[None], dtype=dt_t) for x in (xi_e, xi_a, xi_h))
        for _ in range(cfg.cds_substeps):  # explicit Euler of Algorithm 1 in substeps (stiff hand DS)
            out = self.fz.step(e_, a_, h_, cfg.dt / cfg.cds_substeps, check=False)
            e_, a_, h_ = out["xi_e"], out["xi_a"], out["xi_h"]
        tm["cds"].append(1000 * (time.perf_counter() - t0))
        xi_e_n, xi_a_n, xi_h_n = (out[n][0].numpy() for n in ("xi_e", "xi_a", "xi_h"))
        # 4. gaze command
        t0 = time.perf_counter()
        # the right image error becomes xi_e'; the left image error shrinks by the same factor (vergence follows)
        shrink = float(np.linalg.norm(xi_e_n) / max(np.linalg.norm(xi_e), 1e-9))
        uv_l_des = cl + (uv_now[1] - cl) * min(shrink, 1.0)
        g = self.gaze.solve(seg.gaze_point, qt, q_head, uv_right=c_eye + xi_e_n, uv_left=uv_l_des)
        state.gaze_saturated = bool(cfg.gaze_limit_release and not g.success and self.gaze.at_limit(g.q_head))
        (robot.reset_joints if cfg.head_kinematic else robot.set_targets)("head", g.q_head)
        tm["gaze_ik"].append(1000 * (time.perf_counter() - t0))
        # arm command
        t0 = time.perf_counter()
        if k == 0:
            state.xi_a0_norm = float(np.linalg.norm(xi_a))
        R_cmd = self.palm_rotation(state, seg, float(np.linalg.norm(xi_a_n)))
        ik = self.arm.solve(seg.palm_position + Rz @ xi_a_n, R_cmd, qt, state.q_arm_cmd,
                            q_rest=seg.q_rest, q_torso_rest=self.q_torso)
        state.q_arm_cmd = ik.q_arm
        robot.set_targets("arm", state.q_arm_cmd)
        if cfg.torso_dofs:
            state.q_torso_cmd = ik.q_torso
            robot.set_targets("torso", ik.q_torso)
        tm["arm_ik"].append(1000 * (time.perf_counter() - t0))
        # hand command (limits are physical: the command is saturated there, reported in the log)
        lo, hi = J.limits("hand")
        state.q_hand_cmd = np.clip(seg.hand_posture + xi_h_n, lo, hi)
        xi_h_new = state.q_hand_cmd - seg.hand_posture
        robot.set_targets("hand", state.q_hand_cmd)
        # log
        true_c = scene.object_position(cfg.target)
        fix = self._gaze_point(q_head, qt)
        xi_a_des, xi_h_des = out["xi_a_des"][0].numpy(), out["xi_h_des"][0].numpy()
        for key, v in (("t", k * cfg.dt), ("xi_e", xi_e), ("xi_a", xi_a), ("xi_h", xi_h_new),
                       ("xi_a_des", xi_a_des), ("xi_h_des", xi_h_des),
                       ("target_est", state.est), ("target_true", true_c), ("palm", palm), ("vision_ok", ok),
                       ("gaze_dist_m", float(np.linalg.norm(fix - true_c)) if fix is not None else np.nan),
                       ("q_hand_cmd", state.q_hand_cmd), ("gaze_point", seg.gaze_point),
                       ("segment", state.segment_index),
                       ("gaze_limit_px", float(np.linalg.norm(c_eye - c0)))):
            state.log[key].append(v)
        if state.record_images and k % 5 == 0:
            from vmtorch.sim.scene import external_view

            state.frames.append(external_view(robot.client, 320, 240, target=true_c.tolist(), **self.view))
        # 5. physics (a perturbation that fires in it is logged at this cycle)
        state.log["target_moved"].append(cfg.target in scene.step(self.n_sub))
        state.k += 1
        reached = bool(np.linalg.norm(xi_a) <= seg.tol_m and
                       (not seg.grasp or np.linalg.norm(xi_h_des) <= cfg.hand_tol_rad))
        touch = bool(seg.grasp and cfg.touch_trigger_m is not None and not reached
                     and np.linalg.norm(xi_a) <= cfg.touch_trigger_m and self.hand_touches())
        state.log["touch"].append(touch)
        reached = reached or touch
        return {"reached": reached, "segment": seg, "xi_e": xi_e, "xi_a": xi_a, "xi_h": xi_h_new,
                "xi_a_des": xi_a_des, "xi_h_des": xi_h_des}

    def hand_touches(self, what: str | None = None, distance_m: float = 0.0005) -> bool:
        """Does the hand (palm or any finger link) touch ``what`` (default: the target)? pybullet contact
        distances, standing in for the iCub's palm skin and fingertip sensors."""
        links = self.scene.robot_contacts(self.cfg.target if what is None else what, distance_m)
        return any(n in HAND_LINKS for n in links)

    def palm_rotation(self, state: "TrialState", seg: "ResolvedSegment", xi_a_norm: float) -> np.ndarray:
        """Palm orientation command for an arm state of norm ``xi_a_norm``: the attractor's orientation, or with
        ``orient_near_m`` the orientation coupled to the arm state (a scripted coupling, not learned: the CDS
        states carry positions only), ``slerp(R_attractor, R_start, w)`` with
        ``w = clip((|xi_a| - near) / (|xi_a|_0 - near), 0, 1)``, so the hand turns into the grasp orientation
        during the transport and back out of it when the target moves away."""
        near = self.cfg.orient_near_m
        if near is None or state.palm_rotation0 is None or seg.palm_rotation is None:  # None: position-only IK
            return seg.palm_rotation
        span = max(state.xi_a0_norm - near, 1e-6)
        w = float(np.clip((xi_a_norm - near) / span, 0.0, 1.0))
        if w == 0.0:
            return seg.palm_rotation
        rel = Rotation.from_matrix(seg.palm_rotation.T @ state.palm_rotation0).as_rotvec()
        return seg.palm_rotation @ Rotation.from_rotvec(w * rel).as_matrix()

    def grasp_and_lift(self, state: "TrialState", segment: "Segment | None" = None) -> tuple[str, float]:
        """The scripted grasp reflex, lift and hold after a grasp segment was reached (module docstring);
        returns ``(outcome, lift_m)`` with outcome ``"success"`` or ``"dropped"``."""
        cfg, robot, scene = self.cfg, self.robot, self.scene
        seg = self.resolve_segment(segment, state)
        # grasp reflex (the recipe of tests/test_grasp.py), triggered by the CDS: the fingers re-open (thumb in the
        # palm plane), the palm completes its approach (xi_a -> 0), the thumb opposes (pre-grasp), the hand
        # closes to the power grasp (the fingers stop on the object)
        gpos, R = seg.palm_position, seg.palm_rotation
        q_arm_cmd, qt = state.q_arm_cmd, state.q_torso_cmd
        robot.set_targets("hand", hand_posture("open"))
        scene.step(int(round(0.2 / robot.timestep_s)))
        n_app = max(1, int(round(0.5 * cfg.close_extra_s / cfg.dt)))
        palm_now = robot.palm_pose()[0]
        for i in range(1, n_app + 1):
            ik = self.arm.solve(palm_now + (i / n_app) * (gpos - palm_now), R, qt, q_arm_cmd, q_torso_rest=self.q_torso)
            q_arm_cmd, qt = ik.q_arm, ik.q_torso
            robot.set_targets("arm", q_arm_cmd)
            if cfg.torso_dofs:
                robot.set_targets("torso", qt)
            scene.step(self.n_sub)
        if cfg.touch_approach_m > 0:
            # tactile completion: the stereo estimate may be off by ~5-9 mm towards the hand; move on along the
            # lateral approach axis (-y of the target frame) in 2 mm steps until the palm touches the object
            d_app = _rz(seg.yaw) @ np.array([0.0, -1.0, 0.0])
            p_cur = gpos.copy()
            for _ in range(int(np.ceil(cfg.touch_approach_m / 0.002))):
                if "r_hand" in scene.robot_contacts(cfg.target, 0.0005):
                    break
                p_cur = p_cur + 0.002 * d_app
                ik = self.arm.solve(p_cur, R, qt, q_arm_cmd, q_torso_rest=self.q_torso)
                q_arm_cmd, qt = ik.q_arm, ik.q_torso
                robot.set_targets("arm", q_arm_cmd)
                if cfg.torso_dofs:
                    robot.set_targets("torso", qt)
                scene.step(max(1, self.n_sub // 2))
        robot.move_to("hand", hand_posture("pre_grasp"), max_steps=int(round(0.6 / robot.timestep_s)))
        if cfg.thumb_first_s > 0:  # the thumb's flexion (proximal, distal motors) before the fingers'
            q_thumb = hand_posture("pre_grasp")
            flex = [J.GROUPS["hand"].index(n) for n in ("thumb_proximal", "thumb_distal")]
            q_thumb[flex] = hand_posture("power_grasp")[flex]
            robot.set_targets("hand", q_thumb)
            scene.step(int(round(cfg.thumb_first_s / robot.timestep_s)))
        robot.set_targets("hand", hand_posture("power_grasp"))
        scene.step(int(round(0.5 * cfg.close_extra_s / robot.timestep_s)))
        # lift along a vertical line and hold
        palm0 = robot.palm_pose()[0]
        n_lift = max(1, int(round(cfg.lift_s / cfg.dt)))
        for i in range(1, n_lift + 1):
            ik = self.arm.solve(palm0 + np.array([0.0, 0.0, cfg.lift_m * i / n_lift]), R, qt, q_arm_cmd,
                                q_torso_rest=self.q_torso)
            q_arm_cmd, qt = ik.q_arm, ik.q_torso
            robot.set_targets("arm", q_arm_cmd)
            if cfg.torso_dofs:
                robot.set_targets("torso", qt)
            scene.step(self.n_sub)
        state.q_arm_cmd, state.q_torso_cmd = q_arm_cmd, qt
        scene.step(int(round(cfg.hold_s / robot.timestep_s)))
        c_end = scene.object_position(cfg.target)
        lift = float(c_end[2] - state.obj_z0)
        in_hand = np.linalg.norm(arm_state(robot.palm_pose()[0], c_end, seg.yaw)) < 0.04
        return ("success" if (lift >= cfg.success_lift_m and in_hand) else "dropped"), lift

    def run_trial(self, dropout_cycles: Sequence[int] = (), record_images: bool = False,
                  segments: Sequence["Segment"] | None = None) -> TrialResult:
        """Run Algorithm 1 from the robot's current posture until the object is lifted and held, or a timeout.

        Args:
            dropout_cycles: cycle indices during which vision is switched off (the last estimate is kept).
            record_images: keep an external-view frame every 5 cycles in ``log["frames"]`` (for a GIF).
            segments: attractor segments run in order, each until reached (default ``[Segment()]``: grasp the
                target). A segment with ``grasp=True`` ends the reach: grasp reflex, lift, hold. All segments
                share the cycle budget ``timeout_s``.
        """
        cfg = self.cfg
        st = self.begin_trial(dropout_cycles, record_images)
        if isinstance(st, TrialResult):
            return st
        segs = list(segments) if segments else [Segment()]
        n_max = int(np.ceil(cfg.timeout_s / cfg.dt))
        grasp_cycle, grasp_seg, outcome, lift = None, None, "timeout", 0.0
        for i, seg in enumerate(segs):
            st.segment_index = i
            reached = False
            while st.k < n_max and not reached:
                reached = self.cycle(st, seg)["reached"]
            if not reached:
                break
            if seg is not None and not seg.grasp and i == len(segs) - 1:
                outcome = "reached"  # the last segment is not a grasp: the trial ends at its attractor
            if seg is None or seg.grasp:
                grasp_cycle, grasp_seg = st.k - 1, seg
                break
        if grasp_cycle is not None:
            outcome, lift = self.grasp_and_lift(st, grasp_seg)
        arrays = {k: np.asarray(v) for k, v in st.log.items()}
        if record_images:
            arrays["frames"] = st.frames
        ttg = grasp_cycle * cfg.dt if grasp_cycle is not None else float("nan")
        fe = float(np.linalg.norm(arrays["xi_a"][-1])) if len(arrays["xi_a"]) else float("nan")
        return TrialResult(outcome, outcome == "success", ttg, fe, lift, log=arrays, timings_ms=st.timings)

    def _gaze_point(self, q_head: np.ndarray, q_torso: np.ndarray | None = None) -> np.ndarray | None:
        """Fixation point of the two optical axes (None when they are parallel/divergent)."""
        qt = self.q_torso if q_torso is None else np.asarray(q_torso, float)
        with torch.no_grad():
            pt, valid = self.kin.fixation_point(torch.as_tensor(qt[None]), torch.as_tensor(q_head[None]),
                                                on_parallel="nan", return_valid=True)
        return pt[0].numpy() if bool(valid[0]) else None
