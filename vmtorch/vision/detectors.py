"""Object detectors driven by attention (thesis 5.4): a hue-saturation histogram sliding-window detector and a
keypoint (SIFT, ORB option) detector whose keypoints are restricted by a mask.

Both run in full-image mode (the baseline: every window of a dense grid, every keypoint of the image) or in
attended mode: the histogram detector evaluates only windows anchored at given pixels (Gibbs samples of the
landscape, :func:`vmtorch.vision.attention.gibbs_sample`); the keypoint detector only the region of a mask
(:func:`vmtorch.vision.attention.threshold_by_budget`), cropped to the mask's bounding box so that the scale
space is not built for the ignored part of the image. The thesis used SURF, which free OpenCV builds do not
ship; SIFT is the default here.

Images are RGB ``uint8`` (H, W, 3); pixels ``(u, v)`` = (column, row).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

__all__ = ["HistogramDetector", "KeypointDetector", "MultiHistogramDetector", "MultiKeypointDetector", "Detection",
           "check_image"]


def check_image(image: Any, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Validate an RGB ``uint8`` image (H, W, 3), optionally of size ``shape`` (H, W); raise ``ValueError``."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array (H, W, 3) uint8, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must have shape (H, W, 3), got {image.shape}")
    if shape is not None and image.shape[:2] != tuple(shape):
        raise ValueError(f"image size {image.shape[:2]} does not match the expected (H, W) = {tuple(shape)}")
    return image


@dataclass
class Detection:
    """found: whether the object was detected; uv: (2,) pixel estimate (NaN if not found); score: best score;
    positives: (K, 2) centres of the windows / matched keypoints that voted; n_evaluated: windows or keypoints
    processed (the work done)."""

    found: bool
    uv: np.ndarray
    score: float
    positives: np.ndarray
    n_evaluated: int


class HistogramDetector:
    """Sliding-window detector comparing hue-saturation histograms (OpenCV ``calcHist`` / ``compareHist``).

    Args:
        model_hist: (h_bins, s_bins) float32 model histogram (from :meth:`from_template`).
        window: window side [px] (thesis: 20); stride: grid step of the full-image mode [px].
        threshold: minimal histogram correlation (``cv2.HISTCMP_CORREL``, 1 = identical) of a positive window.
    """

    ranges = [0, 180, 0, 256]

    def __init__(self, model_hist: np.ndarray, window: int = 20, stride: int = 4, threshold: float = 0.5):
        model_hist = np.asarray(model_hist, dtype=np.float32)
        if model_hist.ndim != 2 or not np.isfinite(model_hist).all() or model_hist.sum() <= 0:
            raise ValueError("model_hist must be a finite, non-empty 2-D hue-saturation histogram")
        if int(window) < 2 or int(stride) < 1:
            raise ValueError(f"need window >= 2 and stride >= 1, got {window}, {stride}")
        self.model = model_hist / model_hist.sum()
        self.bins = list(model_hist.shape)
        self.window, self.stride, self.threshold = int(window), int(stride), float(threshold)

    @classmethod
    def from_template(cls, patch_rgb: np.ndarray, bins: tuple[int, int] = (30, 32), mask: np.ndarray | None = None,
                      **kw: Any) -> "HistogramDetector":  # fmt: skip
        """Model histogram of an RGB template patch (optionally only its ``mask`` pixels)."""
        hsv = cv2.cvtColor(check_image(patch_rgb), cv2.COLOR_RGB2HSV)
        m = None if mask is None else np.asarray(mask, dtype=np.uint8)
        hist = cv2.calcHist([hsv], [0, 1], m, list(bins), cls.ranges)
        return cls(hist, **kw)

    def grid(self, shape: tuple[int, int]) -> np.ndarray:
        """Top-left corners (K, 2) ``(u, v)`` of the full-image window grid."""
        H, W = shape
        us = np.arange(0, W - self.window + 1, self.stride)
        vs = np.arange(0, H - self.window + 1, self.stride)
        return np.stack(np.meshgrid(us, vs), -1).reshape(-1, 2)

    def corners(self, anchors: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Top-left corners (M, 2) of windows centred on ``anchors`` (M, 2) ``(u, v)``, shifted to lie inside the
        image (a window never hangs over the border; its anchor stays inside it)."""
        a = np.asarray(anchors)
        if a.ndim != 2 or a.shape[1] != 2:
            raise ValueError(f"anchors must be (M, 2) pixels (u, v), got shape {a.shape}")
        H, W = shape
        if (a[:, 0] < 0).any() or (a[:, 0] >= W).any() or (a[:, 1] < 0).any() or (a[:, 1] >= H).any():
            raise ValueError(f"anchors must lie inside the {W}x{H} image")
        c = a.astype(np.int64) - self.window // 2
        return np.stack([np.clip(c[:, 0], 0, W - self.window), np.clip(c[:, 1], 0, H - self.window)], 1)

    def scores(self, hsv: np.ndarray, corners: np.ndarray) -> np.ndarray:
        """Histogram correlation with the model of each window (K,) at ``corners`` (K, 2) of an HSV image."""
        w = self.window
        out = np.empty(len(corners))
        for i, (u, v) in enumerate(corners):
            h = cv2.calcHist([hsv[v : v + w, u : u + w]], [0, 1], None, self.bins, self.ranges)
            out[i] = cv2.compareHist(self.model, h, cv2.HISTCMP_CORREL)
        return out

    def detect(self, image_rgb: np.ndarray, anchors: np.ndarray | None = None) -> Detection:
        """Full-image mode (``anchors=None``: the dense grid) or attended mode (windows at ``anchors`` (M, 2)).

        The estimate is the score-weighted mean centre of the positive windows (score >= threshold)."""
        image_rgb = check_image(image_rgb)
        hsv = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2HSV)
        shape = image_rgb.shape[:2]
        corners = self.grid(shape) if anchors is None else self.corners(anchors, shape)
        if len(corners) == 0:
            raise ValueError(f"no {self.window}x{self.window} window fits the {shape[1]}x{shape[0]} image")
        s = self.scores(hsv, corners)
        pos = s >= self.threshold
        centres = corners[pos] + (self.window - 1) / 2.0
        if not pos.any():
            return Detection(False, np.full(2, np.nan), float(s.max()), centres, len(corners))
        w = s[pos]
        return Detection(True, (centres * w[:, None]).sum(0) / w.sum(), float(s.max()), centres, len(corners))


