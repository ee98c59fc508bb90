# Motor-primed attention (thesis 5.4, Tables 5.1-5.4): per-stage times, speed-ups against full-image processing and
# detection recall / false positives of both detectors x both kinds of attention, over frames of real CDS reach trials.
#   python scripts/evaluate.py suite=attention              (records the frames once into suite.frames, then reuses them)
#   python scripts/attention_timing.py                      (the same, as its own Hydra app: configs/attention_timing.yaml)
# Keys: speedup_{peripersonal,motor}_{histogram,keypoints}, recall_rate_{target,obstacle}_<attention>_<detector>,
# false_positive_rate_<attention>_<detector> (attention in full, peripersonal, motor), stage medians *_ms; SIFT cost
# model: keypoint_cost_ratio_{mask,crop}_<attention>, keypoint_{area,extrema,descriptor}_share (set cost_breakdown: false
# to skip the breakdown).
run:
  _target_: vmtorch.experiments.attention_eval.evaluate_attention
  _partial_: true
cds_ckpt: checkpoints/cds.pt
projection_ckpt: checkpoints/projection.pt
attention_ckpt: checkpoints/attention.pt
frames: data/attention/reach_frames.npz   # cache of the recorded trials (not committed); re-recorded if missing
rerecord: false
max_frames: null         # null: all recorded frames (>= 200 needed for the thesis' 200 passes)
timing_repeats: 3        # each stage is timed this many times per frame; the per-frame minimum, then the median
fix_allocator: true      # fix glibc's mmap threshold (64 MiB) first: large buffers stay on the heap, no page faults per
                         # pass (vmtorch.utils.timing; full-image SIFT took 8 or 24 ms per frame by the allocator's state)
template_frame: 0        # the detectors' object templates are cropped from this frame (left camera, ground-truth box)
min_area_px: 30          # an object counts as visible in an image with at least this many pixels
tol_px: {histogram: 10, keypoints: 3}   # a positive within the object's box grown by this counts as a hit
detectors:
  histogram:             # hue-saturation sliding windows (thesis: 20x20)
    window: 20
    full_stride: 10      # full-image scan: windows every 10 px (half overlap); the metrics also give stride = window
    bins: [30, 32]
    threshold: 0.5       # minimal histogram correlation of a positive window
  keypoints:             # the thesis used SURF (not in free OpenCV builds): SIFT
    method: sift
    ratio: 0.75
    min_matches: 4
    region: crop         # keypoints of the whole crop (the mask's bounding box, where the scale space is built anyway),
                         # not only of the mask (mask: the thesis); beyond the thesis (docs/results/attention.md, run 10)
    margin: 0            # context pixels around the crop (keypoints stay in the box); counted by budget_on: crop
    options: {}
attention:               # vmtorch.vision.attention_tracker.AttentionSettings
  n_windows: 50          # scanning windows per image (thesis: 50)
  mix: null              # Eq. 5.10 pi for the histogram detector's peripersonal landscape; thesis 0.2, here null (pure
                         # Gaussian): with 0.2 the 50 windows spread over an ellipse that covers the whole close view
                         # and target recall fell to 0.87 of full-image (143 frames, 1 repeat)
  sigma: 3.0
  bandwidth: [40.0, 40.0] # kernel half-widths [px]: the glass is ~50-60 px wide in these close views
  kernel: triangular
  pixel_fraction: 0.4    # keypoint time budget = 40 % of the measured full-image time (thesis: 30 % of the pixels,
                         # which took its SURF 54 % of the full-image time; ours: see budget_on and run 10)
  budget_on: crop        # the budget counts the pixels SIFT processes (the crop: the mask's bounding box + margin), not
                         # the mask's (mask: the thesis; then 30 % of the pixels took 38-40 % of the time); beyond the thesis
  budget_fill: true      # a landscape whose support's crop fits with budget to spare (motor plans) gets the spare
                         # budget around that box (the obstacle taller than its one-point plan's kernel); beyond the thesis
  motor_pixel_fraction: 0.2  # the motor plans' keypoint budget (null: pixel_fraction, the thesis' one budget): the
                         # plans' compact landscape keeps recall 0.99 / 0.99 of full-image at 0.2 in run 10's budget
                         # curve (chosen there, on these frames), 0.4 costs it half its speed-up; beyond the thesis
  threshold_subsample: 1
  n_chains: 1
  range_tol_rad: 0.02    # head joints further outside the attention net's training range: full-image fallback
  motor_mix: null        # weight of the peripersonal Gaussian mixed into the motor landscape (null: thesis, path only)
  lost_after: 5
  max_overlap: 0.0       # two histogram windows of a pass share at most this fraction of a window's area (0: no pixel;
                         # inhibition of return within the pass, beyond the thesis: 50 anchors of the peaked Gaussian
                         # otherwise pile up near its centre). null: the thesis' plain Gibbs sampler. Over 10 sampler
                         # seeds, peripersonal obstacle recall 0.751 (null) -> 0.818 (0.5), 0.878 (0.25), 0.962 (0.0)
