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
  time_base: palm_speed          # the normalised time of mga_time_* (both are always reported, keys *_<base>):
                                 #  palm_speed: movement onset .. offset where the palm's tangential speed (forward
                                 #    kinematics) crosses palm_speed_frac of its peak -- the wrist-speed convention
                                 #    of the human reach-to-grasp studies (Rand et al. 2000, Jeannerod)
                                 #  arm_error: 0 .. |xi_a| (joint-space arm error) below transport_frac of its start
                                 #    (the definition before 2026-12-13)
  palm_speed_frac: 0.05          # onset/offset threshold: this fraction of the peak palm speed ...
  palm_speed_abs_m_s: null       # ... or this fixed speed [m/s] when set (e.g. 0.01)
  q_torso_deg: [15.0, 0.0, 0.0]  # torso of the forward kinematics (the demonstrations')
  transport_frac: 0.05           # arm_error time base: end of the transport at |xi_a| below this fraction of its start
  mga_threshold: 0.05            # MGA time = first time the aperture is within 5 % of its maximum opening
                                 # (mga_time_argmax_*: the argmax itself, the human studies' definition, also reported)
grasp:                           # closed-loop trials on pybullet (vmtorch.experiments.joint_eval.lesion_grasp_trials)
  n_trials: 5                    # per condition (0: kinematic profiles only)
  mode: feedback                 # JointCDSController mode (open_loop | feedback)
plot: true
out_dir: null
threads: 1
