# Double-step saccade adaptation of the IMLE gaze map (thesis 4.4.3; vmtorch.experiments.saccade_adaptation).
#   python scripts/saccade_adaptation.py                                    # thesis: 2.5 cm jumps along y and z
#   python scripts/saccade_adaptation.py step.mode=percent step.percent=-30 # Straube et al. 1997, backward
#   python scripts/saccade_adaptation.py step.mode=percent step.percent=30  # forward
seed: 0                 # start fixations and target positions
n_trials: 1000
ckpt: checkpoints/imle_gaze.pt      # the gaze map that adapts (a copy: the file is not changed)
gaze_ds: checkpoints/cds_joint.pt   # joint-space gaze DS that executes the saccades open loop (null: jump to q_t)
ds: {dt: 0.01, tol_rad: 1.0e-4, max_steps: 400}
adapt_alpha: null       # IMLE forgetting factor during the experiment (null: the map's own)
step:
  mode: fixed           # fixed: displacement_m | percent: percent of the saccade vector (p1 - p_start)
  displacement_m: [0.0, 0.025, 0.025]   # root frame (y: to the robot's right, z: up); the thesis' 2.5 cm in y and z
  percent: -30.0        # step.mode=percent: -30 backward, +30 forward
start:                  # start fixations: eye/neck split-rule postures (like the gaze babbling), torso at zero
  pitch_deg: [-30.0, -20.0]
  yaw_deg: [-15.0, 5.0]
  vergence_deg: [10.0, 14.0]
  eye_share: 0.3
targets:                # first target positions, uniform in this box (root frame, m)
  center: [-0.32, 0.05, 0.08]
  size: [0.12, 0.20, 0.12]
margin_px: 5.0          # targets (before and after the jump) at least this far inside both images
corrective_tol_px: 0.5  # corrective saccades until the jumped target is fixated this well (else no update) ...
max_corrective: 2       # ... or this many were made
fixation_refine: true   # the last corrective saccade is completed by the babbling's fixation behaviour (exact labels)
progress: true
plot: true
out_dir: null           # null: the Hydra run dir (metrics.json, trials.csv, adaptation_curve.png, snapshots.png)
threads: 1
