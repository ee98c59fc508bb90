# Gaze map (thesis 4.3.2, Eqs. 4.3-4.6): residual retinal error after ONE open-loop saccade to the IMLE solution,
# measured in pybullet (vmtorch.experiments.gaze_eval.evaluate_gaze). Key: fixation_error_px_median (goal < 2 px).
run:
  _target_: vmtorch.experiments.gaze_eval.evaluate_gaze
  _partial_: true
targets: kinematic     # a gaze babbling folder (q_c, target; e.g. data/babbling/gaze_eval) or kinematic (seed = cfg.seed)
n_targets: 300         # >= 200 random visible targets
refine_steps: 0
camera: null           # robot intrinsics {left: {...}, right: {...}}; null = iCub simulator (configs/camera/icub_sim.yaml)
plot: true