class KeypointDetector:
    """Keypoint detector + descriptor matcher (SIFT default, ``method="orb"`` option), optionally restricted by a
    mask (thesis 5.3.1: thresholded attention for interest-point detectors).

    Args:
        template_rgb: RGB patch of the object; its keypoint descriptors are the model.
        method: ``sift`` | ``orb``; ratio: Lowe's ratio test; min_matches: matches needed to report a detection.
        crop: in masked mode run the detector on the bounding box of the mask only (the work saving).
    """

    def __init__(self, template_rgb: np.ndarray, method: str = "sift", ratio: float = 0.75, min_matches: int = 4,
                 crop: bool = True, **detector_kw: Any):  # fmt: skip
        if method == "sift":
            self.detector = cv2.SIFT_create(**detector_kw)
            norm = cv2.NORM_L2
        elif method == "orb":
            self.detector = cv2.ORB_create(**detector_kw)
            norm = cv2.NORM_HAMMING
        else:
            raise ValueError(f"method must be 'sift' or 'orb', got {method!r}")
        self.method, self.ratio, self.min_matches, self.crop = method, float(ratio), int(min_matches), bool(crop)
        gray = cv2.cvtColor(check_image(template_rgb), cv2.COLOR_RGB2GRAY)
        _, self.model = self.detector.detectAndCompute(gray, None)
        if self.model is None or len(self.model) < 2:
            raise ValueError(f"the template gives {0 if self.model is None else len(self.model)} {method} "
                             "keypoints; a textured template of at least 2 keypoints is needed")  # fmt: skip
        self.matcher = cv2.BFMatcher(norm)

    def detect(self, image_rgb: np.ndarray, mask: np.ndarray | None = None) -> Detection:
        """Full image (``mask=None``) or only the ``mask`` (H, W) bool pixels; the estimate is the median of the
        matched keypoints."""
        image_rgb = check_image(image_rgb)
        gray = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
        off = np.zeros(2)
        m8 = None
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != gray.shape:
                raise ValueError(f"mask shape {mask.shape} does not match the image {gray.shape}")
            if not mask.any():
                raise ValueError("the mask selects no pixel (zero budget): use full-image processing")
            m8 = mask.astype(np.uint8) * 255
            if self.crop:
                vs, us = np.nonzero(mask)
                v0, v1, u0, u1 = vs.min(), vs.max() + 1, us.min(), us.max() + 1
                gray, m8, off = gray[v0:v1, u0:u1], m8[v0:v1, u0:u1], np.array([u0, v0], dtype=float)
        kps, desc = self.detector.detectAndCompute(gray, m8)
        n = len(kps)
        if desc is None or n < 2:
            return Detection(False, np.full(2, np.nan), 0.0, np.zeros((0, 2)), n)
        pairs = self.matcher.knnMatch(desc, self.model, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < self.ratio * p[1].distance]
        pts = np.array([kps[g.queryIdx].pt for g in good], dtype=float).reshape(-1, 2) + off
        found = len(good) >= self.min_matches
        uv = np.median(pts, 0) if found else np.full(2, np.nan)
        return Detection(found, uv, float(len(good)), pts, n)


