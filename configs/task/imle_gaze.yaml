# Gaze map of thesis 4.3.2 (Eqs. 4.3-4.6) with IMLE: z = [dq (5, rad); q_c (5, rad)] -> xi (4, px), inverse with the
# current posture q_c as context (vmtorch.models.imle_training). Neck roll is 0 in the data and is not learned.
#   python scripts/babble.py dataset=gaze n_samples=20000 seed=0 out_dir=data/babbling/gaze
#   python scripts/train.py task=imle_gaze data=data/babbling/gaze threads=1
#   python scripts/train.py task=imle_gaze data=kinematic threads=1      # samples from the kinematics (fast)
# Checkpoint <ckpt_dir>/imle_gaze.pt (kind "imle_gaze"); learning_curve.png/json in the run dir.
run:
  _target_: vmtorch.models.imle_training.train_imle_gaze
  _partial_: true
name: imle_gaze
imle:                      # vmtorch.models.imle.IMLE hyper-parameters (priors in standardised units)
  alpha: 0.9995            # forgetting factor
  sigma0: 0.3              # prior input width of an expert
  w_sigma: 4.0
  psi0: 3.0e-5             # prior output noise variance (xi std ~65 px: ~0.36 px)
  w_psi: 200.0            # strong prior on small output noise: experts split where a linear fit is poor
  w_lambda: 0.01
  p0: 0.01                 # outlier p-value that creates an expert
  significance: 0.99       # grouping of inverse estimates
  max_solutions: 8
  support_min: 1.0e-3
  max_experts: 5000
context_joints: [0, 2, 3, 4, 5]   # head joints of the posture q_c given to the map as context ([]: xi = f_g(dq) only)
batch_size: 50             # samples per online EM update
epochs: 1
refine_steps: 0            # Gauss-Newton polish of inverse solutions on the forward mixture (off: leaves the manifold)
n_test: 500                # held-out samples (kinematic evaluation)
n_curve_eval: 300          # held-out samples evaluated at each learning-curve point
curve_every: 1000          # learning-curve resolution (samples seen)
kinematic:                 # data=kinematic: vmtorch.models.imle_training.sample_gaze_kinematic (seed = cfg.seed)
  n_samples: 30000
  depth_m: [0.15, 0.6]
  dq_max: [0.6, 0.8, 0.6, 0.7, 0.5]    # |dq| bounds of neck pitch, neck yaw, tilt, version, vergence [rad]
  eye_share: 0.3
  split_jitter: [0.0, 0.0]             # q_t (and q_c) tilt/version deviate up to this from the eye/neck split [rad]
  start: fixation                      # q_c: fixation (an earlier fixation of the same gaze strategy, thesis 4.3.2
                                       # protocol) | random (q_t + dq, any posture)
  version_sign: -1.0                   # split rule version = version_sign * k * yaw: -1 = the eyes share the neck's turn
                                       # (+1, the rule of the maps before: they counter-rotate, azimuths <= 0.45 rad)
camera: null               # null: iCub simulator intrinsics for both eyes (configs/camera/*.yaml layout)
allow_incomplete: false    # true: use the finished shards of a babbling folder that is still being written
progress: true
save_checkpoint: true
