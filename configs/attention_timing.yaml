# Motor-primed attention timing experiment (thesis Tables 5.1-5.4) as its own app:
#   python scripts/attention_timing.py [suite.max_frames=...] [suite.rerecord=true]
# The same function as `python scripts/evaluate.py suite=attention`; settings in configs/suite/attention.yaml.
defaults:
  - suite: attention
  - _self_

seed: 0          # trial scenarios (recording), Gibbs sampler
out_dir: null    # null: the Hydra run dir (metrics.json, attention_tables.md, figures)
threads: 1
