# Projection data (thesis 5.2.1, Fig. 5.3): torso + head joints (9, uniform within limits) and the babbling ball
# (uniform in ball_box_m) -> ball pixels in both images (4) with visibility flags (2).
defaults:
  - /scene@scene: babbling       # the table and the babbling ball (configs/scene/babbling.yaml)
  - _self_
name: projection
pixels_from: render      # render: segment the rendered images (vmtorch.vision.segmentation); exact: pinhole projection
require_visible: both    # both | any (with any, pixels of the camera that did not see the ball are NaN)
ball_box_m: [[-0.45, -0.1], [-0.1, 0.4], [-0.03, 0.45]]   # root frame x, y, z ranges [m] around the reachable space
ball_object: ball        # the scene object babbled with (a sphere)
min_eye_distance_m: 0.1  # redraw balls closer than this to an eye (beyond the vergence range)
ball_hsv_ranges: null    # null: the ball's hue +- 10 (OpenCV units), S >= 120, V >= 40
arm_deg: [-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0]   # fixed right-arm posture during babbling [deg]
segmentation: {method: full, open_kernel_px: 0, close_kernel_px: 0, min_area_px: 4.0}
datamodule:
  _target_: vmtorch.data.datasets.BabblingDataModule
  folder: data/babbling/projection
  inputs: [q_proj, ball]
  targets: [px]
  splits: [0.7, 0.15, 0.15]
  split_seed: 0
  batch_size: 256
