# @package _global_
# Adaptation of the projection networks (thesis 5.2.1): fine-tune the simulator-trained checkpoint on a few samples
# from a robot with other cameras (configs/camera/icub_real.yaml) vs training from scratch on the same samples.
#   python scripts/babble.py dataset=projection camera=icub_real dataset.pixels_from=exact n_samples=1000 seed=2 \
#       out_dir=data/babbling/projection_real
#   python scripts/train.py -m +experiment=projection_adaptation data=data/babbling/projection_real threads=1
# The table <sweep dir>/search_results.md gives the test error [px] per (init_from, n_train_max).
defaults:
  - override /task: projection
task:
  save_checkpoint: false
  plot: false
hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/projection_adaptation/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      task.init_from: null,checkpoints/projection.pt
      task.n_train_max: 25,50,100,200,400,700
  callbacks:
    search_table:
      _target_: vmtorch.models.attention_training.SearchTable
      group_by: [task.init_from, task.n_train_max]
      score: test_error_px
