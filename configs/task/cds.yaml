# Train the five CDS blocks (vmtorch.models.cds_training.train_cds) from demonstrations (scripts/demos.py).
#   python scripts/demos.py                         # -> data/demos/
#   python scripts/train.py task=cds                # -> checkpoints/cds.pt
#   python scripts/train.py task=cds data=my_recordings.csv task.psi_e=full task.select.enabled=true
run:
  _target_: vmtorch.models.cds_training.train_cds
  _partial_: true
name: cds               # checkpoint <ckpt_dir>/cds.pt (kind "cds")
demos: data/demos       # used when data= is not given: a folder with manifest.json, or a .npz/.csv file
n_val: 3                # last n_val demonstrations held out (reported as val_*)
n_components:           # K of each block
  eye: 4
  arm: 4
  hand: 3
  eye_arm: 4
  arm_hand: 5
psi_e: norm             # eye-arm coupling function: norm | horizontal | vertical | full
psi_a: norm             # arm-hand coupling function
alpha_beta: {alpha_a: 1.0, beta_a: 1.0, alpha_h: 1.0, beta_h: 1.0}
seds:                   # vmtorch.models.seds.fit_seds options for the three DS
  objective: mse
  optimizer: lbfgs
  max_steps: 40
  eps: {eye: 4.0, arm: 2.0, hand: 4.0}   # stability margins [1/s]: each DS contracts at least as exp(-eps t)
  tol: 1.0e-5
  patience: 5
finetune:               # optional end-to-end stage: Adam on the rollout error through the differentiable CDS
  enabled: false
  steps: 30
  lr: 0.01
  save: false           # true: the checkpoint holds the fine-tuned model
compare_couplings: true # thesis 3.3.1: the four eye-arm coupling functions, mean absolute difference
select:                 # grid search, k-fold CV on the reproduction RMSE (3.3.1); writes model_selection.md
  enabled: false
  n_folds: 3
  grid: {arm: [3, 4, 6], eye_arm: [3, 4, 6], arm_hand: [3, 5]}
plot: true
progress: false
