# Gaze-arm map data (thesis 4.3.2, Eq. 4.7): arm joints (7, uniform within limits) and the head joints (6) fixating
# the palm centre (vmtorch.sim.fixation, checked in the simulator). Unfixatable palms are redrawn and counted.
name: gaze_arm
torso: zero
check_tol_px: 0.5
# version_sign -1: the split rule of the gaze map's saccade targets (configs/task/imle_gaze.yaml; the eyes share the
# neck's turn); the soft split holds it exactly wherever it stays within the joint limits (vmtorch.sim.fixation)
fixation: {eye_share: 0.3, split_weight: 0.1, tol_px: 0.05, max_iter: 40, version_sign: -1.0}
datamodule:
  _target_: vmtorch.data.datasets.BabblingDataModule
  folder: data/babbling/gaze_arm
  inputs: [q_head]
  targets: [q_arm]
  splits: [0.7, 0.15, 0.15]
  split_seed: 0
  batch_size: 256
