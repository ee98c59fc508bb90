# Virtual lesion of the arm-hand coupling (thesis 4.4.2, Fig. 4.4; vmtorch.experiments.lesion).
#   python scripts/lesion.py                      # kinematic grip profiles + closed-loop grasps (coupled vs lesioned)
#   python scripts/lesion.py grasp.n_trials=0     # kinematic profiles only (seconds)
seed: 0
ckpt: checkpoints/cds_joint.pt   # the joint-space CDS of Algorithm 2
demos: data/demos                # start states of the rollouts (the demonstrations the CDS learned from)
n_val: 3                         # the last n_val demos were held out in training: also reported as heldout_*
kinematic:
  dt: 0.04                       # control period [s] ...
  substeps: 4                    # ... integrated in substeps (as the controllers do)
  duration_s: 3.0
  transport_frac: 0.05           # end of the transport: |xi_a| below this fraction of its start
  mga_threshold: 0.05            # MGA time = first time the aperture is within 5 % of its maximum opening
                                 # (mga_time_argmax_*: the argmax itself, also reported)
grasp:                           # closed-loop trials on pybullet (vmtorch.experiments.joint_eval.lesion_grasp_trials)
  n_trials: 5                    # per condition (0: kinematic profiles only)
  mode: feedback                 # JointCDSController mode (open_loop | feedback)
plot: true
out_dir: null
threads: 1
