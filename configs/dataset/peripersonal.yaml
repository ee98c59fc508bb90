# Peripersonal space (thesis 5.2.2, Fig. 5.4): right-arm joints uniform within limits -> palm position (3, m).
name: peripersonal
torso: zero
datamodule:
  _target_: vmtorch.data.datasets.BabblingDataModule
  folder: data/babbling/peripersonal
  inputs: [q_arm]
  targets: [palm]
  splits: [0.7, 0.15, 0.15]
  split_seed: 0
  batch_size: 256
