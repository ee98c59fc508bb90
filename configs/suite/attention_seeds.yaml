# Peripersonal attention recall over Gibbs sampler seeds (histogram detector, 50 windows), for several attention
# checkpoints on the frames of suite attention (vmtorch.experiments.attention_seeds; docs/results/attention.md):
#   python scripts/evaluate.py suite=attention_seeds
#   python scripts/evaluate.py suite=attention_seeds '+suite.checkpoints.chest=/tmp/ckpt_chest/attention.pt'
defaults:
  - attention     # frames, detectors, attention settings of configs/suite/attention.yaml
  - _self_
run:
  _target_: vmtorch.experiments.attention_seeds.evaluate_attention_seeds
  _partial_: true
n_seeds: 10       # sampler seeds seed, seed + 1, ...
checkpoints:      # label (snake_case, becomes part of the metric keys) -> attention checkpoint
  shipped: checkpoints/attention.pt
