# The joint-space CDS of thesis 4.3.3 / Algorithm 2 (vmtorch.models.cds_joint_training.train_cds_joint): head (6),
# arm (7), hand (9) joint errors, FULL-state couplings, learned from the demonstrations of task=cds.
#   python scripts/demos.py                            # -> data/demos/
#   python scripts/train.py task=cds_joint threads=1   # -> checkpoints/cds_joint.pt
run:
  _target_: vmtorch.models.cds_joint_training.train_cds_joint
  _partial_: true
name: cds_joint         # checkpoint <ckpt_dir>/cds_joint.pt (kind "cds", JOINT_STATE_REPRESENTATION)
demos: data/demos       # used when data= is not given
n_val: 3                # last n_val demonstrations held out (val_*)
n_components: {eye: 3, arm: 3, hand: 2, eye_arm: 3, arm_hand: 4}  # hand 3 in the grasp-attractor model
psi_e: full             # Psi_e(xi_e) = xi_e (6D gaze error -> 7D arm error)
psi_a: full             # Psi_a(xi_a) = xi_a (7D arm error -> 9D hand error)
alpha_beta: {alpha_a: 1.0, beta_a: 1.0, alpha_h: 1.0, beta_h: 1.0}
hand_attractor: mga     # hand DS attractor: mga = each demo's hand at its maximum grip aperture (the opening of the
                        # grip; the closing is the grasp reflex), grasp = the power grasp (the model before 2026-12-13)
hand_fit_hold_samples: 3  # mga: the hand SEDS learns the samples up to the MGA + these (the coupling all)
neck_roll_jitter: 3.0e-3  # rad: neck roll is 0 in every demo; a decaying seeded jitter keeps the covariances regular
seds:
  objective: mse
  optimizer: lbfgs
  max_steps: 40
  eps: {eye: 4.0, arm: 4.0, hand: 4.0}   # stability margins [1/s]
  tol: 1.0e-5
  patience: 5
plot: true
progress: false
