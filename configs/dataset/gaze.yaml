# Gaze map data (thesis 4.3.2, Eq. 4.3-4.6): biretinal error xi (4, px) <-> head displacement dq = q_c - q_t (6, rad).
# q_c: head joints uniform within limits (neck roll 0); target: a pixel uniform in the image of a random eye and a
# depth uniform in depth_m along its ray, visible to both eyes; q_t: vmtorch.sim.fixation (neck roll 0, eyes take
# eye_share of the gaze rotation), checked in the simulator (check_tol_px).
name: gaze
torso: zero              # zero | uniform (within limits)
neck_roll_zero: true     # q_c has neck roll 0 (the fixations q_t always do)
depth_m: [0.15, 0.6]     # target depth along the drawing eye's ray [m]
margin_px: 2.0           # target must project at least this far inside both images
check_tol_px: 0.5        # max fixation error measured in pybullet at q_t
fixation: {eye_share: 0.3, split_weight: 0.1, tol_px: 0.05, max_iter: 40}
datamodule:              # vmtorch.data.datasets.BabblingDataModule over a finished babbling folder
  _target_: vmtorch.data.datasets.BabblingDataModule
  folder: data/babbling/gaze
  inputs: [xi]
  targets: [dq]
  splits: [0.7, 0.15, 0.15]   # train / val / test (thesis 5.2.1 uses 70/15/15)
  split_seed: 0
  batch_size: 256