def _window_hists(image_rgb: np.ndarray, corners: np.ndarray, window: int, bins: list, hsv: np.ndarray | None
                  ) -> list[np.ndarray]:  # fmt: skip
    """Hue-saturation histograms of the windows at ``corners``; with ``hsv=None`` each window is converted on its
    own (attended mode: no pixel outside the windows is touched)."""
    w = window
    if hsv is None:  # gather the windows' pixels (M, w, w, 3) and convert them in one call, as an (M w, w) image
        # indexing a strided view of every window copies M blocks (an index array per pixel took 25x as long)
        view = np.lib.stride_tricks.sliding_window_view(image_rgb, (w, w), axis=(0, 1))  # (H-w+1, W-w+1, 3, w, w)
        stack = np.ascontiguousarray(view[corners[:, 1], corners[:, 0]].transpose(0, 2, 3, 1)).reshape(-1, w, 3)
        conv = cv2.cvtColor(stack, cv2.COLOR_RGB2HSV).reshape(-1, w, w, 3)
        return [cv2.calcHist([conv[i]], [0, 1], None, bins, HistogramDetector.ranges) for i in range(len(corners))]
    return [cv2.calcHist([hsv[v : v + w, u : u + w]], [0, 1], None, bins, HistogramDetector.ranges)
            for u, v in corners]  # fmt: skip


class MultiHistogramDetector:
    """Several objects' :class:`HistogramDetector` s sharing one pass over the windows (each window's histogram is
    computed once and compared with every model). Full-image mode converts the image to HSV once and scans the dense
    grid; attended mode converts and histograms only the windows at the anchors (really sparse).

    Args:
        detectors: name -> :class:`HistogramDetector` (same window, stride and bins).
    """

    def __init__(self, detectors: dict[str, HistogramDetector]):
        if not detectors:
            raise ValueError("need at least one object detector")
        ref = next(iter(detectors.values()))
        for n, d in detectors.items():
            if (d.window, d.stride, d.bins) != (ref.window, ref.stride, ref.bins):
                raise ValueError(f"detector {n!r}: window/stride/bins differ from the others")
        self.detectors, self.ref = dict(detectors), ref

    def detect(self, image_rgb: np.ndarray, anchors: np.ndarray | None = None) -> dict[str, Detection]:
        """name -> :class:`Detection`; ``anchors=None``: full image (dense grid), else windows at ``anchors``."""
        image_rgb = check_image(image_rgb)
        shape, ref = image_rgb.shape[:2], self.ref
        if anchors is None:
            corners = ref.grid(shape)
            hsv = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2HSV)
        else:
            corners = np.unique(ref.corners(anchors, shape), axis=0)  # a window sampled twice is processed once
            hsv = None
        if len(corners) == 0:
            raise ValueError(f"no {ref.window}x{ref.window} window fits the {shape[1]}x{shape[0]} image")
        hists = _window_hists(image_rgb, corners, ref.window, ref.bins, hsv)
        centres_all = corners + (ref.window - 1) / 2.0
        out = {}
        for name, d in self.detectors.items():
            sc = np.array([cv2.compareHist(d.model, h, cv2.HISTCMP_CORREL) for h in hists])
            pos = sc >= d.threshold
            c = centres_all[pos]
            if pos.any():
                w = sc[pos]
                out[name] = Detection(True, (c * w[:, None]).sum(0) / w.sum(), float(sc.max()), c, len(corners))
            else:
                out[name] = Detection(False, np.full(2, np.nan), float(sc.max()), c, len(corners))
        return out


