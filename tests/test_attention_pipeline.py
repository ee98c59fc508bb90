"""Attended detection (thesis 5.3-5.4): multi-object detectors that really process only the attended pixels, the
per-stage pipeline with its fallbacks, the peripersonal -> motor plans switch, the hit criterion of the recall
measure, and the attention babbling options (fixed torso, narrower head range, in-image statistics)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vmtorch.experiments.attention_eval import object_hits
from vmtorch.vision.attention_tracker import AttentionPipeline, AttentionSettings, AttentionTracker
from vmtorch.vision.detectors import (
    Detection,
    HistogramDetector,
    KeypointDetector,
    MultiHistogramDetector,
    MultiKeypointDetector,
)

H, W = 120, 160


def _textured(rng, size, hue_rgb):
    """A square patch of one hue with a random block pattern in brightness (keypoints + a clear histogram)."""
    blocks = rng.uniform(0.3, 1.0, (size // 4, size // 4))
    v = np.kron(blocks, np.ones((4, 4)))[..., None]
    return (v * np.asarray(hue_rgb, float)[None, None]).astype(np.uint8)


def _scene(seed=0, red_at=(40, 50), green_at=(100, 30), size=24):
    rng = np.random.default_rng(seed)
    img = np.full((H, W, 3), (140, 128, 115), np.uint8)  # table colour, unsaturated
    red, green = _textured(rng, size, (230, 15, 15)), _textured(rng, size, (25, 200, 25))
    for patch, (u, v) in ((red, red_at), (green, green_at)):
        img[v : v + size, u : u + size] = patch
    return img, red, green


def _detectors(red, green):
    hist = MultiHistogramDetector({n: HistogramDetector.from_template(p, window=12, stride=4, threshold=0.5)
                                   for n, p in (("target", red), ("obstacle", green))})  # fmt: skip
    kp = MultiKeypointDetector({"target": red, "obstacle": green}, min_matches=3)
    return hist, kp


# ------------------------------------------------------------------------------------------------ detectors


def test_multi_histogram_matches_the_single_detector_and_ignores_pixels_outside_the_windows():
    img, red, green = _scene()
    hist, _ = _detectors(red, green)
    anchors = np.array([[50, 60], [10, 10], [110, 40], [52, 62]])
    many = hist.detect(img, anchors)
    single = HistogramDetector(hist.detectors["target"].model, window=12, stride=4, threshold=0.5)
    ref = single.detect(img, anchors)  # independent reference: one object, whole-image HSV conversion
    np.testing.assert_allclose(many["target"].uv, ref.uv, atol=1e-9)
    assert many["target"].found and many["obstacle"].found and many["target"].n_evaluated == 4
    # really sparse: scrambling every pixel outside the 4 windows changes nothing
    scrambled = np.random.default_rng(1).integers(0, 256, img.shape, dtype=np.uint8)
    keep = np.zeros((H, W), bool)
    for u, v in hist.ref.corners(anchors, (H, W)):
        keep[v : v + 12, u : u + 12] = True
    scrambled[keep] = img[keep]
    again = hist.detect(scrambled, anchors)
    for n in ("target", "obstacle"):
        np.testing.assert_array_equal(again[n].positives, many[n].positives)
    full = hist.detect(img)
    assert full["target"].n_evaluated == len(hist.ref.grid((H, W)))
    assert np.linalg.norm(full["target"].uv - (40 + 11.5, 50 + 11.5)) < 6


def test_multi_keypoint_detector_restricted_to_the_mask_bounding_box():
    img, red, green = _scene()
    _, kp = _detectors(red, green)
    full = kp.detect(img)
    assert full["target"].found and full["obstacle"].found
    ref = KeypointDetector(red, min_matches=3).detect(img)  # one model, the original detector
    assert ref.found and np.linalg.norm(ref.uv - full["target"].uv) < 3
    mask = np.zeros((H, W), bool)
    mask[40:85, 30:75] = True  # around the red square only
    att = kp.detect(img, mask)
    assert att["target"].found and not att["obstacle"].found
    pts, _ = kp.features(img, mask)
    assert len(pts) and mask[pts[:, 1].astype(int), pts[:, 0].astype(int)].all()
    other = img.copy()
    other[:, 90:] = np.random.default_rng(2).integers(0, 256, (H, W - 90, 3))  # outside the mask's box
    np.testing.assert_allclose(kp.features(other, mask)[0], pts)
    wide = MultiKeypointDetector({"target": red}, min_matches=3, margin=8)  # context around the box
    pts_w, _ = wide.features(img, mask)
    assert len(pts_w) and mask[pts_w[:, 1].astype(int), pts_w[:, 0].astype(int)].all()
    with pytest.raises(ValueError, match="margin"):
        MultiKeypointDetector({"target": red}, margin=-1)
    with pytest.raises(ValueError, match="no pixel"):
        kp.detect(img, np.zeros((H, W), bool))
    with pytest.raises(ValueError, match="mask shape"):
        kp.detect(img, np.ones((10, 10), bool))


def test_keypoint_region_crop_keeps_the_keypoints_of_the_whole_box():
    """region='crop': every keypoint of the mask's bounding box (the scale space is built there anyway), still none
    outside it; region='mask': only the mask's. crop_box is the box grown by the margin, clipped."""
    img, red, green = _scene()
    mask = np.zeros((H, W), bool)
    mask[40:85, 30:75] = True
    mask[40:55, 30:45] = False  # a hole in the box's corner, on the red square
    hole = np.zeros((H, W), bool)
    hole[40:55, 30:45] = True
    box = np.zeros((H, W), bool)
    box[40:85, 30:75] = True
    by_mask = MultiKeypointDetector({"target": red}, min_matches=3, margin=8)
    by_crop = MultiKeypointDetector({"target": red}, min_matches=3, margin=8, region="crop")
    pm, _ = by_mask.features(img, mask)
    pc, _ = by_crop.features(img, mask)
    at = lambda p, m: m[p[:, 1].astype(int), p[:, 0].astype(int)]  # noqa: E731
    assert at(pm, mask).all() and at(pc, box).all()
    assert at(pc, hole).any() and not at(pm, hole).any()  # the hole's keypoints come back
    assert len(pc) > len(pm)
    assert by_crop.crop_box(mask) == ((32, 93, 22, 83), (40, 85, 30, 75))
    assert MultiKeypointDetector({"target": red}, crop=False).crop_box(mask)[0] == (0, H, 0, W)
    with pytest.raises(ValueError, match="region"):
        MultiKeypointDetector({"target": red}, region="box")
    with pytest.raises(ValueError, match="crop=True"):
        MultiKeypointDetector({"target": red}, crop=False, region="crop")


