# Joint-space controller (thesis Algorithm 2, vmtorch.experiments.joint_eval.evaluate_perturb_target_joint) with the target jump
# of suite=perturb_target, compared in the same run with the chapter-3 Cartesian controller (cartesian_* keys).
#   python scripts/evaluate.py suite=perturb_target_joint suite.n_trials=20 seed=0
#   python scripts/evaluate.py suite=perturb_target_joint suite.controller.mode=open_loop
run:
  _target_: vmtorch.experiments.joint_eval.evaluate_perturb_target_joint
  _partial_: true
ckpt: checkpoints/cds_joint.pt          # the joint-space CDS (ckpt= overrides)
gaze_map: checkpoints/imle_gaze.pt      # IMLE gaze map (Eqs. 4.5-4.6)
gaze_arm_map: checkpoints/imle_gaze_arm.pt   # IMLE gaze-arm map (Eq. 4.7)
compare_cartesian: true
cartesian_ckpt: checkpoints/cds.pt
n_trials: 20
n_workers: 1           # trial processes (each its own pybullet client); trial i is seeded with seed + i
scene: reach
vision: full_image
workspace:             # as suite=reach
  center: [-0.285, 0.095, 0.0]
  size: [0.10, 0.15, 0.0]
start_offset_m: {x: [0.02, 0.06], y: [0.07, 0.11], z: [0.02, 0.05]}
gaze_start_offset_m: [0.05, 0.12]
perturbation:          # as suite=perturb_target
  jump_m: [0.05, 0.10]
  trigger_distance_m: [0.07, 0.10]
plot: true
progress: true
controller:            # vmtorch.control.joint_controller.JointControllerConfig
  mode: feedback       # open_loop: Algorithm 2 as written | feedback: + visual/proprioceptive feedback (see the module)
  arm_tol_rad: 0.03
  fixation_tol_rad: 0.01
  fixation_vision_every: 5
  refine_m: 0.004
  dt: 0.04
  q_torso_deg: [15.0, 0.0, 0.0]
  hand_tol_rad: 2.0
  close_extra_s: 0.6
  lift_m: 0.08
  lift_s: 1.0
  hold_s: 1.0
  success_lift_m: 0.05
  timeout_s: 8.0
  yaw_candidates_deg: [0.0, -20.0, 20.0]
  vision_every: 1
  smoothing: 0.3
  jump_m: 0.015
  near_m: 0.06
  cds_substeps: 4
cartesian_controller:  # the chapter-3 controller with the settings of suite=perturb_target (vmtorch.control.ControllerConfig)
  dt: 0.04
  q_torso_deg: [15.0, 0.0, 0.0]
  grasp_tol_m: 0.008
  hand_tol_rad: 2.0
  close_extra_s: 0.6
  lift_m: 0.08
  lift_s: 1.0
  hold_s: 1.0
  success_lift_m: 0.05
  timeout_s: 8.0
  yaw_candidates_deg: [0.0, -20.0, 20.0]
  yaw_choice: margin
  vision_every: 1
  smoothing: 0.3
  jump_m: 0.015
  near_m: 0.10
  jump_near_m: 0.03
  cds_substeps: 4
  torso_dofs: [0]
  torso_cost: 4.0
  check_lift: true
  touch_approach_m: 0.015
  touch_trigger_m: 0.03
  gaze_center_eyes: 0.2
  orient_near_m: 0.05
