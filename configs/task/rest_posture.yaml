# Rest posture P(q, x), q = torso pitch/yaw, shoulder roll/pitch, elbow, for obstacle avoidance (thesis 3.2.3): obstacle demonstrations (eight-position protocol,
# vmtorch.data.obstacle_demos) executed on the iCub, GMM by EM, E[q | x] by GMR in the controller.
#   python scripts/train.py task=rest_posture data=generate threads=1      (data=<obstacle_demos.npz> to refit)
run:
  _target_: vmtorch.models.rest_posture.fit_rest_posture_task
  _partial_: true
name: rest_posture
n_components: 4
reg_covar: 1.0e-4      # rad^2 / m^2 on the diagonals (the torso is held fixed in the demos: its variance is 0)
max_iter: 200
n_init: 3
test_every: 4          # every 4th demonstration is held out for the reported GMR error
demos:
  scene: obstacle
  robot: icub          # configs/robot/<robot>.yaml (or a .yaml path)
  targets: [[-0.28, 0.02], [-0.30, 0.05]]
  repeats: 1
  jitter_m: 0.01
  lateral_scale: 0.4
  start_offset_m: [0.03, 0.0, 0.03]
  samples_per_segment: 8
  q_torso_deg: [15.0, 0.0, 0.0]
  hand_noise_deg: 3.0
  candidates:
    shoulder_pitch_deg: [-90.0, -60.0, -30.0]
    shoulder_roll_deg: [20.0, 55.0, 90.0]
    elbow_deg: [20.0, 55.0, 90.0]
  planner:
    margin_m: 0.025
    d_safety_m: 0.071
    coronal_x_m: -0.05