plans:                   # the motor plans of the motor plans-primed landscape (thesis 5.2.3, 5.3.2): their sum
  hand_point: grasp      # reach plan of the hand's grasp centre (ends at the target estimate); palm: the palm path
  obstacles: [obstacle]  # models whose tracked estimates are one-point motor plans of their own ([]: the reach only)
  obstacle_estimate: controller  # the obstacles' plans at the recorded scene's positions, standing in for the
                         # controller's estimates (like the reach plan, which is the controller's); motor_tracked_*
                         # keys: the histogram tracker's own stereo estimates instead (tracked_variant)
  tracked_variant: true
  max_reproj_px: 8.0     # tracker: an obstacle estimate is kept when its stereo reprojection error is at most this
  reach_check: true      # tracker: ... and when the arm IK reaches it (vmtorch.vision.attention_tracker.ReachCheck)
  bootstrap_windows: 150 # tracker: windows per image of the peripersonal looks while an obstacle has no estimate
  bootstrap_cycles: 3    # tracker: at most this many peripersonal cycles waiting for the obstacles' estimates
  history: 7             # tracker: an obstacle estimate is the median of its last 7 accepted triangulations
curve:                   # recall vs speed-up over the budget (budget_curve.json, fig_budget_curve.png); null: off
  every: 3               # every 3rd frame
  repeats: 3             # timing runs per pass: the fastest is kept (1: noisy under load, runs 7-9)
  n_windows: [25, 50, 100, 150, 200]            # histogram windows per image
  pixel_fraction: [0.1, 0.2, 0.3, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65]    # SIFT budget: fraction of the full-image time
random:                  # the thesis' peripersonal detection protocol (5.4, Fig. 5.6(a-b)): a random posture and the
                         # glass and the obstacle at random positions in the reachable space (no reach, peripersonal
                         # only), next to the reach frames; keys random_*, fig_random.png (null: off)
  frames: data/attention/random_frames.npz   # cache (not committed); recorded when missing
  rerecord: false
  n_frames: 213          # kept frames: the glass or the obstacle visible (>= min_area_px) in at least one image
  seed: 1000             # draw k uses the generator seeded seed + k
  xy_lo: [-0.55, -0.35]  # object positions: uniform on this table region (x, y) [m], kept where the tracker's arm IK
  xy_hi: [-0.15, 0.40]   # test (ReachCheck, torso lean as the reach controller) reaches the object's centre
  min_separation_m: 0.08 # from each other and from the distractors
  max_draws_per_frame: 20
progress: true
plot: true               # tables (attention_tables.md), fig_5_2.png, fig_5_6.png, overlay strip
record:                  # vmtorch.experiments.attention_record.record_reach_frames
  n_trials: 4
  every: 1               # keep every control cycle
  suite: reach           # scenario sampler and controller settings of configs/suite/reach.yaml
  scene: reach
  vision: full_image
  obstacle:              # green flute in the reachable space beside the glass (offset from the glass, x y [m])
    spec: {shape: cylinder, size: [0.015, 0.12], rgba: [0.1, 0.8, 0.1, 1.0], role: obstacle}
    offset_m: [-0.03, -0.06]
  distractors:           # same colours, outside the reachable space (checked with the controller's arm IK)
    red_far:   {shape: cylinder, size: [0.02, 0.10], rgba: [0.9, 0.05, 0.05, 1.0], role: distractor, like: target, mass_kg: 0.0, position: [-0.52, 0.02]}
    green_far: {shape: cylinder, size: [0.015, 0.12], rgba: [0.1, 0.8, 0.1, 1.0], role: distractor, like: obstacle, mass_kg: 0.0, position: [-0.52, 0.16]}
    red_left:  {shape: cylinder, size: [0.02, 0.10], rgba: [0.9, 0.05, 0.05, 1.0], role: distractor, like: target, mass_kg: 0.0, position: [-0.27, -0.12]}
  plan:                  # the mentally simulated palm path: CDS rollout from each cycle's state
    dt: 0.01
    n_steps: 200         # 2 s ahead
    n_points: 50         # points of the path projected (thesis: 50)
  texture: {seed: 0, cells: 24, v_range: [60, 255]}   # value-pattern texture per colour (hue kept): keypoints
  controller: {}         # overrides of the reach suite's controller settings (e.g. timeout_s for a short demo)
