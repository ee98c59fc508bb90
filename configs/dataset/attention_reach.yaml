# Peripersonal attention data for the reach experiments (thesis 5.2.2, Eq. 5.3; configs/suite/attention.yaml):
# the `attention` data set for the CDS reach controller, which leans the torso (pitch; 8.6-28.4 deg measured in the
# recorded reach trials, rest 15 deg): the peripersonal cloud is the hand's reachable space with that lean (each
# cloud point draws its torso pitch in 0-40 deg, the arm joints uniform within limits as in 5.2.2), and every posture
# draws its torso pitch in the same range (the network input is torso + head). Head joints in the range that looks
# at the table (the full limits put the cloud outside the image for most postures); the Gaussian summary over the
# cloud points inside the image.
#   python scripts/babble.py dataset=attention_reach n_samples=3000 seed=0 out_dir=data/babbling/attention_reach
defaults:
  - attention
  - _self_
#            pitch roll yaw   (the reach controller moves the pitch only: configs/suite/reach.yaml torso_dofs [0])
torso_lo_deg: [0.0, 0.0, 0.0]
torso_hi_deg: [40.0, 0.0, 0.0]
cloud_torso_lo_deg: [0.0, 0.0, 0.0]
cloud_torso_hi_deg: [40.0, 0.0, 0.0]
#            neck_pitch neck_roll neck_yaw eyes_tilt eyes_version eyes_vergence
head_lo_deg: [-30.0,    -10.0,    -30.0,   -30.0,    -30.0,       3.0]
head_hi_deg: [  0.0,     10.0,     30.0,     5.0,     30.0,       30.0]
stats: image
min_in_image: 0.05
min_in_front: 0.3
datamodule:
  folder: data/babbling/attention_reach
  inputs: [q_torso, q_head]
