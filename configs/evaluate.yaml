# Evaluation suites: python scripts/evaluate.py suite=<name> ckpt=<checkpoint> [suite.<key>=...]
#   python scripts/evaluate.py suite=gaze ckpt=checkpoints/imle_gaze.pt suite.targets=data/babbling/gaze_eval
#   python scripts/evaluate.py suite=gaze_arm ckpt=checkpoints/imle_gaze_arm.pt suite.targets=data/babbling/gaze_arm_eval
defaults:
  - suite: gaze
  - _self_

seed: 0          # every random process of the suite (e.g. kinematic targets)
ckpt: ???        # checkpoint to evaluate
out_dir: null    # null: the Hydra run dir (metrics.json, plots)
threads: 1       # torch intra-op threads (1 is much faster on a busy 2-core machine)
