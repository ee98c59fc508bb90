"""Attention-driven processing (thesis 5.3.1): thresholding by a pixel budget and Gibbs sampling of anchors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from vmtorch.models.attention import gaussian_landscape, kernel_landscape
from vmtorch.vision.attention import (EmptyAttentionError, ProcessingBudget, gibbs_sample, threshold_by_budget,
                                     threshold_by_crop_budget)


def _two_blobs(H=48, W=64):
    """A bimodal landscape with an elongated, correlated blob and a small one (zero outside their 3-sigma cuts)."""
    a = gaussian_landscape(torch.tensor([20.0, 18.0]), torch.tensor([[9.0, 0.0], [5.0, 6.0]]), (H, W))
    b = gaussian_landscape(torch.tensor([50.0, 35.0]), torch.tensor([[4.0, 0.0], [0.0, 3.0]]), (H, W))
    return (0.7 * a + 0.3 * b).numpy().astype(np.float64)


# ------------------------------------------------------------------------------------------------ thresholding


def test_threshold_selects_exactly_the_budget_most_salient_pixels():
    rng = np.random.default_rng(0)
    lam = rng.random((24, 32))  # distinct values: no ties
    for k in (1, 37, 300, 767):
        res = threshold_by_budget(lam, k)
        ref = np.sort(lam.ravel())[::-1][:k]  # independent reference: a full sort
        assert res.n_selected == k and res.mask.sum() == k
        np.testing.assert_array_equal(np.sort(lam[res.mask])[::-1], ref)
        assert res.threshold == ref[-1] and not res.limited_by_support


def test_threshold_never_selects_zero_saliency_and_reports_a_too_large_budget():
    lam = _two_blobs()
    support = int((lam > 0).sum())
    res = threshold_by_budget(lam, support + 500)
    assert res.limited_by_support and res.n_selected == support
    np.testing.assert_array_equal(res.mask, lam > 0)


def test_subsampled_threshold_is_close_to_the_budget():
    lam = gaussian_landscape(torch.tensor([150.0, 110.0]), torch.tensor([[60.0, 0.0], [20.0, 40.0]])).numpy()
    budget = int(0.3 * lam.size)  # thesis: 30 % of the pixels for SURF
    res = threshold_by_budget(lam, budget, subsample=4)  # 4800 subsampled pixels as in the thesis
    assert abs(res.n_selected - budget) < 0.03 * budget


def test_threshold_budget_from_a_measured_cost():
    calls = []
    budget = ProcessingBudget.measure(lambda img: calls.append(float(img.sum())), np.ones((240, 320)),
                                      n_units=240 * 320, repeats=3)  # fmt: skip
    assert len(calls) == 4 and budget.unit_cost_s > 0
    assert budget.units(budget.measured_s) in (budget.n_units - 1, budget.n_units)
    assert ProcessingBudget(1e-6, 1.0, 1).units(0.01) == 10000
    with pytest.raises(ValueError, match="budget_s"):
        budget.units(float("nan"))


def test_threshold_bad_input_gives_clear_errors():
    lam = _two_blobs()
    with pytest.raises(EmptyAttentionError, match="budget of 0"):
        threshold_by_budget(lam, 0)
    with pytest.raises(EmptyAttentionError, match="zero everywhere"):
        threshold_by_budget(np.zeros((10, 10)), 5)
    bad = lam.copy()
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        threshold_by_budget(bad, 5)
    with pytest.raises(ValueError, match="negative"):
        threshold_by_budget(-lam, 5)
    with pytest.raises(ValueError, match="2-D"):
        threshold_by_budget(lam.ravel(), 5)
    with pytest.raises(ValueError, match="floats"):
        threshold_by_budget(np.ones((4, 4), dtype=np.uint8), 5)


# ------------------------------------------------------------------------------------------------ Gibbs sampler


def _chi2_pvalue(samples: np.ndarray, lam: np.ndarray, block: int = 4, min_expected: float = 5.0) -> float:
    """Chi-square goodness of fit of anchor counts against the landscape on block x block cells."""
    H, W = lam.shape
    pmf = lam / lam.sum()
    cells = (samples[:, 1] // block) * (W // block) + samples[:, 0] // block
    obs = np.bincount(cells, minlength=(H // block) * (W // block)).astype(float)
    exp = pmf.reshape(H // block, block, W // block, block).sum((1, 3)).ravel() * len(samples)
    keep = exp >= min_expected
    assert obs[exp == 0].sum() == 0, "anchors in cells of zero saliency"
    o, e = obs[keep], exp[keep]
    o = np.append(o, obs[~keep].sum())  # pool the sparse cells
    e = np.append(e, exp[~keep].sum())
    return float(stats.chisquare(o, e * o.sum() / e.sum()).pvalue)


def _grown_box_area(mask, g):
    """Independent reference: the area of the mask's bounding box grown by g px, clipped to the image."""
    H, W = mask.shape
    vs, us = np.nonzero(mask)
    return (min(H, vs.max() + 1 + g) - max(0, vs.min() - g)) * (min(W, us.max() + 1 + g) - max(0, us.min() - g))


