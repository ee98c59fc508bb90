# Babbling data (thesis 4.3.2, 5.2.1, 5.2.2): python scripts/babble.py dataset=gaze n_samples=200 seed=0 out_dir=DIR
# Sample i is drawn from a random stream seeded by (seed, i) and shard k holds samples [k*shard_size, (k+1)*shard_size),
# so the data do not depend on `workers`; re-running with the same out_dir resumes (only missing shards are made).
defaults:
  - dataset: gaze
  - camera: icub_sim
  - _self_

n_samples: 1000          # exactly this many VALID samples (rejected draws are redrawn and counted in the manifest)
seed: 0
workers: 1               # parallel processes (multiprocessing spawn), one pybullet DIRECT client each
shard_size: 100          # samples per shard file (part of the data set's identity: changing it changes batching)
out_dir: data/babbling/${dataset.name}
overwrite: false         # true: delete an existing babbling folder in out_dir first
max_new_shards: null     # stop after writing this many new shards (babble in chunks; the folder stays resumable)
max_draws_per_sample: 500  # a sample that finds no valid draw in this many attempts is an error (bad config)
progress: true           # tqdm progress bar
plot: true               # quick-look figure babbling_<dataset>.png in the Hydra run dir

hydra:
  run:
    dir: outputs/babble/${dataset.name}/${now:%Y-%m-%d_%H-%M-%S}
