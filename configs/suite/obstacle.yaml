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
robot: icub            # configs/robot/<robot>.yaml (or a .yaml path): forces, speeds, hand friction
left_arm: true         # the robot's URDF with the mirrored left arm (obstacle_controller.second_arm)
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
  # whole-arm clearance (iCub addition, docs/obstacle.md): the via-point and the approach yaw are chosen by the
  # predicted clearance of the whole robot (arm IK along the CDS-predicted segments in a kinematic copy, pybullet
  # closest points), once per (re-)tag; then pre-grasp point above the glass and a descent
  clearance_check: true
  via_distance_scale: [1.4]    # x d_safety_m: 0.099 m from the axis (the open iCub hand reaches 9.5 cm)
  via_dz_m: [0.03, 0.06]       # candidate heights above the base height
  via_base: top                # base height: the enlarged obstacle top (at least the palm start height - 4 cm)
  over_height_m: 0.03          # also a via-point above the axis (top + margin + 3 cm + via_dz_m)
  via_hands: [open]            # hand held in the via segment (the flexed passing hand curls towards the obstacle)
  pregrasp_height_m: 0.10      # pre-grasp point 10 cm above the grasp, then the descent
  pregrasp_tol_m: 0.01
  descent_hand: open
  descent: straight            # an addition outside the thesis' scheme: the arm DS drives the descent from the
                               # pre-grasp point, its palm commands projected onto the vertical line through the
                               # grasp (the CDS transient alone moves the palm 1-1.7 cm towards the approach side,
                               # where the obstacle stands); cds: the plain CDS descent
  freeze_target_above: true
  eye_arm_above: false
  jump_passed_m: 0.06          # a passed obstacle is re-tagged only for a jump above this (occlusion shifts 2-9 cm)
  check_stride: 2
  check_iters: 15
  clearance_yaw: true
  yaw_gain_m: 0.003
  clearance_yaw_candidates_deg: [0, -15, 15, -30, 30, -45, 45, -60, 5, -5, 10, -10, 20, -20, 25]   # each checked
                               # by the controller (grasp, lift, fixation; beyond -45..30 none passes in the obstacle
                               # scenes) and by target_blocked; the 5-deg steps last (session 6: a later candidate
                               # must be yaw_gain_m better, so they change a choice only where they clear more)
  yaw_score: descent           # score = min(grasp posture, predicted descent) clearance
  estimate: axis               # obstacle (x, y): vertical axis fitted to the two blobs (centroids: 3-7 mm bias)
  axis_max_shift_m: 0.015      # an axis fit farther than this from the centroid estimate is not taken (occlusion)
  via_score_descent: false     # via candidates scored without the descent (the same for all; the yaw choice has it)
  retag_in_descent: false      # no via-point once the descent has begun (the occluded obstacle's estimate jumps)
  side_switch_gain_m: 0.01
  stall_s: 1.0
  stall_progress_m: 0.002
  stall_pass_m: 0.04
  min_clearance_m: 0.0          # session 6: a plan predicted inside the obstacle is not executed: every accepted
                               # yaw's grasp / descent predicted in contact -> target_blocked before moving; the
                               # best via-point of the (wider) search in contact -> blocked (never a foreseen contact)
  # session 5 (docs/obstacle.md, "Session 5"):
  follow_prediction: true      # via and pre-grasp segments: the arm IK's rest posture is the checker's predicted
                               # posture (arm + torso) at the nearest predicted palm point, so the executed posture
                               # stays the predicted one (the GMR rest let the arm drift in its null space while
                               # the palm waited at the via-point; the forearm then swung into the obstacle)
  replan_below_m: 0.005        # a best via candidate predicted below 5 mm clearance starts a wider search:
  replan_dz_m: [0.09, 0.12]    # higher via-points, straight up from the palm first, and the other approach yaws
  replan_yaw: true             # the controller accepted at the start (descent scored); the clearest is taken
  occluded_jump_cycles: 10     # a jump of the obstacle estimate seen while the arm overlaps its blob (projected
  occlusion_margin_px: 12.0    # arm links, bounding box + margin) needs 10 consecutive agreeing detections
  # session 6 (docs/obstacle.md, "Session 6"):
  orient_at_via: true          # at the via-point the palm turns to the grasp orientation in place (slerp at
  orient_rate_deg_s: 40.0      # 40 deg/s) before the pre-grasp segment starts, which waits until the arm and torso
  orient_lag_deg: 4.0          # joints are within 4 deg of their commands (or 1.5 s): the instant switch let the
  orient_timeout_s: 1.5        # wrist lag its command by 25 deg and the palm come down 3-4 cm below the predicted path
  reyaw_blocked: true          # an obstacle seen where it blocks the grasp at the trial's yaw (after a jump): the yaw
                               # is chosen again as at the start; target_blocked only if every accepted yaw is
  # session 8 (docs/obstacle.md, "Session 8"):
  gate_model_area: true        # the obstacles' occlusion gate compares blob area / area of the obstacle model
                               # projected at the estimate (a gaze shift shrank the blob by 20 %, the old gate then
                               # rejected 12 unoccluded detections in a row, the jump in between went unseen)
  retreat_m: 0.025             # a jump (also an occluded one not yet taken) that puts the obstacle closer than the
  retreat_cycles: 3            # margin to the robot in its current posture: for 3 cycles the palm withdraws 2 cm
  retreat_step_m: 0.02         # per cycle away from the obstacle axis and 1 cm up (orientation and hand held),
  retreat_up_m: 0.01           # before the re-plan
  retreat_occluded_max: 1      # jumps seen while the arm overlaps the obstacle start one withdrawal until a jump
                               # is taken (the hand's occlusion made phantoms: perturb trial 25, four, a drop)
  blocked_torso_rests_deg:     # every accepted yaw blocked / predicted in contact (target_blocked, or no clear
    - [15.0, -15.0, -20.0]     # via-point: blocked): the yaw chosen again with the arm IK moving the torso's roll
    - [15.0, -15.0, 0.0]       # and yaw too, once per torso rest [pitch, roll, yaw] deg; the clearest is kept
    - [15.0, -15.0, 20.0]      # (perturb trial 15: the forearm in the jumped obstacle at every posture of the
    - [15.0, 0.0, -20.0]       # fixed torso; with rest [15, -15, -20] yaw -60 clears it by 1.4 cm)
    - [15.0, 0.0, 20.0]
    - [15.0, 15.0, -20.0]
    - [15.0, 15.0, 0.0]
    - [15.0, 15.0, 20.0]
  blocked_yaw_candidates_deg: [0, -15, 15, -30, 30, -45, 45, -60, -75]
  # session 9 (docs/obstacle.md, "Session 9"):
  occluded_dv: 0.1             # a blob whose centroid lies > 10 % of the model's projected height off the centroid
                               # of the obstacle model projected at the estimate is partly hidden: occluded (its
                               # jump waits for occluded_jump_cycles); unoccluded 1-3 %. An occlusion growing a few
                               # per cent per cycle passed the gate (perturb trial 26: a 6 cm phantom jump, blocked)
  # session 10 (docs/obstacle.md, "Session 10"):
  second_arm:                  # a trial the right arm ends blocked / target_blocked without contact goes on with the
    ready_palm_m: [-0.26, -0.22, 0.08]   # LEFT arm (vmtorch.sim.mirror: the right arm's models in the mirrored
    withdraw_s: 3.0            # world), from this ready position of its palm; the right arm first withdraws to its
    controller:                # start posture (predicted clear) and the torso turns to the second arm's rest
      q_torso_deg: [15.0, 0.0, -20.0]    # in the mirrored world: the real torso turns 20 deg towards the left arm
    obstacle:                  # the glass lies 4-11 cm right of the midline, across the body for the left arm: only
      clearance_yaw_candidates_deg: [0, 15, -15, 5, -5, 10, -10]   # yaws near 0 reach it (30-45 deg: timeouts)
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
  yaw_candidates_deg: [0.0, -20.0, 20.0, -40.0]   # the start yaw (begin_trial); the clearance choice tries its own list
  vision_every: 1
  smoothing: 0.3
  jump_m: 0.015
  near_m: 0.10
  jump_near_m: 0.03
  cds_substeps: 4
  torso_dofs: [0]
  torso_cost: 4.0
  torso_range_deg: null
  gaze_limit_release: true     # a glass beyond the head's limits (the torso leaned back over an obstacle): the eye
                               # DS converges to the nearest reachable fixation and the arm goes on (perturb trial 17
                               # stalled 7 s with the neck and eyes at their limits, the arm waiting for the eye)
  check_lift: true
  orient_near_m: 0.05
