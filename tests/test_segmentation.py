"""Colour segmentation (thesis Sec. 3.2.4) on synthetic discs with known sub-pixel centres."""

import cv2
import numpy as np
import pytest

from vmtorch.vision.segmentation import (
    BlobNotFoundError,
    ColorSpec,
    FullImageSegmenter,
    LogPolarSegmenter,
    build_segmenter,
    color_specs_from_config,
)

RED = ColorSpec("red", (((0, 120, 80), (8, 255, 255)), ((172, 120, 80), (179, 255, 255))))
BACKGROUND = (60, 90, 60)  # dull green, outside the red ranges


def disc_image(centres, radii, colour=(220, 30, 30)):
    """320x240 RGB image with filled discs drawn at sub-pixel centres (cv2 shift = 4 bits)."""
    img = np.full((240, 320, 3), BACKGROUND, np.uint8)
    for c, r in zip(centres, radii):
        cv2.circle(img, (int(round(c[0] * 16)), int(round(c[1] * 16))), int(round(r * 16)), colour, -1, cv2.LINE_8, 4)
    return img


def random_centres(rng, n, r_min, r_max, rad):
    out = []
    while len(out) < n:
        ang, rr = rng.uniform(0, 2 * np.pi), rng.uniform(r_min, r_max)
        c = np.array([160 + rr * np.cos(ang), 120 + rr * np.sin(ang)])
        if rad + 1 < c[0] < 318 - rad and rad + 1 < c[1] < 238 - rad:
            out.append(c)
    return out


def test_logpolar_maps_match_cv2_warppolar():
    """Our analytic sample positions are those cv2.warpPolar actually samples (independent reference)."""
    seg = LogPolarSegmenter()
    xs, ys = np.meshgrid(np.arange(320, dtype=np.float32), np.arange(240, dtype=np.float32))
    mx = seg.to_logpolar_cv2(xs[..., None].repeat(3, 2))[..., 0]
    my = seg.to_logpolar_cv2(ys[..., None].repeat(3, 2))[..., 0]
    inside = seg.valid & (seg.map_x > 0) & (seg.map_x < 319) & (seg.map_y > 0) & (seg.map_y < 239)
    assert inside.mean() > 0.7
    np.testing.assert_allclose(mx[inside], seg.map_x[inside], atol=1e-2)
    np.testing.assert_allclose(my[inside], seg.map_y[inside], atol=1e-2)
    # The cached-map remap used for speed gives warpPolar's image.
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 256, (240, 320, 3), dtype=np.uint8), (7, 7), 2)
    diff = np.abs(seg.to_logpolar(img).astype(int) - seg.to_logpolar_cv2(img).astype(int))
    assert diff[seg.valid].max() <= 4 and diff[seg.valid].mean() < 0.2  # fixed-point vs float interpolation
    # The Jacobian weights integrate to the area of the mapped disc (pi R^2, R = exp(W_lp K_mag) - 1).
    r_end = np.exp((seg.logpolar_size[0] - 0.5) * np.log(seg.max_radius) / seg.logpolar_size[0]) - 1.0
    assert seg.area_weight.sum() == pytest.approx(np.pi * r_end**2, rel=1e-9)


@pytest.mark.parametrize(
    "r_max, rad, tol_px",
    [(40, 6, 0.6), (100, 6, 2.2), (150, 10, 2.2)],
    ids=["fovea", "mid", "periphery"],
)
def test_logpolar_recovers_disc_centre(r_max, rad, tol_px):
    """Accuracy degrades with eccentricity (log-polar acuity); tolerances are the measured worst case + margin."""
    rng = np.random.default_rng(1)
    seg = LogPolarSegmenter()
    full = FullImageSegmenter()
    errs = []
    for c in random_centres(rng, 25, 0, r_max, rad):
        img = disc_image([c], [rad])
        blob = seg.segment(img, RED)
        assert blob.found
        errs.append(np.linalg.norm(blob.uv - c))
        ref = full.segment(img, RED)
        assert np.linalg.norm(ref.uv - c) < 0.4
        assert blob.area_px == pytest.approx(ref.area_px, rel=0.35)
    assert max(errs) < tol_px, f"worst log-polar error {max(errs):.2f} px"
    assert np.median(errs) < tol_px / 2


