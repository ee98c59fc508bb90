# Obstacle moved during the reach (thesis Fig. 3.5 bottom, 3.3.2; vmtorch.experiments.obstacle_eval):
# the suite obstacle, and the obstacle jumps when the palm comes within a trigger distance of it; it must be
# re-tagged (re-planning every cycle). Keys as suite obstacle plus perturbation_fired_rate.
#   python scripts/evaluate.py suite=perturb_obstacle suite.n_trials=50 suite.n_workers=2 seed=0
defaults:
  - obstacle
  - _self_
run:
  _target_: vmtorch.experiments.obstacle_eval.evaluate_perturb_obstacle
  _partial_: true
name: perturb_obstacle
perturbation:
  jump_m: [0.04, 0.08]             # horizontal, random direction
  min_target_distance_m: 0.075     # keeps it clear of the glass (radius 0.02 + 0.015 + margin 0.025 + 1.5 cm)
  n_alternatives: 10               # fall-back jump targets (same distribution, drawn after the scene) for a first
                                   # one that lies inside the arm when the jump fires (Scene refuses it: an `error` row)
  trigger: horizontal_fraction     # the jump fires when the HORIZONTAL distance palm centre - obstacle axis falls
  trigger_fraction: [0.45, 0.75]   # below this fraction of its value at the start (thesis: at 0.09-0.15 m of a
                                   # ~0.2 m start; here the palm starts 0.05-0.11 m from the axis). A hand passing
                                   # over the obstacle reaches it too (the 3D distance to its centre stays larger)
  trigger_distance_m: [0.05, 0.08] # trigger: distance (the previous rule): 3D palm - obstacle centre distance
