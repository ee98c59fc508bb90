"""Colour-blob segmentation of camera images (thesis Sec. 3.2.4, "Robot vision system").

The thesis converts each 320x240 camera image into a 150x150 **log-polar** image (after Metta et al.,
2004), segments it pixel by pixel by colour, cleans the mask with binary morphology, groups it into
blobs, and back-projects the centroid of the biggest blob into the original image coordinates. This
module implements that pipeline with OpenCV, plus a full-image (Cartesian) variant used as the
reference and for speed comparisons.

Log-polar geometry (``cv2.warpPolar`` with ``cv2.WARP_POLAR_LOG``)
-------------------------------------------------------------------
For a log-polar image of ``W_lp`` columns (radius) and ``H_lp`` rows (angle), OpenCV samples the
Cartesian point::

    r(rho)   = exp(rho * K_mag) - 1,      K_mag   = log(max_radius) / W_lp
    phi(row) = row * K_ang,               K_ang   = 2 pi / H_lp
    (x, y)   = centre + r * (cos phi, sin phi)

(checked against ``cv2.warpPolar`` itself in ``tests/test_segmentation.py``). Near the centre the
mapping over-samples the image (a log-polar pixel covers less than one camera pixel for
r < ~28 px with the default 150x150 / 200 px set-up); in the periphery it under-samples (at r = 100 px
one log-polar pixel spans ~3.6 px radially and ~4.2 px tangentially). This is the non-uniform acuity
the thesis relies on: precise at the fixation point, coarse in the periphery.

Centroid back-projection (why not just map the log-polar centroid)
--------------------------------------------------------------------
The centroid of a blob computed in (rho, row) coordinates is *not* the Cartesian centroid: rho is
logarithmic and the log-polar pixels have very different Cartesian areas. We therefore map every
blob pixel back to its Cartesian sample position (x, y) and weight it by the Cartesian area it
stands for, the Jacobian of the map::

    dA = r * dr * dphi ~ r * (r + 1) * K_mag * K_ang          (per log-polar pixel)

(computed exactly as the area of the annular sector of half a pixel either side of the sample)

so that ``centroid = sum(dA * (x, y)) / sum(dA)`` and ``area_px = sum(dA)`` are Riemann sums of the
Cartesian integrals over the blob. "Biggest blob" is likewise measured by Cartesian area, so a small
noise blob at the fovea (many log-polar pixels) does not beat a larger target in the periphery.
Measured accuracy (``tests/test_segmentation.py``, discs drawn by ``cv2.circle`` at sub-pixel
centres): a disc of radius 6 px within 40 px of the centre is located within 0.5 px (median ~0.1 px);
within 100 px of the centre within ~2 px (median ~0.35 px); a 10 px disc out to 150 px within ~2 px.
The full-image variant is within ~0.3 px everywhere (the rasterisation of ``cv2.circle`` itself).

The angle axis is periodic (row 0 and row H_lp-1 are neighbours), so components touching both ends
of the angle axis are merged; otherwise a blob straddling the positive x axis of the image (phi = 0)
would be split in two.

Colours are thresholded in HSV (OpenCV ranges: H in [0, 180), S and V in [0, 255]); a colour may
have several ranges (red wraps around H = 0). The thesis used RGB thresholds; HSV is more robust to
the shading of the pybullet renderer and is what the configs in ``configs/vision/`` give.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import cv2
import numpy as np

from vmtorch.vision.detectors import check_image

__all__ = [
    "BlobNotFoundError",
    "ColorSpec",
    "Blob",
    "color_mask",
    "LogPolarSegmenter",
    "FullImageSegmenter",
    "build_segmenter",
    "color_specs_from_config",
]


class BlobNotFoundError(RuntimeError):
    """Asked for the centroid of a blob that was not found."""


@dataclass(frozen=True)
class ColorSpec:
    """HSV colour class of one object.

    Attributes:
        name: object name (e.g. ``"target"``).
        hsv_ranges: one or more inclusive ``(lower, upper)`` HSV triples in OpenCV uint8 ranges
            (H in [0, 179], S, V in [0, 255]); a pixel belongs to the colour if it lies in any range.
    """

    name: str
    hsv_ranges: tuple[tuple[tuple[int, int, int], tuple[int, int, int]], ...]

    def __post_init__(self) -> None:
        if not self.hsv_ranges:
            raise ValueError(f"colour spec {self.name!r} has no HSV range")
        for lo, hi in self.hsv_ranges:
            if len(lo) != 3 or len(hi) != 3:
                raise ValueError(f"colour spec {self.name!r}: HSV bounds need 3 values, got {lo}, {hi}")
            for k, (a, b, top) in enumerate(zip(lo, hi, (179, 255, 255))):
                if not (0 <= a <= top and 0 <= b <= top):
                    raise ValueError(
                        f"colour spec {self.name!r}: HSV channel {k} bounds {a}..{b} outside 0..{top}"
                    )
                if a > b:
                    raise ValueError(
                        f"colour spec {self.name!r}: HSV channel {k} lower {a} > upper {b} "
                        "(split a wrapping hue into two ranges)"
                    )

    @classmethod
    def from_config(cls, name: str, cfg: Mapping[str, Any] | Sequence[Any]) -> "ColorSpec":
        """Build from ``{hsv_ranges: [[[h,s,v],[h,s,v]], ...]}`` (or the bare list of ranges)."""
        ranges = cfg.get("hsv_ranges") if isinstance(cfg, Mapping) else cfg
        if ranges is None or len(ranges) == 0:
            raise ValueError(f"colour spec {name!r} has no hsv_ranges")
        out = []
        for rng in ranges:
            if len(rng) != 2:
                raise ValueError(f"colour spec {name!r}: each range is [lower, upper], got {list(rng)}")
            out.append((tuple(int(v) for v in rng[0]), tuple(int(v) for v in rng[1])))
        return cls(name=str(name), hsv_ranges=tuple(out))


def color_specs_from_config(cfg: Mapping[str, Any]) -> dict[str, ColorSpec]:
    """``{name: {hsv_ranges: ...}}`` -> ``{name: ColorSpec}``."""
    if not cfg:
        raise ValueError("no colour specs given")
    return {str(k): ColorSpec.from_config(str(k), v) for k, v in cfg.items()}


@dataclass(frozen=True)
class Blob:
    """Result of segmenting one object in one image.

    ``found`` is explicit: when no blob passes ``min_area_px`` the centroid is NaN and
    :attr:`uv` raises :class:`BlobNotFoundError` instead of returning a silent (0, 0).

    Attributes:
        found: a blob of at least ``min_area_px`` was found.
        u, v: centroid in image pixels (u = column, v = row; pixel centres at integers), NaN if not found.
        area_px: Cartesian area of the biggest blob in camera pixels (0 if nothing was segmented).
        n_blobs: number of connected blobs after morphology (before the area threshold).
        mask: the cleaned binary mask of the biggest blob in the processing domain (log-polar or
            Cartesian), kept for plots; ``None`` when not found.
    """

    found: bool
    u: float
    v: float
    area_px: float
    n_blobs: int
    mask: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def uv(self) -> np.ndarray:
        """Centroid ``(2,)`` = (u, v) in pixels; raises :class:`BlobNotFoundError` if not found."""
        if not self.found:
            raise BlobNotFoundError(f"no blob found (n_blobs={self.n_blobs}, area_px={self.area_px:.1f})")
        return np.array([self.u, self.v], dtype=np.float64)


def _check_image(image: np.ndarray, size: tuple[int, int] | None = None) -> None:
    check_image(image)  # an RGB uint8 (H, W, 3) array; ``size`` is (W, H) here, as the segmenters take it
    if size is not None and (image.shape[1], image.shape[0]) != tuple(size):
        raise ValueError(
            f"image is {image.shape[1]}x{image.shape[0]} (WxH), segmenter was built for {size[0]}x{size[1]}"
        )


def _check_spec(spec: ColorSpec) -> None:
    if not isinstance(spec, ColorSpec):
        raise ValueError(f"spec must be a ColorSpec, got {type(spec).__name__}")


def color_mask(image_rgb: np.ndarray, spec: ColorSpec) -> np.ndarray:
    """Pixel-wise colour segmentation.

    Args:
        image_rgb: ``(H, W, 3)`` uint8 RGB.
        spec: colour class.
    Returns:
        ``(H, W)`` uint8 mask, 255 where the pixel's HSV value lies in one of the spec's ranges.
    """
    _check_image(image_rgb)
    _check_spec(spec)
    return _hsv_mask(cv2.cvtColor(image_rgb, cv2.COLOR_RGB2HSV), spec)


def _hsv_mask(hsv: np.ndarray, spec: ColorSpec) -> np.ndarray:
    """``(H, W, 3)`` uint8 HSV -> ``(H, W)`` uint8 mask of ``spec``."""
    mask = np.zeros(hsv.shape[:2], np.uint8)
    for lo, hi in spec.hsv_ranges:
        mask |= cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8))
    return mask


def _kernel(size: int) -> np.ndarray | None:
    if size < 0:
        raise ValueError(f"morphology kernel size must be >= 0, got {size}")
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)) if size > 1 else None


def _morphology(mask: np.ndarray, open_k: np.ndarray | None, close_k: np.ndarray | None) -> np.ndarray:
    """Opening removes speckle outliers, closing fills small holes (thesis: "binary morphological operations")."""
    if open_k is not None:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, open_k)
    if close_k is not None:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, close_k)
    return mask


def _check_near(near_uv, max_px) -> np.ndarray | None:
    if near_uv is None:
        if max_px is not None:
            raise ValueError("max_px needs near_uv (the pixel the blob must be near)")
        return None
    near = np.asarray(near_uv, float).reshape(-1)
    if near.shape != (2,) or not np.all(np.isfinite(near)):
        raise ValueError(f"near_uv must be a finite (u, v) pixel, got {near_uv!r}")
    if max_px is not None and not (np.isfinite(max_px) and max_px > 0):
        raise ValueError(f"max_px must be a positive number of pixels, got {max_px}")
    return near


def _choose(areas: np.ndarray, centroids: np.ndarray, min_area: float, near: np.ndarray | None,
            max_px: float | None) -> int | None:
    """Index of the chosen component: the biggest, or (``near``) the one nearest ``near`` among those of at least
    ``min_area`` (and within ``max_px``); None when ``near`` is given and no component qualifies."""
    if near is None:
        return int(np.argmax(areas))
    d = np.linalg.norm(np.asarray(centroids, float) - near, axis=1)
    ok = (areas >= min_area) & np.isfinite(d) & (d <= (np.inf if max_px is None else max_px))
    return int(np.flatnonzero(ok)[np.argmin(d[ok])]) if ok.any() else None


class _SegmenterBase:
    def __init__(self, open_kernel_px: int, close_kernel_px: int, min_area_px: float) -> None:
        if min_area_px < 0 or not np.isfinite(min_area_px):
            raise ValueError(f"min_area_px must be finite and >= 0, got {min_area_px}")
        self.open_kernel_px = int(open_kernel_px)
        self.close_kernel_px = int(close_kernel_px)
        self._open_k = _kernel(self.open_kernel_px)
        self._close_k = _kernel(self.close_kernel_px)
        self.min_area_px = float(min_area_px)

    def _prepare(self, image_rgb: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        """Checked RGB image -> HSV image in the processing domain."""
        raise NotImplementedError

    def _segment_hsv(self, hsv: np.ndarray, spec: ColorSpec, near: np.ndarray | None = None,
                     max_px: float | None = None) -> Blob:  # pragma: no cover - abstract
        raise NotImplementedError

    def segment(self, image_rgb: np.ndarray, spec: ColorSpec, near_uv: Sequence[float] | None = None,
                max_px: float | None = None) -> Blob:
        """Biggest blob of colour ``spec`` in ``image_rgb`` ``(H, W, 3)`` uint8 RGB.

        ``near_uv`` (u, v): instead the blob (of at least ``min_area_px``) whose centroid is nearest that pixel,
        e.g. the object's centroid in the previous frame, so that a bigger blob of the same colour elsewhere (a
        distractor, while the object is partly hidden) is not taken; with ``max_px`` only blobs within that
        distance count (none: not found)."""
        _check_spec(spec)
        near = _check_near(near_uv, max_px)
        return self._segment_hsv(self._prepare(image_rgb), spec, near, max_px)

    def segment_all(self, image_rgb: np.ndarray, specs: Mapping[str, ColorSpec]) -> dict[str, Blob]:
        """Segment several objects in one image, ``{name: Blob}`` (the image is mapped and converted once)."""
        if not specs:
            raise ValueError("no colour specs given")
        for spec in specs.values():
            _check_spec(spec)
        hsv = self._prepare(image_rgb)
        return {name: self._segment_hsv(hsv, spec) for name, spec in specs.items()}


class FullImageSegmenter(_SegmenterBase):
    """Colour segmentation on the full-resolution Cartesian image (reference variant).

    Threshold -> open/close -> ``cv2.connectedComponentsWithStats`` -> biggest component; its
    centroid (mean of pixel centres) is the blob position.
    """

    def __init__(self, open_kernel_px: int = 3, close_kernel_px: int = 3, min_area_px: float = 4.0) -> None:
        super().__init__(open_kernel_px, close_kernel_px, min_area_px)

    def _prepare(self, image_rgb: np.ndarray) -> np.ndarray:
        _check_image(image_rgb)
        return cv2.cvtColor(image_rgb, cv2.COLOR_RGB2HSV)

    def _segment_hsv(self, hsv: np.ndarray, spec: ColorSpec, near: np.ndarray | None = None,
                     max_px: float | None = None) -> Blob:
        mask = _morphology(_hsv_mask(hsv, spec), self._open_k, self._close_k)
        n, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n <= 1:
            return Blob(False, float("nan"), float("nan"), 0.0, 0)
        areas = stats[1:, cv2.CC_STAT_AREA].astype(float)
        best = _choose(areas, centroids[1:], self.min_area_px, near, max_px)
        if best is None:
            return Blob(False, float("nan"), float("nan"), float(areas.max()), n - 1)
        best += 1
        area = float(stats[best, cv2.CC_STAT_AREA])
        if area < self.min_area_px:
            return Blob(False, float("nan"), float("nan"), area, n - 1)
        u, v = centroids[best]
        return Blob(True, float(u), float(v), area, n - 1, mask=(labels == best))


class LogPolarSegmenter(_SegmenterBase):
    """Thesis Sec. 3.2.4 segmentation in a log-polar image (default 150x150).

    Args:
        image_size: ``(W, H)`` of the camera images, default (320, 240).
        logpolar_size: ``(W_lp, H_lp)`` = (radius bins, angle bins), default (150, 150).
        center: ``(x, y)`` centre of the log-polar map in pixels; default ``(W/2, H/2)`` = (160, 120),
            the principal point of the iCub simulator cameras.
        max_radius: radius of the mapped disc in pixels; default the half diagonal (200 px for
            320x240), so the whole field of view is kept (the corners beyond ~192 px are lost to the
            ``exp(rho) - 1`` sampling of OpenCV).
        open_kernel_px, close_kernel_px: elliptical kernels of the opening/closing applied in the
            log-polar image (0 or 1 disables).
        min_area_px: smallest Cartesian area (camera pixels) accepted as a detection.
    """

    def __init__(
        self,
        image_size: Sequence[int] = (320, 240),
        logpolar_size: Sequence[int] = (150, 150),
        center: Sequence[float] | None = None,
        max_radius: float | None = None,
        open_kernel_px: int = 3,
        close_kernel_px: int = 3,
        min_area_px: float = 4.0,
    ) -> None:
        super().__init__(open_kernel_px, close_kernel_px, min_area_px)
        if len(image_size) != 2 or min(image_size) <= 0:
            raise ValueError(f"image_size must be (W, H) > 0, got {image_size}")
        if len(logpolar_size) != 2 or min(logpolar_size) < 2:
            raise ValueError(f"logpolar_size must be (W_lp, H_lp) >= 2, got {logpolar_size}")
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.logpolar_size = (int(logpolar_size[0]), int(logpolar_size[1]))
        w, h = self.image_size
        self.center = (float(w) / 2, float(h) / 2) if center is None else (float(center[0]), float(center[1]))
        self.max_radius = float(np.hypot(w / 2, h / 2)) if max_radius is None else float(max_radius)
        if not self.max_radius > 1.0:
            raise ValueError(f"max_radius must be > 1 px, got {self.max_radius}")
        self._build_maps()

    def _build_maps(self) -> None:
        """Cartesian sample position and area weight of every log-polar pixel (see module docstring)."""
        w_lp, h_lp = self.logpolar_size
        k_mag = np.log(self.max_radius) / w_lp
        k_ang = 2.0 * np.pi / h_lp
        r = np.exp(np.arange(w_lp) * k_mag) - 1.0  # (W_lp,)
        phi = np.arange(h_lp) * k_ang  # (H_lp,)
        self.map_x = self.center[0] + r[None, :] * np.cos(phi)[:, None]  # (H_lp, W_lp)
        self.map_y = self.center[1] + r[None, :] * np.sin(phi)[:, None]  # (H_lp, W_lp)
        # Cartesian area represented by each log-polar pixel: the annular sector between the radii
        # half a pixel either side of the sample, dA = K_ang / 2 * (r(rho + 1/2)^2 - r(rho - 1/2)^2)
        # (~ r dr dphi with dr = (r + 1) K_mag drho), so the weights sum to pi r(W_lp - 1/2)^2 exactly.
        r_hi = np.exp((np.arange(w_lp) + 0.5) * k_mag) - 1.0
        r_lo = np.clip(np.exp((np.arange(w_lp) - 0.5) * k_mag) - 1.0, 0.0, None)
        self.area_weight = np.broadcast_to((0.5 * k_ang * (r_hi**2 - r_lo**2))[None, :], (h_lp, w_lp)).copy()
        w, h = self.image_size
        # Samples outside the camera image carry no information (warpPolar fills them with 0).
        self.valid = (
            (self.map_x >= -0.5) & (self.map_x <= w - 0.5) & (self.map_y >= -0.5) & (self.map_y <= h - 0.5)
        )
        self._valid_u8 = self.valid.astype(np.uint8) * 255
        # cv2.warpPolar rebuilds these maps on every call (~1 ms); remapping with the cached maps gives the same
        # image (tests/test_segmentation.py compares the two) in a fraction of the time.
        self._remap = cv2.convertMaps(self.map_x.astype(np.float32), self.map_y.astype(np.float32), cv2.CV_16SC2)

    def to_logpolar(self, image: np.ndarray) -> np.ndarray:
        """Camera image ``(H, W, C)`` -> log-polar image ``(H_lp, W_lp, C)`` (rows = angle, cols = log radius).

        The ``cv2.warpPolar(..., WARP_POLAR_LOG)`` sampling, done with ``cv2.remap`` on the cached maps (see
        :meth:`to_logpolar_cv2` for the direct call; they agree to interpolation rounding)."""
        return cv2.remap(image, *self._remap, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def to_logpolar_cv2(self, image: np.ndarray) -> np.ndarray:
        """Reference: the same log-polar image straight from ``cv2.warpPolar`` (rebuilds its maps each call)."""
        return cv2.warpPolar(
            image,
            self.logpolar_size,
            self.center,
            self.max_radius,
            cv2.WARP_POLAR_LOG | cv2.INTER_LINEAR | cv2.WARP_FILL_OUTLIERS,
        )

    def to_cartesian(self, logpolar: np.ndarray) -> np.ndarray:
        """Inverse warp of a log-polar image back to ``(H, W, ...)`` camera pixels (for display)."""
        return cv2.warpPolar(
            logpolar,
            self.image_size,
            self.center,
            self.max_radius,
            cv2.WARP_POLAR_LOG | cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP | cv2.WARP_FILL_OUTLIERS,
        )

    @staticmethod
    def _merge_angle_wrap(labels: np.ndarray, n: int) -> np.ndarray:
        """Merge components that touch across the periodic angle axis (row 0 <-> row H_lp - 1)."""
        parent = np.arange(n)

        def find(a: int) -> int:
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        top, bottom = labels[0], labels[-1]
        if not (top.any() and bottom.any()):
            return labels
        # 8-connectivity across the seam: column c of row 0 touches columns c-1..c+1 of the last row.
        pairs = set()
        for shift in (-1, 0, 1):
            b = np.roll(bottom, shift)
            if shift == -1:
                b[-1] = 0
            elif shift == 1:
                b[0] = 0
            m = (top > 0) & (b > 0) & (top != b)
            pairs.update(zip(top[m].tolist(), b[m].tolist()))
        if not pairs:
            return labels
        for a, c in pairs:
            ra, rc = find(a), find(c)
            if ra != rc:
                parent[max(ra, rc)] = min(ra, rc)
        roots = np.array([find(i) for i in range(n)])
        return roots[labels]

    def _prepare(self, image_rgb: np.ndarray) -> np.ndarray:
        _check_image(image_rgb, self.image_size)
        return cv2.cvtColor(self.to_logpolar(image_rgb), cv2.COLOR_RGB2HSV)  # (H_lp, W_lp, 3)

    def _segment_hsv(self, hsv: np.ndarray, spec: ColorSpec, near: np.ndarray | None = None,
                     max_px: float | None = None) -> Blob:
        mask = _hsv_mask(hsv, spec) & self._valid_u8
        mask = _morphology(mask, self._open_k, self._close_k)
        n, labels = cv2.connectedComponents(mask, connectivity=8)
        if n <= 1:
            return Blob(False, float("nan"), float("nan"), 0.0, 0)
        labels = self._merge_angle_wrap(labels, n)
        ids = labels.ravel()
        w = self.area_weight.ravel()
        area = np.bincount(ids, weights=w, minlength=n)  # (n,) Cartesian area per label
        area[0] = -1.0  # background
        n_blobs = int(np.count_nonzero(np.bincount(ids, minlength=n)[1:]))
        best = int(np.argmax(area))
        if near is not None and area[best] >= self.min_area_px:  # centroids of all labels (area-weighted)
            ws = np.bincount(ids, weights=w, minlength=n)
            with np.errstate(invalid="ignore", divide="ignore"):
                cu = np.bincount(ids, weights=w * self.map_x.ravel(), minlength=n) / ws
                cv = np.bincount(ids, weights=w * self.map_y.ravel(), minlength=n) / ws
            pick = _choose(area[1:], np.stack([cu[1:], cv[1:]], 1), self.min_area_px, near, max_px)
            if pick is None:
                return Blob(False, float("nan"), float("nan"), float(area[best]), n_blobs)
            best = pick + 1
        if area[best] < self.min_area_px:
            return Blob(False, float("nan"), float("nan"), float(max(area[best], 0.0)), n_blobs)
        sel = ids == best
        ws = w[sel]
        u = float(np.dot(ws, self.map_x.ravel()[sel]) / ws.sum())
        v = float(np.dot(ws, self.map_y.ravel()[sel]) / ws.sum())
        return Blob(True, u, v, float(area[best]), n_blobs, mask=(labels == best))


def build_segmenter(cfg: Mapping[str, Any]) -> _SegmenterBase:
    """Segmenter from a ``configs/vision/*.yaml`` ``segmentation`` block.

    Keys: ``method`` (``logpolar`` | ``full``), ``logpolar_size``, ``center``, ``max_radius``,
    ``open_kernel_px``, ``close_kernel_px``, ``min_area_px``, ``image_size``.
    """
    method = cfg.get("method", "logpolar")
    common = dict(
        open_kernel_px=int(cfg.get("open_kernel_px", 3)),
        close_kernel_px=int(cfg.get("close_kernel_px", 3)),
        min_area_px=float(cfg.get("min_area_px", 4.0)),
    )
    if method == "full":
        return FullImageSegmenter(**common)
    if method == "logpolar":
        center = cfg.get("center")
        return LogPolarSegmenter(
            image_size=tuple(cfg.get("image_size", (320, 240))),
            logpolar_size=tuple(cfg.get("logpolar_size", (150, 150))),
            center=None if center is None else tuple(center),
            max_radius=cfg.get("max_radius"),
            **common,
        )
    raise ValueError(f"unknown segmentation method {method!r}; expected 'logpolar' or 'full'")
