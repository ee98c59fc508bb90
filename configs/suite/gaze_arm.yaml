# Gaze-arm map (thesis 4.3.2, Eq. 4.7): palm position reached with the predicted arm joints vs the fixated target,
# in pybullet (vmtorch.experiments.gaze_eval.evaluate_gaze_arm). Key: reach_error_m_median (goal < 0.015 m).
run:
  _target_: vmtorch.experiments.gaze_eval.evaluate_gaze_arm
  _partial_: true
targets: ???           # a gaze_arm babbling folder NOT used for training (e.g. data/babbling/gaze_arm_share_eval)
n_targets: 300
refine_steps: 0
plot: true
chained:               # both maps chained for extrafoveal targets (gaze map -> q_t -> gaze-arm map); null: off
  gaze_ckpt: checkpoints/imle_gaze.pt
  n_pool: 4000         # start postures drawn from the gaze map's own sampler (fixation postures of its split rule)
  xi_px: [20.0, 100.0] # the target's retinal error at the start posture (worse eye) [px]: outside the fovea
  margin_px: 10.0      # and inside both images by this much