class MultiKeypointDetector:
    """Several objects' keypoint models sharing one feature extraction per image (SIFT default, ORB option).

    Args:
        templates: name -> RGB template patch of the object; margin: pixels of context added around the mask's
            bounding box in cropped mode (keypoints stay inside the box); region: which keypoints of the crop get
            descriptors -- ``mask`` (the thesis: only the mask's pixels) or ``crop`` (every keypoint of the mask's
            bounding box: the scale space and the extrema are computed there anyway, so the box's corners cost only
            their descriptors; beyond the thesis); the rest as :class:`KeypointDetector`.
    """

    def __init__(self, templates: dict[str, np.ndarray], method: str = "sift", ratio: float = 0.75,
                 min_matches: int = 4, crop: bool = True, margin: int = 0, region: str = "mask",
                 **detector_kw: Any):  # fmt: skip
        if not templates:
            raise ValueError("need at least one object template")
        if region not in ("mask", "crop"):
            raise ValueError(f"region must be 'mask' (keypoints of the mask) or 'crop' (of its bounding box), got {region!r}")
        if region == "crop" and not crop:
            raise ValueError("region='crop' needs crop=True (the crop is the mask's bounding box)")
        self.region = region
        self.dets = {n: KeypointDetector(t, method, ratio, min_matches, crop, **detector_kw)
                     for n, t in templates.items()}  # fmt: skip
        ref = next(iter(self.dets.values()))
        self.detector, self.matcher, self.crop = ref.detector, ref.matcher, bool(crop)
        self.ratio, self.min_matches = float(ratio), int(min_matches)
        if int(margin) < 0:
            raise ValueError(f"margin must be >= 0 px, got {margin}")
        self.margin = int(margin)

    def crop_box(self, mask: np.ndarray) -> tuple[tuple[int, int, int, int], tuple[int, int, int, int]]:
        """The region the detector processes for ``mask`` (H, W) bool: ``(v0, v1, u0, u1)`` of the crop (the mask's
        bounding box grown by ``margin``, clipped to the image; the whole image without ``crop``) and of the bounding
        box itself. The crop's area is what the scale space is built on (the cost, see ``AttentionSettings.budget_on``)."""
        H, W = mask.shape
        rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
        if not len(rows):
            raise ValueError("the mask selects no pixel (zero budget): use full-image processing")
        box = (int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
        if not self.crop:
            return (0, H, 0, W), box
        g = self.margin  # context around the box: whole descriptors at its border
        return (max(0, box[0] - g), min(H, box[1] + g), max(0, box[2] - g), min(W, box[3] + g)), box

    def features(self, image_rgb: np.ndarray, mask: np.ndarray | None = None):
        """Keypoints (as an (K, 2) array of image pixels) and descriptors of the image, or of the ``mask`` pixels only
        (the detector runs on the mask's bounding box grown by ``margin``: the scale space is not built for the rest
        of the image; with ``region="crop"`` every keypoint of the bounding box is kept)."""
        image_rgb = check_image(image_rgb)
        gray = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY) if mask is None else None
        off, m8 = np.zeros(2), None
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != image_rgb.shape[:2]:
                raise ValueError(f"mask shape {mask.shape} does not match the image {image_rgb.shape[:2]}")
            if not mask.any():
                raise ValueError("the mask selects no pixel (zero budget): use full-image processing")
            m8 = mask.view(np.uint8) if mask.dtype == bool else (mask != 0).view(np.uint8)
            if self.crop:
                (v0, v1, u0, u1), (b0, b1, c0, c1) = self.crop_box(mask)
                gray = cv2.cvtColor(np.ascontiguousarray(image_rgb[v0:v1, u0:u1]), cv2.COLOR_RGB2GRAY)
                if self.region == "crop":  # every keypoint of the bounding box (the margin is context only)
                    m8 = np.zeros((v1 - v0, u1 - u0), np.uint8)
                    m8[b0 - v0 : b1 - v0, c0 - u0 : c1 - u0] = 1
                else:
                    m8 = np.ascontiguousarray(m8[v0:v1, u0:u1])
                off = np.array([u0, v0], dtype=float)
            else:
                gray = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
            m8 = m8 * np.uint8(255)
        kps, desc = self.detector.detectAndCompute(gray, m8)
        pts = np.array([k.pt for k in kps], dtype=float).reshape(-1, 2) + off
        return pts, desc

    def detect(self, image_rgb: np.ndarray, mask: np.ndarray | None = None) -> dict[str, Detection]:
        """name -> :class:`Detection` (median of the matched keypoints) from one feature extraction."""
        pts, desc = self.features(image_rgb, mask)
        n, out = len(pts), {}
        for name, d in self.dets.items():
            if desc is None or n < 2:
                out[name] = Detection(False, np.full(2, np.nan), 0.0, np.zeros((0, 2)), n)
                continue
            pairs = self.matcher.knnMatch(desc, d.model, k=2)
            idx = [p[0].queryIdx for p in pairs if len(p) == 2 and p[0].distance < self.ratio * p[1].distance]
            good = pts[idx].reshape(-1, 2)
            found = len(idx) >= self.min_matches
            out[name] = Detection(found, np.median(good, 0) if found else np.full(2, np.nan), float(len(idx)), good, n)
        return out
