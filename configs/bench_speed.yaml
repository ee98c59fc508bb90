# Speed benchmark: python scripts/bench_speed.py [sections=[gmr]] [device=cuda] [repeats=11]
defaults:
  - _self_

seed: 0            # random mixtures and queries
sections: [gmr]    # named benchmark sections (scripts/bench_speed.py SECTIONS)
device: cpu        # torch side; the gmr package always runs numpy on the CPU
threads: 1         # torch intra-op threads (null: torch default); 1 = same footing as the numpy reference
repeats: 7         # every time is the median over this many repetitions

gmr:
  n_single: 200    # distinct single queries timed one call each, per repetition
  n_batched: 10000 # queries of one batched call
  cases:           # K components, d_in -> d_out (in_idx = the first d_in features)
    - {n_components: 5, d_in: 3, d_out: 3}
    - {n_components: 10, d_in: 7, d_out: 7}
  error_sweep:     # float32 error only, covariances of growing condition number
    n_components: 5
    d_in: 3
    d_out: 3
    condition_numbers: [1.0e+2, 1.0e+4, 1.0e+6]
  cds:             # one CDS step, thesis 3.2.2 Algorithm 1 (norm couplings, Sec. 3.3); K is not given in the thesis
    dt: 0.01
    inner: 50      # steps per timed repetition
    blocks:
      eye_ds: {n_components: 5, d_in: 2, d_out: 2}     # xi_e (retinal error, 2) -> xi_e_dot
      eye_arm: {n_components: 5, d_in: 1, d_out: 3}    # ||xi_e|| -> desired xi_a
      arm_ds: {n_components: 5, d_in: 3, d_out: 3}     # xi_a - xi_a_des -> xi_a_dot
      arm_hand: {n_components: 5, d_in: 1, d_out: 9}   # ||xi_a|| -> desired xi_h
      hand_ds: {n_components: 5, d_in: 9, d_out: 9}    # xi_h - xi_h_des -> xi_h_dot

imle:              # sections=[imle]: needs a gaze_arm babbling folder not used for training (see README)
  ckpt: checkpoints/imle_gaze_arm.pt
  targets: data/babbling/gaze_arm_share_eval   # python scripts/babble.py dataset=gaze_arm n_samples=1000 seed=101 out_dir=data/babbling/gaze_arm_share_eval
  n_single: 200                          # targets of the single-query timing AND of every accuracy figure
  n_batched: 1000
  n_candidates: 16
  n_candidates_sweep: [4, 8, 12, 16, 24, 32]   # IMLE's own accuracy/time curve (numpy API, as_numpy=True)
  refine_steps: 0                        # as configs/suite/gaze_arm.yaml
  gaze_ckpt: checkpoints/imle_gaze.pt    # gaze map latency (one inverse with the posture as context), same run
  pybullet: {max_iter: 100, residual: 1.0e-4}   # its default accuracy (a few mm): key imle_vs_pybullet_ik_100it_speedup
  pybullet_sweep:                        # accuracy/time curve; matched point = cheapest setting with median error <= IMLE's
    max_iter: [1, 2, 3, 5, 7, 10, 15, 20, 25, 30, 35, 40, 50, 70, 100]   # maxNumIterations at residual below
    residual: 1.0e-4
    residual_m: [0.05, 0.02, 0.01, 0.005, 0.002]   # residualThreshold [m] at residual_max_iter iterations
    residual_max_iter: 100
  pk: {max_iterations: 50, num_retries: 4, pos_tolerance: 1.0e-3, lr: 0.5}   # key imle_vs_pk_ik_default_speedup
  pk_sweep: {max_iterations: [1, 2, 5, 10, 50], num_retries: [1, 4]}   # grid, the other settings of pk; matched like pybullet
  plot: true                             # imle_ik_curve.png / .json in out_dir (null: the Hydra run dir)
  out_dir: null