def test_sift_cost_breakdown_splits_the_full_pass():
    """The shares (flat-image scale space, keypoint extrema, descriptors) add up to the full pass; a textured scene
    has keypoints and descriptors cost something per keypoint."""
    from vmtorch.experiments.attention_eval import sift_cost_breakdown

    img, red, green = _scene()
    _, kp = _detectors(red, green)
    b = sift_cost_breakdown(np.stack([img, img]), kp.detector, repeats=2)
    assert b["keypoint_n_keypoints"] > 5 and b["keypoint_full_ms"] > 0
    assert b["keypoint_area_share"] + b["keypoint_extrema_share"] + b["keypoint_descriptor_share"] == pytest.approx(1.0)
    assert 0 < b["keypoint_area_share"] < 1 and b["keypoint_descriptor_us_per_keypoint"] > 0
    # the objects' share: on a flat table every keypoint lies on the two patches (boxes u0, v0, u1, v1, area)
    both = np.array([[40, 50, 63, 73, 576], [100, 30, 123, 53, 576]], float)
    o = sift_cost_breakdown(np.stack([img, img]), kp.detector, 1, np.stack([both, both]), tol_px=3)
    assert o["keypoint_object_share"] > 0.95
    assert o["keypoint_object_area_fraction"] == pytest.approx(2 * 30**2 / (H * W), rel=0.01)
    assert o["keypoint_object_area_fraction"] < o["keypoint_object_cost_bound"] < 1.0
    red_only = both.copy()
    red_only[1] = -1.0  # the green patch not in view: only the red patch's keypoints count
    r = sift_cost_breakdown(np.stack([img]), kp.detector, 1, red_only[None], tol_px=3)
    assert 0.2 < r["keypoint_object_share"] < 0.8 and r["keypoint_object_cost_bound"] < o["keypoint_object_cost_bound"]
    with pytest.raises(ValueError, match="object_boxes"):
        sift_cost_breakdown(np.stack([img, img]), kp.detector, 1, both[None])


# ------------------------------------------------------------------------------------------------ pipeline


class _Att:
    """Stand-in for the peripersonal network: a fixed Gaussian per camera, training range |q| <= 0.5 rad."""

    def __init__(self, mu=(52.0, 62.0), sd=12.0):
        self.mu, self.sd = torch.tensor(mu), sd

    def __call__(self, q):
        mu = self.mu.expand(1, 2, 2).clone()
        L = (self.sd * torch.eye(2)).expand(1, 2, 2, 2).clone()
        return mu, L

    def out_of_range(self, q, tol=0.0):
        return (q.abs() > 0.5 + tol).any(-1)


class _Proj:
    """Stand-in for the projection networks: u = 1000 x + 52, v = 1000 y + 62 in both cameras."""

    def project(self, path, q, check_range=False):
        uv = torch.stack([1000 * path[:, 0] + 52, 1000 * path[:, 1] + 62], -1)
        return torch.stack([uv, uv], 1)  # (T, 2, 2)


def _pipe(att=None, **kw):
    img, red, green = _scene()
    hist, kp = _detectors(red, green)
    s = AttentionSettings(n_windows=30, mix=0.2, bandwidth=(15.0, 15.0), **kw)
    return AttentionPipeline(att or _Att(), _Proj(), hist, kp, s, seed=0, image_shape=(H, W)), np.stack([img, img])


