"""Segmented CDS reach around obstacles: the obstacle as an intermediary target (thesis 3.2.3, Figure 3.4).

Every control cycle, before :meth:`CDSController.cycle`:

1. **perception of the obstacles**: the obstacle colour is segmented in the two camera images that the target
   perception of the cycle rendered (no extra rendering) and the two centroids triangulated; the object's model
   (radius, height) is known, its position comes from vision. Small changes of the estimate are smoothed, jumps
   (a moved obstacle) taken at once, like the target estimate;
2. **forward planning** (:class:`~vmtorch.control.planning.EyeArmPlanner`): the eye-arm CDS is integrated from the
   current states (retinal error of the target estimate, palm in the target frame) to convergence, and every
   obstacle not yet passed is tagged against the predicted palm path (certain / likely / ignored);
3. **segment choice**: the first tagged obstacle along the path gets a via-point ``d_safety`` from its axis on the
   predicted collision side; the segment is then *start -> via-point* with the gaze on the obstacle, the arm DS'
   attractor at the via-point and the hand DS' attractor at the passing hand configuration. A via-point that the
   arm IK cannot reach, or that lies inside another obstacle's enlarged cylinder, is moved to the other side; with
   neither side free the trial ends as ``"blocked"`` (the robot stops, nothing is presented as a grasp). The
   via-point segment is kept until the palm is within ``pass_tol_m`` of the via-point (the obstacle is then
   passed) unless the obstacle moves by more than ``jump_m``, when it is re-tagged (and possibly dropped). With no
   tagged obstacle the segment is *-> grasp* (gaze, arm and hand to the target);
4. the **rest posture** of the arm IK's secondary task is ``E[q | x]`` of the learned model (GMR,
   :class:`~vmtorch.models.rest_posture.RestPosture`) at the current palm, so the whole arm swings around the
   obstacle; the shoulder pitch, shoulder roll and elbow parts are applied (the controller of issue 4 holds the torso
fixed, and the demonstrations keep it there).

With ``clearance_check`` (the suites' setting; an engineering addition for the iCub's hand, docs/obstacle.md) the
via-point is chosen among candidates (both sides, 1.4 x d_safety, heights above the obstacle top, and a point above
the obstacle axis) by the whole robot's predicted clearance (:class:`ClearanceChecker`: the arm IK along the
CDS-predicted segments in a kinematic copy of the robot, pybullet closest points), once per (re-)tag; the approach
yaw likewise at the start. With ``pregrasp_height_m`` the via-point is followed by a pre-grasp point above the grasp
and the descent to it (three attractors of the same CDS); in those two segments the target estimate is kept and the
eye-arm coupling is off (gaze attractor = the current fixation point).

With ``orient_at_via`` the palm turns to the grasp orientation at the via-point (in place, at a limited rate) before
the pre-grasp segment starts; with ``min_clearance_m`` a plan the checker predicts closer than that to an obstacle
is not executed (``target_blocked`` before moving when every accepted yaw's grasp / descent is, ``blocked`` when the
best via-point of the search is); with ``reyaw_blocked`` a target blocked at the trial's yaw (after the obstacle
moved) gets the approach yaw chosen again.

An obstacle whose enlarged cylinder contains the grasp position of the palm, or that overlaps the target, makes the
grasp impossible without touching it: the trial ends as ``"target_blocked"`` before moving (or as soon as it is
seen there). Contacts: every cycle pybullet's closest points between the robot (any link) and every obstacle;
an obstacle that moved by more than 5 mm without a scripted perturbation also counts as touched.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from vmtorch.control.cds_controller import CDSController, OcclusionGate, Segment, TrialResult
from vmtorch.control.planning import (Cylinder, EyeArmPlanner, PlannerConfig, hand_paths, plan_obstacles,
                                      palm_path, segment_point_distance, via_point)
from vmtorch.data.demos import arm_state, grasp_frame
from vmtorch.sim import joints as J

__all__ = ["ObstacleController", "ObstacleConfig", "ObstacleTrial"]


@dataclass
class ObstacleConfig:
    """Settings of :class:`ObstacleController` (``configs/suite/obstacle.yaml`` ``obstacle_controller:``)."""

    obstacles: Sequence[str] = ("obstacle",)  # scene objects (and colour specs) that may obstruct the reach
    pass_tol_m: float = 0.02  # the via-point is reached (the obstacle passed) within this distance
    smoothing: float = 0.3
    jump_m: float = 0.03  # a larger change of an obstacle estimate: it moved (re-tag at once); the arm occluding
    # part of the obstacle shifts its centroid by up to ~2 cm
    jump_passed_m: float | None = None  # jump threshold of an obstacle already passed (None: jump_m); its
    # estimate is frozen otherwise. The hand descending beside it occludes it and shifts the stereo estimate by
    # 2-9 cm, which re-tagged it and sent the hand back up
    free_rotation: bool = True  # via segments: position-only arm IK (ViaSegment)
    hold_passing_hand: bool = True  # via segments: the hand holds the passing preshape. The arm-hand coupling of
    # cds.pt was learned on grasps only: with the passing configuration as the hand DS' attractor it still opens
    # the hand to the grasp aperture while |xi_a| is large, and the open fingers (9.5 cm) touched the obstacle
    via_above_top: bool = True  # anterior via-points at least at the enlarged obstacle's top: passing in front of
    # the obstacle, the forearm trails back over it (posterior: it trails away from it, the path height is kept)
    gaze_release_m: float = 0.05  # the gaze leaves the obstacle for the target when the palm is this close to the
    # via-point (humans: the gaze leaves the obstacle before the hand passes it, thesis 2.2.5); 0: at the via-point
    passing_hand_deg: Sequence[float] | None = None  # passing hand configuration; None: the rest-posture model's
    timeout_s: float = 12.0  # whole trial, both segments
    fixation_px: float = 10.0  # the obstacle counts as fixated when its retinal error falls below this
    contact_distance_m: float = 0.0  # closest-point distance counted as contact (0: touching or penetrating)
    moved_m: float = 0.005  # an obstacle displaced this much without a scripted perturbation was touched
    via_reach_tol_m: float = 0.005  # a via-point the arm IK reaches within this is reachable
    on_table: bool = True  # obstacles stand on the table: their height from the table top, not from stereo
    vision: bool = True  # False: obstacle positions from the simulator (ground truth), for tests of the scheme
    estimate: str = "centroid"  # obstacle (x, y) from stereo: "centroid" (triangulated blob centroids) or "axis"
    # (the vertical cylinder axis fitted to the two blobs' symmetry axes, :func:`vertical_axis_xy`; the centroids
    # of a tall cylinder seen from above are different points of it in the two images: 3-7 mm horizontal bias)
    axis_max_shift_m: float = 0.015  # "axis": a fit farther than this from the centroid estimate is not taken
    via_score_descent: bool = True  # the via-point candidates are scored with the descent from the pre-grasp
    # point too (False: without it; it is the same for every candidate, and where it is the closest part all
    # candidates tied at its clearance, the first won; the yaw choice scores it, yaw_score: descent)
    retag_in_descent: bool = True  # False: no via-point once the descent from the pre-grasp point has begun (the
    # hand beside the glass occludes the obstacle; a re-tag there sent it back up through the obstacle)
    # --- whole-arm clearance (engineering addition for the iCub's hand and forearm, see docs/obstacle.md) ---
    clearance_check: bool = False  # choose the via-point (side, distance, height) and the approach yaw by the
    # predicted clearance of the whole robot (ClearanceChecker: arm IK along the CDS-predicted segments, pybullet
    # closest points in a kinematic copy of the robot); once per (re-)tag, not every cycle
    via_distance_scale: Sequence[float] = (1.0, 1.4)  # candidate via distances, times d_safety_m
    via_dz_m: Sequence[float] = (0.0, 0.04, 0.08)  # candidate via heights above the base height (below)
    via_base: str = "top"  # base height of the candidates: "top" (enlarged obstacle top, at least the palm's
    # start height minus 4 cm) or "path" (the predicted palm height where it passes, the thesis' via-point)
    pregrasp_height_m: float | None = None  # after the via-point: a pre-grasp point this high above the grasp,
    # then the descent to the grasp (the side grasp's lateral approach sweeps an obstacle standing 6-10 cm beside
    # the glass); None: via-point -> grasp, as in the thesis
    pregrasp_tol_m: float = 0.02
    freeze_target_above: bool = True  # pre-grasp and descent segments keep the target estimate: the hand above
    # the glass occludes it, the estimate jumped by 1-3 cm and the eye-arm coupling (retinal error -> the
    # demonstrations' start offset) pushed the palm 3-5 cm sideways into the obstacle
    eye_arm_above: bool = False  # pre-grasp and descent segments: the gaze attractor is the target (True) or the
    # point the eyes fixate (False: no eye-arm coupling there; the torso lean of the arm IK moves the cameras, the
    # retinal error of the glass grew to 3-8 px and the coupling pushed the palm 3-5 cm sideways into the obstacle)
    descent_hand: str = "open"  # hand held during the descent from the pre-grasp point (hand_posture preset)
    descent: str = "cds"  # descent from the pre-grasp point: "cds" (the arm DS' attractor at the grasp; its
    # transient moves the palm ~1.7 cm towards the approach side) or "straight" (an addition outside the thesis'
    # scheme: the arm DS still drives the descent towards the grasp, but every palm command is projected onto the
    # vertical line through the grasp position, so the palm goes straight down; ViaSegment.straight)
    check_stride: int = 3  # clearance check: every n-th point of the predicted segments
    check_iters: int = 15  # arm IK iterations per checked point (warm started along the path)
    min_clearance_m: float | None = None  # best predicted clearance below this: outcome "blocked" (None: go)
    stall_s: float = 1.0  # a via / pre-grasp segment whose |xi_a| improved by less than stall_progress_m in this
    stall_progress_m: float = 0.002  # time while below stall_pass_m counts as reached (0: off)
    stall_pass_m: float = 0.04
    over_height_m: float | None = None  # also a candidate via-point above the obstacle axis, this high above
    # the enlarged top (plus via_dz_m); None: anterior / posterior only (the thesis' sides)
    clearance_yaw: bool = True  # with clearance_check: the approach yaw (of the controller's candidates) whose
    # grasp posture keeps the robot farthest from the obstacles
    side_switch_gain_m: float = 0.01  # a re-tag switches the side only for this much more predicted clearance
    yaw_gain_m: float = 0.003  # a later yaw candidate must improve the grasp posture's clearance by this
    clearance_yaw_candidates_deg: Sequence[float] | None = None  # approach yaws the clearance choice tries
    # (each still checked by the controller: grasp and lift reachable, glass fixatable); None: the controller's
    # yaw_candidates_deg
    yaw_score: str = "grasp"  # what the yaw choice scores: "grasp" (the grasp posture) or "descent" (the grasp
    # posture and the predicted descent from the pre-grasp point, the smaller clearance)
    via_hands: Sequence[str] = ("passing",)  # candidate hand postures held in the via segment: "passing" (the
    # model's passing configuration), "start" (the hand as it is at the start), or a hand_posture preset
    replan_below_m: float | None = None  # with clearance_check: a best via candidate predicted below this
    # clearance (the checker foresees a contact, e.g. after the obstacle moved) starts a wider search: higher
    # via-points (replan_dz_m), straight up from the palm first, and (replan_yaw) the other approach yaws the
    # controller accepted at the start, the descent scored; the clearest plan is taken (None: off)
    replan_dz_m: Sequence[float] = (0.09, 0.12)
    replan_yaw: bool = True
    occluded_jump_cycles: int | None = None  # a jump of an obstacle estimate seen while the arm (its links
    # projected into the images with the known joint angles) overlaps the obstacle's blob in either image is taken
    # only after this many consecutive occluded detections agree on it (within jump_m / 2); unoccluded jumps at
    # once. The hand above the obstacle occludes it and its estimate jumped by 3-4 cm, re-tagging it up to seven
    # times in one trial (None: every jump at once)
    occlusion_margin_px: float = 12.0  # the blob's bounding box is enlarged by this for the arm overlap test
    follow_prediction: bool = False  # with clearance_check: in the via and pre-grasp segments the arm IK's rest
    # posture (arm and torso) is the checker's predicted posture at the nearest predicted palm point of that
    # segment, not the GMR rest: with the GMR rest the arm drifted in its null space while the palm waited at the
    # via-point (wrist 40 deg, elbow 11 deg, torso 14 deg off the prediction) and the forearm swung into the
    # obstacle when the grasp orientation was imposed; the clearance the checker predicted is then the executed one
    orient_at_via: bool = False  # with pregrasp_height_m: when the via-point is reached the palm first turns to the
    # grasp orientation there (the palm held where it is), and the pre-grasp segment starts only when the executed
    # arm and torso joints are within orient_lag_deg of the commanded ones (or after orient_timeout_s). Without it
    # the orientation switched at once at the start of the pre-grasp segment: the wrist lagged its command by up to
    # 25 deg (arm speed limit), the palm ended ~5 mm below every command, and since the arm DS restarts from the
    # measured palm each cycle the palm came down 3-4 cm below the predicted path onto the obstacle's top
    orient_lag_deg: float = 4.0
    orient_rate_deg_s: float = 30.0  # the commanded palm orientation turns at this rate (slerp from the palm's
    # orientation when the via-point is reached): an instant switch made the joints swing the palm by ~5 cm
    orient_timeout_s: float = 1.5  # after the turn has been commanded
    reyaw_blocked: bool = False  # with clearance_check and clearance_yaw: an obstacle seen (e.g. after it moved)
    # where it blocks the grasp at the trial's yaw (target_blocked) makes the controller choose the approach yaw
    # again as at the start (choose_yaw_for_clearance, from the current posture); only if every accepted yaw is
    # blocked too does the trial end as target_blocked (False: at once)
    # --- session 8 ---
    gate_model_area: bool = False  # the obstacles' occlusion gate (a blob shrunk below occlusion_frac of its area at
    # the last accepted detection is skipped, up to occlusion_max_cycles in a row) compares the blob area divided by
    # the area of the obstacle's model (known radius and height, standing on the table) projected into that camera
    # at the detection's estimate and clipped to the image (model_area_px): the eyes moving (distance, vergence,
    # the border of the image) change the blob's size but not this ratio (measured 1.05-1.08 unoccluded), a hand in
    # front of the obstacle does. Without it a shrink caused by the gaze alone blinded the controller for 12
    # cycles, during which the obstacle jumped against the hand (perturb_obstacle trial 12: contact). Only where the
    # model's projection lies whole in both images; cut by the border, the blob area is gated as without the option
    # (a blob leaving the image has a biased centroid and the model clipped there shrinks with it: perturb trial 21)
    retreat_m: float | None = None  # with clearance_check: a jump of an obstacle estimate (taken, or an occluded one
    # held back by occluded_jump_cycles) that puts the obstacle (true size, at the new estimate) closer than this to
    # any robot link in the current posture starts a withdrawal reflex before any re-plan: for retreat_cycles
    # cycles the arm IK's palm command is the palm moved retreat_step_m away from the obstacle axis (horizontally,
    # from the axis to the closest robot point, measured again with every detection) and retreat_up_m up, the palm
    # orientation and the hand held; once per jump (None: off)
    retreat_cycles: int = 3
    retreat_occluded_max: int | None = None  # withdrawals an obstacle's jumps seen while the arm overlaps its blob
    # (held back, not yet taken) may start until a jump of it is taken (None: no limit). The hand occluding an
    # obstacle beside the glass makes its centroid jump back and forth: each phantom started a withdrawal during the
    # grasp approach (perturb trial 25: four, the glass dropped). A real jump is taken after occluded_jump_cycles
    # agreeing detections and re-planned for; a real jump after the allowed phantoms gets no reflex (the cost)
    retreat_step_m: float = 0.02
    retreat_up_m: float = 0.01
    retreat_passed: bool = False  # also for an obstacle already passed (False: not; its estimate is frozen and a
    # jump of it is mostly the hand beside the glass occluding it: perturb trial 10, a withdrawal from such a
    # phantom in the pre-grasp segment let the phantom be seen unoccluded and taken -> target_blocked)
    retreat_in_descent: bool = False  # also in the descent from the pre-grasp point (False: not; the hand beside the
    # glass occludes the obstacle and its estimate jumps, as for retag_in_descent: obstacle trial 3 withdrew from
    # such a phantom 0.2 s before the grasp and dropped the glass)
    blocked_torso_rests_deg: Sequence[Sequence[float]] | None = None  # with clearance_check and clearance_yaw: when
    # every accepted approach yaw is blocked or predicted in contact (target_blocked at the start or after a jump,
    # or no via-point clear of the moved obstacle: blocked), the yaw is chosen again from other torso postures
    # [pitch, roll, yaw] of this list: the torso's roll and yaw commanded there (the arm IK's lean still moves the
    # pitch, its rest the listed pitch); the clearest (yaw, torso) is kept for the rest of the trial (with the side
    # grasp the forearm lies 8-12 cm behind the glass: an obstacle jumped there touches it at every arm posture of
    # the upright torso, perturb_obstacle trials 15, 18, 26). None: off
    blocked_yaw_candidates_deg: Sequence[float] | None = None  # yaws tried then (None: clearance_yaw_candidates_deg)
    # --- session 9 ---
    occluded_dv: float | None = None  # a detection whose blob centroid lies farther than this fraction of the
    # model's projected height above or below the centroid of the obstacle model projected at its estimate (in
    # either image; the model standing on the table, model_projection) counts as occluded (occluded_jump_cycles
    # applies), whatever the arm overlap test says: a blob cut by something in front of it or by the image border
    # loses its lower or upper part, its centroid moves up or down and the stereo estimate with it. The occlusion
    # gate compares with the LAST accepted detection, so an occlusion that grows a few per cent per cycle passes
    # it: in perturb_obstacle trial 26 the arm hid the passed obstacle from the right camera outside the links the
    # overlap test projects (blob 1343 -> 568 px while the model stays at ~1300), the estimate rose from 1.7 to 7 cm
    # above the table and drifted 6 cm towards the robot, was taken as a jump and the trial ended blocked. (The
    # stereo height alone is no test: unoccluded it lies 0.7-1.7 cm above the model's centre, by the view.) None: off
    # --- session 10 ---
    second_arm: Mapping[str, Any] | None = None  # a trial the right arm ends blocked / target_blocked (no contact)
    # goes on with the LEFT arm (a robot built with urdf_cfg left_arm: true): the right arm withdraws to its start
    # posture in joint space (if the checker predicts that path clear), the torso turns to the second arm's rest and
    # this controller, run on the mirrored world (vmtorch.sim.mirror: the left arm is the right arm there, every
    # model holds unchanged), reaches from the left arm's ready posture. Keys: ready_palm_m (3,) the left palm's
    # ready position in the root frame (set by place_second_arm at the trial's set-up), controller / obstacle:
    # overrides of the ControllerConfig / ObstacleConfig of the mirrored controller (e.g. its torso rest
    # q_torso_deg in the mirrored world and its approach yaws), withdraw_s: the withdrawal's time limit. None: off


@dataclass
class ObstacleTrial:
    """A :class:`TrialResult` plus what the obstacle scheme did."""

    result: TrialResult
    outcome: str  # the reach outcome, or target_blocked / blocked
    contact: bool  # any robot link touched an obstacle
    contact_links: list
    min_palm_obstacle_m: float  # horizontal distance palm centre - obstacle axis, smallest over the trial
    min_robot_obstacle_m: float  # smallest surface distance between any robot link and any obstacle
    tags: list  # per cycle: list of (name, kind, side) of the tags
    plans: list  # predicted palm paths (T, 3) when the plan changed (first plan, segment changes, moved obstacles)
    planning_ms: list
    fixated: dict  # obstacle name -> its retinal error fell below fixation_px during a via segment
    first_tag: dict  # obstacle name -> (kind, side) of the first tagging (None: ignored at the start)
    log: dict = field(default_factory=dict)
    clearance_check_ms: list = field(default_factory=list)  # cost of each via choice with the clearance check
    contact_cycles: dict = field(default_factory=dict)  # cycle -> (segment: obstacle name / pre / descent /
    # target, robot links touching an obstacle) for every cycle with a contact
    yaw_deg: float = float("nan")  # approach yaw of the trial
    yaw_scores: dict = field(default_factory=dict)  # clearance choice: yaw [deg] -> predicted clearance [m] (None:
    # rejected by the controller)
    occluded_jumps_rejected: int = 0  # detections of an estimate jump not taken (occluded view, not confirmed)
    reyawed: list = field(default_factory=list)  # reyaw_blocked: (cycle, new approach yaw [deg]) of each re-choice
    retreats: list = field(default_factory=list)  # retreat_m: (cycle, robot-obstacle distance [m], link) of each
    # withdrawal cycle
    torso_fallbacks: list = field(default_factory=list)  # blocked_torso_rests_deg: (cycle, yaw [deg], torso rest
    # [deg] or None when no posture cleared, predicted clearance [m]) of each try
    arm: str = "right"  # the arm that ended the trial (second_arm: "left")
    second_arm: dict | None = None  # second_arm: first_outcome, first_duration_s, switched, withdraw_clearance_m,
    # withdraw_s, withdraw_contact_links, second_outcome (None: the first arm's trial was not blocked)
    first_log: dict | None = None  # second_arm: the first (right) arm's log


@dataclass
class Prediction:
    """The checker's predicted path of a chosen plan: palm points (N, 3), arm (N, 7) and torso (N, 3) postures and
    the segment of each point (N,) ("via", "pre", "descent", "grasp")."""

    points: np.ndarray
    q_arm: np.ndarray
    q_torso: np.ndarray
    segment: np.ndarray

    def posture_near(self, palm: np.ndarray, segment: str) -> tuple[np.ndarray, np.ndarray] | None:
        """Arm and torso posture predicted at the point of ``segment`` nearest to ``palm`` (None: no such point)."""
        idx = np.flatnonzero(self.segment == segment)
        if not len(idx):
            return None
        i = idx[np.argmin(np.linalg.norm(self.points[idx] - np.asarray(palm, float), axis=1))]
        return self.q_arm[i].copy(), self.q_torso[i].copy()


@dataclass
class ViaSegment(Segment):
    """A via-point :class:`Segment` whose palm orientation is free (position-only arm IK): with the side-grasp
    orientation the iCub's forearm trails horizontally behind the palm and sweeps an obstacle the palm passes in
    front of (measured: penetration 1-4 cm at every approach yaw); free, the rest posture lifts the forearm."""

    free_rotation: bool = True
    hold_hand: Any = None  # (9,) hand posture commanded throughout the segment instead of the hand DS output
    fixed_rotation: bool = False  # the attractor's orientation throughout (no orientation coupling to |xi_a|)
    straight: bool = False  # palm commands projected onto the vertical line through the attractor (the arm DS
    # output keeps its height; its horizontal transient is removed): the straight descent (ObstacleConfig.descent)
    torso_rest: Any = None  # (3,) rest posture of the torso for the arm IK in this segment (None: the controller's
    # q_torso), or a callable f(ctl, state) -> (3,)
    command_position: Any = None  # (3,) palm position given to the arm IK this cycle instead of the arm DS output
    # (the withdrawal reflex, ObstacleConfig.retreat_m); the gaze and the logging run as in any cycle


class _CachingController(CDSController):
    """The CDS controller, keeping the camera images its target perception rendered (for the obstacles), and
    honouring :class:`ViaSegment`'s free orientation."""

    images: dict = {}
    freeze_target: bool = False  # perceive() keeps the last target estimate (pre-grasp and descent segments)

    def cycle(self, state, segment=None):
        straight = getattr(segment, "straight", False)
        torso_rest = getattr(segment, "torso_rest", None)
        command = getattr(segment, "command_position", None)
        if not straight and torso_rest is None and command is None:
            return self._cycle_hold(state, segment)
        real_solve = self.arm.solve
        line = grasp_frame(state.est, state.yaw)[0] if straight and segment.palm_position is None else None
        qt_rest = torso_rest(self, state) if callable(torso_rest) else torso_rest

        def solve(position, *a, **k):  # the arm command of this cycle (onto the vertical line; its torso rest)
            p = np.array(position if command is None else command, float)
            if straight:
                xy = line if line is not None else np.asarray(
                    segment.palm_position(self, state) if callable(segment.palm_position) else segment.palm_position)
                p[:2] = xy[:2]
            if qt_rest is not None:
                k["q_torso_rest"] = np.asarray(qt_rest, float)
            return real_solve(p, *a, **k)

        self.arm.solve = solve
        try:
            return self._cycle_hold(state, segment)
        finally:
            del self.arm.solve  # back to the class method

    def _cycle_hold(self, state, segment):
        hold = getattr(segment, "hold_hand", None)
        if hold is None:
            return super().cycle(state, segment)
        hold = np.asarray(hold, float)
        real = self.robot.set_targets

        def set_targets(group, q):
            return real(group, hold if group == "hand" else q)

        self.robot.set_targets = set_targets
        try:
            out = super().cycle(state, segment)
        finally:
            del self.robot.set_targets  # back to the class method
        state.q_hand_cmd = hold.copy()
        return out

    def palm_rotation(self, state, seg, xi_a_norm):  # a free ViaSegment (palm_rotation None): the base returns None
        if getattr(seg, "fixed_rotation", False):  # pre-grasp and descent: already in the grasp orientation
            return seg.palm_rotation
        return super().palm_rotation(state, seg, xi_a_norm)

    def resolve_segment(self, segment, state):
        out = super().resolve_segment(segment, state)
        if getattr(segment, "free_rotation", False):
            out.palm_rotation = None  # ArmIK.solve: position only
        out.fixed_rotation = bool(getattr(segment, "fixed_rotation", False))
        return out

    def perceive(self):
        imgs, real = {}, self.robot.render

        def render(side, **kw):
            imgs[side] = real(side, **kw)
            return imgs[side]

        self.robot.render = render
        try:
            out = super().perceive()
        finally:
            del self.robot.render  # back to the class method
            self.images = {s: (im, self.robot.camera_pose(s)) for s, im in imgs.items()}
        if self.freeze_target:  # the images still serve the obstacles; the target estimate is kept (a drop-out)
            return None, None
        return out


