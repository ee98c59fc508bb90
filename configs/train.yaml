# Learning tasks: python scripts/train.py task=<name> data=<file> [task.<key>=...]
#   python scripts/train.py task=gmm data=points.npy task.n_components=4
#   python scripts/train.py task=gmm data=points.csv task.columns=[x,y] task.select.criterion=bic
defaults:
  - task: gmm
  - _self_

seed: 0                # every random process of the task (EM k-means++ draws, CV folds, ...)
data: ???              # input array file (.npy | .npz | .csv), relative to the launch directory
ckpt_dir: checkpoints  # checkpoint folder, relative to the launch directory
ckpt_name: null        # null: <task.name>.pt
out_dir: null          # null: the Hydra run dir (metrics.json, plots)
threads: null          # torch intra-op threads; null = torch default (1 is much faster on a busy 2-core machine)
