"""The neuroscience-grounded controller of thesis chapter 4 (Algorithm 2) on the simulated iCub.

Every control cycle (``dt`` = 40 ms, like Algorithm 1):

* **gaze target** (first pass, and when a perturbation is detected): the biretinal error of the target
  (Eq. 4.3; the stereo target estimate projected into both cameras at the current head joints) goes through the
  IMLE gaze map, ``q_t = q_c - f_g^-1(xi_g*; q_c)`` (Eqs. 4.5-4.6, ``checkpoints/imle_gaze.pt``);
* **gaze DS in head-joint coordinates**: ``xi_e = q_c - q_t`` (6D) is stepped by the joint-space CDS
  (``checkpoints/cds_joint.pt``) and the head is commanded to ``q_c' = q_t + xi_e'``: OPEN LOOP, no vision in
  flight. Vision is read only at fixations (``|xi_e| < fixation_tol_rad``, every ``fixation_vision_every``
  cycles) to detect a perturbation of the target (a change of the estimate by more than ``jump_m``), which starts
  a new gaze target and a new arm target. A fixation that still sees the target more than ``corrective_px`` from a
  fovea issues a corrective saccade (a new gaze target from the gaze map, at most ``max_corrective``; the arm
  target is kept, as in Algorithm 2);
* **arm target in joint coordinates** (first pass and on perturbation only): ``x_t = f_ga(q_t)`` (Eq. 4.7, the
  IMLE gaze-arm map ``checkpoints/imle_gaze_arm.pt``, best branch);
* **arm DS in joint space** ``xi_a = x_c - x_t`` (7D, ``x_c`` read from the arm encoders), **hand DS**
  ``xi_h = h_c - h_t`` (9D, the commanded hand as in Algorithm 1; ``h_t`` the model's hand attractor
  ``hand_target``: the pre-grasp aperture of the shipped ``cds_joint.pt``, whose hand DS opens the grip, or the
  power grasp of older checkpoints), FULL-state couplings (6D gaze error -> 7D arm error -> 9D hand error); the
  arm is commanded to ``x_t + xi_a'`` (position targets): no IK in the loop. The logged ``xi_h``/``xi_h_des`` are
  in the chapter-3 convention (hand minus the POWER GRASP), so that the coordination metrics of ``reach_eval``
  (``mga_time_norm``, ``hand_reopen_rad``) mean the same for both controllers; the model's own ``xi_h_des`` is
  logged as ``xi_h_des_model``.

``mode`` (the switch of the issue): ``open_loop`` is Algorithm 2 as written (vision only at fixations, the arm
target only from the gaze-arm map); ``feedback`` adds visual and proprioceptive feedback: the arm target from the
map is refined once (first pass, perturbation) by the arm IK to the side-grasp pose of the visual target estimate
(started from the map's solution), and vision runs every ``vision_every`` cycles, the arm target being refined
again when the estimate changes by more than ``refine_m``. The gaze-arm map reaches the fixated point with ~1.5 cm
error and an arbitrary palm orientation (it was learned from uniformly drawn arm postures), which a side grasp of
the glass does not tolerate; the thesis' Algorithm 2 ends with feedback as well.

Additions for the scenarios of ``suite=reach`` (15 x 15 x 7.5 cm box, raised glasses on a column, palm starts
0.16-0.24 m away in a free orientation; ``docs/chapter4.md``), all shared with or taken from the chapter-3 controller:

* ``torso_dofs`` (feedback mode): the refinement IK may lean the torso pitch (as the chapter-3 arm IK does; without
  it the near and far thirds of the box are unreachable with the lift), and the torso is commanded along a scripted
  coupling to the joint-space arm state, ``torso = torso_t + w (torso_0 - torso_t)``, ``w = |xi_a'| / |xi_a|`` at the
  time the target was set (the maps and the CDS know no torso; ``open_loop`` keeps the start torso). Vision,
  the biretinal error and the logs use the measured torso;
* ``refine_seed: map_or_current``: the refinement IK runs from the map's arm target and from the current arm
  posture and takes the solution whose straight joint-space path keeps elbow, forearm and wrist highest above the
  table (:meth:`JointCDSController.path_height`; the arm DS moves nearly straight in joint space, and a low
  branch put the forearm on the table on the way, stalling the arm 5-6 cm from the glass);
* ``jump_approach: pregrasp`` (feedback mode; ``suite=perturb_target_joint``): after a target jump the arm target is
  first a pre-grasp posture -- the palm ``pregrasp_m`` back from the new grasp pose along the approach axis (+y of
  the target frame), in the grasp orientation, an IK solution started from the grasp posture so both lie on one
  branch -- and, once ``|x_c - x_pre| <= pregrasp_tol_rad``, the grasp posture itself (no IK at the switch; the grasp
  cannot be declared before it). Both are solved at the perturbation (and again when the estimate moves by
  ``refine_m``), none in the cycles between. With ``direct`` the straight joint-space path from the posture at the
  jump to the new grasp posture swept the OPEN fingertips (``r_middle_3``) through the jumped glass while the palm
  was still 8-11 cm away (``docs/chapter4.md``); the pre-grasp posture makes the last segment a short approach
  along the palm normal, as the chapter-3 controller's Cartesian path ends;
* ``grasp_up_m`` (feedback mode, off in the suites): the refined grasp palm position this far above the glass
  centre (the grasp reflex still ends at the centre): at near glasses on the table every grasp posture of the side
  grasp puts the forearm on the table (pybullet clearance 0-8 mm for all approach yaws and IK seeds), and the
  joint-space arm stalled there 4 cm from the glass (``perturb_target_joint`` trial 12);
* ``table_touch_up_m`` (feedback mode, off in the suites): a touch of the table by the forearm on the way to the
  grasp posture re-solves that posture this much higher, once per arm target (measured in ``docs/chapter4.md``);
* ``touch_trigger_m``: a touch of the glass by the hand (:meth:`CDSController.hand_touches`) within
  ``|palm - grasp| <= touch_trigger_m`` starts the grasp reflex at once, as in chapter 3.

The grasp is declared when ``|xi_a| <= arm_tol_rad`` and the arm-hand coupling asks for a closing hand; then the
chapter-3 controller's scripted grasp reflex, lift and hold run (:meth:`CDSController.grasp_and_lift`, reused
unchanged: it finishes the last millimetres to the visual grasp position). Perception, the approach yaw and the
trial bookkeeping are the chapter-3 controller's too (this class derives from :class:`CDSController`).
Timings per cycle (``timings_ms``): vision, cds, gaze_map (IMLE gaze inverse), arm_map (IMLE gaze-arm inverse),
arm_ik (the feedback refinements), all 0 in the cycles where they do not run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from vmtorch.control.cds_controller import CDSController, ControllerConfig, Segment, TrialResult, TrialState
from vmtorch.data.demos import _rz
from vmtorch.sim import joints as J

__all__ = ["JointCDSController", "JointControllerConfig", "MODES", "thumb_index_aperture"]

MODES = ("open_loop", "feedback")


def thumb_index_aperture(robot) -> float:
    """Grip aperture [m]: the distance between the tips of the thumb and the index finger of the simulated hand in
    its current (measured) posture (the kinematic lesion profiles and the closed-loop log ``grip_aperture_m``)."""
    import pybullet as pb

    def tip(link: str) -> np.ndarray:
        s = pb.getLinkState(robot.id, robot.link_index(link), computeForwardKinematics=True,
                            physicsClientId=robot.client)
        # the distal segment is a box from its link origin to its tip with the centre of mass in the middle
        return 2.0 * np.asarray(s[0]) - np.asarray(s[4])

    return float(np.linalg.norm(tip("r_thumb_3") - tip("r_index_3")))


@dataclass
class JointControllerConfig(ControllerConfig):
    """:class:`ControllerConfig` plus the Algorithm-2 settings (``configs/suite/reach_joint.yaml`` ``controller:``)."""

    mode: str = "feedback"  # open_loop | feedback (module docstring)
    arm_tol_rad: float = 0.03  # |xi_a| (joint error) at which the grasp may be declared
    fixation_tol_rad: float = 0.01  # |xi_e| below which the gaze is at its target (a fixation: vision may run)
    fixation_vision_every: int = 5  # vision every n-th cycle during fixations (perturbation detection)
    refine_m: float = 0.004  # feedback mode: re-refine the arm target when the estimate moves this much
    corrective_px: float = 4.0  # at a fixation, a retinal error above this (either eye) issues a corrective saccade
    max_corrective: int = 2  # corrective saccades per gaze target
    map_refine_steps: int = 0  # Gauss-Newton polish of the IMLE inverse predictions
    refine_seed: str = "map"  # feedback-mode IK refinement started from the map's arm target ("map") or from it and
    # the current arm posture, the solution whose joint path keeps the forearm highest above the table taken
    # ("map_or_current", JointCDSController.path_height)
    jump_approach: str = "direct"  # feedback mode, after a target jump: "direct" (the arm target is the grasp posture)
    # or "pregrasp" (first a pre-grasp posture pregrasp_m back from the glass along the approach axis, then the grasp;
    # module docstring). open_loop ignores it (its arm target is the gaze-arm map's only)
    pregrasp_m: float = 0.08  # pre-grasp palm position: this far back along the approach axis from the grasp
    pregrasp_up_m: float = 0.0  # ... and this far above it
    pregrasp_tol_rad: float = 0.12  # |x_c - x_pre| (joint error) at which the arm target switches to the grasp
    pregrasp_fallback_m: Sequence[float] = field(default_factory=tuple)  # shorter pre-grasp distances tried in order
    # when no acceptable pre-grasp posture exists at pregrasp_m (a far glass: the palm 8 cm back in the grasp
    # orientation is out of reach); () = none
    pregrasp_accept_m: float = 0.0  # a pre-grasp IK result that did not converge is still taken when its palm is
    pregrasp_accept_rad: float = 0.0  # within these of the pre-grasp pose (a via posture need not be exact); 0: only
    # converged solutions. Without any acceptable pre-grasp posture the arm goes straight to the grasp posture
    # (event "pregrasp_failed"), the direct approach that swept the open fingers into jumped glasses (docs/chapter4.md)
    table_touch_up_m: float = 0.0  # feedback mode: a touch of the table by the forearm (its skin) while the arm moves
    # to the grasp posture re-solves the grasp posture this far higher, once per arm target (0: off)
    grasp_up_m: float = 0.0  # feedback mode: the joint-space grasp target's palm this far above the glass centre (the
    # reflex ends at the centre): clearance for the forearm over the table at near glasses
    hand_clip: str = "limits"  # the hand commands clipped to the motor limits ("limits") or to the range of the
    # demonstrated hand postures stored in the checkpoint ("demos"): the full-state arm-hand coupling extrapolates
    # wildly for arm states unlike the demonstrations' (docs/chapter4.md)
    coupling_deadband_rad: float = 0.0  # the eye-arm coupling reads a gaze state of exactly 0 while |xi_e| is below
    # this (a fixation): near its attractor the GMR of the full-state coupling is hypersensitive (a 0.4 mrad gaze
    # error gives desired arm states up to 0.3-0.5 rad), which pulled converged arms away again (docs/chapter4.md);
    # the gaze DS itself runs on the true state. 0: off
    efference_pulse: Sequence[float] | None = None  # TMS-like offset (6, rad) of the gaze efference copy ...
    efference_pulse_cycles: Sequence[int] = field(default_factory=tuple)  # ... in these cycles (thesis 4.4.4)


class JointCDSController(CDSController):
    """Algorithm 2 on pybullet (module docstring).

    Args:
        robot, scene, vision, kinematics: as :class:`CDSController`.
        model: the joint-space :class:`~vmtorch.models.cds.CDS` (``JOINT_STATE_REPRESENTATION``).
        gaze_map, gaze_arm_map: IMLE models (``vmtorch.models.imle_training.load_map``) and the gaze map's context
            joints ``gaze_context``.
        config: :class:`JointControllerConfig` or a mapping of its fields.
        hand_target: the hand attractor ``h_t`` (9 motors, rad) the model's ``xi_h`` is relative to
            (:func:`vmtorch.models.cds_joint_training.load_joint_cds`); default the power grasp.
        hand_range: ``(lo, hi)`` of the demonstrated hand postures (9 each; ``hand_clip: demos`` needs it).
    """

    def __init__(self, robot, scene, model, gaze_map, gaze_arm_map, vision: Mapping[str, Any], config=None,
                 kinematics=None, gaze_context: Sequence[int] = (0, 2, 3, 4, 5), hand_target=None, hand_range=None):
        from vmtorch.models.cds import JOINT_STATE_REPRESENTATION

        if model.state_representation != JOINT_STATE_REPRESENTATION:
            raise ValueError(f"JointCDSController needs the joint-space CDS ({JOINT_STATE_REPRESENTATION}), got "
                             f"{model.state_representation}: train it with task=cds_joint")
        cfg = config if isinstance(config, JointControllerConfig) else JointControllerConfig(**dict(config or {}))
        if cfg.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {cfg.mode!r}")
        if cfg.refine_seed not in ("map", "map_or_current"):
            raise ValueError(f"refine_seed must be 'map' or 'map_or_current', got {cfg.refine_seed!r}")
        if cfg.jump_approach not in ("direct", "pregrasp"):
            raise ValueError(f"jump_approach must be 'direct' or 'pregrasp', got {cfg.jump_approach!r}")
        if not cfg.coupling_deadband_rad >= 0:
            raise ValueError(f"coupling_deadband_rad must be >= 0, got {cfg.coupling_deadband_rad}")
        if cfg.efference_pulse is not None and np.asarray(cfg.efference_pulse).shape != (6,):
            raise ValueError(f"efference_pulse must give 6 head-joint offsets [rad], got {cfg.efference_pulse}")
        super().__init__(robot, scene, model, vision, config=cfg, kinematics=kinematics)
        self.gaze_map, self.gaze_arm_map = gaze_map, gaze_arm_map
        self.gaze_context = [int(c) for c in gaze_context]
        self.lo_head, self.hi_head = J.limits("head")
        self.lo_arm, self.hi_arm = J.limits("arm")
        if hand_target is None:
            self.hand_target = self.q_grasp.copy()
        else:
            h = np.asarray(hand_target, float)
            if h.shape != (9,) or not np.all(np.isfinite(h)):
                raise ValueError(f"hand_target must be 9 finite hand motor angles [rad], got {hand_target}")
            self.hand_target = J.check_in_limits("hand", h)
        if cfg.hand_clip not in ("limits", "demos"):
            raise ValueError(f"hand_clip must be 'limits' or 'demos', got {cfg.hand_clip!r}")
        self.hand_lo, self.hand_hi = J.limits("hand")
        if cfg.hand_clip == "demos":
            if hand_range is None:
                raise ValueError("hand_clip='demos' needs the demonstrated hand range (hand_range=(lo, hi)); the "
                                 "checkpoint has none: retrain it with task=cds_joint")
            lo, hi = (np.asarray(v, float) for v in hand_range)
            if lo.shape != (9,) or hi.shape != (9,) or np.any(lo > hi):
                raise ValueError(f"hand_range must be (lo (9,), hi (9,)) with lo <= hi, got {hand_range}")
            self.hand_lo, self.hand_hi = np.maximum(lo, self.hand_lo), np.minimum(hi, self.hand_hi)

    # ------------------------------------------------------------------ the reference-frame maps (Eqs. 4.5-4.7)
    def biretinal_error(self, est: np.ndarray, q_head: np.ndarray, q_torso: np.ndarray | None = None) -> np.ndarray:
        """``xi_g = p_c - p_t`` (4: left u, v, right u, v; Eq. 4.3) of the target estimate at head joints q_head
        (torso: the measured one unless given)."""
        qt = self.robot.joints("torso") if q_torso is None else q_torso
        uv = self.gaze.pixels(est, qt, q_head)[0]  # (2, 2): right, left
        il, ir = self.robot.intrinsics["left"], self.robot.intrinsics["right"]
        return np.r_[np.array([il.cx, il.cy]) - uv[1], np.array([ir.cx, ir.cy]) - uv[0]]

    def gaze_target(self, est: np.ndarray, q_head: np.ndarray, smallest: bool = False) -> np.ndarray:
        """``q_t = q_c - f_g^-1(xi_g; q_c)`` (Eqs. 4.5-4.6), inside the head limits, neck roll 0. The best inverse
        branch, or with ``smallest`` (corrective saccades) the valid branch with the smallest displacement (a
        few-pixel correction must not switch the eye/neck split)."""
        from vmtorch.models.imle_training import HEAD_FREE, gaze_inverse

        q_c = np.array(q_head, float)
        q_c[1] = 0.0  # the map has no neck roll (the iCub gaze keeps the head upright)
        xi = self.biretinal_error(est, q_c)
        _, q_t, inv = gaze_inverse(self.gaze_map, xi[None], q_c[None], int(self.cfg.map_refine_steps),
                                   self.gaze_context)
        q_t = q_t[0].numpy()
        if smallest and int(inv.n_solutions[0]) > 1:
            sols = inv.solutions[0][inv.valid[0]].numpy()  # (S, 5) displacements of the free joints
            dq = np.zeros(6)
            dq[list(HEAD_FREE)] = sols[int(np.argmin(np.linalg.norm(sols, axis=1)))]
            q_t = q_c - dq
        q_t = np.clip(q_t, self.lo_head, self.hi_head)
        q_t[1] = 0.0
        return q_t

    def arm_target(self, q_t: np.ndarray) -> np.ndarray:
        """``x_t = f_ga(q_t)`` (Eq. 4.7, best branch), inside the arm limits."""
        from vmtorch.models.imle_training import gaze_arm_inverse

        x_t, _ = gaze_arm_inverse(self.gaze_arm_map, q_t[None], int(self.cfg.map_refine_steps))
        return np.clip(x_t[0].numpy(), self.lo_arm, self.hi_arm)

    def refine_arm_target(self, x_t: np.ndarray, est: np.ndarray, yaw: float,
                          q_torso: np.ndarray | None = None,
                          offset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Feedback mode: the arm IK from the map's solution to the side-grasp pose of the visual estimate (palm
        moved by ``offset``, target frame ``Rz(yaw)``: the pre-grasp pose). Returns ``(arm joints, torso joints)``;
        the torso moves only in ``torso_dofs`` (rest: ``q_torso_deg``)."""
        from vmtorch.data.demos import grasp_frame

        g, R = grasp_frame(est, yaw)
        if offset is not None:
            g = g + _rz(yaw) @ np.asarray(offset, float)
        qt = self.robot.joints("torso") if q_torso is None else q_torso
        r = self.arm.solve(g, R, qt, x_t, max_iter=60, q_torso_rest=self.q_torso)
        if self.cfg.refine_seed == "map_or_current":
            # the IK also from the current arm posture; of the two solutions the one whose joint-space path from the
            # current posture keeps the arm (elbow, forearm, wrist) highest above the table is taken: the arm DS
            # moves along a nearly straight line in joint space, and the collision-free branch the IK finds from the
            # map's solution can lower the forearm onto the table on the way (perturb_target_joint seed 0: trials 2
            # and 3 stalled 5-6 cm from the glass, one with each seed)
            x_c = self.robot.joints("arm")
            r2 = self.arm.solve(g, R, qt, x_c, max_iter=60, q_torso_rest=self.q_torso)
            if r2.success and (not r.success or self.path_height(x_c, self.robot.joints("torso"), r2.q_arm, r2.q_torso)
                               > self.path_height(x_c, self.robot.joints("torso"), r.q_arm, r.q_torso)):
                r = r2
        return r.q_arm, np.asarray(r.q_torso, float)

    def _set_arm_targets(self, x_seed: np.ndarray, state: TrialState, x_c: np.ndarray, pregrasp: bool) -> None:
        """Feedback mode: the grasp posture (:meth:`refine_arm_target` from ``x_seed``) and, with ``pregrasp``, the
        pre-grasp posture before it (the palm ``pregrasp_m`` back along the approach axis, ``pregrasp_up_m`` up,
        grasp orientation; IK from the grasp posture, so both lie on one IK branch) as the arm target. Without a
        pre-grasp IK solution the arm target is the grasp posture."""
        cfg = self.cfg
        self._raised = False
        up = np.array([0.0, 0.0, cfg.grasp_up_m]) if cfg.grasp_up_m else None
        self._x_grasp, self._torso_grasp = self.refine_arm_target(x_seed, state.est, state.yaw, state.q_torso_cmd,
                                                                  offset=up)
        x_t, torso_t, self._stage = self._x_grasp, self._torso_grasp, "grasp"
        if pregrasp:
            from vmtorch.data.demos import grasp_frame

            g0, R = grasp_frame(state.est, state.yaw)
            for d in (cfg.pregrasp_m, *cfg.pregrasp_fallback_m):  # the longest acceptable back-off first
                g = g0 + _rz(state.yaw) @ np.array([0.0, float(d), cfg.pregrasp_up_m + cfg.grasp_up_m])
                r = self.arm.solve(g, R, self._torso_grasp, self._x_grasp, max_iter=60, q_torso_rest=self.q_torso)
                if r.success or (r.position_error_m <= cfg.pregrasp_accept_m
                                 and r.rotation_error_rad <= cfg.pregrasp_accept_rad):
                    x_t, torso_t, self._stage = r.q_arm, np.asarray(r.q_torso, float), "pregrasp"
                    state.log["events"].append((state.k, f"pregrasp_{100 * float(d):.0f}cm"))
                    break
            else:
                state.log["events"].append((state.k, "pregrasp_failed"))
        self._aim(x_t, torso_t, state, x_c)

    def _aim(self, x_t: np.ndarray, torso_t: np.ndarray, state: TrialState, x_c: np.ndarray) -> None:
        """Make ``(x_t, torso_t)`` the arm and torso target; the torso coupling (``torso_dofs``) restarts from the
        torso command and the arm error of now."""
        self._x_t, self._torso_t = x_t, torso_t
        self._torso_from, self._xa_ref = state.q_torso_cmd.copy(), float(np.linalg.norm(x_c - x_t))

    def _grasp_pose(self, state: TrialState) -> tuple[np.ndarray, np.ndarray]:
        from vmtorch.data.demos import grasp_frame

        g, R = grasp_frame(state.est, state.yaw)
        return g + np.array([0.0, 0.0, self.cfg.grasp_up_m]), R

    def path_height(self, q_arm0, q_torso0, q_arm1, q_torso1, n: int = 6) -> float:
        """Lowest height [m, root z] of the elbow, forearm and wrist frames along the straight joint-space path
        (arm and torso) from ``(q_arm0, q_torso0)`` to ``(q_arm1, q_torso1)`` (``n`` points, forward kinematics)."""
        w = np.linspace(0.0, 1.0, n)[:, None]
        qa = (1 - w) * np.asarray(q_arm0, float) + w * np.asarray(q_arm1, float)
        qt = (1 - w) * np.asarray(q_torso0, float) + w * np.asarray(q_torso1, float)
        chain = self.kin._chains["palm"]
        q = torch.as_tensor(np.concatenate([qt, qa], axis=1), dtype=self.kin.dtype)
        with torch.no_grad():
            frames = chain.forward_kinematics_tensor(q[:, self.kin._perm_palm])
        z = [frames[chain.frame_to_idx[f]][:, 2, 3] for f in ("r_elbow_1", "r_forearm", "r_wrist_1")]
        return float(torch.stack(z).min())

    def _fixation_error(self, q_t: np.ndarray, est: np.ndarray, q_torso: np.ndarray | None = None) -> float:
        """Distance of the fixation point of the gaze target joints from the target estimate [m] (NaN: no fixation)."""
        p = self._gaze_point(q_t, q_torso)
        return float(np.linalg.norm(p - est)) if p is not None else float("nan")

    def palm_of(self, q_arm: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            T = self.kin.palm(torch.as_tensor(self.q_torso[None]), torch.as_tensor(np.asarray(q_arm, float)[None]))
        return T[0, :3, 3].numpy()

    # ------------------------------------------------------------------ one cycle of Algorithm 2
    def begin_trial(self, dropout_cycles: Sequence[int] = (), record_images: bool = False):
        st = super().begin_trial(dropout_cycles, record_images)
        if isinstance(st, TrialResult):
            return st
        for k in ("gaze_map", "arm_map"):
            st.timings[k] = []
        for k in ("q_head", "q_t", "x_c", "x_t", "xi_e_q", "xi_a_q", "xi_h_des_model", "reach_err_m",
                  "gaze_target_err_m", "efference", "q_torso", "grip_aperture_m"):
            st.log[k] = []
        st.log["events"] = []
        self._pending = "first_pass"
        self._pending_gaze, self._n_corrective = False, 0
        self._q_t = self._x_t = self._torso_t = None
        self._x_grasp = self._torso_grasp = None
        self._raised = False
        self._stage = "grasp"  # "pregrasp" while the arm target is the pre-grasp posture (jump_approach)
        self._torso_from, self._xa_ref = st.q_torso_cmd.copy(), 1.0
        self._est_at_target = st.est.copy()
        return st

    def cycle(self, state: TrialState, segment=None) -> dict:
        """One cycle of Algorithm 2 (module docstring); ``segment`` must be None (the grasp of the target)."""
        if segment is not None and segment != Segment():
            raise ValueError("the joint-space controller reaches the grasp of the target only (segment=None)")
        cfg, robot, scene, tm = self.cfg, self.robot, self.scene, state.timings
        k = state.k
        dt_t = self.model.dtype
        q_head = robot.joints("head")
        x_c = robot.joints("arm")
        q_torso = robot.joints("torso")
        at_fixation = self._q_t is not None and float(np.linalg.norm(q_head - self._q_t)) < cfg.fixation_tol_rad
        # 1. vision: first pass; at fixations (perturbation detection); every vision_every cycles in feedback mode
        t0 = time.perf_counter()
        ok = False
        if cfg.mode == "feedback":
            look = k > 0 and k % max(1, cfg.vision_every) == 0
        else:
            look = k > 0 and at_fixation and k % max(1, cfg.fixation_vision_every) == 0
        if look and k not in state.dropouts:
            new, state.uv_r = self.perceive()
            if new is not None:
                ok = True
                jump = float(np.linalg.norm(new - state.est)) > cfg.jump_m
                near = float(np.linalg.norm(robot.palm_pose()[0] - state.est)) < cfg.near_m
                if jump:
                    state.est = new
                    self._pending = "perturbation"
                elif not near:
                    state.est = state.est + cfg.smoothing * (new - state.est)
                if (not jump and at_fixation and self._n_corrective < cfg.max_corrective and
                        np.abs(self.biretinal_error(state.est, q_head)).reshape(2, 2).max() > cfg.corrective_px):
                    self._pending_gaze = True  # corrective saccade: a new gaze target, the arm target is kept
        ok = ok or k == 0
        tm["vision"].append(1000 * (time.perf_counter() - t0))
        # 2. targets in joint coordinates: first pass and on perturbation only
        t_gm = t_am = t_ik = 0.0
        if self._pending is None and self._pending_gaze:
            t0 = time.perf_counter()
            self._q_t = self.gaze_target(state.est, q_head, smallest=True)
            t_gm = 1000 * (time.perf_counter() - t0)
            self._n_corrective += 1
            self._pending_gaze = False
            state.log["events"].append((k, "corrective_saccade"))
        if self._pending is not None:
            t0 = time.perf_counter()
            self._q_t = self.gaze_target(state.est, q_head)
            t_gm = 1000 * (time.perf_counter() - t0)
            self._n_corrective, self._pending_gaze = 0, False
            t0 = time.perf_counter()
            x_map = self.arm_target(self._q_t)
            t_am = 1000 * (time.perf_counter() - t0)
            self._x_map = x_map
            self._x_t = x_map
            if cfg.mode == "feedback":
                t0 = time.perf_counter()
                pre = self._pending == "perturbation" and cfg.jump_approach == "pregrasp"
                self._set_arm_targets(x_map, state, x_c, pregrasp=pre)
                t_ik = 1000 * (time.perf_counter() - t0)
            self._est_at_target = state.est.copy()
            state.log["events"].append((k, self._pending))
            self._pending = None
        elif cfg.mode == "feedback" and float(np.linalg.norm(state.est - self._est_at_target)) > cfg.refine_m:
            t0 = time.perf_counter()
            self._set_arm_targets(self._x_grasp, state, x_c, pregrasp=self._stage == "pregrasp")
            t_ik = 1000 * (time.perf_counter() - t0)
            self._est_at_target = state.est.copy()
        if (cfg.mode == "feedback" and cfg.table_touch_up_m > 0 and self._stage == "grasp" and not self._raised
                and "r_forearm" in scene.robot_contacts("table", 0.0005)):
            # the forearm skin touches the table on the way to the grasp posture: the grasp posture raised (one IK)
            t0 = time.perf_counter()
            g, R = self._grasp_pose(state)
            g = g + np.array([0.0, 0.0, cfg.table_touch_up_m])
            r = self.arm.solve(g, R, self._torso_t, self._x_t, max_iter=60, q_torso_rest=self.q_torso)
            if r.success:
                self._x_grasp, self._torso_grasp = r.q_arm, np.asarray(r.q_torso, float)
                self._aim(self._x_grasp, self._torso_grasp, state, x_c)
            self._raised = True
            t_ik += 1000 * (time.perf_counter() - t0)
            state.log["events"].append((k, "forearm_on_table"))
        if self._stage == "pregrasp" and float(np.linalg.norm(x_c - self._x_t)) <= cfg.pregrasp_tol_rad:
            # the pre-grasp posture is reached: the arm target becomes the grasp posture (no new IK)
            self._aim(self._x_grasp, self._torso_grasp, state, x_c)
            self._stage = "grasp"
            state.log["events"].append((k, "pregrasp_reached"))
        tm["gaze_map"].append(t_gm)
        tm["arm_map"].append(t_am)
        tm["arm_ik"].append(t_ik)
        tm["gaze_ik"].append(0.0)
        q_t, x_t, h_t = self._q_t, self._x_t, self.hand_target
        # 3. states and the CDS (full couplings)
        xi_e = q_head - q_t
        xi_a = x_c - x_t
        xi_h = state.q_hand_cmd - h_t
        t0 = time.perf_counter()
        e_, a_, h_ = (torch.as_tensor(np.asarray(x, float)[None], dtype=dt_t) for x in (xi_e, xi_a, xi_h))
        pulse = None
        if cfg.efference_pulse is not None and k in set(int(c) for c in cfg.efference_pulse_cycles):
            pulse = torch.as_tensor(np.asarray(cfg.efference_pulse, float)[None], dtype=dt_t)
        h_dt = cfg.dt / cfg.cds_substeps
        for _ in range(cfg.cds_substeps):
            eff = pulse
            if cfg.coupling_deadband_rad > 0:
                e_next = e_ + self.fz.plans["eye"](e_, check=False) * h_dt  # the state the coupling reads (CDS.step)
                if float(e_next.norm()) < cfg.coupling_deadband_rad:
                    eff = -e_next if pulse is None else pulse - e_next
            out = self.fz.step(e_, a_, h_, h_dt, check=False, efference=eff)
            e_, a_, h_ = out["xi_e"], out["xi_a"], out["xi_h"]
        tm["cds"].append(1000 * (time.perf_counter() - t0))
        xi_e_n, xi_a_n, xi_h_n = (out[n][0].numpy() for n in ("xi_e", "xi_a", "xi_h"))
        # 4. commands: head (open loop, kinematic like the chapter-3 controller), arm and hand position targets
        q_head_cmd = np.clip(q_t + xi_e_n, self.lo_head, self.hi_head)
        q_head_cmd[1] = q_head[1]
        (robot.reset_joints if cfg.head_kinematic else robot.set_targets)("head", q_head_cmd)
        state.q_arm_cmd = np.clip(x_t + xi_a_n, self.lo_arm, self.hi_arm)
        robot.set_targets("arm", state.q_arm_cmd)
        if cfg.torso_dofs and self._torso_t is not None:
            # feedback mode with torso_dofs: the torso lean of the IK refinement, coupled to the joint-space arm
            # state (a scripted coupling, like orient_near_m in chapter 3: the maps and the CDS know no torso),
            # torso = target + w (torso when the target was set - target), w = |xi_a'| / |xi_a| then
            w = float(np.clip(np.linalg.norm(xi_a_n) / max(self._xa_ref, 1e-6), 0.0, 1.0))
            state.q_torso_cmd = self._torso_t + w * (self._torso_from - self._torso_t)
            robot.set_targets("torso", state.q_torso_cmd)
        state.q_hand_cmd = np.clip(h_t + xi_h_n, self.hand_lo, self.hand_hi)
        xi_h_new = state.q_hand_cmd - h_t
        robot.set_targets("hand", state.q_hand_cmd)
        # log (the chapter-3 keys with Cartesian states for the comparison, plus the joint-space ones)
        true_c = scene.object_position(cfg.target)
        palm = robot.palm_pose()[0]
        seg = self.resolve_segment(None, state)
        c0 = state.c0
        xi_e_px = self.gaze.pixels(state.est, q_torso, q_head)[0][0] - c0
        xi_a_m = (palm - seg.palm_position) @ _rz(seg.yaw)
        fix = self._gaze_point(q_head, q_torso)
        xi_a_des, xi_h_des = out["xi_a_des"][0].numpy(), out["xi_h_des"][0].numpy()
        to_grasp = h_t - self.q_grasp  # the logs in the chapter-3 convention (module docstring)
        for key, v in (("t", k * cfg.dt), ("xi_e", xi_e_px), ("xi_a", xi_a_m), ("xi_h", xi_h_new + to_grasp),
                       ("xi_a_des", xi_a_des), ("xi_h_des", xi_h_des + to_grasp), ("xi_h_des_model", xi_h_des),
                       ("target_est", state.est),
                       ("target_true", true_c), ("palm", palm), ("vision_ok", ok),
                       ("gaze_dist_m", float(np.linalg.norm(fix - true_c)) if fix is not None else np.nan),
                       ("q_hand_cmd", state.q_hand_cmd), ("gaze_point", state.est.copy()), ("segment", 0),
                       ("q_head", q_head), ("q_t", q_t.copy()), ("x_c", x_c), ("x_t", x_t.copy()), ("xi_e_q", xi_e),
                       ("xi_a_q", xi_a),
                       ("reach_err_m", float(np.linalg.norm(self.palm_of(self._x_map) - state.est))),
                       ("gaze_target_err_m", self._fixation_error(q_t, state.est, q_torso)),
                       ("q_torso", q_torso),
                       ("grip_aperture_m", thumb_index_aperture(robot)),  # measured fingers (before this step)
                       ("efference", pulse is not None)):
            state.log[key].append(v)
        if state.record_images and k % 5 == 0:
            from vmtorch.sim.scene import external_view

            state.frames.append(external_view(robot.client, 320, 240, target=true_c.tolist(), **self.view))
        # 5. physics (Scene.step returns the objects a perturbation moved)
        moved = scene.step(self.n_sub)
        if "target_moved" in state.log:
            state.log["target_moved"].append(cfg.target in (moved or ()))
        state.k += 1
        reached = bool(self._stage != "pregrasp" and np.linalg.norm(xi_a) <= cfg.arm_tol_rad
                       and np.linalg.norm(xi_h_des) <= cfg.hand_tol_rad)
        # the chapter-3 touch trigger: a touch of the glass by the hand near the grasp pose starts the grasp reflex
        touch = bool(cfg.touch_trigger_m is not None and not reached
                     and np.linalg.norm(xi_a_m) <= cfg.touch_trigger_m and self.hand_touches())
        state.log["touch"].append(touch)
        reached = reached or touch
        return {"reached": reached, "segment": seg, "xi_e": xi_e, "xi_a": xi_a, "xi_h": xi_h_new,
                "xi_a_des": xi_a_des, "xi_h_des": xi_h_des}

    def run_trial(self, dropout_cycles: Sequence[int] = (), record_images: bool = False,
                  segments=None) -> TrialResult:
        """:meth:`CDSController.run_trial` with the Algorithm-2 cycle (no via-point segments)."""
        if segments:
            raise ValueError("the joint-space controller reaches the grasp of the target only (no segments)")
        return super().run_trial(dropout_cycles, record_images)
