# @package _global_
# Architecture search of thesis 5.2.1: 10 architectures x 10 initialisation seeds, 70/15/15 split (fixed), early
# stopping; a table of the test pixel error per architecture (mean +- std over seeds) is written to
# <sweep dir>/search_results.md and .csv at the end of the multirun (callback SearchTable).
#   python scripts/train.py -m +experiment=projection_search data=data/babbling/projection threads=1
# Reduced run: sweep values on the command line replace those below, e.g.
#   python scripts/train.py -m +experiment=projection_search data=... seed=0,1 'task.hidden=[10],[25,25]'
defaults:
  - override /task: projection
task:
  save_checkpoint: false
  plot: false
hydra:
  mode: MULTIRUN
  sweep:
    dir: outputs/projection_search/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    params:
      task.hidden: "[5],[10],[25],[50],[5,5],[10,10],[15,15],[25,25],[50,50],[25,25,25]"
      seed: range(0,10)
  callbacks:
    search_table:
      _target_: vmtorch.models.attention_training.SearchTable
      group_by: task.hidden
      score: test_error_px
