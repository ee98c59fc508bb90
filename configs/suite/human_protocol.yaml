# The eight-position protocol of the human study (thesis 2.2.1-2.2.2, scaled: vmtorch.data.obstacle_demos.
# protocol_positions): per position tagged / fixated / side / minimum distance / palm speed profile next to the
# human results of Figures 2.3 and 2.4 (human_protocol.png, protocol_table.md). n_trials = 8 x repeats.
#   python scripts/evaluate.py suite=human_protocol seed=0
defaults:
  - obstacle
  - _self_
run:
  _target_: vmtorch.experiments.obstacle_eval.evaluate_human_protocol
  _partial_: true
name: human_protocol
n_trials: 8
protocol:
  target: [-0.345, 0.08]     # glass centre (x, y) [m], inside the workspace of suite reach
  lateral_scale: 0.4         # hand -> obstacle -> target 25 + 20 cm (human) x 0.4; offsets from the line x 0.5
  start_offset_m: [0.03, 0.0, 0.08]   # palm start minus the grasp position, besides the lateral distance
