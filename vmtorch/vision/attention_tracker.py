"""Attention-driven detection of the scene objects for a control loop (thesis 5.3-5.4).

:class:`AttentionPipeline` runs one stereo pass of attended processing with per-stage timing (thesis Tables 5.1-5.4):

=================  ===============================================  =============================================
stage              peripersonal space-primed                        motor plans-primed
=================  ===============================================  =============================================
``infer``          attention parameters ``g(q_head)`` (Eq. 5.3)     planned palm path through ``f_i`` (Eq. 5.6)
``landscape``      Gaussian inside 3 sigma (Eqs. 5.4-5.5, 5.10)     triangular-kernel smoothing (Eqs. 5.7-5.9)
``select``         histogram: Gibbs anchors; keypoints: threshold   (same)
``process``        the detector on the anchors' windows / the mask  (same)
=================  ===============================================  =============================================

``kind="full"`` is the baseline: the same detector on the whole image (``process`` only).

Fallbacks (documented, flagged in the :class:`StereoPass`): a head configuration outside the attention network's
training range (more than ``range_tol_rad``; ``out_of_range="flag"`` uses the extrapolated landscape instead), a
landscape that is zero on an image (the ellipse or the path outside the view) or a
missing path -> full-image processing of that camera.

:class:`AttentionTracker` is the peripersonal -> motor plans switch of 5.3.2 for the controller loop: peripersonal
attention bootstraps the first detection of the target; once the target has been seen in both cameras and a planned
path is available (the reach has started), motor plans-primed attention takes over; after ``lost_after`` cycles
without the target it falls back to peripersonal attention.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import torch

from vmtorch.vision.attention import EmptyAttentionError, ProcessingBudget, gibbs_sample, threshold_by_budget
from vmtorch.vision.detectors import Detection, MultiHistogramDetector, MultiKeypointDetector, check_image

__all__ = ["AttentionSettings", "AttentionPipeline", "AttentionTracker", "StereoPass", "clusters", "KINDS", "DETECTORS"]

KINDS = ("full", "peripersonal", "motor")
DETECTORS = ("histogram", "keypoints")
STAGES = ("infer", "landscape", "select", "process")


@dataclass
class AttentionSettings:
    """n_windows: scanning windows per image (thesis 50); mix: pi of Eq. 5.10 for the histogram detector's
    peripersonal landscape (thesis 0.2); sigma: cut-off (3); bandwidth, kernel: Eqs. 5.7-5.9; pixel_fraction: the
    keypoint detector's time budget as a fraction of its measured full-image time (thesis: 30 % of the pixels);
    threshold_subsample: grid step of the threshold selection; n_chains: Gibbs chains; range_tol_rad: tolerance of
    the head range check; out_of_range: ``full`` (fall back to full-image processing for a head configuration
    outside the training range) or ``flag`` (use the network's extrapolation, flagged in the pass); motor_mix:
    weight of the peripersonal Gaussian mixed into the motor plans landscape (None: the pure motor landscape of the
    thesis; both parts normalised to unit mass first; attends objects off the planned path); lost_after: tracker cycles without the target before it returns to peripersonal."""

    n_windows: int = 50
    mix: float | None = 0.2
    sigma: float = 3.0
    bandwidth: tuple[float, float] = (20.0, 20.0)
    kernel: str = "triangular"
    pixel_fraction: float = 0.3
    threshold_subsample: int = 1
    n_chains: int = 1
    range_tol_rad: float = 0.02
    out_of_range: str = "full"
    motor_mix: float | None = None
    lost_after: int = 5

    def __post_init__(self):
        if self.motor_mix is not None and not 0.0 <= float(self.motor_mix) <= 1.0:
            raise ValueError(f"motor_mix must be in [0, 1] or None, got {self.motor_mix}")
        if self.out_of_range not in ("full", "flag"):
            raise ValueError(f"out_of_range must be 'full' (fall back to full-image processing) or 'flag' (use the "
                             f"extrapolated landscape, flagged), got {self.out_of_range!r}")
        if int(self.n_windows) < 1:
            raise ValueError(f"n_windows must be >= 1, got {self.n_windows}")
        if not 0.0 < float(self.pixel_fraction) <= 1.0:
            raise ValueError(f"pixel_fraction must be in (0, 1], got {self.pixel_fraction}")
        self.bandwidth = tuple(float(b) for b in self.bandwidth)


@dataclass
class StereoPass:
    """detections: per camera (left, right) name -> :class:`Detection`; times_s: stage -> seconds (both cameras);
    anchors / masks: per camera (None where not used); landscapes: (2, H, W) or None; fallback: per camera, True
    where full-image processing was used instead; out_of_range: the head configuration was outside the training
    range; path_uv: (2, T, 2) projected path (motor) or None."""

    kind: str
    detector: str
    detections: list[dict[str, Detection]]
    times_s: dict[str, float]
    anchors: list[np.ndarray | None] = field(default_factory=lambda: [None, None])
    masks: list[np.ndarray | None] = field(default_factory=lambda: [None, None])
    landscapes: np.ndarray | None = None
    fallback: list[bool] = field(default_factory=lambda: [False, False])
    out_of_range: bool = False
    path_uv: np.ndarray | None = None

    @property
    def total_s(self) -> float:
        return float(sum(self.times_s.values()))


class AttentionPipeline:
    """One stereo pass of attended (or full-image) detection with per-stage timing (module docstring).

    Args:
        attention: :class:`~vmtorch.models.attention.PeripersonalAttentionNet`; projection:
            :class:`~vmtorch.models.projection.StereoProjectionNet`.
        histogram, keypoints: the detectors (either may be None if unused).
        settings: :class:`AttentionSettings` or a mapping of its fields; seed: Gibbs sampler seed.
        image_shape: (H, W) of the camera images.
    """

    def __init__(self, attention, projection, histogram: MultiHistogramDetector | None = None,
                 keypoints: MultiKeypointDetector | None = None, settings: AttentionSettings | Mapping | None = None,
                 seed: int = 0, image_shape: tuple[int, int] = (240, 320)):  # fmt: skip
        self.att, self.proj = attention, projection
        self.hist, self.kp = histogram, keypoints
        self.s = settings if isinstance(settings, AttentionSettings) else AttentionSettings(**dict(settings or {}))
        self.rng = np.random.default_rng(int(seed))
        self.shape = (int(image_shape[0]), int(image_shape[1]))
        self.budget: ProcessingBudget | None = None
        self.n_pixels: int | None = None

    # ------------------------------------------------------------------ start-up
    def measure_budget(self, image_rgb: np.ndarray, repeats: int = 5) -> int:
        """Cost per pixel of the keypoint detector on a full image (thesis 5.3.1, measured at start-up) and the
        pixel budget: ``pixel_fraction`` of the full-image time."""
        if self.kp is None:
            raise ValueError("no keypoint detector to measure")
        image_rgb = check_image(image_rgb, self.shape)
        self.budget = ProcessingBudget.measure(self.kp.features, image_rgb, n_units=image_rgb.shape[0] * image_rgb.shape[1],
                                               repeats=repeats)  # fmt: skip
        self.n_pixels = self.budget.units(self.s.pixel_fraction * self.budget.measured_s)
        return self.n_pixels

    # ------------------------------------------------------------------ one pass
    def _detect(self, detector: str, image: np.ndarray, anchors=None, mask=None) -> dict[str, Detection]:
        if detector == "histogram":
            if self.hist is None:
                raise ValueError("no histogram detector configured")
            return self.hist.detect(image, anchors)
        if self.kp is None:
            raise ValueError("no keypoint detector configured")
        return self.kp.detect(image, mask)

    def run(self, images: np.ndarray, q_proj: Any, kind: str, detector: str, path: Any = None) -> StereoPass:
        """One stereo pass. ``images`` (2, H, W, 3) uint8 (left, right); ``q_proj`` (9,) torso + head [rad];
        ``path`` (T, 3) planned palm positions [m] (motor plans only)."""
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        if detector not in DETECTORS:
            raise ValueError(f"detector must be one of {DETECTORS}, got {detector!r}")
        images = np.asarray(images)
        if images.ndim != 4 or images.shape[0] != 2:
            raise ValueError(f"images must be a stereo pair (2, H, W, 3), got shape {images.shape}")
        for im in images:
            check_image(im, self.shape)
        q = torch.as_tensor(np.asarray(q_proj, float), dtype=torch.float32).reshape(-1)
        if q.shape != (9,) or not torch.isfinite(q).all():
            raise ValueError(f"q_proj must be 9 finite joint angles (torso 3 + head 6) [rad], got {tuple(q.shape)}")
        times = dict.fromkeys(STAGES, 0.0)
        out = StereoPass(kind, detector, [{}, {}], times)
        todo = [0, 1]  # cameras still needing full-image processing
        if kind != "full" and detector == "keypoints" and self.n_pixels is None:
            self.measure_budget(images[0])
        if kind == "peripersonal":
            q_head = q[3:][None]
            out.out_of_range = bool(self.att.out_of_range(q_head, self.s.range_tol_rad)[0])
            if not out.out_of_range or self.s.out_of_range == "flag":
                todo = self._attended(out, images, self._peripersonal(q_head, detector, times), detector)
        elif kind == "motor" and path is not None:
            lams = self._motor(torch.as_tensor(np.asarray(path, float), dtype=torch.float32), q, times, out)
            todo = self._attended(out, images, lams, detector)
        for j in todo:  # baseline or fallback
            t0 = time.perf_counter()
            out.detections[j] = self._detect(detector, images[j])
            times["process"] += time.perf_counter() - t0
            out.fallback[j] = kind != "full"
        return out

    @torch.no_grad()
    def _peripersonal(self, q_head: torch.Tensor, detector: str, times: dict) -> list[np.ndarray]:
        from vmtorch.models.attention import gaussian_landscape

        t0 = time.perf_counter()
        mu, L = self.att(q_head)
        t1 = time.perf_counter()
        mix = self.s.mix if detector == "histogram" else None
        lams = [gaussian_landscape(mu[0, j], L[0, j], self.shape, self.s.sigma, mix).numpy() for j in range(2)]
        t2 = time.perf_counter()
        times["infer"] += t1 - t0
        times["landscape"] += t2 - t1
        return lams

    @torch.no_grad()
    def _motor(self, path: torch.Tensor, q: torch.Tensor, times: dict, out: StereoPass) -> list[np.ndarray]:
        from vmtorch.models.attention import kernel_landscape

        t0 = time.perf_counter()
        uv = self.proj.project(path, q)  # (T, 2, 2)
        t1 = time.perf_counter()
        lams = [kernel_landscape(uv[:, j], self.shape, self.s.bandwidth, self.s.kernel).numpy() for j in range(2)]
        t2 = time.perf_counter()
        times["infer"] += t1 - t0
        times["landscape"] += t2 - t1
        out.path_uv = uv.permute(1, 0, 2).numpy()
        w = self.s.motor_mix
        if w:
            q_head = q[3:][None]
            out.out_of_range = bool(self.att.out_of_range(q_head, self.s.range_tol_rad)[0])
            if not out.out_of_range or self.s.out_of_range == "flag":
                peri = self._peripersonal(q_head, "keypoints", times)  # pure Gaussians (no uniform part)
                t3 = time.perf_counter()
                for j in range(2):
                    m, g = lams[j].sum(), peri[j].sum()
                    if m > 0 and g > 0:
                        lams[j] = (1.0 - w) * lams[j] / m + w * peri[j] / g
                    elif g > 0:
                        lams[j] = peri[j]
                times["landscape"] += time.perf_counter() - t3
        return lams

    def _attended(self, out: StereoPass, images: np.ndarray, lams: list[np.ndarray], detector: str) -> list[int]:
        out.landscapes = np.stack(lams)
        todo = []
        for j in range(2):
            t0 = time.perf_counter()
            try:
                if detector == "histogram":
                    a = gibbs_sample(lams[j], self.s.n_windows, self.rng, n_chains=self.s.n_chains)
                    out.anchors[j] = a
                else:
                    m = threshold_by_budget(lams[j], self.n_pixels, self.s.threshold_subsample).mask
                    out.masks[j] = m
            except EmptyAttentionError:
                out.times_s["select"] += time.perf_counter() - t0
                todo.append(j)
                continue
            t1 = time.perf_counter()
            out.detections[j] = self._detect(detector, images[j], anchors=out.anchors[j], mask=out.masks[j])
            t2 = time.perf_counter()
            out.times_s["select"] += t1 - t0
            out.times_s["process"] += t2 - t1
        return todo


class AttentionTracker:
    """The peripersonal -> motor plans switch (thesis 5.3.2) as a per-cycle component for the controller loop.

    ``step(images, q_proj, path)`` returns the :class:`StereoPass` of the cycle; ``mode`` is the attention used for
    the *next* cycle. The target estimate per camera is the detection's ``uv`` (None where not found); the controller
    triangulates them like its segmentation centroids.

    Args:
        pipeline: an :class:`AttentionPipeline`; detector: ``histogram`` | ``keypoints``;
        target: name of the target object's model in the detector.
    """

    def __init__(self, pipeline: AttentionPipeline, detector: str = "histogram", target: str = "target",
                 robust_px: float | None = None):  # fmt: skip
        if detector not in DETECTORS:
            raise ValueError(f"detector must be one of {DETECTORS}, got {detector!r}")
        if robust_px is not None and not float(robust_px) > 0:
            raise ValueError(f"robust_px must be > 0 or None, got {robust_px}")
        self.p, self.detector, self.target = pipeline, detector, target
        self.robust_px = None if robust_px is None else float(robust_px)
        self.reset()

    def reset(self) -> None:
        self.mode, self.n_lost, self.history = "peripersonal", 0, []

    def step(self, images: np.ndarray, q_proj: Any, path: Any = None) -> StereoPass:
        kind = self.mode if (self.mode != "motor" or path is not None) else "peripersonal"
        res = self.p.run(images, q_proj, kind, self.detector, path)
        seen = [bool(d.get(self.target) is not None and d[self.target].found) for d in res.detections]
        self.history.append(kind)
        if all(seen):
            self.n_lost = 0
            self.mode = "motor"  # bootstrapped: the planned movement guides the next cycles
        else:
            self.n_lost += 1
            if self.mode == "motor" and self.n_lost >= self.p.s.lost_after:
                self.mode = "peripersonal"
        return res

    def target_uv(self, res: StereoPass) -> list[np.ndarray | None]:
        """Per camera (left, right): the target's pixel estimate, or None. With ``robust_px`` the mean of the
        positives within ``robust_px`` of the densest one (the positive with the most others that close), so that
        positives on a same-colour object elsewhere do not pull the estimate; else the detection's own estimate."""
        out = []
        for d in res.detections:
            det = d.get(self.target)
            if det is None or not det.found:
                out.append(None)
            elif self.robust_px is None or len(det.positives) < 3:
                out.append(det.uv)
            else:
                out.append(clusters(det.positives, self.robust_px, 1)[0][0])
        return out

    def target_candidates(self, res: StereoPass, max_k: int = 3) -> list[list[tuple[np.ndarray, int]]]:
        """Per camera: up to ``max_k`` clusters ``(centre, size)`` of the target's positives (see :func:`clusters`;
        radius ``robust_px``, 30 px if unset), biggest first; empty where the target was not detected."""
        r = self.robust_px or 30.0
        return [clusters(d[self.target].positives, r, max_k) if self.target in d and d[self.target].found else []
                for d in res.detections]  # fmt: skip


def clusters(points: np.ndarray, radius: float, max_k: int = 3) -> list[tuple[np.ndarray, int]]:
    """Greedy clusters of positives (K, 2): the point with the most others within ``radius``, the mean of those, then
    the same among the rest; up to ``max_k`` ``(centre (2,), size)``, biggest first."""
    p = np.asarray(points, float).reshape(-1, 2)
    out = []
    left = np.ones(len(p), bool)
    while left.any() and len(out) < int(max_k):
        q = p[left]
        near = np.linalg.norm(q[:, None] - q[None], axis=-1) <= radius  # (K, K)
        i = int(near.sum(1).argmax())
        members = near[i]
        out.append((q[members].mean(0), int(members.sum())))
        idx = np.flatnonzero(left)
        left[idx[members]] = False
    return out
