# Learn the projection networks f_left, f_right of thesis Eq. 5.1 (5.2.1) from a projection babbling folder:
#   python scripts/babble.py dataset=projection n_samples=1500 seed=0 out_dir=data/babbling/projection
#   python scripts/train.py task=projection data=data/babbling/projection threads=1
# c = [ball (3, m); q_proj (9, rad)] -> px (u, v) per camera; checkpoint <ckpt_dir>/projection.pt (kind "projection").
run:
  _target_: vmtorch.models.attention_training.train_projection
  _partial_: true
name: projection
hidden: [25, 25]          # thesis 5.2.1 best: two hidden layers of 25 tanh units, linear output
activation: tanh
splits: [0.7, 0.15, 0.15] # train / val / test (thesis 5.2.1)
split_seed: 0             # the partition is fixed across init seeds (cfg.seed seeds the initial weights)
batch_size: 100000        # full batch: L-BFGS (a quasi-Newton stand-in for the thesis' Levenberg-Marquardt)
trainer:
  optimizer:              # Adam alternative: {_target_: torch.optim.Adam, _partial_: true, lr: 0.01} + batch_size: 128
    _target_: torch.optim.LBFGS
    _partial_: true
    lr: 1.0
    max_iter: 20          # L-BFGS iterations per epoch (one full-batch step)
    line_search_fn: strong_wolfe
  plateau: null           # e.g. {factor: 0.5, patience: 15}: ReduceLROnPlateau on val_loss (for Adam)
  max_epochs: 300
  patience: 30            # early stopping on val_loss (thesis: LM with early stopping)
  min_delta: 0.0
  progress: false         # Lightning's tqdm bar
timing: {n_points: 50, repeats: 200}
init_from: null          # a projection checkpoint to fine-tune (adaptation to another robot) instead of training anew
n_train_max: null         # use only the first n samples of the train split (adaptation curves)
save_checkpoint: true
plot: true