def test_full_image_recovers_disc_centre_and_area():
    rng = np.random.default_rng(2)
    seg = FullImageSegmenter()
    for c in random_centres(rng, 20, 0, 140, 8):
        blob = seg.segment(disc_image([c], [8]), RED)
        assert blob.found
        assert np.linalg.norm(blob.uv - c) < 0.4
        assert blob.area_px == pytest.approx(np.pi * 8**2, rel=0.1)


def test_logpolar_centroid_is_not_the_logpolar_pixel_mean():
    """Regression: the unweighted mean of the blob's sample positions is biased towards the centre."""
    seg = LogPolarSegmenter()
    c = np.array([230.3, 150.7])
    blob = seg.segment(disc_image([c], [15]), RED)
    naive = np.array([seg.map_x[blob.mask].mean(), seg.map_y[blob.mask].mean()])
    assert np.linalg.norm(blob.uv - c) < 0.6
    assert np.linalg.norm(naive - c) > 2 * np.linalg.norm(blob.uv - c)


def test_blob_across_angle_seam_is_one_blob():
    """A disc on the +x axis of the image straddles phi = 0 (rows 0 and H_lp-1) and must not be split."""
    seg = LogPolarSegmenter()
    c = np.array([235.4, 120.2])
    blob = seg.segment(disc_image([c], [10]), RED)
    assert blob.n_blobs == 1
    assert np.linalg.norm(blob.uv - c) < 1.0
    assert blob.area_px == pytest.approx(np.pi * 100, rel=0.15)


@pytest.mark.parametrize("segmenter", [LogPolarSegmenter(), FullImageSegmenter()], ids=["logpolar", "full"])
def test_smaller_noise_blobs_are_ignored(segmenter):
    rng = np.random.default_rng(3)
    target = np.array([120.6, 140.3])
    noise = [np.array([40.0, 40.0]), np.array([280.0, 200.0]), np.array([165.0, 118.0])]  # one at the fovea
    img = disc_image([target] + noise, [12, 5, 5, 4])
    # Salt noise of isolated red pixels, removed by the opening.
    ys, xs = rng.integers(0, 240, 150), rng.integers(0, 320, 150)
    img[ys, xs] = (220, 30, 30)
    blob = segmenter.segment(img, RED)
    assert blob.found
    assert blob.n_blobs >= 3
    assert np.linalg.norm(blob.uv - target) < 1.0


@pytest.mark.parametrize("segmenter", [LogPolarSegmenter(), FullImageSegmenter()], ids=["logpolar", "full"])
def test_near_uv_takes_the_nearest_blob_not_the_biggest(segmenter):
    small, big = np.array([130.4, 110.2]), np.array([240.0, 170.0])  # a partly hidden glass, a bigger distractor
    img = disc_image([small, big], [7, 14])
    assert np.linalg.norm(segmenter.segment(img, RED).uv - big) < 1.0  # default: the biggest
    b = segmenter.segment(img, RED, near_uv=small + [6.0, -4.0])  # last frame's centroid, a few px off
    assert b.found and np.linalg.norm(b.uv - small) < 1.0
    assert b.area_px == pytest.approx(np.pi * 49, rel=0.2)
    assert segmenter.segment(img, RED, near_uv=big - 3.0, max_px=20.0).uv == pytest.approx(big, abs=1.0)
    far = segmenter.segment(img, RED, near_uv=[40.0, 40.0], max_px=30.0)  # nothing within 30 px: not seen
    assert not far.found and np.isnan(far.u)
    tiny = disc_image([small, big], [3, 14])  # the near blob is below min_area_px: the other one
    strict = type(segmenter)(min_area_px=60.0)
    assert strict.segment(tiny, RED, near_uv=small).uv == pytest.approx(big, abs=1.0)
    with pytest.raises(ValueError, match="near_uv"):
        segmenter.segment(img, RED, near_uv=[np.nan, 3.0])
    with pytest.raises(ValueError, match="max_px needs near_uv"):
        segmenter.segment(img, RED, max_px=10.0)
    with pytest.raises(ValueError, match="max_px"):
        segmenter.segment(img, RED, near_uv=small, max_px=-1.0)