class ClearanceChecker:
    """Whole-robot clearance along a predicted palm path, in a kinematic copy of the robot.

    The copy (:class:`~vmtorch.sim.robot.ICub` on its own pybullet client, the same URDF) never runs physics:
    for every checked palm point the controller's arm IK (with the rest posture the controller would use there,
    warm started from the previous point, as in the closed loop) gives the posture, the copy is reset to it
    (arm, torso, hand) and pybullet's closest points between all robot links and the obstacle cylinders (static
    bodies at the estimated positions) give the signed distance. This is what the obstacle demonstrations'
    teacher measures, applied to the controller's own predicted path.
    """

    def __init__(self, robot, arm_ik, rest_fn, max_distance_m: float = 0.2):
        from vmtorch.sim.robot import ICub

        self.copy = ICub(urdf=robot.urdf_path)
        self.arm, self.rest_fn, self.max_d = arm_ik, rest_fn, float(max_distance_m)
        self.bodies: dict[str, tuple[int, tuple]] = {}
        self.names = {i: n for n, i in self.copy._link_index.items()}

    def set_obstacles(self, cyls: Mapping[str, Cylinder]) -> None:
        """Place the obstacle cylinders (their true size, no margin: the margin is the clearance itself)."""
        import pybullet as p

        c = self.copy.client
        for n in [n for n in self.bodies if n not in cyls]:
            p.removeBody(self.bodies.pop(n)[0], physicsClientId=c)
        for n, cyl in cyls.items():
            key = (round(cyl.radius, 6), round(cyl.z_top - cyl.z_bottom, 6))
            if n not in self.bodies or self.bodies[n][1] != key:
                if n in self.bodies:
                    p.removeBody(self.bodies[n][0], physicsClientId=c)
                col = p.createCollisionShape(p.GEOM_CYLINDER, radius=key[0], height=key[1], physicsClientId=c)
                self.bodies[n] = (p.createMultiBody(0.0, col, -1, physicsClientId=c), key)
            p.resetBasePositionAndOrientation(self.bodies[n][0], [cyl.x, cyl.y, 0.5 * (cyl.z_bottom + cyl.z_top)],
                                              [0, 0, 0, 1], physicsClientId=c)

    def distance(self) -> tuple[float, str]:
        """Smallest signed distance [m] between the copy's links and the obstacles, and the link."""
        import pybullet as p

        best, link = self.max_d, "-"
        for bid, _ in self.bodies.values():
            for pt in p.getClosestPoints(self.copy.id, bid, self.max_d, physicsClientId=self.copy.client):
                if pt[8] < best:
                    best, link = float(pt[8]), self.names.get(pt[3], str(pt[3]))
        return best, link

    def posture_distance(self, q_arm, q_torso, q_hand) -> tuple[float, str]:
        """:meth:`distance` with the copy set to the posture (arm, torso, hand)."""
        self.copy.reset_joints("arm", q_arm)
        self.copy.reset_joints("torso", q_torso)
        self.copy.reset_joints("hand", q_hand)
        return self.distance()

    def path(self, points, rotations, hands, q_arm0, q_torso0, q_torso_rest, iters: int = 15) -> dict:
        """Clearance along palm ``points`` (N, 3) with palm ``rotations`` (N entries, None: position only) and
        hand postures (N, 9): ``{"clearance_m", "link", "index", "max_position_error_m", "q_arm", "q_torso",
        "distances", "position_errors", "q_path", "qt_path"}`` (the last four per point: clearance, the arm IK's
        position error, arm and torso posture)."""
        q, qt = np.asarray(q_arm0, float).copy(), np.asarray(q_torso0, float).copy()
        out = {"clearance_m": self.max_d, "link": "-", "index": -1, "max_position_error_m": 0.0, "distances": [],
               "position_errors": [], "q_path": [], "qt_path": []}
        for i, (x, R, h) in enumerate(zip(points, rotations, hands)):
            r = self.arm.solve(x, R, qt, q, max_iter=iters, q_rest=self.rest_fn(x), q_torso_rest=q_torso_rest)
            q, qt = r.q_arm, r.q_torso
            out["q_path"].append(q.copy())
            out["qt_path"].append(qt.copy())
            out["max_position_error_m"] = max(out["max_position_error_m"], r.position_error_m)
            out["position_errors"].append(float(r.position_error_m))
            d, link = self.posture_distance(q, qt, h)
            out["distances"].append(d)
            if d < out["clearance_m"]:
                out.update(clearance_m=d, link=link, index=i)
        out["q_arm"], out["q_torso"] = q, qt
        return out

    def closest(self, q_arm, q_torso, q_hand) -> tuple[float, str, np.ndarray]:
        """Smallest signed distance [m] between the copy (set to the posture) and the obstacles, the link and the
        closest point on the robot (3,). The posture may be a measured one: it is clipped to the joint limits."""
        import pybullet as p

        from vmtorch.sim.joints import limits

        for group, q in (("arm", q_arm), ("torso", q_torso), ("hand", q_hand)):
            self.copy.reset_joints(group, np.clip(np.asarray(q, float), *limits(group)))
        best, link, pt_r = self.max_d, "-", np.full(3, np.nan)
        for bid, _ in self.bodies.values():
            for pt in p.getClosestPoints(self.copy.id, bid, self.max_d, physicsClientId=self.copy.client):
                if pt[8] < best:
                    best, link, pt_r = float(pt[8]), self.names.get(pt[3], str(pt[3])), np.asarray(pt[5], float)
        return best, link, pt_r

    def close(self) -> None:
        self.copy.close()


