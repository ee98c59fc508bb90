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

from vmtorch.control.cds_controller import CDSController, Segment, TrialResult
from vmtorch.control.planning import (Cylinder, EyeArmPlanner, PlannerConfig, hand_paths, plan_obstacles,
                                      palm_path, segment_point_distance, via_point)
from vmtorch.data.demos import arm_state, grasp_frame

__all__ = ["ObstacleController", "ObstacleConfig", "ObstacleTrial"]


@dataclass
class ObstacleConfig:
    """Settings of :class:`ObstacleController` (``configs/suite/obstacle.yaml`` ``obstacle_controller:``)."""

    obstacles: Sequence[str] = ("obstacle",)  # scene objects (and colour specs) that may obstruct the reach
    pass_tol_m: float = 0.02  # the via-point is reached (the obstacle passed) within this distance
    smoothing: float = 0.3
    jump_m: float = 0.03  # a larger change of an obstacle estimate: it moved (re-tag at once); the arm occluding
    # part of the obstacle shifts its centroid by up to ~2 cm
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


@dataclass
class ViaSegment(Segment):
    """A via-point :class:`Segment` whose palm orientation is free (position-only arm IK): with the side-grasp
    orientation the iCub's forearm trails horizontally behind the palm and sweeps an obstacle the palm passes in
    front of (measured: penetration 1-4 cm at every approach yaw); free, the rest posture lifts the forearm."""

    free_rotation: bool = True
    hold_hand: Any = None  # (9,) hand posture commanded throughout the segment instead of the hand DS output


