# Peripersonal attention (thesis 5.2.2, Eq. 5.2-5.3, Fig. 5.5): head joints (6, uniform within limits) -> mean and
# lower Cholesky factor of the projected peripersonal cloud per camera, lambda = [mu_u, mu_v, L11, L21, L22] (px).
# The cloud = palm positions of samples [0, cloud_size) of dataset=peripersonal seed=cloud_seed (torso zero) with
# x <= cloud_x_max_m.
name: attention
torso: zero
cloud_size: 2000
cloud_seed: 0
cloud_x_max_m: 0.0       # peripersonal space = cloud points in front of the body (root frame x <= this; front is -x)
min_depth_m: 0.1         # cloud points used for the summary: at least this far in front of the camera
min_in_front: 0.5        # redraw postures with less than this fraction of the cloud in front of a camera
min_in_image: 0.05       # ... or less than this fraction of it inside an image
datamodule:
  _target_: vmtorch.data.datasets.BabblingDataModule
  folder: data/babbling/attention
  inputs: [q_torso, q_head]
  targets: [lambda_left, lambda_right]
  splits: [0.7, 0.15, 0.15]
  split_seed: 0
  batch_size: 256