class ObstacleController:
    """The segmented eye-arm-hand controller (module docstring).

    Args:
        robot, scene, model, vision, config: as :class:`~vmtorch.control.CDSController` (``config`` = its
            ``ControllerConfig`` fields).
        planner: :class:`PlannerConfig` or mapping; obstacle: :class:`ObstacleConfig` or mapping.
        rest_posture: a :class:`~vmtorch.models.rest_posture.RestPosture` (None: ``ArmIK.q_rest`` throughout and
            ``passing_hand_deg`` must be given).
    """

    def __init__(self, robot, scene, model, vision: Mapping[str, Any], config=None, planner=None, obstacle=None,
                 rest_posture=None, kinematics=None):
        from vmtorch.vision.segmentation import color_specs_from_config

        self.ctl = _CachingController(robot, scene, model, vision, config=config, kinematics=kinematics)
        self.robot, self.scene = robot, scene
        self._build_args = (model, vision, config, planner, obstacle, rest_posture, kinematics)
        self.second = None  # the mirrored controller of the left arm (second_arm), built on first use
        self.pcfg = planner if isinstance(planner, PlannerConfig) else PlannerConfig(**dict(planner or {}))
        self.ocfg = obstacle if isinstance(obstacle, ObstacleConfig) else ObstacleConfig(**dict(obstacle or {}))
        if self.ocfg.second_arm is not None and not getattr(robot, "left_arm", False):
            raise ValueError("second_arm needs a robot with a left arm (suite left_arm: true, or the robot's "
                             "urdf_cfg left_arm: true)")
        self.planner = EyeArmPlanner(self.ctl.fz, self.pcfg)
        self.rest = rest_posture
        specs = color_specs_from_config(dict(dict(vision)["colors"]))
        self.specs = {}
        for name in self.ocfg.obstacles:
            if name == self.ctl.cfg.target:
                raise ValueError(f"obstacle {name!r} is the target")
            obj = scene._get(name)  # clear error for an unknown object
            if obj.shape != "cylinder":
                raise ValueError(f"obstacle {name!r} must be a cylinder (the planner models obstacles as cylinders), "
                                 f"got {obj.shape}")
            if self.ocfg.vision and name not in specs:
                raise ValueError(f"no colour spec for the obstacle {name!r} (have {sorted(specs)})")
            self.specs[name] = specs.get(name)
        self._obs_gates: dict = {}  # obstacle name -> OcclusionGate
        self.occluded: dict = {}  # obstacle name -> the arm overlapped its blob at the last perception
        self._last_side: dict = {}
        if self.ocfg.passing_hand_deg is not None:
            self.passing_hand = np.radians(np.asarray(self.ocfg.passing_hand_deg, float))
            if self.passing_hand.shape != (9,):
                raise ValueError(f"passing_hand_deg must have 9 values, got {self.passing_hand.shape}")
        elif rest_posture is not None:
            self.passing_hand = np.asarray(rest_posture.passing_hand, float)
        else:
            raise ValueError("give obstacle.passing_hand_deg or a rest-posture model with a passing hand")
        if self.ocfg.pregrasp_height_m is not None and not self.ocfg.pregrasp_height_m > 0:
            raise ValueError(f"pregrasp_height_m must be > 0 or None, got {self.ocfg.pregrasp_height_m}")
        if self.ocfg.descent not in ("cds", "straight"):
            raise ValueError(f"descent must be 'cds' or 'straight', got {self.ocfg.descent!r}")
        if self.ocfg.estimate not in ("centroid", "axis"):
            raise ValueError(f"estimate must be 'centroid' or 'axis', got {self.ocfg.estimate!r}")
        if self.ocfg.yaw_score not in ("grasp", "descent"):
            raise ValueError(f"yaw_score must be 'grasp' or 'descent', got {self.ocfg.yaw_score!r}")
        if self.ocfg.via_base not in ("top", "path"):
            raise ValueError(f"via_base must be 'top' or 'path', got {self.ocfg.via_base!r}")
        if self.ocfg.check_stride < 1 or not len(self.ocfg.via_distance_scale) or not len(self.ocfg.via_dz_m):
            raise ValueError("check_stride must be >= 1 and via_distance_scale, via_dz_m non-empty")
        if self.ocfg.occluded_dv is not None and not self.ocfg.occluded_dv > 0:
            raise ValueError(f"occluded_dv must be > 0 or None, got {self.ocfg.occluded_dv}")
        from vmtorch.sim.hand import hand_posture

        self.descent_hand = hand_posture(self.ocfg.descent_hand)
        self.checker = ClearanceChecker(robot, self.ctl.arm, self._rest) if self.ocfg.clearance_check else None
        self._q_torso0 = self.ctl.q_torso.copy()  # restored at every trial's start and end (blocked_torso_rests_deg)
        self._torso_rests = None
        if self.ocfg.blocked_torso_rests_deg is not None:
            rests = np.radians(np.asarray(self.ocfg.blocked_torso_rests_deg, float))
            if rests.ndim != 2 or rests.shape[1] != 3 or not len(rests):
                raise ValueError(f"blocked_torso_rests_deg must be a list of [pitch, roll, yaw], got "
                                 f"{self.ocfg.blocked_torso_rests_deg}")
            self._torso_rests = rests

    def close(self) -> None:
        """Close the clearance checker's pybullet client (the robot and the scene are the caller's)."""
        if self.checker is not None:
            self.checker.close()
            self.checker = None
        if self.second is not None:
            self.second.close()
            self.second = None

    # ------------------------------------------------------------------ the second arm (session 10)
    def second_controller(self) -> "ObstacleController":
        """The left arm's controller: this controller's settings (with ``second_arm``'s overrides) on the mirrored
        robot and scene (:mod:`vmtorch.sim.mirror`)."""
        if self.ocfg.second_arm is None:
            raise ValueError("second_arm is not configured (ObstacleConfig.second_arm)")
        if self.second is None:
            from dataclasses import asdict, is_dataclass

            from vmtorch.sim.mirror import MirroredRobot, MirroredScene

            sa = dict(self.ocfg.second_arm)
            unknown = set(sa) - {"ready_palm_m", "controller", "obstacle", "withdraw_s"}
            if unknown:
                raise ValueError(f"second_arm: unknown keys {sorted(unknown)}")
            model, vision, config, planner, _, rest, kin = self._build_args
            ctl_cfg = asdict(config) if is_dataclass(config) else dict(config or {})
            ctl_cfg.update(dict(sa.get("controller") or {}))
            ob = asdict(self.ocfg)
            ob.update(dict(sa.get("obstacle") or {}))
            ob["second_arm"] = None
            mr = MirroredRobot(self.robot)
            self.second = ObstacleController(mr, MirroredScene(self.scene, mr), model, vision, config=ctl_cfg,
                                             planner=self.pcfg, obstacle=ob, rest_posture=rest, kinematics=kin)
        return self.second

    def place_second_arm(self) -> None:
        """Trial set-up: put the left arm (kinematically) at its ready posture, ``second_arm.ready_palm_m`` with
        the side grasp's orientation (yaw 0) in the mirrored world, the hand relaxed."""
        from vmtorch.data.demos import HAND_REST
        from vmtorch.sim.mirror import mirror_point

        sec = self.second_controller()
        ready = np.asarray(self.ocfg.second_arm.get("ready_palm_m"), float)
        if ready.shape != (3,) or not np.isfinite(ready).all():
            raise ValueError(f"second_arm.ready_palm_m must be a finite (3,) position, got {ready}")
        from vmtorch.control.arm_ik import ArmIK

        pos = mirror_point(ready)
        _, R = grasp_frame(pos, 0.0)
        arm_only = ArmIK(kinematics=sec.ctl.arm.kin, q_rest=sec.ctl.arm.q_rest)  # the torso stays where it is
        ik = arm_only.solve(pos, R, sec.robot.joints("torso"), sec.ctl.arm.q_rest, max_iter=200)
        if not ik.success:
            raise ValueError(f"second_arm.ready_palm_m {ready.tolist()} is out of the left arm's reach "
                             f"({ik.position_error_m * 100:.1f} cm)")
        sec.robot.reset_joints("arm", ik.q_arm)
        sec.robot.reset_joints("hand", HAND_REST)
        table = self.scene.robot_contacts("table", 0.0)
        if any(k.startswith("l_") for k in table):
            raise ValueError(f"second_arm.ready_palm_m {ready.tolist()}: the left arm touches the table "
                             f"({sorted(k for k in table if k.startswith('l_'))})")

    def _switch_arm(self, trial: "ObstacleTrial", record_images: bool, perturbed: Sequence[str]) -> "ObstacleTrial":
        """The right arm is blocked: withdraw it, hand over to the left arm (``second_arm``); see ObstacleConfig."""
        from vmtorch.sim.mirror import mirror_point, mirror_torso

        robot, scene, ctl = self.robot, self.scene, self.ctl
        sec = self.second_controller()
        sa = dict(self.ocfg.second_arm)
        t_first = float(trial.result.log["t"][-1]) if len(trial.result.log.get("t", [])) else 0.0
        info = {"first_outcome": trial.outcome, "first_duration_s": t_first, "switched": False}
        trial.second_arm = info
        q0, q1 = robot.joints("arm"), self._q_arm_start
        qt = robot.joints("torso")
        qt_goal = mirror_torso(sec._q_torso0)  # the second arm's torso rest, in the real world
        if self.checker is not None:  # the withdrawal path, predicted (the torso turning at the end)
            cyls = {n: self.cylinder(n, scene.object_position(n)) for n in self.specs}
            self.checker.set_obstacles(cyls)
            hand = np.clip(robot.joints("hand"), *J.limits("hand"))  # read back a hair past a limit
            ds = [self.checker.posture_distance(q0 + f * (q1 - q0), qt + max(0.0, 2 * f - 1) * (qt_goal - qt), hand)[0]
                  for f in np.linspace(0.0, 1.0, 11)]
            info["withdraw_clearance_m"] = float(min(ds))
            if min(ds) <= 0.0:
                return trial  # no withdrawal predicted clear: the first arm's outcome stands
        # pending perturbations now follow the left palm (a horizontal trigger keeps its fraction of the start
        # distance, now the left palm's)
        palm_l = robot.palm_pose(side="left")[0]
        for q in scene.perturbations:
            if not q.fired and q.trigger == "horizontal":
                o = scene.object_position(q.obj)[:2]
                d_r, d_l = float(np.hypot(*(self._palm0[:2] - o))), float(np.hypot(*(palm_l[:2] - o)))
                q.trigger_distance_m *= d_l / max(d_r, 1e-6)
        scene.palm_side = "left"
        links: set = set()
        n_cyc = int(round(float(sa.get("withdraw_s", 3.0)) / ctl.cfg.dt))
        n_sub = max(1, int(round(ctl.cfg.dt / robot.timestep_s)))
        robot.set_targets("arm", q1)
        k = 0
        for k in range(1, n_cyc + 1):
            if k * ctl.cfg.dt > 1.0 or np.max(np.abs(robot.joints("arm") - q1)) < np.radians(5.0):
                robot.set_targets("torso", qt_goal)
            scene.step(n_sub)
            for n in self.specs:
                links |= set(scene.robot_contacts(n, 0.0))
            if (np.max(np.abs(robot.joints("arm") - q1)) < np.radians(3.0)
                    and np.max(np.abs(robot.joints("torso") - qt_goal)) < np.radians(2.0)):
                break
        info.update({"switched": True, "withdraw_s": k * ctl.cfg.dt, "withdraw_contact_links": sorted(links)})
        trial2 = sec.run_trial(record_images=record_images, perturbed=perturbed)
        scene.palm_side = "right"
        # the second trial's world quantities back to the real world (logs, plans)
        for key in ("palm", "target_est", "target_true", "gaze_point", "xi_a", "xi_a_des", "obstacle_est", "via"):
            v = trial2.log.get(key)
            if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[-1] == 3:
                trial2.log[key] = mirror_point(v)
        for pl in trial2.plans:
            for key in ("path", "via", "executed"):
                if isinstance(pl.get(key), np.ndarray) and pl[key].shape[-1] == 3:
                    pl[key] = mirror_point(pl[key])
            pl["arm"] = "left"
        t_total = t_first + k * ctl.cfg.dt
        if np.isfinite(trial2.result.time_to_grasp_s):
            trial2.result.time_to_grasp_s += t_total
        info["second_outcome"] = trial2.outcome
        if links:  # a contact during the withdrawal
            trial2.contact, trial2.result.success = True, False
            trial2.contact_links = sorted(set(trial2.contact_links) | links)
        trial2.min_palm_obstacle_m = float(np.nanmin([trial.min_palm_obstacle_m, trial2.min_palm_obstacle_m]))
        trial2.min_robot_obstacle_m = float(np.nanmin([trial.min_robot_obstacle_m, trial2.min_robot_obstacle_m]))
        trial2.planning_ms = list(trial.planning_ms) + list(trial2.planning_ms)
        trial2.clearance_check_ms = list(trial.clearance_check_ms) + list(trial2.clearance_check_ms)
        trial2.plans = list(trial.plans) + list(trial2.plans)
        trial2.fixated = {n: bool(trial.fixated.get(n) or trial2.fixated.get(n)) for n in self.specs}
        trial2.first_tag = trial.first_tag
        trial2.occluded_jumps_rejected += trial.occluded_jumps_rejected
        trial2.second_arm = info
        trial2.arm = "left"
        trial2.first_log = trial.result.log
        return trial2

    # ------------------------------------------------------------------ perception
    def perceive_obstacles(self) -> dict[str, np.ndarray]:
        """Stereo estimates (3,) of the obstacles seen in both of the last rendered images."""
        from vmtorch.vision.stereo import DegenerateStereoError, triangulate

        if not self.ocfg.vision:
            return {n: self.scene.object_position(n) for n in self.specs}
        imgs = self.ctl.images
        self.occluded = {}  # obstacle name -> the arm overlaps its blob in an image (arm_overlaps)
        if set(imgs) != {"left", "right"}:
            return {}
        out = {}
        for name, spec in self.specs.items():
            b = {s: self.ctl.segmenter.segment(imgs[s][0], spec) for s in ("left", "right")}
            if not (b["left"].found and b["right"].found):
                continue
            # occlusion gate (as the target's, CDSController.perceive): the arm passing in front of the obstacle
            # hides part of it and shifts its centroid by centimetres; a blob that shrank below occlusion_frac of
            # its area at the last accepted detection is skipped (for at most occlusion_max_cycles in a row)
            gate = self._obs_gates.setdefault(name, OcclusionGate(self.ctl.cfg.occlusion_frac,
                                                                  self.ctl.cfg.occlusion_max_cycles))
            areas = [b["left"].area_px, b["right"].area_px]
            if not self.ocfg.gate_model_area and not gate.accept(areas):
                continue
            try:
                est = triangulate(b["left"].uv, b["right"].uv, imgs["left"][1], imgs["right"][1],
                                  self.robot.intrinsics["left"], self.robot.intrinsics["right"],
                                  min_ray_angle_rad=self.ctl.min_ray_angle)
            except DegenerateStereoError:
                continue
            if self.ocfg.gate_model_area:
                model = [self.model_area_px(name, est.point_root, imgs[sd][1], self.robot.intrinsics[sd],
                                            inside=True) for sd in ("left", "right")]
                norm = [a / max(m[0], 1.0) for a, m in zip(areas, model)]
                raw_gate = self._obs_gates.setdefault((name, "raw"), OcclusionGate(self.ctl.cfg.occlusion_frac,
                                                                                   self.ctl.cfg.occlusion_max_cycles))
                if all(m[1] for m in model):  # the model seen whole in both images: area / model area
                    if not gate.accept(norm):
                        continue  # smaller than the model's projection there, relative to the last accepted
                    raw_gate.accept(areas, gate=False)
                else:  # the model cut by the image border (the blob too, its centroid biased): the blob area,
                    if not raw_gate.accept(areas):  # as without the option
                        continue
                    gate.accept(norm, gate=False)
            out[name] = np.asarray(est.point_root, float)
            self.occluded[name] = any(self.arm_overlaps(b[sd].mask, imgs[sd][1], self.robot.intrinsics[sd],
                                                        out[name]) for sd in ("left", "right"))
            if self.ocfg.estimate == "axis" and b["left"].mask is not None and b["right"].mask is not None:
                r, h = (float(v) for v in self.scene._get(name).size[:2])
                z0 = self.scene.table_top_z
                xy = vertical_axis_xy([b["left"].mask, b["right"].mask], [imgs["left"][1], imgs["right"][1]],
                                      [self.robot.intrinsics["left"], self.robot.intrinsics["right"]],
                                      np.linspace(z0 + 0.1 * h, z0 + 0.9 * h, 5))
                # a partly occluded blob (the hand in front of it) tilts its major axis: far from the centroid
                # estimate, the fit is not taken
                if xy is not None and np.hypot(*(xy - out[name][:2])) <= self.ocfg.axis_max_shift_m:
                    out[name][:2] = xy
            if self.ocfg.occluded_dv is not None:  # the blob's centroid off the model's: part of it hidden
                for sd in ("left", "right"):
                    m = self.model_projection(name, out[name], imgs[sd][1], self.robot.intrinsics[sd])
                    if np.isfinite(m["v"]) and abs(b[sd].uv[1] - m["v"]) > self.ocfg.occluded_dv * m["height"]:
                        self.occluded[name] = True
        return out

    ARM_LINKS = ("r_elbow_1", "r_wrist_1", "r_palm", "r_index_3", "r_middle_3", "r_ring_3", "r_little_3",
                 "r_thumb_3")

    def arm_points(self) -> np.ndarray:
        """Points (N, 3) along the right forearm and hand from the robot's link poses (known joint angles):
        elbow -> wrist -> palm (5 points per segment) and the fingertips."""
        P = {n: self.robot.link_pose(n)[:3, 3] for n in self.ARM_LINKS}
        t = np.linspace(0.0, 1.0, 5)[:, None]
        seg = [P["r_elbow_1"] + t * (P["r_wrist_1"] - P["r_elbow_1"]), P["r_wrist_1"] + t * (P["r_palm"] - P["r_wrist_1"])]
        return np.vstack(seg + [np.stack([P[n] for n in self.ARM_LINKS[3:]])])

    def model_area_px(self, name: str, center: np.ndarray, cam_pose, K, inside: bool = False):
        """Area [px] of the obstacle model (its cylinder, known radius and height, standing on the table at the
        (x, y) of ``center``) projected into the camera (pose (4, 4), intrinsics ``K``), clipped to the image: the
        convex hull of the projected top and bottom circles, counted on the pixel grid (0 where it is behind the
        camera or outside the image). ``inside=True``: ``(area, whether the whole projection lies in the image)``."""
        m = self.model_projection(name, center, cam_pose, K)
        return (m["area"], m["whole"]) if inside else m["area"]

    def model_projection(self, name: str, center: np.ndarray, cam_pose, K) -> dict:
        """The obstacle model projected into the camera (see :meth:`model_area_px`): ``{"area"}`` [px, clipped to the
        image], ``"whole"`` (the projection lies in the image), ``"v"`` (image row of the centroid of its pixels,
        nan where none) and ``"height"`` [px] (rows it spans, unclipped)."""
        from matplotlib.path import Path as MplPath
        from scipy.spatial import ConvexHull

        none = {"area": 0.0, "whole": False, "v": float("nan"), "height": float("nan")}
        r, h = (float(v) for v in self.scene._get(name).size[:2])
        z0 = self.scene.table_top_z if self.ocfg.on_table else float(center[2]) - h / 2
        a = np.linspace(0.0, 2 * np.pi, 32, endpoint=False)
        ring = np.stack([center[0] + r * np.cos(a), center[1] + r * np.sin(a)], 1)
        P = np.vstack([np.c_[ring, np.full(len(a), z)] for z in (z0, z0 + h)])  # (64, 3)
        T = np.asarray(cam_pose, float)
        pc = (P - T[:3, 3]) @ T[:3, :3]  # camera frame (z forward)
        if np.any(pc[:, 2] < 1e-3):
            return none
        uv = np.stack([K.fx * pc[:, 0] / pc[:, 2] + K.cx, K.fy * pc[:, 1] / pc[:, 2] + K.cy], 1)
        hull = uv[ConvexHull(uv).vertices]
        whole = bool(np.all(hull.min(0) >= 0) and np.all(hull.max(0) <= [K.width - 1, K.height - 1]))
        u0, v0 = np.maximum(np.floor(hull.min(0)), 0).astype(int)
        u1, v1 = np.minimum(np.ceil(hull.max(0)), [K.width - 1, K.height - 1]).astype(int)
        if u1 < u0 or v1 < v0:
            return none
        U, V = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
        inside = MplPath(hull).contains_points(np.c_[U.ravel(), V.ravel()])
        return {"area": float(inside.sum()), "whole": whole,
                "v": float(V.ravel()[inside].mean()) if inside.any() else float("nan"),
                "height": float(hull[:, 1].max() - hull[:, 1].min())}

    def arm_overlaps(self, mask, cam_pose, K, center) -> bool:
        """True when a point of the arm (:meth:`arm_points`), projected into the camera, falls inside the blob's
        bounding box enlarged by ``occlusion_margin_px`` and lies nearer the camera than the obstacle's far side
        (it may hide part of the silhouette)."""
        if mask is None:
            return False
        vs, us = np.nonzero(np.asarray(mask))
        if not len(us):
            return False
        T = np.asarray(cam_pose, float)
        pc = (self.arm_points() - T[:3, 3]) @ T[:3, :3]  # camera frame (z forward)
        zc = (np.asarray(center, float) - T[:3, 3]) @ T[:3, :3]
        ok = (pc[:, 2] > 1e-3) & (pc[:, 2] < zc[2] + 0.05)
        if not np.any(ok):
            return False
        u = K.fx * pc[ok, 0] / pc[ok, 2] + K.cx
        v = K.fy * pc[ok, 1] / pc[ok, 2] + K.cy
        m = self.ocfg.occlusion_margin_px
        return bool(np.any((u >= us.min() - m) & (u <= us.max() + m) & (v >= vs.min() - m) & (v <= vs.max() + m)))

    def cylinder(self, name: str, center: np.ndarray) -> Cylinder:
        """The obstacle model (known radius and height) at the estimated position; with ``on_table`` it stands on
        the table (the stereo height of a tall object whose top the arm occludes jumps by centimetres)."""
        r, h = (float(v) for v in self.scene._get(name).size[:2])
        c = np.array(center, float)
        if self.ocfg.on_table:
            c[2] = self.scene.table_top_z + h / 2
        return Cylinder.from_center(c, r, h, name)

    # ------------------------------------------------------------------ helpers
    def _rest(self, palm: np.ndarray) -> np.ndarray:
        q = self.ctl.arm.q_rest.copy()
        if self.rest is not None:
            post = self.rest.predict(palm)  # torso pitch, torso yaw, shoulder roll, shoulder pitch, elbow
            q[0], q[1], q[3] = post[3], post[2], post[4]  # arm order: shoulder_pitch, shoulder_roll, _, elbow
        return q

    def _via_z(self, tag, cyl: Cylinder, side: str) -> float:
        z = float(tag.closest_point[2])
        if self.ocfg.via_above_top and side == "anterior":
            return max(z, cyl.enlarged(self.pcfg.margin_m).z_top)
        return z

    def _via_free(self, v: np.ndarray, name: str, cyls: dict, R: np.ndarray) -> bool:
        for n, c in cyls.items():
            if n != name:
                E = c.enlarged(self.pcfg.margin_m)
                if np.hypot(v[0] - c.x, v[1] - c.y) <= E.radius and E.z_bottom <= v[2] <= E.z_top:
                    return False
        R = None if self.ocfg.free_rotation else R
        q0 = self.robot.joints("arm")  # from the current posture (a far initial guess can end in a joint limit)
        return self.ctl.arm.solve(v, R, self.ctl.q_torso, q0, max_iter=200, q_rest=self._rest(v)).position_error_m \
            < self.ocfg.via_reach_tol_m

    def target_blocked(self, est: np.ndarray, yaw: float, cyls: dict) -> str | None:
        """Name of an obstacle that overlaps the target or whose enlarged cylinder holds the grasp position."""
        g, R = grasp_frame(est, yaw)
        pts = [P[0] for P in hand_paths(g[None], R, self.pcfg.hand_points_m)]  # the hand points at the grasp
        r_t = float(self.scene._get(self.ctl.cfg.target).size[0])
        for n, c in cyls.items():
            d_axes = np.hypot(est[0] - c.x, est[1] - c.y)
            if d_axes < r_t + c.radius or any(np.hypot(p[0] - c.x, p[1] - c.y) < c.radius + self.pcfg.margin_m
                                              for p in pts):
                return n
        return None

    def choose_yaw_for_clearance(self, st, cyls: dict, candidates_deg: Sequence[float] | None = None) -> float:
        """Among the approach yaws the controller accepts (``candidates_deg``, default ``clearance_yaw_candidates_deg``,
        default the controller's ``yaw_candidates_deg``; each must pass :meth:`CDSController.choose_yaw`: grasp and lift
        reachable, the glass fixatable), the one whose grasp posture (the arm IK from the current posture, the
        rest posture of the model, the descent hand) keeps the robot farthest from the obstacles; with
        ``yaw_score: descent`` the score is the smaller of that and the predicted descent's clearance (pre-grasp
        point -> grasp, :meth:`descent_path`). A later candidate must be ``yaw_gain_m`` better than the earlier
        ones to be taken. A yaw at which :meth:`target_blocked` holds (the enlarged obstacle contains a hand point
        at the grasp) is skipped; with every accepted yaw blocked the trial's yaw stays and the trial ends as
        ``target_blocked``. The scores are kept in ``self.yaw_scores`` (yaw [deg] -> clearance [m], None: rejected
        by the controller, "blocked")."""
        ctl = self.ctl
        cands = list(ctl.cfg.yaw_candidates_deg)
        listed = self.ocfg.clearance_yaw_candidates_deg if candidates_deg is None else candidates_deg
        tries = cands if listed is None else [float(y) for y in listed]
        self.checker.set_obstacles(cyls)
        q0 = self.robot.joints("arm")
        best_yaw, best_d = st.yaw, -np.inf
        self.yaw_scores = {}
        try:
            for y in tries:
                ctl.cfg.yaw_candidates_deg = [y]
                yaw = ctl.choose_yaw(st.est, st.q_torso_cmd)
                if yaw is None:
                    self.yaw_scores[float(y)] = None
                    continue
                if self.target_blocked(st.est, yaw, cyls) is not None:  # the enlarged obstacle holds the hand there
                    self.yaw_scores[float(y)] = "blocked"
                    continue
                g, R = grasp_frame(st.est, yaw)
                r = ctl.arm.solve(g, R, st.q_torso_cmd, q0, max_iter=200, q_rest=self._rest(g),
                                  q_torso_rest=ctl.q_torso)
                d = self.checker.posture_distance(r.q_arm, r.q_torso, self.descent_hand)[0]
                if self.ocfg.yaw_score == "descent" and self.ocfg.pregrasp_height_m is not None:
                    P = self.descent_path(st.est, yaw)[::-1]  # grasp -> pre-grasp, warm started at the grasp
                    rd = self.checker.path(list(P), [R] * len(P), [self.descent_hand] * len(P), r.q_arm, r.q_torso,
                                           ctl.q_torso, self.ocfg.check_iters)
                    d = min(d, rd["clearance_m"])
                self.yaw_scores[float(y)] = float(d)
                if d > best_d + self.ocfg.yaw_gain_m:
                    best_yaw, best_d = yaw, d
        finally:
            ctl.cfg.yaw_candidates_deg = cands
        # the best accepted yaw still predicted in contact (grasp or descent): no approach clears the obstacle
        lim = self.ocfg.min_clearance_m
        self.yaw_predicted_contact = bool(lim is not None and np.isfinite(best_d) and best_d < lim)
        self.yaw_best_clearance = float(best_d)
        return float(best_yaw)

    def torso_fallback(self, st, cyls: dict) -> dict | None:
        """``blocked_torso_rests_deg``: the approach yaw chosen again (:meth:`choose_yaw_for_clearance`) from each
        listed torso posture (the torso command's roll and yaw set there, the rest posture of the arm IK's pitch lean
        the listed pitch); the clearest choice that is neither blocked nor (``min_clearance_m``) predicted in contact
        is kept: the trial's torso command (``st.q_torso_cmd``, sent to the robot) and the controller's torso rest
        stay there for the rest of the trial. Returns ``{"yaw", "q_torso", "clearance_m"}``, or None (nothing
        changed) when no posture clears."""
        if self._torso_rests is None or self.checker is None:
            return None
        ctl = self.ctl
        qtc0, qt0, scores0 = st.q_torso_cmd.copy(), ctl.q_torso.copy(), dict(self.yaw_scores)
        pc0, bc0 = self.yaw_predicted_contact, getattr(self, "yaw_best_clearance", np.nan)
        best = None
        try:
            for rest in self._torso_rests:
                qt = qtc0.copy()
                qt[1:] = rest[1:]  # roll and yaw commanded; the pitch leans from where it is
                st.q_torso_cmd, ctl.q_torso = qt, rest.copy()
                yaw = self.choose_yaw_for_clearance(st, cyls, self.ocfg.blocked_yaw_candidates_deg)
                d = self.yaw_best_clearance
                if self.target_blocked(st.est, yaw, cyls) is not None or self.yaw_predicted_contact or \
                        not np.isfinite(d):
                    continue
                if best is None or d > best["clearance_m"] + self.ocfg.yaw_gain_m:
                    best = {"yaw": float(yaw), "q_torso": qt.copy(), "q_torso_rest": rest.copy(),
                            "clearance_m": float(d), "yaw_scores": dict(self.yaw_scores)}
        finally:
            st.q_torso_cmd, ctl.q_torso = qtc0, qt0
            self.yaw_scores, self.yaw_predicted_contact, self.yaw_best_clearance = scores0, pc0, bc0
        if best is None:
            return None
        st.q_torso_cmd, ctl.q_torso = best["q_torso"].copy(), best.pop("q_torso_rest")
        self.robot.set_targets("torso", st.q_torso_cmd)
        self.yaw_scores, self.yaw_predicted_contact = best.pop("yaw_scores"), False
        return best

    def reyaw_for_blocked(self, st, cyls: dict) -> float | None:
        """``reyaw_blocked``: the approach yaw chosen again (:meth:`choose_yaw_for_clearance`, from the current
        posture) for obstacles that block the grasp at the trial's yaw; None when every accepted yaw is blocked
        too, or (``min_clearance_m``) predicted in contact."""
        yaw = self.choose_yaw_for_clearance(st, cyls)
        if self.target_blocked(st.est, yaw, cyls) is not None or self.yaw_predicted_contact:
            return None
        return float(yaw)

    def descent_path(self, est: np.ndarray, yaw: float) -> np.ndarray:
        """Predicted palm points (N, 3) of the descent from the pre-grasp point to the grasp of ``est`` (every
        ``check_stride``-th point of the CDS rollout, or with ``descent: straight`` the vertical line in 2 cm
        steps), the grasp last."""
        g = grasp_frame(est, yaw)[0]
        pre = g + np.array([0.0, 0.0, float(self.ocfg.pregrasp_height_m)])
        if self.ocfg.descent == "straight":  # clearance along a vertical line changes slowly: 2 cm steps
            n = max(2, int(np.ceil(self.ocfg.pregrasp_height_m / 0.02)) + 1)
            return np.linspace(pre, g, n)[1:]
        return self._segment_path(pre, g, yaw)

    def _fixation_point(self, ctl, st) -> np.ndarray:
        """Gaze attractor of the pre-grasp and descent segments without the eye-arm coupling: the point the eyes
        fixate now (retinal error ~0), or the target estimate where the optical axes do not meet."""
        p = ctl._gaze_point(self.robot.joints("head"), st.q_torso_cmd)
        return st.est.copy() if p is None or not np.all(np.isfinite(p)) else p

    def pregrasp_point(self, st) -> np.ndarray | None:
        """The pre-grasp point (3,): ``pregrasp_height_m`` above the grasp position of the target estimate."""
        h = self.ocfg.pregrasp_height_m
        if h is None:
            return None
        return grasp_frame(st.est, st.yaw)[0] + np.array([0.0, 0.0, float(h)])

    def _segment_path(self, start: np.ndarray, attractor: np.ndarray, yaw: float) -> np.ndarray:
        """CDS-predicted palm path (every ``check_stride``-th point, the end included) of a segment from ``start``
        to ``attractor`` (the arm DS with the gaze on its target, xi_e = 0)."""
        from vmtorch.data.demos import _rz

        A, _ = self.planner.rollout(np.zeros(2), (np.asarray(start, float) - attractor) @ _rz(yaw))
        P = palm_path(A, attractor, yaw)
        idx = np.unique(np.r_[np.arange(1, len(P), self.ocfg.check_stride), len(P) - 1])
        return P[idx]

    def predicted_segments(self, st, palm: np.ndarray, via: np.ndarray, via_hand=None,
                           descent: bool = True, labels: bool = False) -> tuple[list, ...]:
        """The palm points, palm rotations (None: free) and hand postures the controller is predicted to go
        through: start -> via-point (free orientation, passing hand), [via -> pre-grasp (grasp orientation,
        passing hand), pre-grasp -> grasp (grasp orientation, descent hand) | via -> grasp]. ``descent=False``
        leaves out the descent from the pre-grasp point (the same for every via-point). ``labels=True`` adds a
        fourth list: the segment of every point ("via", "pre", "descent" or "grasp")."""
        g, R = grasp_frame(st.est, st.yaw)
        pre = self.pregrasp_point(st)
        R_via = None if self.ocfg.free_rotation else R
        hv = self.passing_hand if via_hand is None else via_hand
        pts, rots, hands, names = [], [], [], []
        segs = [(palm, via, R_via, hv, "via")]
        if pre is not None:
            segs += [(via, pre, R, hv, "pre")] + ([(pre, g, R, self.descent_hand, "descent")] if descent else [])
        else:
            segs += [(via, g, R, self.descent_hand, "grasp")]
        for a, b, rot, hand, name in segs:
            down = pre is not None and a is pre
            P = self.descent_path(st.est, st.yaw) if down else self._segment_path(a, b, st.yaw)
            if name == "pre" and self.ocfg.orient_at_via:  # the turn to the grasp orientation at the via-point
                P = np.vstack([np.asarray(a, float)[None], P])
            pts += list(P)
            rots += [rot] * len(P)
            hands += [hand] * len(P)
            names += [name] * len(P)
        return (pts, rots, hands, names) if labels else (pts, rots, hands)

    def choose_via(self, st, tag, cyls: dict) -> dict | None:
        """The via-point for the tagged obstacle ``tag``: with ``clearance_check`` the candidate (side: the
        tagged side first; distance ``d_safety_m`` times ``via_distance_scale``; height ``via_dz_m`` above the
        base height) whose predicted segments keep the whole robot farthest from the obstacles; else the
        thesis' via-point on the tagged side (the other side if that one is not reachable or free).
        Returns ``{name, side, kind, via, switched, clearance_m, link}`` or None (no side possible)."""
        cyl = cyls[tag.name]
        sides = [tag.side] + [x for x in ("anterior", "posterior") if x != tag.side]
        base = {"name": tag.name, "kind": tag.kind, "clearance_m": float("nan"), "link": None}
        if self.checker is None:
            R = grasp_frame(st.est, st.yaw)[1]
            for side in sides:
                v = via_point(cyl, side, self.pcfg.d_safety_m, self._via_z(tag, cyl, side))
                if self._via_free(v, tag.name, cyls, R):
                    return {**base, "side": side, "via": v, "switched": side != tag.side}
            return None
        palm = self.robot.palm_pose()[0]
        E = cyl.enlarged(self.pcfg.margin_m)
        z0 = max(E.z_top, palm[2] - 0.04) if self.ocfg.via_base == "top" else float(tag.closest_point[2])
        self.checker.set_obstacles(cyls)
        q0, qt0 = self.robot.joints("arm"), st.q_torso_cmd
        keep = self._last_side.get(tag.name)  # re-tag of an obstacle that moved: its side is kept unless the
        keep = None if keep == "up" else keep  # (straight up from the palm is no side of the obstacle)
        if keep is not None:                  # other side is side_switch_gain_m clearer
            sides = [keep] + [x for x in sides if x != keep]
        hands_c = {h: self._hand(h) for h in self.ocfg.via_hands}
        if self.ocfg.over_height_m is not None and "over" not in sides:
            sides = sides + ["over"]

        def candidates(dzs, up: bool = False):  # (side, distance scale, dz, hand name, via-point)
            out = []
            for side, ds, dz, hn in ((a, b, c, d) for a in sides for b in self.ocfg.via_distance_scale
                                     for c in dzs for d in hands_c):
                if side == "over":  # above the axis (an iCub addition: its hand is as wide as the gaps it passes)
                    if ds != self.ocfg.via_distance_scale[0]:
                        continue
                    v = np.array([cyl.x, cyl.y, E.z_top + self.ocfg.over_height_m + float(dz)])
                else:
                    v = via_point(cyl, side, self.pcfg.d_safety_m * float(ds), z0 + float(dz))
                out.append((side, float(ds), float(dz), hn, v))
            if up:  # straight up from the palm first (re-approach from higher)
                out += [("up", 0.0, float(dz), hn, palm + np.array([0.0, 0.0, float(dz)]))
                        for dz in dzs for hn in hands_c]
            return [c for c in out if self._outside_others(c[4], tag.name, cyls)]

        self.candidates = []  # (side, distance scale, dz, hand name, checker result) of every candidate
        cands = candidates(self.ocfg.via_dz_m)
        best = self._best_via(st, palm, cands, base, tag, keep, q0, qt0, hands_c, self.ocfg.via_score_descent)
        self.n_plain_candidates = len(self.candidates)  # the rest of self.candidates: the fall-back search
        lim = self.ocfg.replan_below_m
        if lim is not None and (best is None or best["clearance_m"] < lim):
            # fall-back (the checker foresees a contact): higher via-points, straight up first, and the other
            # approach yaws the controller accepted at the start; the descent is scored (it differs by yaw)
            cands = cands + candidates(self.ocfg.replan_dz_m, up=True)
            yaws = [st.yaw]
            if self.ocfg.replan_yaw:
                yaws += [np.radians(float(y)) for y, v in self.yaw_scores.items()
                         if isinstance(v, float) and abs(np.radians(float(y)) - st.yaw) > 1e-6]
            yaw0, fb = st.yaw, None
            try:
                for yaw in yaws:
                    st.yaw = float(yaw)
                    if self.target_blocked(st.est, st.yaw, cyls) is not None:
                        continue
                    bb = self._best_via(st, palm, cands, base, tag, None, q0, qt0, hands_c, True)
                    if bb is not None and (fb is None or bb["clearance_m"] > fb["clearance_m"] + 1e-4):
                        fb = {**bb, "yaw": float(yaw)}
            finally:
                st.yaw = yaw0
            if fb is not None:
                fb["replanned"] = True
                best = fb
        if best is not None:
            self._last_side[tag.name] = best["side"]
        if best is not None and self.ocfg.min_clearance_m is not None and \
                best["clearance_m"] < self.ocfg.min_clearance_m:
            return None
        return best

    def _best_via(self, st, palm, cands, base, tag, keep, q0, qt0, hands_c, descent: bool) -> dict | None:
        """The candidate of ``cands`` (side, distance scale, dz, hand name, via-point) with the largest predicted
        clearance at the trial's yaw ``st.yaw`` (a switch from the ``keep`` side needs side_switch_gain_m)."""
        best = None
        for side, ds, dz, hn, v in cands:
            pts, rots, hands, names = self.predicted_segments(st, palm, v, hands_c[hn], descent=descent, labels=True)
            r = self.checker.path(pts, rots, hands, q0, qt0, self.ctl.q_torso, self.ocfg.check_iters)
            self.candidates.append((side, round(float(ds), 2), float(dz), hn, r))
            if r["max_position_error_m"] > 2 * self.ocfg.via_reach_tol_m:
                continue  # the arm cannot follow the predicted path
            gain = 1e-4 if best is None or best["side"] == side or keep is None else self.ocfg.side_switch_gain_m
            if best is None or r["clearance_m"] > best["clearance_m"] + gain:
                best = {**base, "side": side, "via": v, "switched": side != tag.side,
                        "clearance_m": float(r["clearance_m"]), "link": r["link"],
                        "distance_m": self.pcfg.d_safety_m * float(ds), "dz_m": float(dz),
                        "hand": hands_c[hn], "hand_name": hn,
                        "pred": Prediction(np.asarray(pts), np.asarray(r["q_path"]), np.asarray(r["qt_path"]),
                                           np.asarray(names))}
        return best

    def _orient_turn(self) -> dict:
        """The turn of ``orient_at_via`` from the palm's pose now: ``{"palm": (3,), "n_turn": f(R_goal) -> cycles of
        the turn, "turn": f(R_goal, n) -> the palm rotation (3, 3) commanded at cycle n}`` (slerp at
        ``orient_rate_deg_s``)."""
        from scipy.spatial.transform import Rotation, Slerp

        pos, quat = self.robot.palm_pose()
        R0 = Rotation.from_quat(quat)
        step = np.radians(self.ocfg.orient_rate_deg_s) * self.ctl.cfg.dt

        def n_turn(Rg) -> int:
            return max(1, int(np.ceil((R0.inv() * Rotation.from_matrix(Rg)).magnitude() / step)))

        def turn(Rg, n: int) -> np.ndarray:
            t = min(1.0, (n + 1) / n_turn(Rg))
            return Slerp([0.0, 1.0], Rotation.concatenate([R0, Rotation.from_matrix(Rg)]))([t]).as_matrix()[0]

        return {"palm": np.asarray(pos, float).copy(), "n_turn": n_turn, "turn": turn}

    def _hand(self, name: str) -> np.ndarray:
        """A via-segment hand posture by name (``ObstacleConfig.via_hands``)."""
        from vmtorch.sim.hand import hand_posture

        if name == "passing":
            return self.passing_hand
        if name == "start":
            return self.robot.joints("hand")
        return hand_posture(name)

    def _outside_others(self, v: np.ndarray, name: str, cyls: dict) -> bool:
        for n, c in cyls.items():
            if n != name:
                E = c.enlarged(self.pcfg.margin_m)
                if np.hypot(v[0] - c.x, v[1] - c.y) <= E.radius and E.z_bottom <= v[2] <= E.z_top:
                    return False
        return True

    def plan(self, st) -> tuple[list, float]:
        """Predicted paths (T, 3) of the hand points (the palm first) of the direct reach from the current state,
        and the cost [ms]."""
        t0 = time.perf_counter()
        # retinal error of the target estimate in the right camera (pinhole projection with the camera pose)
        T = self.robot.camera_pose("right")
        pc = T[:3, :3].T @ (st.est - T[:3, 3])
        K = self.robot.intrinsics["right"]
        xi_e = np.array([K.fx * pc[0] / pc[2] + K.cx, K.fy * pc[1] / pc[2] + K.cy]) - st.c0
        xi_a = arm_state(self.robot.palm_pose()[0], st.est, st.yaw)
        A, _ = self.planner.rollout(xi_e, xi_a)
        g, R = grasp_frame(st.est, st.yaw)
        path = palm_path(A, g, st.yaw)
        return hand_paths(path, R, self.pcfg.hand_points_m), 1000 * (time.perf_counter() - t0)

    # ------------------------------------------------------------------ one trial
    def run_trial(self, record_images: bool = False, perturbed: Sequence[str] = ()) -> ObstacleTrial:
        """Reach and grasp the target around the obstacles, from the robot's current posture.

        Args:
            record_images: external-view frames every 5 cycles in ``log["frames"]``.
            perturbed: obstacles that a scripted perturbation may move (not counted as touched when they move).
        """
        self.ctl.q_torso = self._q_torso0.copy()  # (blocked_torso_rests_deg changes it during a trial)
        self._q_arm_start, self._palm0 = self.robot.joints("arm").copy(), self.robot.palm_pose()[0].copy()
        try:
            trial = self._run_trial(record_images, perturbed)
        finally:
            self.ctl.q_torso = self._q_torso0.copy()
        if (self.ocfg.second_arm is not None and trial.outcome in ("blocked", "target_blocked")
                and not trial.contact):
            trial = self._switch_arm(trial, record_images, perturbed)
        return trial

    def _run_trial(self, record_images: bool, perturbed: Sequence[str]) -> ObstacleTrial:
        ctl, cfg, ocfg, robot, scene = self.ctl, self.ctl.cfg, self.ocfg, self.robot, self.scene
        start_pos = {n: scene.object_position(n) for n in self.specs}
        ctl.freeze_target = False
        st = ctl.begin_trial(record_images=record_images)
        self._last_side = {}  # obstacle name -> side of its last via-point (kept on re-tags, see choose_via)
        self._obs_gates = {}  # obstacle name -> OcclusionGate (fresh each trial)
        self.yaw_scores = {}
        self.yaw_predicted_contact = False
        if isinstance(st, TrialResult):
            return self._finish(st, st.outcome, [], [], [], {}, {}, start_pos, perturbed)
        est_obs: dict[str, np.ndarray] = {}
        passed: set[str] = set()
        active = None  # dict(name, side, kind, via, center)
        tags_log, plans, planning_ms, check_ms = [], [], [], []
        torso_fb = []  # blocked_torso_rests_deg: (cycle, yaw [deg], torso rest [deg] | None, clearance [m])
        failed_fb: list = []  # obstacle positions (1 cm) of the tries that found nothing

        def fallback(cyls_now) -> float | None:  # the yaw chosen again with the torso (None: none clears)
            key = sorted((n, round(c.x, 2), round(c.y, 2)) for n, c in cyls_now.items())
            if self._torso_rests is None or len(torso_fb) >= 2 or key in failed_fb:
                return None  # (not again for the obstacles where a try failed)
            t_fb = time.perf_counter()
            fb = self.torso_fallback(st, cyls_now)
            if fb is None:
                failed_fb.append(key)
            check_ms.append(1000 * (time.perf_counter() - t_fb))
            torso_fb.append((st.k, None if fb is None else float(np.degrees(fb["yaw"])),
                             None if fb is None else np.degrees(fb["q_torso"]).tolist(),
                             None if fb is None else fb["clearance_m"]))
            return None if fb is None else fb["yaw"]

        if self.checker is not None and ocfg.clearance_yaw:
            t_check = time.perf_counter()
            seen = self.perceive_obstacles()
            if seen:
                cyls0 = {n: self.cylinder(n, c) for n, c in seen.items()}
                st.yaw = self.choose_yaw_for_clearance(st, cyls0)
                check_ms.append(1000 * (time.perf_counter() - t_check))
                if self.yaw_predicted_contact or self.target_blocked(st.est, st.yaw, cyls0) is not None:
                    yaw_fb = fallback(cyls0)  # every accepted yaw blocked: the torso too (blocked_torso_rests_deg)
                    if yaw_fb is not None:
                        st.yaw = yaw_fb
            else:
                check_ms.append(1000 * (time.perf_counter() - t_check))
        # min_clearance_m: every accepted yaw's grasp / descent is predicted closer than that: target_blocked
        # before moving (a foreseen contact is not executed)
        start_blocked = bool(getattr(self, "yaw_predicted_contact", False))
        first_contact: dict = {}  # cycle -> (segment mode, links) of the cycles with contact
        pass_hand = self.passing_hand
        prev_stall: list = [None, []]  # segment mode, |xi_a| history (stall detection of via / pre-grasp segments)
        approach = None  # after a via-point: "orient" (turn at the via-point, orient_at_via), "pre" (-> pre-grasp
        # point), "descent" (-> grasp), None (direct)
        orient_at, n_orient = None, 0  # the palm held while turning (orient_at_via), cycles spent turning
        fixated = {n: False for n in self.specs}
        first_tag: dict = {}
        contact_links: set = set()
        seg_index, prev_mode, outcome = 0, None, "timeout"
        n_max = int(np.ceil(ocfg.timeout_s / cfg.dt))
        grasp_cycle, grasp_seg = None, None
        extra = {k: [] for k in ("palm_obstacle_m", "robot_obstacle_m", "obstacle_est", "via", "active", "speed",
                                 "q_robot", "obstacle_occluded")}
        prev_palm = robot.palm_pose()[0]
        pred = None  # the checker's prediction of the chosen plan (Prediction), for follow_prediction
        occ_jumps: dict = {}  # obstacle name -> consecutive occluded detections of a jump (occluded_jump_cycles)
        n_occ_rejected = 0
        n_reyaw, reyawed = 0, []  # reyaw_blocked: yaw choices after the start, (cycle, new yaw [deg])
        retreat_from: dict = {}  # retreat_m: obstacle name -> (cylinder, distance, link, robot point) of a jump
        retreat_spent: set = set()  # obstacles whose current (not yet taken) jump has had its withdrawal
        retreat_left, retreats = 0, []  # cycles of withdrawal left, (cycle, distance [m], link) of each
        retreat_occluded: dict = {}  # obstacle -> withdrawals started by occluded jumps since one of its jumps was taken
        while st.k < n_max:
            # 1. obstacle perception (images of the last target perception)
            for n, new in self.perceive_obstacles().items():
                old = est_obs.get(n)
                jump = ocfg.jump_passed_m if (n in passed and ocfg.jump_passed_m is not None) else ocfg.jump_m
                is_jump = old is not None and np.linalg.norm((new - old)[:2]) > jump
                occluded = self.occluded.get(n, False)  # the arm overlaps its blob in this perception
                if ocfg.retreat_m is not None and self.checker is not None and (
                        ocfg.retreat_passed or n not in passed) and (
                        ocfg.retreat_in_descent or approach != "descent") and (
                        (is_jump and n not in retreat_spent) or n in retreat_from):
                    # withdrawal reflex (retreat_m): the obstacle where it is now seen, against the current posture;
                    # once per jump (a jump held back as occluded does not start it again), the direction updated
                    # with every detection during it
                    self.checker.set_obstacles({n: self.cylinder(n, new)})
                    d_r, link_r, pt_r = self.checker.closest(robot.joints("arm"), robot.joints("torso"),
                                                             robot.joints("hand"))
                    if n in retreat_from:
                        retreat_from[n] = (self.cylinder(n, new), d_r, link_r, pt_r)
                    elif d_r < ocfg.retreat_m and not (occluded and ocfg.retreat_occluded_max is not None
                                                       and retreat_occluded.get(n, 0) >= ocfg.retreat_occluded_max):
                        retreat_from[n], retreat_left = (self.cylinder(n, new), d_r, link_r, pt_r), ocfg.retreat_cycles
                        retreat_spent.add(n)
                        if occluded:
                            retreat_occluded[n] = retreat_occluded.get(n, 0) + 1
                if not is_jump:
                    retreat_spent.discard(n)  # the jump was taken (or not seen again): a later one may withdraw
                if is_jump and ocfg.occluded_jump_cycles is not None and occluded:
                    # an occluded view: the jump must be confirmed by consecutive occluded detections
                    h = occ_jumps.setdefault(n, [])
                    if h and np.linalg.norm((new - h[-1])[:2]) > 0.5 * ocfg.jump_m:
                        h.clear()
                    h.append(new)
                    if len(h) < ocfg.occluded_jump_cycles:
                        n_occ_rejected += 1
                        continue
                occ_jumps.pop(n, None)
                if old is None or is_jump:
                    est_obs[n] = new
                    if old is not None:
                        retreat_occluded.pop(n, None)
                        passed.discard(n)  # a moved obstacle is planned for again
                        if active is not None and active["name"] == n:
                            active = None
                elif n not in passed and np.linalg.norm(robot.palm_pose()[0] - old) > cfg.near_m:
                    est_obs[n] = old + ocfg.smoothing * (new - old)
            cyls = {n: self.cylinder(n, c) for n, c in est_obs.items()}
            blocked_by = self.target_blocked(st.est, st.yaw, cyls)
            if blocked_by is not None and ocfg.reyaw_blocked and self.checker is not None and ocfg.clearance_yaw \
                    and n_reyaw < 2:
                n_reyaw += 1  # choose the yaw again for the obstacle where it is now (at most twice a trial)
                t_check = time.perf_counter()
                yaw = self.reyaw_for_blocked(st, cyls)
                check_ms.append(1000 * (time.perf_counter() - t_check))
                if yaw is None:
                    yaw = fallback(cyls)  # every accepted yaw blocked: with the torso (blocked_torso_rests_deg)
                if yaw is not None:
                    blocked_by, st.yaw, active, pred = None, float(yaw), None, None
                    reyawed.append((st.k, float(np.degrees(yaw))))
                    if approach in ("orient", "descent"):
                        approach = "pre"  # to the pre-grasp point of the new yaw first
            if blocked_by is not None or start_blocked:
                outcome = "target_blocked"
                break
            # 2. forward planning + tagging (every cycle)
            paths, ms = self.plan(st)
            path = paths[0]
            t0 = time.perf_counter()
            tags = plan_obstacles(paths, [c for n, c in cyls.items() if n not in passed], self.pcfg)
            planning_ms.append(ms + 1000 * (time.perf_counter() - t0))
            tags_log.append([(t.name, t.kind, t.side) for t in tags])
            for n in cyls:
                if n not in first_tag:
                    t = next((t for t in tags if t.name == n), None)
                    first_tag[n] = (t.kind, t.side) if t is not None and t.tagged else None
            # 3. segment choice
            if active is None and retreat_left == 0 and (ocfg.retag_in_descent or approach != "descent"):
                # (during a withdrawal the re-plan waits: it is made from the posture the withdrawal leaves)
                tagged = [t for t in tags if t.tagged]
                if tagged:
                    t = tagged[0]
                    t_check = time.perf_counter()
                    active = self.choose_via(st, t, cyls)
                    check_ms.append(1000 * (time.perf_counter() - t_check))
                    if active is None and (yaw_fb := fallback(cyls)) is not None:
                        st.yaw, pred = yaw_fb, None  # no via-point clears the obstacle: yaw and torso again
                        t_check = time.perf_counter()
                        active = self.choose_via(st, t, cyls)
                        check_ms.append(1000 * (time.perf_counter() - t_check))
                    if active is None:
                        outcome = "blocked"
                        break
                    approach = None
                    if active.get("yaw") is not None:  # the re-plan's fall-back chose another approach yaw
                        st.yaw = active["yaw"]
                    plans.append({"cycle": st.k, "path": path, "via": active["via"], "obstacle": t.name,
                                  "kind": t.kind, "side": active["side"], "clearance_m": active["clearance_m"],
                                  "link": active["link"], "replanned": bool(active.get("replanned", False)),
                                  "yaw_deg": float(np.degrees(st.yaw))})
                elif not plans or plans[-1].get("via") is not None:
                    plans.append({"cycle": st.k, "path": path, "via": None})
            elif active is not None:  # follow the (smoothed) estimate of the obstacle
                c = cyls[active["name"]]
                if active["side"] == "over":
                    active["via"] = np.array([c.x, c.y, active["via"][2]])
                elif active["side"] != "up":  # (straight up from the palm: a fixed point)
                    active["via"] = via_point(c, active["side"], active.get("distance_m") or self.pcfg.d_safety_m,
                                              active["via"][2])
            palm = robot.palm_pose()[0]
            q_rest = self._rest(palm)
            if active is not None and active.get("pred") is not None:
                pred = active["pred"]  # kept for the pre-grasp segment after the via-point
            stage = "via" if active is not None else ("pre" if approach == "orient" else approach)
            follow = pred.posture_near(palm, stage) if (ocfg.follow_prediction and pred is not None and
                                                        stage in ("via", "pre")) else None
            if follow is not None:  # the checker's predicted posture as the IK's rest (ObstacleConfig)
                q_rest, torso_rest = follow
            else:
                torso_rest = None
            if active is not None:
                # the release is kept once made (hysteresis: the eye-arm coupling moves the palm when the gaze jumps)
                active["released"] = active.get("released", False) or \
                    np.linalg.norm(palm - active["via"]) < ocfg.gaze_release_m
                release = active["released"]
                pass_hand = active.get("hand", self.passing_hand)
                seg = ViaSegment(gaze_point=None if release else est_obs[active["name"]], palm_position=active["via"],
                                 hand_posture=pass_hand, q_rest=q_rest, grasp=False, tol_m=ocfg.pass_tol_m,
                                 free_rotation=ocfg.free_rotation, torso_rest=torso_rest,
                                 hold_hand=pass_hand if ocfg.hold_passing_hand else None)
            gz_above = None if ocfg.eye_arm_above else self._fixation_point
            if approach == "orient" and active is None:  # turn to the grasp orientation at the via-point
                seg = ViaSegment(gaze_point=gz_above, palm_position=orient_at["palm"],
                                 palm_rotation=orient_at["turn"](grasp_frame(st.est, st.yaw)[1], n_orient),
                                 q_rest=q_rest,
                                 grasp=False, tol_m=0.0, free_rotation=False, fixed_rotation=True,
                                 torso_rest=torso_rest, hold_hand=pass_hand if ocfg.hold_passing_hand else None)
            elif approach == "pre" and active is None:  # via-point -> pre-grasp point above the grasp
                seg = ViaSegment(gaze_point=gz_above, palm_position=lambda c, s: self.pregrasp_point(s),
                                 palm_rotation=lambda c, s: grasp_frame(s.est, s.yaw)[1], q_rest=q_rest,
                                 grasp=False, tol_m=ocfg.pregrasp_tol_m, free_rotation=False, fixed_rotation=True,
                                 torso_rest=torso_rest, hold_hand=pass_hand if ocfg.hold_passing_hand else None)
            elif approach == "descent" and active is None:  # pre-grasp point -> grasp, the hand held open
                seg = ViaSegment(gaze_point=gz_above, q_rest=q_rest, grasp=True, free_rotation=False,
                                 straight=ocfg.descent == "straight",
                                 fixed_rotation=True, hold_hand=self.descent_hand)
            elif active is None:
                seg = Segment(q_rest=q_rest)
            if retreat_left > 0 and retreat_from:  # withdrawal reflex: away from the nearest jumped obstacle
                cyl_r, d_r, link_r, pt_r = min(retreat_from.values(), key=lambda v: v[1])
                away = np.array([pt_r[0] - cyl_r.x, pt_r[1] - cyl_r.y, 0.0])
                away = away / max(np.linalg.norm(away), 1e-9)
                pos_now, quat_now = robot.palm_pose()
                from scipy.spatial.transform import Rotation

                R_now = Rotation.from_quat(quat_now).as_matrix()
                cmd = pos_now + ocfg.retreat_step_m * away + np.array([0.0, 0.0, ocfg.retreat_up_m])
                seg = ViaSegment(gaze_point=getattr(seg, "gaze_point", None), palm_position=cmd, palm_rotation=R_now,
                                 q_rest=q_rest, grasp=False, tol_m=0.0, free_rotation=False, fixed_rotation=True,
                                 command_position=cmd, hold_hand=st.q_hand_cmd.copy())
                retreats.append((st.k, float(d_r), link_r))
                retreat_left -= 1
                if retreat_left == 0:
                    retreat_from.clear()
            elif retreat_left > 0:
                retreat_left = 0
            mode = active["name"] if active is not None else (approach or "target")
            if mode != prev_mode:  # segments are numbered in the order they run (log["segment"])
                seg_index, prev_mode = seg_index + (prev_mode is not None), mode
            st.segment_index = seg_index
            ctl.freeze_target = bool(ocfg.freeze_target_above and approach in ("orient", "pre", "descent"))
            info = ctl.cycle(st, seg)
            # 4. bookkeeping: contacts, distances, fixation
            d_min = np.inf
            for n in self.specs:
                cl = scene.robot_contacts(n, distance=0.2)
                if cl:
                    d_min = min(d_min, min(cl.values()))
                    now = [k for k, v in cl.items() if v <= ocfg.contact_distance_m]
                    contact_links.update(now)
                    if now:
                        first_contact.setdefault(st.k - 1, (mode, sorted(now)))
            palm = robot.palm_pose()[0]
            dp = [np.hypot(*(palm[:2] - scene.object_position(n)[:2])) for n in self.specs]
            extra["palm_obstacle_m"].append(min(dp) if dp else np.nan)
            extra["robot_obstacle_m"].append(d_min)
            extra["obstacle_est"].append(np.array([est_obs.get(n, np.full(3, np.nan)) for n in self.specs]))
            extra["via"].append(active["via"] if active is not None else np.full(3, np.nan))
            extra["active"].append(active["name"] if active is not None else "")
            extra["obstacle_occluded"].append(any(self.occluded.values()))
            extra["speed"].append(float(np.linalg.norm(palm - prev_palm) / cfg.dt))
            extra["q_robot"].append(np.r_[robot.joints("arm"), robot.joints("torso"), robot.joints("hand")])
            prev_palm = palm
            if active is not None and not release and np.linalg.norm(info["xi_e"]) < ocfg.fixation_px:
                fixated[active["name"]] = True
            if not info["reached"] and mode in (prev_stall[0],) and ocfg.stall_s > 0:
                # a via / pre-grasp segment whose palm stopped short of its attractor (the arm settles a few cm
                # away from some high via-points): passed when near enough and no progress for stall_s
                prev_stall[1].append(float(np.linalg.norm(info["xi_a"])))
                n_st = int(round(ocfg.stall_s / cfg.dt))
                h = prev_stall[1]
                if not info["segment"].grasp and len(h) > n_st and h[-1] < ocfg.stall_pass_m and \
                        h[-n_st - 1] - h[-1] < ocfg.stall_progress_m:
                    info["reached"] = True
            else:
                prev_stall[:] = [mode, [float(np.linalg.norm(info["xi_a"]))]]
            if approach == "orient" and active is None:  # turned when the joints caught up with the command
                n_orient += 1
                lag = max(np.max(np.abs(robot.joints("arm") - st.q_arm_cmd)),
                          np.max(np.abs(robot.joints("torso") - st.q_torso_cmd)))
                n_turn = orient_at["n_turn"](grasp_frame(st.est, st.yaw)[1])
                info["reached"] = (n_orient > n_turn and lag < np.radians(ocfg.orient_lag_deg)) or \
                    (n_orient - n_turn) * cfg.dt >= ocfg.orient_timeout_s
            if info["reached"]:
                prev_stall[:] = [None, []]
                if active is not None:
                    passed.add(active["name"])
                    active = None
                    approach = "pre" if ocfg.pregrasp_height_m is not None else None
                    if approach == "pre" and ocfg.orient_at_via:
                        approach, orient_at, n_orient = "orient", self._orient_turn(), 0
                elif approach == "orient":
                    approach = "pre"
                elif approach == "pre":
                    approach = "descent"
                else:
                    grasp_cycle, grasp_seg = st.k - 1, seg
                    break
        ctl.freeze_target = False
        lift = 0.0
        if grasp_cycle is not None:
            outcome, lift = ctl.grasp_and_lift(st, grasp_seg)
            for n in self.specs:  # contacts at the end of the grasp and lift
                contact_links.update(k for k, v in scene.robot_contacts(n, ocfg.contact_distance_m).items())
        arrays = {k: np.asarray(v) for k, v in st.log.items()}
        arrays.update({k: np.asarray(v) for k, v in extra.items()})
        if record_images:
            arrays["frames"] = st.frames
        ttg = grasp_cycle * cfg.dt if grasp_cycle is not None else float("nan")
        fe = float(np.linalg.norm(arrays["xi_a"][-1])) if len(arrays.get("xi_a", [])) else float("nan")
        res = TrialResult(outcome, outcome == "success", ttg, fe, lift, log=arrays, timings_ms=st.timings)
        trial = self._finish(res, outcome, tags_log, plans, planning_ms, fixated, first_tag, start_pos, perturbed,
                             contact_links)
        trial.clearance_check_ms = check_ms
        trial.contact_cycles = first_contact
        trial.yaw_deg = float(np.degrees(st.yaw))
        trial.yaw_scores = dict(getattr(self, "yaw_scores", {}))
        trial.occluded_jumps_rejected = n_occ_rejected
        trial.reyawed = reyawed
        trial.retreats = retreats
        trial.torso_fallbacks = torso_fb
        return trial

    def _finish(self, res, outcome, tags_log, plans, planning_ms, fixated, first_tag, start_pos, perturbed,
                contact_links=()) -> ObstacleTrial:
        links = set(contact_links)
        for n, p0 in start_pos.items():
            if n not in perturbed and np.linalg.norm(self.scene.object_position(n)[:2] - p0[:2]) > self.ocfg.moved_m:
                links.add(f"<{n} displaced>")
        L = res.log
        pod = L.get("palm_obstacle_m", np.zeros(0))
        rod = L.get("robot_obstacle_m", np.zeros(0))
        contact = bool(links)
        success = bool(res.success and not contact)
        res.success = success
        return ObstacleTrial(result=res, outcome=outcome, contact=contact, contact_links=sorted(links),
                             min_palm_obstacle_m=float(np.min(pod)) if len(pod) else float("nan"),
                             min_robot_obstacle_m=float(np.min(rod)) if len(rod) else float("nan"),
                             tags=tags_log, plans=plans, planning_ms=planning_ms, fixated=fixated,
                             first_tag=first_tag, log=L)