class _CachingController(CDSController):
    """The CDS controller, keeping the camera images its target perception rendered (for the obstacles), and
    honouring :class:`ViaSegment`'s free orientation."""

    images: dict = {}

    def cycle(self, state, segment=None):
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

    def palm_rotation(self, state, seg, xi_a_norm):
        if seg.palm_rotation is None:  # a free (position-only) ViaSegment
            return None
        return super().palm_rotation(state, seg, xi_a_norm)

    def resolve_segment(self, segment, state):
        out = super().resolve_segment(segment, state)
        if getattr(segment, "free_rotation", False):
            out.palm_rotation = None  # ArmIK.solve: position only
        return out

    def perceive(self):
        imgs, real = {}, self.robot.render

        def render(side, **kw):
            imgs[side] = real(side, **kw)
            return imgs[side]

        self.robot.render = render
        try:
            return super().perceive()
        finally:
            del self.robot.render  # back to the class method
            self.images = {s: (im, self.robot.camera_pose(s)) for s, im in imgs.items()}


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
        self.pcfg = planner if isinstance(planner, PlannerConfig) else PlannerConfig(**dict(planner or {}))
        self.ocfg = obstacle if isinstance(obstacle, ObstacleConfig) else ObstacleConfig(**dict(obstacle or {}))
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
        if self.ocfg.passing_hand_deg is not None:
            self.passing_hand = np.radians(np.asarray(self.ocfg.passing_hand_deg, float))
            if self.passing_hand.shape != (9,):
                raise ValueError(f"passing_hand_deg must have 9 values, got {self.passing_hand.shape}")
        elif rest_posture is not None:
            self.passing_hand = np.asarray(rest_posture.passing_hand, float)
        else:
            raise ValueError("give obstacle.passing_hand_deg or a rest-posture model with a passing hand")

    # ------------------------------------------------------------------ perception
    def perceive_obstacles(self) -> dict[str, np.ndarray]:
        """Stereo estimates (3,) of the obstacles seen in both of the last rendered images."""
        from vmtorch.vision.stereo import DegenerateStereoError, triangulate

        if not self.ocfg.vision:
            return {n: self.scene.object_position(n) for n in self.specs}
        imgs = self.ctl.images
        if set(imgs) != {"left", "right"}:
            return {}
        out = {}
        for name, spec in self.specs.items():
            b = {s: self.ctl.segmenter.segment(imgs[s][0], spec) for s in ("left", "right")}
            if not (b["left"].found and b["right"].found):
                continue
            try:
                est = triangulate(b["left"].uv, b["right"].uv, imgs["left"][1], imgs["right"][1],
                                  self.robot.intrinsics["left"], self.robot.intrinsics["right"],
                                  min_ray_angle_rad=self.ctl.min_ray_angle)
            except DegenerateStereoError:
                continue
            out[name] = np.asarray(est.point_root, float)
        return out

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
        ctl, cfg, ocfg, robot, scene = self.ctl, self.ctl.cfg, self.ocfg, self.robot, self.scene
        start_pos = {n: scene.object_position(n) for n in self.specs}
        st = ctl.begin_trial(record_images=record_images)
        if isinstance(st, TrialResult):
            return self._finish(st, st.outcome, [], [], [], {}, {}, start_pos, perturbed)
        est_obs: dict[str, np.ndarray] = {}
        passed: set[str] = set()
        active = None  # dict(name, side, kind, via, center)
        tags_log, plans, planning_ms = [], [], []
        fixated = {n: False for n in self.specs}
        first_tag: dict = {}
        contact_links: set = set()
        seg_index, prev_mode, outcome = 0, None, "timeout"
        n_max = int(np.ceil(ocfg.timeout_s / cfg.dt))
        grasp_cycle, grasp_seg = None, None
        extra = {k: [] for k in ("palm_obstacle_m", "robot_obstacle_m", "obstacle_est", "via", "active", "speed")}
        prev_palm = robot.palm_pose()[0]
        while st.k < n_max:
            # 1. obstacle perception (images of the last target perception)
            for n, new in self.perceive_obstacles().items():
                old = est_obs.get(n)
                if old is None or np.linalg.norm((new - old)[:2]) > ocfg.jump_m:
                    est_obs[n] = new
                    if old is not None:
                        passed.discard(n)  # a moved obstacle is planned for again
                        if active is not None and active["name"] == n:
                            active = None
                elif np.linalg.norm(robot.palm_pose()[0] - old) > cfg.near_m:
                    est_obs[n] = old + ocfg.smoothing * (new - old)
            cyls = {n: self.cylinder(n, c) for n, c in est_obs.items()}
            blocked_by = self.target_blocked(st.est, st.yaw, cyls)
            if blocked_by is not None:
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
            if active is None:
                tagged = [t for t in tags if t.tagged]
                if tagged:
                    t = tagged[0]
                    R = grasp_frame(st.est, st.yaw)[1]
                    sides = [t.side] + [s for s in ("anterior", "posterior") if s != t.side]
                    for side in sides:
                        v = via_point(cyls[t.name], side, self.pcfg.d_safety_m, self._via_z(t, cyls[t.name], side))
                        if self._via_free(v, t.name, cyls, R):
                            active = {"name": t.name, "side": side, "kind": t.kind, "via": v,
                                      "switched": side != t.side}
                            break
                    if active is None:
                        outcome = "blocked"
                        break
                    plans.append({"cycle": st.k, "path": path, "via": active["via"], "obstacle": t.name,
                                  "kind": t.kind, "side": active["side"]})
                elif not plans or plans[-1].get("via") is not None:
                    plans.append({"cycle": st.k, "path": path, "via": None})
            elif active is not None:  # follow the (smoothed) estimate of the obstacle
                c = cyls[active["name"]]
                active["via"] = via_point(c, active["side"], self.pcfg.d_safety_m, active["via"][2])
            palm = robot.palm_pose()[0]
            q_rest = self._rest(palm)
            if active is not None:
                # the release is kept once made (hysteresis: the eye-arm coupling moves the palm when the gaze jumps)
                active["released"] = active.get("released", False) or \
                    np.linalg.norm(palm - active["via"]) < ocfg.gaze_release_m
                release = active["released"]
                seg = ViaSegment(gaze_point=None if release else est_obs[active["name"]], palm_position=active["via"],
                                 hand_posture=self.passing_hand, q_rest=q_rest, grasp=False, tol_m=ocfg.pass_tol_m,
                                 free_rotation=ocfg.free_rotation,
                                 hold_hand=self.passing_hand if ocfg.hold_passing_hand else None)
            else:
                seg = Segment(q_rest=q_rest)
            mode = "target" if active is None else active["name"]
            if mode != prev_mode:  # segments are numbered in the order they run (log["segment"])
                seg_index, prev_mode = seg_index + (prev_mode is not None), mode
            st.segment_index = seg_index
            info = ctl.cycle(st, seg)
            # 4. bookkeeping: contacts, distances, fixation
            d_min = np.inf
            for n in self.specs:
                cl = scene.robot_contacts(n, distance=0.2)
                if cl:
                    d_min = min(d_min, min(cl.values()))
                    contact_links.update(k for k, v in cl.items() if v <= ocfg.contact_distance_m)
            palm = robot.palm_pose()[0]
            dp = [np.hypot(*(palm[:2] - scene.object_position(n)[:2])) for n in self.specs]
            extra["palm_obstacle_m"].append(min(dp) if dp else np.nan)
            extra["robot_obstacle_m"].append(d_min)
            extra["obstacle_est"].append(np.array([est_obs.get(n, np.full(3, np.nan)) for n in self.specs]))
            extra["via"].append(active["via"] if active is not None else np.full(3, np.nan))
            extra["active"].append(active["name"] if active is not None else "")
            extra["speed"].append(float(np.linalg.norm(palm - prev_palm) / cfg.dt))
            prev_palm = palm
            if active is not None and not release and np.linalg.norm(info["xi_e"]) < ocfg.fixation_px:
                fixated[active["name"]] = True
            if info["reached"]:
                if active is not None:
                    passed.add(active["name"])
                    active = None
                else:
                    grasp_cycle, grasp_seg = st.k - 1, seg
                    break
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
        return self._finish(res, outcome, tags_log, plans, planning_ms, fixated, first_tag, start_pos, perturbed,
                            contact_links)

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


def min_distance_to_path(path: np.ndarray, point_xy: np.ndarray) -> float:
    """Smallest horizontal distance of a polyline (T, 3) from a point (2,) (for plots and summaries)."""
    return float(segment_point_distance(np.asarray(path)[:, :2], np.asarray(point_xy, float))[0].min())
