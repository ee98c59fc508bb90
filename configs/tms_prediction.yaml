# The model's prediction (thesis 4.4.4; vmtorch.experiments.prediction): a TMS-like pulse on the efference copy of the
# gaze commands (read by the eye-arm coupling) during a reach, and its effect on the arm's kinematics.
#   python scripts/tms_prediction.py
#   python scripts/tms_prediction.py pulse.onset_s=0.4 pulse.amplitude_rad=[0,0,0,0,0.2,0]
seed: 0
ckpt: checkpoints/cds_joint.pt
demos: data/demos            # start states of the reaches
dt: 0.04
substeps: 4
duration_s: 2.5
q_torso_deg: [15.0, 0.0, 0.0]   # the demonstrations' torso (palm positions by forward kinematics)
pulse:
  amplitude_rad: [0.0, 0.0, 0.0, 0.1, 0.1, 0.0]   # offset of the copy: eyes tilt and version by 0.1 rad (5.7 deg)
  onset_s: 0.2
  duration_s: 0.04                                # one control cycle
plot: true
out_dir: null
threads: 1
