# Adaptation of the gaze map to a different robot (issue 6): camera intrinsics of a calibrated real iCub
# (shared/icub-facts.md) and head-encoder offsets; online update() vs retraining from scratch on the same samples
# (vmtorch.experiments.gaze_eval.adapt_gaze).
#   python scripts/evaluate.py suite=gaze_adapt ckpt=checkpoints/imle_gaze.pt
run:
  _target_: vmtorch.experiments.gaze_eval.adapt_gaze
  _partial_: true
camera:
  left: {fx: 219.1, fy: 219.0, cx: 174.7, cy: 102.9}
  right: {fx: 225.9, fy: 227.0, cx: 157.9, cy: 113.5}
joint_offsets_deg: [1.0, 0.0, -1.0, 0.5, 0.5, 0.0]   # head encoders read q_true - offset (neck roll stays 0)
eval_at: [0, 250, 1000, 2500, 5000, 10000, 20000]   # samples of the changed robot
batch_size: 10
adapt_alpha: 0.999         # forgetting factor while adapting (the map's own is 0.9995)
forget: 0.01               # IMLE.forget(factor) once before adapting: old statistics weigh 1% (1.0 = plain update();
                           # previous map: with forget 1.0, adapt_alpha 0.99: 5.5 px after 5k samples, 2.8 px after 20k)
n_test: 300
goal_px: 2.0
plot: true