def blob_axis(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Centroid (u, v) and unit direction (2,) of the major axis (second moments) of a binary mask; None for a
    blob without a clear major axis (eigenvalues within 20 %)."""
    v, u = np.nonzero(mask)
    if len(u) < 5:
        return None
    m = np.array([u.mean(), v.mean()])
    C = np.cov(np.stack([u - m[0], v - m[1]]))
    w, V = np.linalg.eigh(C)
    if w[1] < 1.2 * w[0]:
        return None
    return m, V[:, 1]


def vertical_axis_xy(masks, poses, intrinsics, z_samples, max_residual_m: float | None = 0.003) -> np.ndarray | None:
    """(x, y) [m] of a vertical cylinder's axis from its blobs in two (or more) cameras.

    The silhouette of a cylinder is symmetric about the image of its axis: each blob's major axis, back-projected,
    is a plane through the camera centre that contains the 3D axis. The vertical line x = const, y = const
    closest to all planes (least squares of the signed plane distances at the heights ``z_samples``) is the axis.
    ``poses``: (4, 4) camera poses in the root frame (z forward, as ``ICub.camera_pose``); ``intrinsics``:
    :class:`~vmtorch.sim.camera.CameraIntrinsics` (or (3, 3) K matrices). None where a blob has no clear major axis
    or a plane misses the fitted vertical line by more than ``max_residual_m`` at some height (a blob axis tilted by
    occlusion)."""
    from vmtorch.vision.stereo import camera_matrix, pixel_rays

    A, b = [], []
    for mask, T, K in zip(masks, poses, intrinsics):
        ax = blob_axis(np.asarray(mask))
        if ax is None:
            return None
        m, d = ax
        rays = pixel_rays(np.stack([m, m + 20.0 * d]), np.asarray(T, float), camera_matrix(K))
        n = np.cross(rays[0], rays[1])
        n /= np.linalg.norm(n)
        c = T[:3, 3]
        for z in z_samples:  # n . ((x, y, z) - c) = 0
            A.append(n[:2])
            b.append(n @ c - n[2] * z)
    A, b = np.asarray(A), np.asarray(b)
    if np.linalg.matrix_rank(A) < 2:
        return None
    xy = np.linalg.lstsq(A, b, rcond=None)[0]
    if max_residual_m is not None and np.max(np.abs(A @ xy - b)) > max_residual_m:
        return None  # the planes do not meet in a vertical line (a tilted blob axis: occlusion)
    return xy


def min_distance_to_path(path: np.ndarray, point_xy: np.ndarray) -> float:
    """Smallest horizontal distance of a polyline (T, 3) from a point (2,) (for plots and summaries)."""
    return float(segment_point_distance(np.asarray(path)[:, :2], np.asarray(point_xy, float))[0].min())
