# Gaze-arm map of thesis 4.3.2 (Eq. 4.7) with IMLE: learned as q_arm (7) -> q_head fixating the palm (5, neck roll 0),
# used through the inverse prediction x_t = f_ga(q_t) (multi-valued: every branch, best first).
#   python scripts/babble.py dataset=gaze_arm n_samples=6000 seed=0 out_dir=data/babbling/gaze_arm
#   python scripts/train.py task=imle_gaze_arm data=data/babbling/gaze_arm threads=1
# Checkpoint <ckpt_dir>/imle_gaze_arm.pt (kind "imle_gaze_arm"); learning_curve.png/json in the run dir.
run:
  _target_: vmtorch.models.imle_training.train_imle_gaze_arm
  _partial_: true
name: imle_gaze_arm
imle:
  alpha: 0.9995
  sigma0: 0.3              # prior input width of an expert (standardised units)
  w_sigma: 4.0
  psi0: 1.0e-4             # prior output noise variance (standardised)
  w_psi: 200.0             # strong prior on small output noise: experts split where a linear fit is poor
  w_lambda: 0.01
  p0: 0.01
  significance: 0.99
  max_solutions: 8
  support_min: 1.0e-3
  max_experts: 5000
batch_size: 20
epochs: 2
refine_steps: 0
n_test: 300
n_curve_eval: 200
curve_every: 500
allow_incomplete: false    # true: use the complete shards of a babbling folder that is still being written
progress: true
save_checkpoint: true
