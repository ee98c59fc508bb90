# Where the iCub can grasp + lift + fixate the glass at all (vmtorch.experiments.reach_eval.workspace_feasibility):
#   python scripts/reach_feasibility.py                     # the reach suite's x-y box, 5 heights, lifts 8 and 6 cm
suite: reach          # configs/suite/<suite>.yaml: workspace box, scene, controller (yaw candidates, yaw_choice)
ckpt_dir: checkpoints # <ckpt_dir>/cds.pt unless ckpt= is given (the controller needs a CDS; not used to move)
ckpt: null
n: 4                  # grid points per axis in x and y (corners included)
z_m: [0.0, 0.075, 0.10, 0.125, 0.15]   # glass-centre heights [m] (0: standing on the table)
lift_m: [0.08, 0.06]  # lift of the success test (the suite: 8 cm; success needs 5 cm)
progress: true
out_dir: null
seed: 0
threads: 1
