# Main job (`make demo` = `python scripts/demo.py hydra.run.dir=outputs/demo`): the simulated iCub world end to
# end (vmtorch.experiments.demo.run_demo). Angles in radians except keys ending in _deg.
defaults:
  - robot: icub
  - camera: icub_sim
  - scene: reach
  - vision: logpolar
  - _self_

seed: 0
progress: true

motion:                       # moved through position control (set_targets + step), recorded
  fixate: target              # scene object the eyes fixate (point_eyes: simple geometry)
  torso_deg: [20.0, 0.0, 0.0]              # lean forward (pitch, roll, yaw) to look down at the table
  neck_deg: [-28.0, 0.0, -20.0]            # neck pitch, roll, yaw while fixating (the eyes do the rest)
  start_arm_deg: [-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0]     # home posture, hand above the table (reset)
  arm_target_deg: [-50.0, 70.0, 20.0, 60.0, 0.0, 0.0, 0.0]   # pre-reach posture, hand right of the target
  max_steps: 720              # 3 s at 240 Hz
  tol_rad: 0.005
  n_frames: 4                 # external snapshots in motion.png

external_view:                # third-person camera for motion.png
  eye: [-0.85, 0.6, 0.45]
  target: [-0.2, 0.08, 0.08]
  intrinsics: {fx: 520.0, fy: 520.0, cx: 240.0, cy: 180.0, width: 480, height: 360, near: 0.05, far: 10.0}

stereo_eval:                  # vmtorch.experiments.stereo_eval.run_stereo_eval
  n_placements: 20            # ~1 s each on one core (two renders dominate)
  object_color: ball          # colour spec (vision.colors) of the evaluation sphere
  object_radius_m: 0.02       # the babbling ball (configs/scene/babbling.yaml)
  object_rgba: [0.1, 0.2, 0.95, 1.0]
  workspace_box_m:            # root frame: in front of the robot (x < 0), right-arm side, above the table
    x: [-0.55, -0.12]
    y: [-0.25, 0.4]
    z: [-0.05, 0.35]
  distance_range_m: [0.2, 0.5]   # from the midpoint of the eyes
  max_eccentricity_deg: 20.0  # gaze offset from the object
  neck_pitch_deg: [-30.0, 5.0]
  neck_yaw_deg: [-25.0, 25.0]
  margin_px: 2.0              # the whole sphere must be this far inside both images
  min_visible_fraction: 0.85  # less visible (occluded by the robot) -> reported as occluded, not scored
  min_ray_angle_rad: ${vision.stereo.min_ray_angle_rad}
  hide_scene_objects: true    # move the scene's objects away during the evaluation (put back afterwards)
  compare_full_image: true    # also score the full-image segmentation on the same placements
  timing_repeats: 3           # vision step timed 3x per placement, fastest kept (shared CPUs)

reach:                        # look-reach-grasp with the learned CDS controller (configs/suite/reach.yaml)
  enabled: true
  ckpt: checkpoints/cds.pt    # python scripts/demos.py && python scripts/train.py task=cds
  n_trials: 3                 # closed-loop trials, seeded with seed + i (about 10 s each, 30 s for a timeout)

extras:                       # later chapters: fn(out_dir=<demo dir>/<name>, **the other keys) -> metrics
  imle:                       # IMLE gaze map (issue 6): one-saccade fixations, measured in pybullet (~10 s)
    enabled: true
    fn: vmtorch.experiments.gaze_eval.demo_gaze_saccades
    n_targets: 30
    seed: ${seed}
  chapter4:                   # saccade adaptation (short, 4 cm region), arm-hand lesion, TMS prediction (~15 s);
    enabled: true             # full runs: scripts/saccade_adaptation.py, scripts/lesion.py, scripts/tms_prediction.py
    fn: vmtorch.experiments.chapter4.demo_chapter4
    n_trials: 60
  attention:                  # motor-primed attention overlays during a reach (issue 8; records a 2 s reach, ~20 s)
    enabled: true
    fn: vmtorch.experiments.attention_eval.attention_overlay_demo
    seed: ${seed}
  obstacle:                   # one obstacle trial (issue 5, ~20 s): protocol position 5 (tagged, passed over a
    enabled: true             # via-point, grasped without contact in the measured run); suite=obstacle: 88 %
    fn: vmtorch.experiments.obstacle_eval.demo_obstacle_trial   # contact-free successes over 50 trials (docs/obstacle.md)
    seed: ${seed}
    position: 5

hydra:
  run:
    dir: outputs/demo/${now:%Y-%m-%d_%H-%M-%S}
