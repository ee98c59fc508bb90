# Joint-space controller (thesis Algorithm 2, vmtorch.experiments.joint_eval.evaluate_reach_joint) on the scenarios of
# suite=reach, compared in the same run with the chapter-3 Cartesian controller (cartesian_* keys).
#   python scripts/evaluate.py suite=reach_joint suite.n_trials=20 seed=0 threads=1 suite.n_workers=1
#   python scripts/evaluate.py suite=reach_joint suite.controller.mode=open_loop suite.compare_cartesian=false
# The scenarios (workspace, support column, palm start offsets and orientation, gaze start) and the Cartesian
# controller are NOT repeated here: `chapter3` is configs/suite/reach.yaml itself (Hydra defaults entry), so the two
# suites draw the same scenes for the same seed (tests/test_joint_controller.py). Override them as
# suite.chapter3.workspace.size=... etc.; suite.chapter3.n_trials / n_workers / plot are not used (the keys below are).
defaults:
  - reach@chapter3
  - _self_
run:
  _target_: vmtorch.experiments.joint_eval.evaluate_reach_joint
  _partial_: true
ckpt: checkpoints/cds_joint.pt          # the joint-space CDS (ckpt= overrides)
gaze_map: checkpoints/imle_gaze.pt      # IMLE gaze map (Eqs. 4.5-4.6)
gaze_arm_map: checkpoints/imle_gaze_arm.pt   # IMLE gaze-arm map (Eq. 4.7)
compare_cartesian: true                 # run suite.chapter3's controller (suite=reach's) on the same scenarios
cartesian_ckpt: checkpoints/cds.pt
n_trials: 20
n_workers: 1           # trial processes (each its own pybullet client); trial i is seeded with seed + i
plot: true
progress: true
controller:            # vmtorch.control.joint_controller.JointControllerConfig
  mode: feedback       # open_loop: Algorithm 2 as written | feedback: + visual/proprioceptive feedback (see the module)
  arm_tol_rad: 0.03
  fixation_tol_rad: 0.01
  fixation_vision_every: 5
  refine_m: 0.004
  refine_seed: map_or_current  # the refinement IK from the map's arm target and from the current arm, the nearer
                               # solution taken (map only: its branch put the forearm on the table, docs/chapter4.md)
  jump_approach: pregrasp      # as perturb_target_joint (a jump of the estimate: pre-grasp posture, then the grasp)
  pregrasp_m: 0.08
  pregrasp_up_m: 0.0
  pregrasp_tol_rad: 0.12
  pregrasp_fallback_m: [0.06, 0.04]  # no acceptable pre-grasp posture 8 cm back (a far glass): try these
  pregrasp_accept_m: 0.005          # a non-converged pre-grasp IK result within 5 mm / 0.1 rad is taken
  pregrasp_accept_rad: 0.1          # (before: the direct approach, fingers into the glass: trials 17, 31, 43, 46)
  coupling_deadband_rad: 0.01   # = fixation_tol_rad: at a fixation the eye-arm coupling reads a gaze state of 0
                               # (its GMR is hypersensitive near the attractor: converged arms were pulled away)
  hand_clip: demos             # hand commands inside the demonstrated hand postures (the full-state arm-hand
                               # coupling extrapolates for unlike arm states: fingers into the glass, docs/chapter4.md)
  grasp_up_m: 0.0
  vision_every: 1
  smoothing: 0.3
  jump_m: 0.015
  near_m: 0.06
  cds_substeps: 4
  # the trial, grasp, lift and reachability settings are the chapter-3 controller's (suite.chapter3.controller):
  dt: ${..chapter3.controller.dt}
  q_torso_deg: ${..chapter3.controller.q_torso_deg}
  hand_tol_rad: ${..chapter3.controller.hand_tol_rad}
  close_extra_s: ${..chapter3.controller.close_extra_s}
  lift_m: ${..chapter3.controller.lift_m}
  lift_s: ${..chapter3.controller.lift_s}
  hold_s: ${..chapter3.controller.hold_s}
  success_lift_m: ${..chapter3.controller.success_lift_m}
  timeout_s: ${..chapter3.controller.timeout_s}
  yaw_candidates_deg: ${..chapter3.controller.yaw_candidates_deg}
  yaw_choice: ${..chapter3.controller.yaw_choice}
  check_lift: ${..chapter3.controller.check_lift}
  touch_approach_m: ${..chapter3.controller.touch_approach_m}   # grasp reflex completed by touch
  touch_trigger_m: ${..chapter3.controller.touch_trigger_m}     # a hand touch within |xi_a| <= 3 cm starts the reflex
  gaze_center_eyes: ${..chapter3.controller.gaze_center_eyes}   # (gaze IK of the fixation check in choose_yaw)
  # feedback mode: the IK refinement of the map's arm target may lean the torso pitch like the chapter-3 arm IK,
  # the torso following the joint-space arm state (joint_controller module); open_loop keeps the start torso
  torso_dofs: ${..chapter3.controller.torso_dofs}
  torso_cost: ${..chapter3.controller.torso_cost}
  torso_range_deg: ${..chapter3.controller.torso_range_deg}