def test_pipeline_attended_passes_time_every_stage_and_find_the_target():
    pipe, imgs = _pipe()
    q = np.zeros(9)
    path = np.zeros((10, 3)) + np.linspace(0, 0.01, 10)[:, None] * np.array([1.0, 0.5, 0.0])
    for kind in ("peripersonal", "motor"):
        for det in ("histogram", "keypoints"):
            r = pipe.run(imgs, q, kind, det, path)
            assert r.fallback == [False, False]
            assert all(r.times_s[s] > 0 for s in ("infer", "landscape", "select", "process"))
            assert all(d["target"].found for d in r.detections)
            if det == "histogram":  # anchors inside the landscape's support
                for j in range(2):
                    a = r.anchors[j]
                    assert len(a) == 30 and (r.landscapes[j][a[:, 1], a[:, 0]] > 0).all()
            else:
                support = int((r.landscapes[0] > 0).sum())  # a budget beyond the support selects all of it
                assert min(pipe.n_pixels, support) <= r.masks[0].sum() < H * W
    full = pipe.run(imgs, q, "full", "histogram")
    assert full.times_s["infer"] == 0 and full.times_s["process"] > 0 and full.landscapes is None


def test_pipeline_crop_budget_counts_the_processed_crop():
    """budget_on='crop': the crop the detector processes (box + margin) fits the pixel budget, and StereoPass.crop_px
    reports it; the default counts the mask, whose box is larger than the budget."""
    img, red, green = _scene()
    hist, _ = _detectors(red, green)
    kp = MultiKeypointDetector({"target": red, "obstacle": green}, min_matches=3, margin=4, region="crop")
    for on in ("mask", "crop"):
        s = AttentionSettings(pixel_fraction=0.3, budget_on=on)
        pipe = AttentionPipeline(_Att(sd=30.0), _Proj(), hist, kp, s, seed=0, image_shape=(H, W))
        r = pipe.run(np.stack([img, img]), np.zeros(9), "peripersonal", "keypoints")
        assert all(c is not None for c in r.crop_px)
        if on == "crop":
            assert max(r.crop_px) <= pipe.n_pixels < H * W
        else:
            assert r.masks[0].sum() >= pipe.n_pixels and r.crop_px[0] > pipe.n_pixels
    full = pipe.run(np.stack([img, img]), np.zeros(9), "full", "keypoints")
    assert full.crop_px == [H * W, H * W]
    # motor plans with budget to spare: budget_fill spends it around the plan's support, still within the budget
    path = np.array([[0.0, 0.0, 0.0], [0.005, 0.002, 0.0]])
    s = AttentionSettings(pixel_fraction=0.5, budget_on="crop", bandwidth=(10.0, 10.0))
    plain = AttentionPipeline(_Att(), _Proj(), hist, kp, s, seed=0, image_shape=(H, W))
    filled = AttentionPipeline(_Att(), _Proj(), hist, kp, AttentionSettings(**{**s.__dict__, "budget_fill": True}),
                               seed=0, image_shape=(H, W))  # fmt: skip
    rp = plain.run(np.stack([img, img]), np.zeros(9), "motor", "keypoints", path)
    rf = filled.run(np.stack([img, img]), np.zeros(9), "motor", "keypoints", path)
    assert (rf.masks[0] >= rp.masks[0]).all() and rf.masks[0].sum() > rp.masks[0].sum()
    assert rp.crop_px[0] < rf.crop_px[0] <= filled.n_pixels
    # motor_pixel_fraction: the motor plans' own (smaller) budget; the peripersonal one is unchanged
    s2 = AttentionSettings(**{**s.__dict__, "budget_fill": True, "motor_pixel_fraction": 0.1})
    own = AttentionPipeline(_Att(), _Proj(), hist, kp, s2, seed=0, image_shape=(H, W))
    ro = own.run(np.stack([img, img]), np.zeros(9), "motor", "keypoints", path)
    assert own.n_pixels == pytest.approx(filled.n_pixels, rel=0.01)  # (each pipeline measures its own cost)
    assert own.n_pixels_motor == pytest.approx(0.2 * own.n_pixels, rel=0.01)  # 0.1 vs pixel_fraction 0.5
    assert max(ro.crop_px) <= own.n_pixels_motor < rf.crop_px[0]
    with pytest.raises(ValueError, match="motor_pixel_fraction"):
        AttentionSettings(motor_pixel_fraction=0.0)
    with pytest.raises(ValueError, match="budget_on"):
        AttentionSettings(budget_on="box")
    with pytest.raises(ValueError, match="budget_fill"):
        AttentionSettings(budget_fill=True)


def test_motor_mix_adds_the_peripersonal_gaussian_off_the_path():
    path = np.array([[0.07, 0.04, 0.0], [0.08, 0.045, 0.0]])  # projects to (122..132, 102..107), far from red
    pure, imgs = _pipe()
    r = pure.run(imgs, np.zeros(9), "motor", "keypoints", path)
    assert r.landscapes[0][62, 52] == 0  # the red square's centre is off the plan's support
    mixed, _ = _pipe(motor_mix=0.5)
    r2 = mixed.run(imgs, np.zeros(9), "motor", "keypoints", path)
    lam = r2.landscapes[0]
    assert lam[62, 52] > 0 and abs(lam.sum() - 1.0) < 1e-4  # both parts of unit mass
    assert r2.detections[0]["target"].found
    with pytest.raises(ValueError, match="motor_mix"):
        AttentionSettings(motor_mix=1.5)


