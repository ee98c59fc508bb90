# Attended vision in the closed loop (thesis 5.3.2): the CDS controller with its target estimate from the
# AttentionTracker (peripersonal bootstrap, then motor plans) against the unchanged full-image segmentation, in scenes
# where the controller SEES same-colour distractors outside the reachable space.
#   python scripts/evaluate.py suite=attention_loop
# Keys: success_rate_{full,attended}, target_error_m_median_{full,attended}, vision_ms_median_attended,
# motor_rate_attended, outcomes_*.
defaults:
  - attention     # scenes, detectors, attention settings and checkpoints of configs/suite/attention.yaml
  - _self_
run:
  _target_: vmtorch.experiments.attention_loop.evaluate_attention_loop
  _partial_: true
n_trials: 6
first_trial: 0          # scenario seeds seed + first_trial + i (the recorded trials are 0-3)
robust_px: 30           # target pixel = mean of the positives within 30 px of the densest one (AttentionTracker)
refine_px: 45           # colour centroid within 45 px of the densest cluster of positive windows (null: windows' mean)
refine_iters: 5         # session 9: the crop re-centred on the last centroid up to 5 times (a mean shift), and
refine_component: true  # only the connected colour blob nearest the centre: one crop around a cluster centre off
                        # the glass' middle cut it and took in an adjacent distractor's pixels; scenario 3's estimate
                        # was 2.5-5 cm off (up and back) and the hand knocked the glass off (docs/results/attention.md)
bootstrap_looks: 5      # before the first estimate: up to 5 peripersonal looks (new windows each) before "not_visible"
record:
  controller:             # overrides of the reach suite's controller (both controllers; the attended one perceives
    track_blob_px: 40     # its own way): the full-image baseline takes the red blob nearest its last centroid, not
                          # the biggest, so the distractor is not taken while the hand hides the glass (scenario 1
                          # was dropped that way; ControllerConfig.track_blob_px). null: the biggest blob
