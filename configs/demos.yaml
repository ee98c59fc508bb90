# Human-like demonstrations executed on the simulated iCub (vmtorch.data.demos.generate_demos), 25 Hz.
#   python scripts/demos.py                 # -> data/demos/{demos.npz, demos.csv, manifest.json}
#   python scripts/demos.py n_demos=40 seed=3 out_dir=data/demos40
seed: 0
n_demos: 20
out_dir: data/demos           # relative to the launch directory
robot: icub                   # configs/robot/<robot>.yaml (or a .yaml path): the robot's physics
rate_hz: 25.0
workspace:                    # target (glass centre) box, root frame [m]; the glass stands on the table (z fixed)
  center: [-0.285, 0.095, 0.0]
  size: [0.10, 0.15, 0.0]
q_torso_deg: [15.0, 0.0, 0.0] # torso leaning forward (reach and view of the table)
start_offset_m:               # palm start minus grasp position in the target frame (x back, y lateral, z up)
  x: [0.02, 0.06]
  y: [0.07, 0.11]
  z: [0.02, 0.05]
timing:
  duration_s: [0.9, 1.3]      # transport duration
  lead_s: [0.15, 0.3]         # saccade onset -> arm onset
  saccade_s: [0.10, 0.18]
  mga_tau: [0.6, 0.72]         # normalised time of the maximum grip aperture
  residual_px: [10.0, 16.0]   # retinal error left after the saccade [px], removed during the transport
  lateral_lag: [0.7, 0.85]    # back/vertical components finish at this fraction of the transport
  close_distance_m: [0.015, 0.025]  # the hand closes as the palm comes this close to the grasp position
gaze_start_offset_m: [0.05, 0.12]
yaw_candidates_deg: [0.0, -20.0, 20.0]
hold_s: 0.4
progress: true
