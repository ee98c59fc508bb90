# CDS reach-and-grasp (thesis 3.3.2): glass at a random position in the workspace box, closed loop on pybullet
# (vmtorch.experiments.reach_eval.evaluate_reach). Keys: success_rate, n_trials, time_to_grasp_s_median,
# gaze_lead_ms_median, gaze_arm_correlation_median, control_step_ms_median, batched_scene_steps_per_s.
#   python scripts/evaluate.py suite=reach suite.n_trials=50 suite.n_workers=2 seed=0
run:
  _target_: vmtorch.experiments.reach_eval.evaluate_reach
  _partial_: true
ckpt_dir: checkpoints  # <ckpt_dir>/cds.pt unless ckpt= is given
n_trials: 50
n_workers: 1           # trial processes (each its own pybullet client); trial i is seeded with seed + i
scene: reach           # configs/scene/<scene>.yaml
vision: full_image     # configs/vision/<vision>.yaml
workspace:             # glass centres, root frame [m]. The glass stands on the table, so z does not vary; in x the
  center: [-0.285, 0.095, 0.0]   # side grasp reaches 10 cm with the torso leaning 15 deg (see the report)
  size: [0.10, 0.15, 0.0]
start_offset_m: {x: [0.02, 0.06], y: [0.07, 0.11], z: [0.02, 0.05]}   # palm start minus grasp position
gaze_start_offset_m: [0.05, 0.12]
batch_scenes: 10000    # batched kinematic rollout for batched_scene_steps_per_s
plot: true             # states.png, targets.png, trial.gif (first trial)
progress: true
controller:            # vmtorch.control.ControllerConfig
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
  vision_every: 1
  smoothing: 0.3
  jump_m: 0.015
  near_m: 0.06
  cds_substeps: 4