@pytest.mark.parametrize("margin", [0, 6])
def test_crop_budget_takes_the_largest_mask_whose_grown_box_fits(margin):
    """Against brute force over every distinct value: the selected threshold is the lowest whose mask's grown box fits
    the budget (a tilted Gaussian, partly outside the image, and a motor-plans landscape with two separate parts)."""
    tilted = gaussian_landscape(torch.tensor([30.0, 50.0]), torch.tensor([[25.0, 0.0], [15.0, 10.0]]), (80, 100)).numpy()
    plans = kernel_landscape(torch.tensor([[20.0, 20.0], [25.0, 22.0], [80.0, 60.0]]), (80, 100), (8.0, 8.0)).numpy()
    for lam in (tilted, plans):
        vals = np.unique(lam[lam > 0])[::-1]  # descending
        for n in (300, 1500, 4000):
            r = threshold_by_crop_budget(lam, n, margin)
            assert _grown_box_area(r.mask, margin) <= n
            np.testing.assert_array_equal(r.mask, lam >= r.threshold)
            fits = [d for d in vals if _grown_box_area(lam >= d, margin) <= n]
            assert r.threshold == pytest.approx(min(fits))  # no lower threshold's box fits (brute force)
            assert r.mask.sum() >= threshold_by_budget(lam, 1).mask.sum()
    # the whole support fits: all of it, flagged
    r = threshold_by_crop_budget(plans, 80 * 100, margin)
    assert r.limited_by_support and r.n_selected == int((plans > 0).sum())


@pytest.mark.parametrize("margin", [0, 5])
def test_crop_budget_fill_spends_the_spare_budget_around_the_support(margin):
    """fill: a compact support whose box fits gets the largest grown box that still fits (brute force over growths);
    a landscape whose support does not fit is unchanged."""
    plans = kernel_landscape(torch.tensor([[20.0, 20.0], [30.0, 25.0]]), (80, 100), (6.0, 6.0)).numpy()
    for n in (1200, 3000, 8000):
        r = threshold_by_crop_budget(plans, n, margin, fill=True)
        assert r.limited_by_support and (r.mask >= (plans > 0)).all()  # the support and more
        vs, us = np.nonzero(r.mask)
        assert r.mask[vs.min() : vs.max() + 1, us.min() : us.max() + 1].all()  # one rectangle
        assert _grown_box_area(r.mask, margin) <= n
        grow = np.zeros_like(r.mask)
        sv, su = np.nonzero(plans > 0)
        e = max(vs.max() - sv.max(), sv.min() - vs.min(), us.max() - su.max(), su.min() - us.min())
        grow[max(0, sv.min() - e - 1) : sv.max() + e + 2, max(0, su.min() - e - 1) : su.max() + e + 2] = True
        assert _grown_box_area(grow, margin) > n or grow.all()  # one more pixel of growth would not fit
    tilted = gaussian_landscape(torch.tensor([30.0, 50.0]), torch.tensor([[25.0, 0.0], [15.0, 10.0]]), (80, 100)).numpy()
    np.testing.assert_array_equal(threshold_by_crop_budget(tilted, 1500, margin, fill=True).mask,
                                  threshold_by_crop_budget(tilted, 1500, margin).mask)


def test_crop_budget_bad_input_gives_clear_errors():
    lam = kernel_landscape(torch.tensor([[20.0, 20.0]]), (40, 50), (5.0, 5.0)).numpy()
    with pytest.raises(EmptyAttentionError, match="admits nothing"):
        threshold_by_crop_budget(lam, 0)
    with pytest.raises(EmptyAttentionError, match="smaller than"):
        threshold_by_crop_budget(lam, 20, margin=4)  # one pixel's box grown by 4 px: 81 px
    with pytest.raises(ValueError, match="margin"):
        threshold_by_crop_budget(lam, 100, margin=-1)
    with pytest.raises(EmptyAttentionError, match="zero everywhere"):
        threshold_by_crop_budget(np.zeros((40, 50)), 100)


