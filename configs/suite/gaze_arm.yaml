# Gaze-arm map (thesis 4.3.2, Eq. 4.7): palm position reached with the predicted arm joints vs the fixated target,
# in pybullet (vmtorch.experiments.gaze_eval.evaluate_gaze_arm). Key: reach_error_m_median (goal < 0.015 m).
run:
  _target_: vmtorch.experiments.gaze_eval.evaluate_gaze_arm
  _partial_: true
targets: ???           # a gaze_arm babbling folder NOT used for training (e.g. data/babbling/gaze_arm_eval)
n_targets: 300
refine_steps: 0
plot: true
