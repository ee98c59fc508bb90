# Obstacle avoidance by forward planning (thesis 3.2.3, 3.3.2; vmtorch.experiments.obstacle_eval.evaluate_obstacle):
# glass at a random position of the workspace box, palm start 12-18 cm to its right, the obstacle (champagne glass)
# on or near the straight palm-glass path. Keys: success_rate (grasped, held, no contact), n_trials, contact_rate,
# min_obstacle_distance_m_median, planning_ms_median, grasp_success_rate, failures_*_n.
#   python scripts/evaluate.py suite=obstacle suite.n_trials=50 suite.n_workers=2 seed=0
run:
  _target_: vmtorch.experiments.obstacle_eval.evaluate_obstacle
  _partial_: true
name: obstacle
ckpt_dir: checkpoints  # <ckpt_dir>/cds.pt (unless ckpt= is given) and <ckpt_dir>/<rest_posture_ckpt>
rest_posture_ckpt: rest_posture.pt   # null: ArmIK.q_rest throughout (obstacle_controller.passing_hand_deg needed)
n_trials: 50
n_workers: 1           # trial processes (each its own pybullet client); trial i is seeded with seed + i
max_resample: 20       # redraw a scene whose palm start the arm IK cannot reach (counted: resampled_scenes_n)
scene: obstacle        # configs/scene/<scene>.yaml
vision: full_image     # configs/vision/<vision>.yaml (the obstacle colour spec is "obstacle")
workspace:             # glass centres, root frame [m], on the table: the 15 x 15 cm box of suite reach (issue 4), whose
  center: [-0.345, 0.115, 0.0]   # controller leans the torso and checks the gaze and the lift for it; z is fixed
  size: [0.15, 0.15, 0.0]        # (no support column in the obstacle scene), so not the issue's 15 cm cube
start_offset_m: {x: [0.0, 0.06], y: [0.12, 0.18], z: [0.06, 0.12]}   # palm start minus grasp position (suite reach)
gaze_start_offset_m: [0.05, 0.12]
obstacle_placement:
  fraction: [0.4, 0.6]     # along the straight path from the glass axis to the palm start
  offset_m: [-0.03, 0.03]  # across it ("on or near the straight path")
bench_calls: 300       # planning benchmark (planning_bench_ms_*): one rollout + tagging per call, random starts
plot: true             # paths.png (predicted vs executed), trial.gif (first trial), trials.json
progress: true
planner:               # vmtorch.control.planning.PlannerConfig
  dt: 0.04
  max_steps: 150
  converge_m: 0.003
  margin_m: 0.025      # thesis 5 cm for a human hand; the iCub hand is about half as large
  d_safety_m: 0.071    # thesis 0.142 +- 0.01 m (human), halved for the iCub (3.3.2)
  coronal_x_m: -0.05   # front of the iCub torso (root frame x)
  likely: true
obstacle_controller:   # vmtorch.control.obstacle_controller.ObstacleConfig
  obstacles: [obstacle]
  pass_tol_m: 0.02
  jump_m: 0.03
  timeout_s: 12.0
  fixation_px: 10.0
  gaze_release_m: 0.05
  free_rotation: true
  hold_passing_hand: true
  via_above_top: true
  on_table: true
  vision: true
controller:            # vmtorch.control.ControllerConfig (as suite reach, a longer timeout for two segments)
  dt: 0.04
  q_torso_deg: [15.0, 0.0, 0.0]
  grasp_tol_m: 0.008
  hand_tol_rad: 2.0
  close_extra_s: 0.6
  lift_m: 0.08
  lift_s: 1.0
  hold_s: 1.0
  success_lift_m: 0.05
  timeout_s: 12.0
  yaw_candidates_deg: [0.0, -20.0, 20.0]
  vision_every: 1
  smoothing: 0.3
  jump_m: 0.015
  near_m: 0.10
  jump_near_m: 0.03
  cds_substeps: 4
  torso_dofs: [0]
  torso_cost: 4.0
  torso_range_deg: null
  check_lift: true
  orient_near_m: 0.05