def test_gibbs_anchors_follow_the_landscape_chi_square():
    lam = _two_blobs()
    independent = gibbs_sample(lam, 20000, rng=1, n_chains=20000)  # one exact draw per chain
    assert _chi2_pvalue(independent, lam) > 1e-3
    chain = gibbs_sample(lam, 3000, rng=2, n_chains=1, thin=5)  # the thesis' single chain, thinned
    assert _chi2_pvalue(chain, lam) > 1e-3
    # the test has power: the same anchors are rejected against a shifted landscape
    assert stats.chisquare(*_counts(independent, np.roll(lam, 4, axis=1))).pvalue < 1e-6


def _counts(samples, lam, block=4):
    H, W = lam.shape
    cells = (samples[:, 1] // block) * (W // block) + samples[:, 0] // block
    obs = np.bincount(cells, minlength=(H // block) * (W // block)).astype(float)
    exp = (lam / lam.sum()).reshape(H // block, block, W // block, block).sum((1, 3)).ravel() * len(samples)
    exp = np.maximum(exp, 1e-3)
    return obs, exp * obs.sum() / exp.sum()


def test_gibbs_exact_on_a_small_pmf_with_holes():
    lam = np.array([[0.0, 1.0, 2.0, 0.0], [3.0, 0.0, 0.5, 1.5], [0.0, 0.0, 0.0, 0.0], [1.0, 2.0, 0.0, 4.0]])
    s = gibbs_sample(lam, 40000, rng=3, n_chains=40000)
    counts = np.zeros_like(lam)
    np.add.at(counts, (s[:, 1], s[:, 0]), 1)
    assert counts[lam == 0].sum() == 0
    p = stats.chisquare(counts[lam > 0], lam[lam > 0] / lam.sum() * len(s)).pvalue
    assert p > 1e-3


def test_gibbs_single_chain_marginals_ks():
    """The motor-plans landscape (triangular kernels along a path): KS test of each marginal of a thinned chain
    against the landscape's marginal CDF (discrete: compare at the integer support)."""
    t = torch.linspace(0, 1, 40)[:, None]
    pts = torch.cat([60 + 180 * t, 200 - 120 * t + 30 * torch.sin(6 * t)], 1)  # (40, 2)
    lam = kernel_landscape(pts, (240, 320), (15.0, 15.0)).double().numpy()
    s = gibbs_sample(lam, 2000, rng=4, n_chains=4, thin=10, burn_in=5)
    for axis, marg in ((0, lam.sum(0)), (1, lam.sum(1))):
        cdf = np.cumsum(marg) / marg.sum()
        emp = np.searchsorted(np.sort(s[:, axis]), np.arange(len(cdf)), side="right") / len(s)
        d = np.abs(emp - cdf).max()
        assert d < 1.63 / np.sqrt(len(s)) * 1.5  # ~ KS 1 % critical value, with slack for the thinned correlation


def test_gibbs_is_seeded_and_checks_its_input():
    lam = _two_blobs()
    np.testing.assert_array_equal(gibbs_sample(lam, 50, rng=7), gibbs_sample(lam, 50, rng=7))
    assert not np.array_equal(gibbs_sample(lam, 50, rng=7), gibbs_sample(lam, 50, rng=8))
    s = gibbs_sample(torch.as_tensor(lam), 50, rng=7, n_chains=5)
    assert s.shape == (50, 2) and s.dtype == np.int64
    with pytest.raises(EmptyAttentionError, match="zero everywhere"):
        gibbs_sample(np.zeros((20, 30)), 50)
    with pytest.raises(EmptyAttentionError, match="zero windows"):
        gibbs_sample(lam, 0)
    with pytest.raises(ValueError, match="n_chains"):
        gibbs_sample(lam, 10, n_chains=0)


def _window_pixels(corners, shape, w=20):
    """Boolean pixel masks (K, H, W) of the windows at top-left ``corners`` (an independent overlap reference)."""
    m = np.zeros((len(corners), *shape), bool)
    for k, (u, v) in enumerate(corners):
        m[k, v : v + w, u : u + w] = True
    return m


def _max_shared_fraction(anchors, shape, w=20):
    from vmtorch.vision.detectors import HistogramDetector

    corners = HistogramDetector(np.ones((4, 4), np.float32), window=w).corners(anchors, shape)  # the detector's
    m = _window_pixels(corners, shape, w).reshape(len(corners), -1).astype(np.int64)
    shared = m @ m.T  # pixels shared by each pair of windows
    np.fill_diagonal(shared, 0)
    return shared.max() / (w * w)


def test_gibbs_distinct_windows_share_at_most_the_fraction_and_cover_more():
    """The inhibition-of-return option (beyond the thesis): M windows, no pair sharing more than max_overlap of a
    window's area, placed as the detector places them -- also for a mode at the image border, where the detector
    shifts windows inside the image -- and more pixels covered than the plain sampler's windows."""
    H, W = 240, 320
    peaked = gaussian_landscape(torch.tensor([170.0, 120.0]), torch.tensor([[40.0, 0.0], [12.0, 30.0]]), (H, W)).numpy()
    border = gaussian_landscape(torch.tensor([4.0, 236.0]), torch.tensor([[60.0, 0.0], [0.0, 54.0]]), (H, W)).numpy()
    for lam, M in ((peaked, 50), (border, 20)):  # the border mode's support (a quarter ellipse) holds fewer windows
        plain = gibbs_sample(lam, M, rng=0)
        assert _max_shared_fraction(plain, (H, W)) > 0.5  # the plain sampler does pile windows up (test has power)
        for f in (0.0, 0.25, 0.5):
            a = gibbs_sample(lam, M, rng=0, max_overlap=f, window=20)
            assert a.shape == (M, 2) and a.dtype == np.int64
            assert (lam[a[:, 1], a[:, 0]] > 0).all()  # on the landscape's support
            assert _max_shared_fraction(a, (H, W)) <= f + 1e-12
        from vmtorch.vision.detectors import HistogramDetector

        hd = HistogramDetector(np.ones((4, 4), np.float32), window=20)
        cover = lambda x: _window_pixels(hd.corners(x, (H, W)), (H, W)).any(0).sum()  # noqa: E731
        assert cover(gibbs_sample(lam, M, rng=0, max_overlap=0.25)) > 1.1 * cover(plain)


def test_gibbs_distinct_is_seeded_keeps_the_input_and_checks_its_settings():
    lam = _two_blobs().astype(np.float32)
    before = lam.copy()
    a = gibbs_sample(lam, 12, rng=5, max_overlap=0.25, window=8)
    np.testing.assert_array_equal(a, gibbs_sample(lam, 12, rng=5, max_overlap=0.25, window=8))
    assert not np.array_equal(a, gibbs_sample(lam, 12, rng=6, max_overlap=0.25, window=8))
    np.testing.assert_array_equal(lam, before)  # the inhibition works on a copy
    with pytest.raises(EmptyAttentionError, match="zero everywhere"):
        gibbs_sample(np.zeros((20, 30)), 5, max_overlap=0.0, window=4)
    with pytest.raises(EmptyAttentionError, match="zero windows"):
        gibbs_sample(lam, 0, max_overlap=0.0)
    with pytest.raises(ValueError, match="max_overlap"):
        gibbs_sample(lam, 5, max_overlap=1.0)
    with pytest.raises(ValueError, match="window"):
        gibbs_sample(lam, 5, max_overlap=0.5, window=64)
    with pytest.raises(ValueError, match="one chain"):
        gibbs_sample(lam, 5, n_chains=2, max_overlap=0.5, window=8)


def test_gibbs_distinct_returns_fewer_anchors_only_when_the_support_is_full():
    lam = np.zeros((60, 80))
    lam[20:40, 30:50] = 1.0  # a 20 x 20 support: at most a 3 x 3 grid of disjoint 8-px windows fits inside it
    a = gibbs_sample(lam, 50, rng=1, max_overlap=0.0, window=8)
    assert 4 <= len(a) <= 9 and _max_shared_fraction(a, lam.shape, 8) == 0
    assert (lam[a[:, 1], a[:, 0]] > 0).all()
    m = _window_pixels(a - 4, lam.shape, 8).any(0)  # interior windows: corner = anchor - w // 2
    # nothing more fits: every support pixel is an anchor whose window would share pixels with a chosen one
    free = [(u, v) for v in range(20, 40) for u in range(30, 50) if not m[max(0, v - 4) : v + 4, max(0, u - 4) : u + 4].any()]
    assert free == []


# ------------------------------------------------------------------------------------------------ detectors


def _scene(seed=0):
    """A 240x320 noisy grey image with a red disc at (230, 60) and a textured patch at rows 140-180, cols 40-80."""
    import cv2

    rng = np.random.default_rng(seed)
    img = rng.integers(90, 140, (240, 320, 3), dtype=np.uint8)
    cv2.circle(img, (230, 60), 12, (220, 30, 30), -1)
    tex = (rng.random((40, 40)) > 0.5).astype(np.uint8) * 200 + 20
    tex = cv2.resize(cv2.resize(tex, (10, 10), interpolation=cv2.INTER_AREA), (40, 40), interpolation=cv2.INTER_NEAREST)
    img[140:180, 40:80] = tex[..., None]
    return img, img[140:180, 40:80].copy()


def test_histogram_detector_full_and_attended():
    from vmtorch.vision.detectors import HistogramDetector

    img, _ = _scene()
    patch = np.zeros((20, 20, 3), np.uint8)
    patch[:] = (220, 30, 30)
    det = HistogramDetector.from_template(patch, window=20, stride=4, threshold=0.5)
    full = det.detect(img)
    assert full.found and np.linalg.norm(full.uv - [230, 60]) < 3.0
    assert full.n_evaluated == len(det.grid((240, 320)))
    near = det.detect(img, anchors=np.array([[228, 58], [233, 63], [20, 20]]))
    assert near.found and near.n_evaluated == 3 and np.linalg.norm(near.uv - [230, 60]) < 5.0
    far = det.detect(img, anchors=np.array([[60, 200], [300, 220]]))  # attention elsewhere: not seen
    assert not far.found and np.isnan(far.uv).all()
    with pytest.raises(ValueError, match="uint8"):
        det.detect(img.astype(np.float32))
    with pytest.raises(ValueError, match="inside"):
        det.detect(img, anchors=np.array([[400, 10]]))


def test_keypoint_detector_restricted_by_the_mask():
    from vmtorch.vision.detectors import KeypointDetector

    img, tpl = _scene()
    det = KeypointDetector(tpl, method="sift")
    full = det.detect(img)
    assert full.found and np.linalg.norm(full.uv - [59.5, 159.5]) < 6.0
    mask = np.zeros((240, 320), bool)
    mask[120:200, 20:100] = True
    masked = det.detect(img, mask)
    assert masked.found and masked.n_evaluated < full.n_evaluated
    assert np.linalg.norm(masked.uv - [59.5, 159.5]) < 6.0
    assert (masked.positives[:, 0] >= 20).all() and (masked.positives[:, 1] < 200).all()
    away = np.zeros((240, 320), bool)
    away[:80, 200:] = True
    assert not det.detect(img, away).found
    with pytest.raises(ValueError, match="selects no pixel"):
        det.detect(img, np.zeros((240, 320), bool))
    with pytest.raises(ValueError, match="method"):
        KeypointDetector(tpl, method="surf")
    assert KeypointDetector(tpl, method="orb", edgeThreshold=7, patchSize=15).detect(img).n_evaluated > 0


def test_overlay_blends_the_landscape_and_draws_windows():
    from vmtorch.vision.attention import overlay

    img = np.full((240, 320, 3), 100, np.uint8)
    lam = gaussian_landscape(torch.tensor([100.0, 80.0]), torch.tensor([[20.0, 0.0], [0.0, 15.0]])).numpy()
    out = overlay(img, lam, anchors=np.array([[250, 200]]), path_uv=np.array([[10, 10], [60, 10]]))
    assert out.shape == img.shape and out.dtype == np.uint8
    assert out[80, 100, 0] == round(0.4 * 100 + 0.6 * 255) and out[80, 100, 1] in (39, 40)  # red blend at the peak
    assert (out[239, 0] == 100).all()  # untouched where the landscape is zero
    assert tuple(out[190, 250]) == (40, 80, 255)  # window border (top edge at v = 200 - 10)
    assert (out[10, 30] > 200).all()  # white plan line
    with pytest.raises(ValueError, match="does not match"):
        overlay(img, lam[:100])
