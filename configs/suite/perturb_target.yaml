# CDS reach-and-grasp with a target jump (thesis Fig. 3.5, 3.7): glass at a random position in the workspace box, closed loop on pybullet
# (vmtorch.experiments.reach_eval.evaluate_perturb_target). Keys: success_rate, n_trials, time_to_grasp_s_median,
# hand_reopen_rad_median, gaze_lead_ms_median, gaze_arm_correlation_median, control_step_ms_median, batched_scene_steps_per_s.
#   python scripts/evaluate.py suite=perturb_target suite.n_trials=50 suite.n_workers=2 seed=0
run:
  _target_: vmtorch.experiments.reach_eval.evaluate_perturb_target
  _partial_: true
ckpt_dir: checkpoints  # <ckpt_dir>/cds.pt unless ckpt= is given
n_trials: 50
n_workers: 1           # trial processes (each its own pybullet client); trial i is seeded with seed + i
scene: reach           # configs/scene/<scene>.yaml
robot: icub            # configs/robot/<robot>.yaml (or a .yaml path): forces, speeds, hand friction
vision: full_image     # configs/vision/<vision>.yaml
workspace:             # glass centres, root frame [m]: a 15 x 15 cm square on the table (a jumping glass cannot
  center: [-0.345, 0.115, 0.0]   # take its support column along, so perturb_target keeps the glass on the table)
  size: [0.15, 0.15, 0.0]
support: null
start_offset_m: {x: [0.0, 0.06], y: [0.12, 0.18], z: [0.06, 0.12]}   # palm start minus grasp position (target
                                                                    # frame): the palm starts ~0.16-0.24 m from the glass
start_orientation: free  # relaxed start orientation (position-only IK); grasp: the grasp orientation from the start
gaze_start_offset_m: [0.05, 0.12]
perturbation:
  jump_m: [0.05, 0.10]          # horizontal jump, random direction, kept inside the workspace box
  max_cos_to_hand: 0.5          # ... and at least 60 deg away from the direction of the approaching hand
  trigger_distance_m: [0.09, 0.15]   # palm-glass distance that fires it (thesis 0.09-0.15 m)
  jump_clearance: pre_jump      # at firing, a jump that would bring the glass closer to the robot than it was (onto
                                # the approaching fingers) is replaced by the next of n_alternatives drawn with the
                                # same rules (a distance [m] instead: that clearance; null: off, the jump as drawn)
  n_alternatives: 8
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
  yaw_choice: margin   # the feasible yaw whose grasp posture is farthest from the arm limits (first: the first feasible)
  vision_every: 1
  smoothing: 0.3
  jump_m: 0.015
  near_m: 0.10         # palm this close to the estimate: only jumps update it (hand occlusion)
  jump_near_m: 0.03    # ... jumps of more than this (occlusion shifts the centroids by up to ~2 cm)
  cds_substeps: 4
  torso_dofs: [0]      # the arm IK may lean the torso (pitch) towards near/far targets (rest: q_torso_deg)
  torso_cost: 4.0
  torso_range_deg: null  # e.g. [[0.0, 40.0]]: tighter torso pitch limits
  check_lift: true     # an approach yaw must reach the lifted pose too
  touch_approach_m: 0.015  # grasp reflex: finish the approach until the palm touches the glass (<= 1.5 cm)
  touch_trigger_m: 0.03 # a touch of the glass by the hand (palm or a finger) within |xi_a| <= 3 cm starts the
                        # grasp reflex at once (the closing thumb pushed raised glasses off their column)
  gaze_center_eyes: 0.2 # gaze IK re-centres the eyes in the null space, the neck takes over (far-right glasses:
                        # eyes at their version limit lost the fixation when the torso moved)
  orient_near_m: 0.05  # palm orientation coupled to |xi_a|: start orientation -> grasp orientation at 5 cm
