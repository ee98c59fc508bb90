# Peripersonal attention data for the reach experiments (thesis 5.2.2, Eq. 5.3; configs/suite/attention.yaml):
# the `attention` data set with the torso leaning 15 deg forward like the CDS reach controller (for the cloud and
# every posture), head joints in the range that looks at the table (the full limits put the cloud outside the image
# for most postures), and the Gaussian summary over the cloud points inside the image.
#   python scripts/babble.py dataset=attention_reach n_samples=3000 seed=0 out_dir=data/babbling/attention_reach
defaults:
  - attention
  - _self_
torso_deg: [15.0, 0.0, 0.0]
#            neck_pitch neck_roll neck_yaw eyes_tilt eyes_version eyes_vergence
head_lo_deg: [-30.0,    -10.0,    -30.0,   -30.0,    -30.0,       3.0]
head_hi_deg: [  0.0,     10.0,     30.0,     5.0,     30.0,       30.0]
stats: image
min_in_image: 0.05
min_in_front: 0.3
datamodule:
  folder: data/babbling/attention_reach
