# Learn the peripersonal attention network g_i (thesis 5.2.2, Eq. 5.3) from an attention babbling folder:
#   python scripts/babble.py dataset=attention_reach n_samples=3000 seed=0 out_dir=data/babbling/attention_reach   (shipped; or dataset=attention)
#   python scripts/train.py task=attention data=data/babbling/attention_reach threads=1
# [q_torso, q_head] (9, rad) -> [mu_u, mu_v, L11, L21, L22] per camera; checkpoint <ckpt_dir>/attention.pt (kind "attention",
# format version 2: version-1 head-only files are refused).
run:
  _target_: vmtorch.models.attention_training.train_attention
  _partial_: true
name: attention
hidden: [25, 25]
activation: tanh
min_diag_px: 0.5          # floor on the diagonal of L [px]: Sigma = L L^T stays positive definite
splits: [0.7, 0.15, 0.15]
split_seed: 0
batch_size: 256
trainer:
  optimizer:
    _target_: torch.optim.Adam
    _partial_: true
    lr: 0.01
  plateau: {factor: 0.5, patience: 15}
  max_epochs: 600
  patience: 40
  min_delta: 0.0
  progress: false
save_checkpoint: true