def test_pipeline_fallbacks_and_bad_input():
    pipe, imgs = _pipe()
    q_out = np.r_[np.zeros(3), 0.9, np.zeros(5)]  # neck pitch outside the stand-in's range
    r = pipe.run(imgs, q_out, "peripersonal", "histogram")
    assert r.out_of_range and r.fallback == [True, True] and r.detections[0]["target"].found
    flag, _ = _pipe(out_of_range="flag")
    r = flag.run(imgs, q_out, "peripersonal", "histogram")
    assert r.out_of_range and r.fallback == [False, False]
    far, _ = _pipe(att=_Att(mu=(-500.0, -500.0)))  # the ellipse misses the image: zero landscape
    r = far.run(imgs, np.zeros(9), "peripersonal", "keypoints")
    assert r.fallback == [True, True] and not r.landscapes.any()
    r = pipe.run(imgs, np.zeros(9), "motor", "histogram", path=None)  # no plan yet
    assert r.fallback == [True, True]
    with pytest.raises(ValueError, match="stereo pair"):
        pipe.run(imgs[0], np.zeros(9), "full", "histogram")
    with pytest.raises(ValueError, match="does not match"):
        pipe.run(np.zeros((2, 240, 320, 3), np.uint8), np.zeros(9), "full", "histogram")
    with pytest.raises(ValueError, match="uint8"):
        pipe.run(imgs.astype(np.float32), np.zeros(9), "full", "histogram")
    with pytest.raises(ValueError, match="q_proj"):
        pipe.run(imgs, np.zeros(6), "full", "histogram")
    with pytest.raises(ValueError, match="kind"):
        pipe.run(imgs, np.zeros(9), "everything", "histogram")
    with pytest.raises(ValueError, match="out_of_range"):
        AttentionSettings(out_of_range="ignore")


