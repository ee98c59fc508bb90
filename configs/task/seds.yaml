# Fit a SEDS stable dynamical system (vmtorch.models.seds) on demonstrations in the target frame.
#   python scripts/train.py task=seds data=demos.npy task.n_components=6        # (N, 2d) [xi, xi_dot]
#   python scripts/train.py task=seds data=null task.lasa_shape=Sshape task.subsample=10
run:
  _target_: vmtorch.models.seds_training.train_seds
  _partial_: true
name: seds             # checkpoint <ckpt_dir>/seds.pt (kind "seds")
n_components: 6
objective: mse         # mse (velocity error) | likelihood (joint negative log-likelihood)
optimizer: lbfgs       # lbfgs | adam
max_steps: 100         # optimiser steps (L-BFGS: <= 20 inner iterations each)
lr: 1.0                # 1.0 for lbfgs (strong-Wolfe line search); ~1e-3 for adam (tests: 3e-3 mse, 1e-3 likelihood)
tol: 1.0e-4            # early stopping: relative improvement counted as progress
patience: 5            # early stopping: steps without progress (on validation data when there is any)
eps: 0.01              # stability margin: A_k + A_k^T <= -2 eps I (1/time unit)
normalise: true        # train on xi / (data extent), rescale the model back
em:
  max_iter: 200
  tol: 1.0e-6
  n_init: 3
lasa_shape: null       # e.g. Sshape: use LASA demonstrations instead of cfg.data
subsample: 1           # every n-th sample (LASA: offset n//2 becomes the validation set)
val_fraction: 0.0      # file data: random held-out fraction for early stopping (seeded by cfg.seed)
target: null           # attractor position in the data frame; null = data already in the target frame
shift_to_target: false # with target: subtract it explicitly (otherwise a target off the origin is an error)
key: null              # array name inside an .npz
columns: null          # column selection (indices or CSV header names)
delimiter: ","
dtype: float64
n_check: 10            # convergence check: rollouts from the n_check training states farthest from the target
check_steps: 5000
check_dt: null         # null: (data extent / mean speed) / 200
check_tol_frac: 0.01
plot: true
progress: true