@pytest.mark.parametrize("segmenter", [LogPolarSegmenter(), FullImageSegmenter()], ids=["logpolar", "full"])
def test_not_found_is_explicit(segmenter):
    blob = segmenter.segment(disc_image([], []), RED)
    assert not blob.found and np.isnan(blob.u) and np.isnan(blob.v) and blob.area_px == 0.0
    with pytest.raises(BlobNotFoundError):
        blob.uv
    # A blob below min_area_px is reported with its area but not found.
    strict = build_segmenter({"method": "full", "min_area_px": 1000})
    tiny = strict.segment(disc_image([np.array([100.0, 100.0])], [6]), RED)
    assert not tiny.found and tiny.area_px > 50


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((240, 320, 3), np.float32),
        np.zeros((240, 320), np.uint8),
        np.zeros((240, 320, 4), np.uint8),
        np.zeros((120, 160, 3), np.uint8),
    ],
    ids=["float", "gray", "rgba", "wrong_size"],
)
def test_bad_image_raises(image):
    with pytest.raises(ValueError):
        LogPolarSegmenter().segment(image, RED)
    if image.shape[:2] != (120, 160):
        with pytest.raises(ValueError):
            FullImageSegmenter().segment(image, RED)


def test_bad_spec_raises():
    with pytest.raises(ValueError):
        ColorSpec("empty", ())
    with pytest.raises(ValueError):
        ColorSpec.from_config("empty", {"hsv_ranges": []})
    with pytest.raises(ValueError):
        ColorSpec("bad", (((200, 0, 0), (10, 255, 255)),))
    with pytest.raises(ValueError):
        color_specs_from_config({})
    with pytest.raises(ValueError):
        build_segmenter({"method": "sift"})
    with pytest.raises(ValueError):
        FullImageSegmenter().segment(disc_image([], []), "red")


def test_segment_all_equals_segment_per_object():
    green = ColorSpec("green", (((48, 120, 40), (76, 255, 255)),))
    img = disc_image([np.array([100.3, 80.2])], [9])
    cv2.circle(img, (230, 170), 12, (20, 200, 20), -1)
    for seg in (LogPolarSegmenter(), FullImageSegmenter()):
        both = seg.segment_all(img, {"red": RED, "green": green})
        for name, spec in (("red", RED), ("green", green)):
            one = seg.segment(img, spec)
            assert both[name].found and (both[name].u, both[name].v, both[name].area_px) == (one.u, one.v, one.area_px)
        assert np.linalg.norm(both["green"].uv - [230, 170]) < 1.5


def test_jacobian_centroid_agrees_with_inverse_warped_mask():
    """Independent reference: inverse-warp the log-polar blob mask (cv2.WARP_INVERSE_MAP) to camera pixels and
    take its Cartesian moments; the area-weighted log-polar centroid must agree."""
    seg = LogPolarSegmenter()
    rng = np.random.default_rng(5)
    for c in random_centres(rng, 10, 10, 110, 10):
        blob = seg.segment(disc_image([c], [10]), RED)
        back = seg.to_cartesian(blob.mask.astype(np.uint8) * 255)
        m = cv2.moments(back, binaryImage=True)
        ref = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
        assert np.linalg.norm(blob.uv - ref) < 0.3  # measured <= 0.14 px
        assert blob.area_px == pytest.approx(m["m00"], rel=0.05)  # measured within 2 %