class _TorsoAtt(_Att):
    """Stand-in whose Gaussian moves with the torso pitch (u = 52 + 100 q[0]); it records the inputs it got."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def __call__(self, q):
        self.seen.append(q.clone())
        mu, L = super().__call__(q)
        mu[..., 0] += 100.0 * q[0, 0]
        return mu, L


def test_peripersonal_pass_gives_the_network_the_torso_and_the_flag_checks_it():
    att = _TorsoAtt()
    pipe, imgs = _pipe(att=att)
    q = np.r_[0.3, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.1]
    r = pipe.run(imgs, q, "peripersonal", "keypoints")
    assert att.seen[-1].shape == (1, 9) and torch.allclose(att.seen[-1][0].double(), torch.tensor(q))
    lam = r.landscapes[0]
    u_peak = int(np.argmax(lam.max(0)))
    assert abs(u_peak - 82) <= 1  # the torso pitch moved the landscape by 100 * 0.3 px
    r = pipe.run(imgs, np.r_[0.9, np.zeros(8)], "peripersonal", "keypoints")  # torso outside the range
    assert r.out_of_range and r.fallback == [True, True]


def test_tracker_bootstraps_with_peripersonal_switches_to_motor_and_falls_back_when_lost():
    pipe, imgs = _pipe(lost_after=2)
    tr = AttentionTracker(pipe, "histogram")
    path = np.zeros((5, 3))
    r = tr.step(imgs, np.zeros(9), path)
    assert r.kind == "peripersonal" and tr.mode == "motor"
    uv = tr.target_uv(r)
    assert all(u is not None and np.linalg.norm(u - (51.5, 61.5)) < 8 for u in uv)
    assert tr.step(imgs, np.zeros(9), path).kind == "motor"
    blank = np.full_like(imgs, 128)
    tr.step(blank, np.zeros(9), path)
    assert tr.mode == "motor"  # one miss is tolerated
    tr.step(blank, np.zeros(9), path)
    assert tr.mode == "peripersonal" and tr.history == ["peripersonal", "motor", "motor", "motor"]
    assert tr.target_uv(tr.step(blank, np.zeros(9), None)) == [None, None]


def test_clusters_and_the_robust_target_estimate_ignore_a_same_colour_object_elsewhere():
    from vmtorch.vision.attention_tracker import StereoPass, clusters

    rng = np.random.default_rng(0)
    big = rng.normal((60, 50), 4, (12, 2))
    small = rng.normal((140, 20), 4, (5, 2))
    cl = clusters(np.r_[small, big], 15, 3)
    assert [n for _, n in cl] == [12, 5] and np.linalg.norm(cl[0][0] - big.mean(0)) < 1e-9
    pts = np.r_[small, big]
    det = Detection(True, pts.mean(0), 1.0, pts, 17)
    res = StereoPass("motor", "histogram", [{"target": det}, {"target": det}], {})
    pipe, _ = _pipe()
    robust, plain = AttentionTracker(pipe, robust_px=15), AttentionTracker(pipe)
    assert np.linalg.norm(robust.target_uv(res)[0] - big.mean(0)) < 1e-9  # the distractor cluster is ignored
    assert np.linalg.norm(plain.target_uv(res)[0] - big.mean(0)) > 20  # the weighted mean is pulled towards it
    assert [len(c) for c in robust.target_candidates(res)] == [2, 2]
    with pytest.raises(ValueError, match="robust_px"):
        AttentionTracker(pipe, robust_px=0)


def test_object_hits_needs_a_detection_with_a_positive_inside_the_grown_box():
    box = np.array([10.0, 20.0, 30.0, 40.0, 300.0])
    det = lambda pts, found=True: Detection(found, np.zeros(2), 1.0, np.array(pts, float).reshape(-1, 2), 5)  # noqa: E731
    assert object_hits(det([[20, 30]]), box, 0)
    assert not object_hits(det([[20, 30]], found=False), box, 0)
    assert not object_hits(det([[35, 30]]), box, 3) and object_hits(det([[35, 30]]), box, 5)
    assert not object_hits(det([]), box, 10)


def test_object_hits_min_points_needs_the_evidence_on_the_object():
    """Keypoints: 3 matches on the object and 5 on a same-textured distractor elsewhere are no detection of the
    object with min_matches = 4 (the full image used to count it)."""
    box = np.array([10.0, 20.0, 30.0, 40.0, 300.0])
    pts = np.r_[[[15, 25], [20, 30], [25, 35]], np.full((5, 2), 200.0)]
    det = Detection(True, np.zeros(2), 8.0, pts, 40)
    assert object_hits(det, box, 3) and not object_hits(det, box, 3, min_points=4)
    assert object_hits(Detection(True, np.zeros(2), 8.0, np.r_[pts, [[12, 22]]], 40), box, 3, min_points=4)
    with pytest.raises(ValueError, match="min_points"):
        object_hits(det, box, 3, min_points=0)


# ------------------------------------------------------------------------------------------------ motor plans


def test_plans_landscape_is_the_sum_of_the_plans_kernel_landscapes():
    from vmtorch.models.attention import kernel_landscape
    from vmtorch.vision.attention_tracker import plans_landscape

    rng = np.random.default_rng(0)
    plans = [rng.uniform(-30, 350, (40, 2)), rng.uniform(0, 240, (1, 2)), np.array([[500.0, 500.0]])]  # one off-image
    ref = sum(kernel_landscape(torch.tensor(p, dtype=torch.float64), (240, 320), (25.0, 35.0)).numpy() for p in plans)
    w = np.concatenate([np.full(len(p), 1.0 / len(p)) for p in plans])
    got = plans_landscape(np.concatenate(plans), w, (240, 320), (25.0, 35.0))
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-9)
    inside = [rng.uniform(60, 180, (30, 2)), np.array([[100.0, 120.0]])]
    w_in = np.concatenate([np.full(len(p), 1.0 / len(p)) for p in inside])
    assert abs(plans_landscape(np.concatenate(inside), w_in, (240, 320), (25.0, 35.0)).sum() - 2.0) < 1e-3  # unit mass
    assert not plans_landscape(np.array([[900.0, 900.0]]), np.ones(1), (240, 320), (25.0, 25.0)).any()


def test_motor_landscape_sums_the_reach_plan_and_an_obstacle_plan():
    pipe, imgs = _pipe()
    path = np.array([[0.0, 0.0, 0.0], [0.001, 0.001, 0.0]])  # on the red square (52..76, 62..86)
    r = pipe.run(imgs, np.zeros(9), "motor", "histogram", path)
    assert r.detections[0]["target"].found and not r.detections[0]["obstacle"].found
    green = np.array([[0.06, -0.02, 0.0]])  # the green square's centre (112, 42) through the stand-in projection
    r2 = pipe.run(imgs, np.zeros(9), "motor", "histogram", [path, green])
    assert r2.detections[0]["target"].found and r2.detections[0]["obstacle"].found
    assert len(r2.plans_uv) == 2 and np.allclose(r2.plans_uv[1][0, 0], (112, 42))
    np.testing.assert_allclose(r2.path_uv, r.path_uv)  # path_uv: the first (reach) plan
    with pytest.raises(ValueError, match="motor plan 1"):
        pipe.run(imgs, np.zeros(9), "motor", "histogram", [path, np.zeros((3, 2))])


def test_hand_plan_of_the_grasp_centre_ends_at_the_target():
    from vmtorch.data.demos import grasp_frame
    from vmtorch.vision.attention_tracker import hand_plan

    c, yaw = np.array([-0.3, 0.05, 0.02]), 0.4
    g, _ = grasp_frame(c, yaw)  # the palm at the grasp
    palm = np.linspace(g + np.array([0.1, 0.1, 0.05]), g, 20)
    hp = hand_plan(palm, yaw)
    np.testing.assert_allclose(hp[-1], c, atol=1e-12)
    assert np.allclose(np.diff(hp, axis=0), np.diff(palm, axis=0))  # a rigid shift of the palm path
    np.testing.assert_allclose(hand_plan(palm, yaw, point=np.zeros(3)), palm)
    with pytest.raises(ValueError, match="palm_path"):
        hand_plan(np.zeros((5, 2)), 0.0)


def test_triangulate_learned_inverts_the_projection_networks_and_flags_mismatched_pixels():
    from vmtorch.models.projection import load_projection
    from vmtorch.vision.attention_tracker import triangulate_learned

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    proj = load_projection(root / "checkpoints" / "projection.pt")
    q = np.radians([15.0, 0, 0, -25.0, 0, 5.0, -20.0, 10.0, 15.0])
    X = np.array([[-0.3, 0.05, 0.02], [-0.35, 0.15, 0.05]])
    with torch.no_grad():
        uv = proj.project(torch.tensor(X, dtype=torch.float32), torch.tensor(q, dtype=torch.float32)).numpy()
    for k in range(2):
        x, err = triangulate_learned(proj, uv[k], q)
        assert np.linalg.norm(x - X[k]) < 2e-3 and err < 0.5
    xs, errs = triangulate_learned(proj, uv, q)  # both pairs at once
    assert xs.shape == (2, 3) and np.allclose(xs, X, atol=2e-3)
    bad = np.stack([uv[0, 0], uv[1, 1]])  # left pixel of one point, right pixel of the other
    bad[1, 1] += 30  # and off the epipolar line
    assert triangulate_learned(proj, bad, q)[1] > 5
    with pytest.raises(ValueError, match="uv"):
        triangulate_learned(proj, np.zeros(3), q)


class _StereoProj:
    """Stand-in stereo projection with depth: u = 1000 x + 52 -+ 200 z (left, right), v = 1000 y + 62."""

    nets = {"left": type("N", (), {"c_mean": torch.zeros(12)})()}

    def project(self, path, q, check_range=False):
        u, v = 1000 * path[:, 0] + 52, 1000 * path[:, 1] + 62
        return torch.stack([torch.stack([u - 200 * path[:, 2], v], -1), torch.stack([u + 200 * path[:, 2], v], -1)], 1)


def test_tracker_estimates_the_obstacle_and_makes_it_a_motor_plan():
    img, red, green = _scene()
    hist, kp = _detectors(red, green)
    s = AttentionSettings(n_windows=80, mix=None, bandwidth=(15.0, 15.0))
    pipe = AttentionPipeline(_Att(mu=(82.0, 52.0), sd=20.0), _StereoProj(), hist, kp, s, seed=0, image_shape=(H, W))
    imgs = np.stack([img, img])  # the same image: every point at z = 0
    tr = AttentionTracker(pipe, "histogram", obstacles=("obstacle",), robust_px=15)
    path = np.array([[0.0, 0.0, 0.0], [0.001, 0.001, 0.0]])  # the reach plan: on the red square
    r = tr.step(imgs, np.zeros(9), path)
    assert r.kind == "peripersonal" and tr.mode == "motor"
    est = tr.estimates["obstacle"]
    assert (np.abs(est[:2] - (0.0595, -0.0195)) < 0.012).all() and abs(est[2]) < 0.01  # on the green square
    plans = tr.plans(path)
    assert len(plans) == 2 and np.allclose(plans[1], est[None])
    r = tr.step(imgs, np.zeros(9), path)
    assert r.kind == "motor" and r.detections[0]["obstacle"].found and len(tr.last_plans) == 2
    none = AttentionTracker(pipe, "histogram", obstacles=("obstacle",), robust_px=15, reachable=lambda x: False,
                            bootstrap_windows=120, bootstrap_cycles=2)  # fmt: skip
    r = none.step(imgs, np.zeros(9), path)
    assert len(r.anchors[0]) == 120 and none.mode == "peripersonal"  # waits for the obstacle (bootstrap look)
    assert none.estimates == {} and len(none.plans(path)) == 1  # out of reach: no motor plan
    r = none.step(imgs, np.zeros(9), path)
    assert len(r.anchors[0]) == 120 and none.mode == "motor"  # gave up waiting after bootstrap_cycles
    hist7 = AttentionTracker(pipe, "histogram", obstacles=("obstacle",), robust_px=15, history=7)
    for _ in range(3):
        hist7.step(imgs, np.zeros(9), None)  # peripersonal looks: the estimate is the median of the accepted ones
    acc = np.stack(hist7._accepted["obstacle"])
    assert len(acc) == 3 and np.allclose(hist7.estimates["obstacle"], np.median(acc, 0))
    with pytest.raises(ValueError, match="obstacle"):
        AttentionTracker(pipe, "histogram", obstacles=("target",))


# ------------------------------------------------------------------------------------------------ babbling options


def test_attention_babbling_fixed_torso_head_range_and_in_image_statistics():
    from vmtorch.data.babbling import BabblingError, Rejected, make_generator

    cfg = {"name": "attention", "cloud_size": 300, "torso_deg": [15.0, 0.0, 0.0], "stats": "image",
           "head_lo_deg": [-30, -5, -20, -30, -20, 5], "head_hi_deg": [0, 5, 20, 0, 20, 25]}  # fmt: skip
    gen = make_generator("attention", cfg)
    try:
        rng = np.random.default_rng(0)
        got = []
        while len(got) < 8:
            try:
                got.append(gen.propose(rng))
            except Rejected:
                pass
        for smp in got:
            np.testing.assert_allclose(smp["q_torso"], np.radians([15.0, 0, 0]))
            qd = np.degrees(smp["q_head"])
            assert (qd >= np.array(cfg["head_lo_deg"]) - 1e-9).all() and (qd <= np.array(cfg["head_hi_deg"]) + 1e-9).all()
            for side in ("left", "right"):
                mu = smp[f"lambda_{side}"][:2]
                assert 0 <= mu[0] < 320 and 0 <= mu[1] < 240  # the in-image statistics keep mu in the image
    finally:
        gen.close()
    with pytest.raises(BabblingError, match="stats"):
        make_generator("attention", {"cloud_size": 10, "stats": "everything"})
    with pytest.raises(BabblingError, match="empty head range"):
        make_generator("attention", {"cloud_size": 10, "head_lo_deg": [10] * 6, "head_hi_deg": [0] * 6})


# ------------------------------------------------------------------------------------------------ the suite


@pytest.mark.slow
def test_attention_suite_records_a_short_reach_and_reports_every_key(tmp_path):
    """End to end on a 0.4 s reach: the recorded path starts at the measured palm (the rollout starts from the
    cycle's state), the target is visible, and the suite writes finite metrics, the tables and the figures."""
    from hydra import compose, initialize_config_dir

    from vmtorch.experiments.attention_eval import evaluate_attention
    from vmtorch.experiments.attention_record import load_frames

    configs = str((__import__("pathlib").Path(__file__).resolve().parents[1] / "configs"))
    frames = tmp_path / "frames.npz"
    with initialize_config_dir(configs, version_base="1.3"):
        cfg = compose("evaluate", overrides=["suite=attention", f"suite.frames={frames}", f"out_dir={tmp_path}",
                                             "suite.timing_repeats=1", "suite.progress=false",
                                             "suite.record.n_trials=1", "suite.record.every=2",
                                             "+suite.record.controller.timeout_s=0.4",
                                             f"suite.random.frames={tmp_path / 'random.npz'}",
                                             "suite.random.n_frames=3"])  # fmt: skip
    m, obj = evaluate_attention(cfg)
    d = load_frames(frames)
    assert len(d["rgb"]) == m["n_frames"] >= 4
    np.testing.assert_allclose(d["path"][:, 0], d["palm"], atol=1e-6)
    assert (d["boxes"][:, :, 0, 4] > 100).all()  # the target is in view of both eyes
    from vmtorch.experiments.attention_eval import reach_plans

    s = {"plans": {"hand_point": "grasp"}}  # the grasp centre's plan ends at the controller's target estimate
    ends = np.stack([p[-1] for p in reach_plans(d, s)])
    assert np.linalg.norm(ends - d["target_est"], axis=1).max() < 0.01
    assert m["motor_obstacle_plan_rate"] == 1.0 and m["obstacle_estimate_error_m_median"] == 0.0
    assert (tmp_path / "budget_curve.json").is_file() and (tmp_path / "fig_budget_curve.png").is_file()
    for mode in ("peripersonal", "motor"):
        for det in ("histogram", "keypoints"):
            assert m[f"speedup_{mode}_{det}"] > 0
            assert 0 <= m[f"recall_rate_target_{mode}_{det}"] <= 1
            fp = m.get(f"false_positive_rate_{mode}_{det}")  # left out when no distractor was visible
            assert fp is None or 0 <= fp <= 1
    assert "Table 5.4" in obj["tables"] and (tmp_path / "attention_tables.md").is_file()
    assert m["heap_allocator_fixed"] is __import__("sys").platform.startswith("linux")  # glibc: fixed for the timings
    assert m["load_average_end"] >= 0  # recorded with the timings (a loaded machine slows the passes unevenly)
    for f in ("fig_5_2.png", "fig_5_5.png", "fig_5_6.png", "fig_random.png"):
        assert (tmp_path / f).stat().st_size > 10_000
    assert m["random_n_frames"] == 3 and m["random_n_draws"] >= 3  # the thesis' random-posture protocol
    for det in ("histogram", "keypoints"):
        assert m[f"random_speedup_peripersonal_{det}"] > 0
        for mode in ("full", "peripersonal"):
            for obj in ("target", "obstacle"):
                v = m.get(f"random_recall_rate_{obj}_{mode}_{det}")  # left out when the object was never visible
                assert v is None or 0 <= v <= 1


def test_random_posture_frames_put_the_objects_in_reach_and_in_view():
    """The thesis' peripersonal protocol (Fig. 5.6(a-b)): a random posture within the given range, the glass and
    the obstacle at random reachable positions of the table region, apart; only frames with an object in view."""
    from omegaconf import OmegaConf

    from vmtorch.experiments.attention_record import record_random_frames

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    s = OmegaConf.to_container(OmegaConf.load(root / "configs" / "suite" / "attention.yaml"), resolve=True)
    rnd = {**s["random"], "n_frames": 2}
    lo = np.radians([0, 0, 0, -30, -10, -30, -30, -30, 3.0])
    hi = np.radians([40, 0, 0, 0, 10, 30, 5, 30, 30.0])
    near = lambda x: float(np.linalg.norm(np.asarray(x)[:2] - np.array([-0.3, 0.1]))) < 0.15  # noqa: E731
    d = record_random_frames(s["record"], rnd, s["cds_ckpt"], lo, hi, near, progress=False)
    assert len(d["rgb"]) == 2 and d["rgb"].shape[1:] == (2, 240, 320, 3)
    assert ((d["q_proj"] >= lo - 1e-6) & (d["q_proj"] <= hi + 1e-6)).all()
    xy = d["positions"][:, :2, :2]  # the glass and the obstacle
    assert all(near(p) for p in xy.reshape(-1, 2))
    assert (np.linalg.norm(xy[:, 0] - xy[:, 1], axis=1) >= rnd["min_separation_m"]).all()
    assert ((d["boxes"][:, :, :2, 4] >= 30).any((1, 2))).all()  # the glass or the obstacle in view in every frame
    assert len(set(map(tuple, np.round(xy[:, 0], 4)))) == 2  # new positions per draw


@pytest.mark.slow
def test_random_posture_frames_refuse_a_reachable_distractor():
    from omegaconf import OmegaConf

    from vmtorch.experiments.attention_record import record_random_frames

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    s = OmegaConf.to_container(OmegaConf.load(root / "configs" / "suite" / "attention.yaml"), resolve=True)
    with pytest.raises(ValueError, match="distractor"):
        record_random_frames(s["record"], {**s["random"], "n_frames": 1}, s["cds_ckpt"], np.zeros(9), np.zeros(9),
                             lambda x: True, progress=False)  # fmt: skip


@pytest.mark.slow
def test_attended_controller_bootstraps_on_the_reachable_glass_despite_same_colour_distractors(tmp_path):
    """The full-image segmentation locks onto a distractor in trial 0's first view (the trial ends "unreachable");
    the attended controller's first estimate is the glass (peripersonal bootstrap, reachable candidate)."""
    from omegaconf import OmegaConf

    from vmtorch.control import CDSController
    from vmtorch.experiments.attention_eval import build_detectors
    from vmtorch.experiments.attention_loop import make_attended_controller_class
    from vmtorch.experiments.attention_record import record_reach_frames, setup_world, start_trial
    from vmtorch.models.attention import load_attention
    from vmtorch.models.projection import load_projection

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    s = OmegaConf.to_container(OmegaConf.load(root / "configs" / "suite" / "attention.yaml"), resolve=True)
    s["record"].update(n_trials=1, controller={"timeout_s": 0.1})
    frames = record_reach_frames(s["record"], s["cds_ckpt"], seed=0, progress=False)  # templates (frame 0)
    hist, kp = build_detectors(frames, s["detectors"])
    pipe = AttentionPipeline(load_attention(s["attention_ckpt"]), load_projection(s["projection_ckpt"]), hist, kp,
                             s["attention"], seed=0)  # fmt: skip
    full = setup_world(s["record"], s["cds_ckpt"], CDSController, hide_distractors=False)
    att = setup_world(s["record"], s["cds_ckpt"], make_attended_controller_class(), hide_distractors=False,
                      tracker=AttentionTracker(pipe, robust_px=30), plan=s["record"]["plan"])  # fmt: skip
    try:
        start_trial(full, 0, 0)
        start_trial(att, 0, 0)
        c = att.scene.object_position("target")
        r_full = full.ctl.begin_trial()  # the biggest red blob is a distractor, out of reach: the trial ends there
        assert getattr(r_full, "outcome", None) == "unreachable"
        assert np.linalg.norm(r_full.log["target_est"] - c) > 0.1
        att.ctl.reset_attention()
        st = att.ctl.begin_trial()
        assert hasattr(st, "est") and np.linalg.norm(st.est - c) < 0.03  # the visible top biases z by ~2 cm
        assert att.ctl.modes == ["peripersonal"] and att.ctl.planned_path() is not None
    finally:
        full.close()
        att.close()


def test_seed_sweep_suite_rejects_bad_settings_before_any_work():
    from omegaconf import OmegaConf

    from vmtorch.experiments.attention_seeds import evaluate_attention_seeds

    def cfg(**suite):
        return OmegaConf.create({"seed": 0, "suite": {"n_seeds": 2, "checkpoints": {"shipped": "x.pt"}, **suite}})

    with pytest.raises(ValueError, match="suite.checkpoints"):
        evaluate_attention_seeds(cfg(checkpoints={}))
    with pytest.raises(ValueError, match="snake_case"):
        evaluate_attention_seeds(cfg(checkpoints={"Head-Only": "x.pt"}))
    with pytest.raises(ValueError, match="n_seeds"):
        evaluate_attention_seeds(cfg(n_seeds=0))


def test_attended_refine_takes_the_glass_blob_not_an_adjacent_distractor():
    """AttendedController.refine (attention_loop, session 9): a cluster of positive windows centred on the upper
    part of the glass, a same-coloured distractor just above it in the image. One crop around the cluster centre
    cuts the glass and takes in the distractor's pixels, so the centroid lies ~20 px above the glass'. With the
    crop re-centred (refine_iters) on the connected blob nearest the centre (refine_component), the centroid is the
    glass' within 1 px."""
    from omegaconf import OmegaConf

    from vmtorch.experiments.attention_loop import make_attended_controller_class
    from vmtorch.utils.paths import CONFIGS
    from vmtorch.vision.segmentation import color_specs_from_config

    cls = make_attended_controller_class()
    ctl = cls.__new__(cls)  # only the refinement: no robot, scene or tracker
    vision = OmegaConf.to_container(OmegaConf.load(CONFIGS / "vision" / "full_image.yaml"), resolve=True)
    ctl.spec = color_specs_from_config(vision["colors"])["target"]
    img = np.full((240, 320, 3), 120, np.uint8)
    img[100:170, 150:174] = (230, 15, 15)  # the glass: centroid (161.5, 134.5)
    img[60:97, 146:178] = (230, 15, 15)  # a distractor above it, 3 px apart
    glass = np.array([161.5, 134.5])
    uv = np.array([161.0, 110.0])  # the cluster centre on the glass' upper part
    ctl.refine_px = 45.0
    ctl.refine_iters, ctl.refine_component = 1, False
    one, _ = ctl.refine(img, uv)
    assert np.linalg.norm(one - glass) > 10.0
    ctl.refine_iters, ctl.refine_component = 5, True
    c, area = ctl.refine(img, uv)
    np.testing.assert_allclose(c, glass, atol=1.0)
    assert area == 70 * 24
