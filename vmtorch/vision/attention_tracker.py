"""Attention-driven detection of the scene objects for a control loop (thesis 5.3-5.4).

:class:`AttentionPipeline` runs one stereo pass of attended processing with per-stage timing (thesis Tables 5.1-5.4):

=================  ===============================================  =============================================
stage              peripersonal space-primed                        motor plans-primed
=================  ===============================================  =============================================
``infer``          attention parameters ``g(q_proj)`` (Eq. 5.3)     planned palm path through ``f_i`` (Eq. 5.6)
``landscape``      Gaussian inside 3 sigma (Eqs. 5.4-5.5, 5.10)     triangular-kernel smoothing (Eqs. 5.7-5.9)
``select``         histogram: Gibbs anchors; keypoints: threshold   (same)
``process``        the detector on the anchors' windows / the mask  (same)
=================  ===============================================  =============================================

``kind="full"`` is the baseline: the same detector on the whole image (``process`` only).

Fallbacks (documented, flagged in the :class:`StereoPass`): a torso + head configuration outside the attention network's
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

from vmtorch.vision.attention import (EmptyAttentionError, ProcessingBudget, gibbs_sample, threshold_by_budget,
                                     threshold_by_crop_budget)
from vmtorch.vision.detectors import Detection, MultiHistogramDetector, MultiKeypointDetector, check_image

__all__ = ["AttentionSettings", "AttentionPipeline", "AttentionTracker", "StereoPass", "clusters", "hand_plan",
           "triangulate_learned", "ReachCheck", "plans_landscape", "KINDS", "DETECTORS"]

KINDS = ("full", "peripersonal", "motor")
CLOCKS = {"cpu": time.thread_time, "wall": time.perf_counter}
DETECTORS = ("histogram", "keypoints")
STAGES = ("infer", "landscape", "select", "process")


@dataclass
class AttentionSettings:
    """n_windows: scanning windows per image (thesis 50); mix: pi of Eq. 5.10 for the histogram detector's
    peripersonal landscape (thesis 0.2); sigma: cut-off (3); bandwidth, kernel: Eqs. 5.7-5.9; pixel_fraction: the
    keypoint detector's time budget as a fraction of its measured full-image time (thesis: 30 % of the pixels);
    threshold_subsample: grid step of the threshold selection; n_chains: Gibbs chains; range_tol_rad: tolerance of
    the torso + head range check; out_of_range: ``full`` (fall back to full-image processing for a configuration
    outside the training range) or ``flag`` (use the network's extrapolation, flagged in the pass); motor_mix:
    weight of the peripersonal Gaussian mixed into the motor plans landscape (None: the pure motor landscape of the
    thesis; both parts normalised to unit mass first; attends objects off the planned path); lost_after: tracker cycles without the target before it returns to peripersonal;
    max_overlap: None (the thesis' Gibbs sampler) or the largest fraction of a window's area that two histogram windows
    of a pass may share (inhibition of return within the pass, beyond the thesis:
    :func:`vmtorch.vision.attention.gibbs_sample`); budget_on: what the keypoint pixel budget counts -- ``mask`` (the
    thesis: the thresholded mask's pixels) or ``crop`` (the pixels the cropping detector processes: the mask's bounding
    box grown by the detector's ``margin``, :func:`vmtorch.vision.attention.threshold_by_crop_budget`; beyond the
    thesis); budget_fill: with ``budget_on="crop"``, a landscape whose support's box fits with budget to spare (motor
    plans) gets the spare budget as the pixels around that box (``threshold_by_crop_budget(fill=True)``; beyond the
    thesis); motor_pixel_fraction: the keypoint budget of the motor plans landscapes, a fraction of the full-image
    time like ``pixel_fraction`` (None: ``pixel_fraction``, the thesis' one budget for both kinds; the plans' compact
    landscape needs less than the peripersonal Gaussian, beyond the thesis)."""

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
    max_overlap: float | None = None
    budget_on: str = "mask"
    budget_fill: bool = False
    motor_pixel_fraction: float | None = None

    def __post_init__(self):
        if self.budget_on not in ("mask", "crop"):
            raise ValueError(f"budget_on must be 'mask' (the mask's pixels) or 'crop' (the processed crop's), "
                             f"got {self.budget_on!r}")
        if self.budget_fill and self.budget_on != "crop":
            raise ValueError("budget_fill needs budget_on='crop' (the spare budget is counted in crop pixels)")
        if self.max_overlap is not None and not 0.0 <= float(self.max_overlap) < 1.0:
            raise ValueError(f"max_overlap must be in [0, 1) or None, got {self.max_overlap}")
        if self.motor_mix is not None and not 0.0 <= float(self.motor_mix) <= 1.0:
            raise ValueError(f"motor_mix must be in [0, 1] or None, got {self.motor_mix}")
        if self.out_of_range not in ("full", "flag"):
            raise ValueError(f"out_of_range must be 'full' (fall back to full-image processing) or 'flag' (use the "
                             f"extrapolated landscape, flagged), got {self.out_of_range!r}")
        if int(self.n_windows) < 1:
            raise ValueError(f"n_windows must be >= 1, got {self.n_windows}")
        if not 0.0 < float(self.pixel_fraction) <= 1.0:
            raise ValueError(f"pixel_fraction must be in (0, 1], got {self.pixel_fraction}")
        if self.motor_pixel_fraction is not None and not 0.0 < float(self.motor_pixel_fraction) <= 1.0:
            raise ValueError(f"motor_pixel_fraction must be in (0, 1] or None, got {self.motor_pixel_fraction}")
        self.bandwidth = tuple(float(b) for b in self.bandwidth)


@dataclass
class StereoPass:
    """detections: per camera (left, right) name -> :class:`Detection`; times_s: stage -> seconds (both cameras);
    anchors / masks: per camera (None where not used); landscapes: (2, H, W) or None; fallback: per camera, True
    where full-image processing was used instead; out_of_range: the torso + head configuration was outside the training
    range; path_uv: (2, T, 2) projected path (motor: the first plan) or None; plans_uv: every plan's (2, T_k, 2);
    crop_px: per camera, the pixels the keypoint detector processed (its crop's area; the whole image in full-image
    mode)."""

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
    plans_uv: list[np.ndarray] | None = None
    crop_px: list[int | None] = field(default_factory=lambda: [None, None])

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
        clock: ``cpu`` -- the stages' CPU time of the calling thread (``time.thread_time``; the thesis' tables are CPU
            times, and a loaded machine's preemption does not enter; the detectors run single-threaded) -- or ``wall``
            (``time.perf_counter``).
    """

    def __init__(self, attention, projection, histogram: MultiHistogramDetector | None = None,
                 keypoints: MultiKeypointDetector | None = None, settings: AttentionSettings | Mapping | None = None,
                 seed: int = 0, image_shape: tuple[int, int] = (240, 320), clock: str = "cpu"):  # fmt: skip
        self.att, self.proj = attention, projection
        self.hist, self.kp = histogram, keypoints
        self.s = settings if isinstance(settings, AttentionSettings) else AttentionSettings(**dict(settings or {}))
        self.rng = np.random.default_rng(int(seed))
        self.shape = (int(image_shape[0]), int(image_shape[1]))
        self.budget: ProcessingBudget | None = None
        self.n_pixels: int | None = None  # keypoint budget [px] of the peripersonal landscapes ...
        self.n_pixels_motor: int | None = None  # ... and of the motor plans landscapes (motor_pixel_fraction)
        if clock not in CLOCKS:
            raise ValueError(f"clock must be one of {tuple(CLOCKS)}, got {clock!r}")
        self.clock = CLOCKS[clock]

    # ------------------------------------------------------------------ start-up
    def measure_budget(self, image_rgb: np.ndarray, repeats: int = 5) -> int:
        """Cost per pixel of the keypoint detector on a full image (thesis 5.3.1, measured at start-up) and the
        pixel budgets: ``pixel_fraction`` (peripersonal; returned) and ``motor_pixel_fraction`` (motor plans) of the
        full-image time."""
        if self.kp is None:
            raise ValueError("no keypoint detector to measure")
        image_rgb = check_image(image_rgb, self.shape)
        self.budget = ProcessingBudget.measure(self.kp.features, image_rgb, n_units=image_rgb.shape[0] * image_rgb.shape[1],
                                               repeats=repeats, clock=self.clock)  # fmt: skip
        self.set_budget_fractions(self.s.pixel_fraction, self.s.motor_pixel_fraction)
        return self.n_pixels

    def set_budget_fractions(self, peripersonal: float, motor: float | None = None) -> None:
        """The keypoint pixel budgets from the measured cost (``measure_budget`` first): ``peripersonal`` and
        ``motor`` (None: the same) fractions of the full-image time."""
        if self.budget is None:
            raise ValueError("measure_budget first: no measured cost per pixel")
        self.n_pixels = self.budget.units(float(peripersonal) * self.budget.measured_s)
        self.n_pixels_motor = self.n_pixels if motor is None else self.budget.units(float(motor) * self.budget.measured_s)

    def _window(self) -> int:
        """The histogram windows' side [px] (what the sampler's overlap option keeps apart)."""
        if self.hist is None:
            raise ValueError("no histogram detector configured")
        return int(getattr(self.hist, "ref", self.hist).window)

    # ------------------------------------------------------------------ one pass
    def _detect(self, detector: str, image: np.ndarray, anchors=None, mask=None) -> dict[str, Detection]:
        if detector == "histogram":
            if self.hist is None:
                raise ValueError("no histogram detector configured")
            return self.hist.detect(image, anchors)
        if self.kp is None:
            raise ValueError("no keypoint detector configured")
        return self.kp.detect(image, mask)

    def run(self, images: np.ndarray, q_proj: Any, kind: str, detector: str, path: Any = None,
            n_windows: int | None = None) -> StereoPass:
        """One stereo pass. ``images`` (2, H, W, 3) uint8 (left, right); ``q_proj`` (9,) torso + head [rad];
        ``path`` (motor plans only): one motor plan (T, 3) of root-frame positions [m] (e.g. the planned hand path),
        or a list of motor plans (T_k, 3) -- the landscape is then the sum of their landscapes (Eq. 5.7 per plan:
        each plan has unit mass), thesis 5.2.3 / 5.3.2 (the target's reach and the obstacles). ``n_windows``: this
        pass' number of histogram windows per image (default: the settings')."""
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
            q_in = q[None]  # torso + head: the attention network's input
            out.out_of_range = bool(self.att.out_of_range(q_in, self.s.range_tol_rad)[0])
            if not out.out_of_range or self.s.out_of_range == "flag":
                todo = self._attended(out, images, self._peripersonal(q_in, detector, times), detector, n_windows,
                                      self.n_pixels)
        elif kind == "motor" and path is not None:
            lams = self._motor(_plans(path), q, times, out)
            todo = self._attended(out, images, lams, detector, n_windows, self.n_pixels_motor)
        for j in todo:  # baseline or fallback
            t0 = self.clock()
            out.detections[j] = self._detect(detector, images[j])
            times["process"] += self.clock() - t0
            out.fallback[j] = kind != "full"
            if detector == "keypoints":
                out.crop_px[j] = int(images[j].shape[0] * images[j].shape[1])
        return out

    @torch.no_grad()
    def _peripersonal(self, q_in: torch.Tensor, detector: str, times: dict) -> list[np.ndarray]:
        from vmtorch.models.attention import gaussian_landscape

        t0 = self.clock()
        mu, L = self.att(q_in)
        t1 = self.clock()
        mix = self.s.mix if detector == "histogram" else None
        lams = [gaussian_landscape(mu[0, j], L[0, j], self.shape, self.s.sigma, mix).numpy() for j in range(2)]
        t2 = self.clock()
        times["infer"] += t1 - t0
        times["landscape"] += t2 - t1
        return lams

    @torch.no_grad()
    def _motor(self, plans: list[np.ndarray], q: torch.Tensor, times: dict, out: StereoPass) -> list[np.ndarray]:
        from vmtorch.models.attention import kernel_landscape

        t0 = self.clock()
        pts = torch.as_tensor(plans[0] if len(plans) == 1 else np.concatenate(plans), dtype=torch.float32)
        uv_all = self.proj.project(pts, q)  # (sum T_k, 2, 2): all plans through both networks in one call
        t1 = self.clock()
        ends = np.cumsum([len(p) for p in plans])[:-1]
        uvs = torch.tensor_split(uv_all, ends.tolist()) if len(plans) > 1 else (uv_all,)
        if self.s.kernel == "triangular":  # all plans in one product restricted to the kernels' support
            uv_np = uv_all.numpy()
            w = np.concatenate([np.full(len(p), 1.0 / len(p), np.float32) for p in plans])
            lams = [plans_landscape(uv_np[:, j], w, self.shape, self.s.bandwidth) for j in range(2)]
        else:
            lams = []
            for j in range(2):
                lam = kernel_landscape(uvs[0][:, j], self.shape, self.s.bandwidth, self.s.kernel)
                for uv in uvs[1:]:  # Eq. 5.7 per plan (unit mass each), summed
                    lam += kernel_landscape(uv[:, j], self.shape, self.s.bandwidth, self.s.kernel)
                lams.append(lam.numpy())
        t2 = self.clock()
        times["infer"] += t1 - t0
        times["landscape"] += t2 - t1
        out.path_uv = uvs[0].permute(1, 0, 2).numpy()
        out.plans_uv = [uv.permute(1, 0, 2).numpy() for uv in uvs]
        w = self.s.motor_mix
        if w:
            q_in = q[None]  # torso + head: the attention network's input
            out.out_of_range = bool(self.att.out_of_range(q_in, self.s.range_tol_rad)[0])
            if not out.out_of_range or self.s.out_of_range == "flag":
                peri = self._peripersonal(q_in, "keypoints", times)  # pure Gaussians (no uniform part)
                t3 = self.clock()
                for j in range(2):
                    m, g = lams[j].sum(), peri[j].sum()
                    if m > 0 and g > 0:
                        lams[j] = (1.0 - w) * lams[j] / m + w * peri[j] / g
                    elif g > 0:
                        lams[j] = peri[j]
                times["landscape"] += self.clock() - t3
        return lams

    def _attended(self, out: StereoPass, images: np.ndarray, lams: list[np.ndarray], detector: str,
                  n_windows: int | None, n_pixels: int | None) -> list[int]:  # fmt: skip
        # n_pixels: the keypoint budget of this kind of landscape (self.n_pixels or self.n_pixels_motor)
        M = self.s.n_windows if n_windows is None else int(n_windows)
        if M < 1:
            raise ValueError(f"n_windows must be >= 1, got {n_windows}")
        out.landscapes = np.stack(lams)
        todo = []
        for j in range(2):
            t0 = self.clock()
            try:
                if detector == "histogram":
                    a = gibbs_sample(lams[j], M, self.rng, n_chains=self.s.n_chains, max_overlap=self.s.max_overlap,
                                     window=self._window())  # fmt: skip
                    out.anchors[j] = a
                elif self.s.budget_on == "crop":
                    if not getattr(self.kp, "crop", False):
                        raise ValueError("budget_on='crop' needs a keypoint detector that crops (crop=True)")
                    out.masks[j] = threshold_by_crop_budget(lams[j], n_pixels, int(self.kp.margin),
                                                            bool(self.s.budget_fill)).mask
                else:
                    m = threshold_by_budget(lams[j], n_pixels, self.s.threshold_subsample).mask
                    out.masks[j] = m
            except EmptyAttentionError:
                out.times_s["select"] += self.clock() - t0
                todo.append(j)
                continue
            t1 = self.clock()
            out.detections[j] = self._detect(detector, images[j], anchors=out.anchors[j], mask=out.masks[j])
            t2 = self.clock()
            out.times_s["select"] += t1 - t0
            out.times_s["process"] += t2 - t1
            if out.masks[j] is not None and hasattr(self.kp, "crop_box"):  # bookkeeping, outside the timed stages
                (v0, v1, u0, u1), _ = self.kp.crop_box(out.masks[j])
                out.crop_px[j] = int((v1 - v0) * (u1 - u0))
        return todo


def plans_landscape(uv: np.ndarray, weights: np.ndarray, shape: tuple[int, int] = (240, 320),
                    bandwidth: Any = (20.0, 20.0)) -> np.ndarray:  # fmt: skip
    """The sum of several plans' triangular-kernel landscapes (Eqs. 5.7-5.9) in one product: ``uv`` (N, 2) the
    projected points of all plans, ``weights`` (N,) ``1 / N_k`` for the points of plan k (each plan of unit mass).
    ``Lambda = K_v^T diag(w) K_u / (h^h h^v)``, computed only on the rows and columns inside the kernels' support (the
    triangular kernel is zero beyond one width), float32. Equals the sum of
    :func:`vmtorch.models.attention.kernel_landscape` over the plans (tested)."""
    H, W = int(shape[0]), int(shape[1])
    hh, hv = (float(b) for b in bandwidth)
    uv = np.asarray(uv, np.float32).reshape(-1, 2)
    w = np.asarray(weights, np.float32).reshape(-1)
    if len(w) != len(uv) or not np.isfinite(uv).all():
        raise ValueError(f"need finite points (N, 2) and N weights, got {uv.shape} and {w.shape}")
    if not (hh > 0 and hv > 0):
        raise ValueError(f"kernel widths must be > 0, got {tuple(bandwidth)}")
    ku = np.maximum(0.0, 1.0 - np.abs((np.arange(W, dtype=np.float32)[None] - uv[:, :1]) / np.float32(hh)))  # (N, W)
    kv = np.maximum(0.0, 1.0 - np.abs((np.arange(H, dtype=np.float32)[None] - uv[:, 1:]) / np.float32(hv)))  # (N, H)
    out = np.zeros((H, W), np.float32)
    cols, rows = np.flatnonzero(ku.any(0)), np.flatnonzero(kv.any(0))
    if len(cols) and len(rows):
        c0, c1, r0, r1 = cols[0], cols[-1] + 1, rows[0], rows[-1] + 1
        a = torch.from_numpy(np.ascontiguousarray(kv[:, r0:r1].T * (w / np.float32(hh * hv))[None]))
        # the product in torch (its thread setting; numpy's BLAS may spawn threads that stall on a loaded machine)
        out[r0:r1, c0:c1] = (a @ torch.from_numpy(np.ascontiguousarray(ku[:, c0:c1]))).numpy()
    return out


def hand_plan(palm_path: Any, yaw: float, point: Any = None) -> np.ndarray:
    """The planned path (T, 3) of a point of the hand, given in the palm frame, from the planned palm path (T, 3)
    with the side-grasp orientation of the approach ``yaw`` (``vmtorch.sim.hand.side_grasp_rotation``). The default
    point is the grasp centre (``vmtorch.data.demos.GRASP_IN_PALM``: where the glass axis sits in the closed hand), so
    the plan ends at the target estimate instead of 2.2 cm beside it (the palm)."""
    from vmtorch.data.demos import GRASP_IN_PALM
    from vmtorch.sim.hand import side_grasp_rotation

    P = np.asarray(palm_path, float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"palm_path must be (T, 3), got shape {P.shape}")
    pt = GRASP_IN_PALM if point is None else np.asarray(point, float)
    return P + side_grasp_rotation(float(yaw)) @ pt


def triangulate_learned(projection, uv: Any, q_proj: Any, x0: Any = None, iters: int = 8
                        ) -> tuple[np.ndarray, float | np.ndarray]:  # fmt: skip
    """The root-frame point (3,) whose projections through the learned networks (Eq. 5.6) best match the stereo
    pixels ``uv`` (2, 2) (left, right) at the joints ``q_proj`` (9,): damped Gauss-Newton on the 4 residuals from
    ``x0`` (default: the mean training point of the left network), the Jacobian by forward differences. Returns
    (x, rms reprojection error [px]); a large error says the two pixels are not one point (e.g. different objects in
    the two images). ``uv`` (P, 2, 2) solves P pixel pairs at once (x (P, 3), errors (P,)), one network call per
    iteration for all of them."""
    uv_a = np.asarray(uv, float)
    single = uv_a.shape == (2, 2)
    if not single and (uv_a.ndim != 3 or uv_a.shape[1:] != (2, 2)):
        raise ValueError(f"uv must be (2, 2) or (P, 2, 2) pixels (left, right), got shape {uv_a.shape}")
    if not np.isfinite(uv_a).all():
        raise ValueError("uv holds NaN or inf")
    uv_t = torch.as_tensor(uv_a.reshape(-1, 4), dtype=torch.float32)  # (P, 4)
    P = len(uv_t)
    q = torch.as_tensor(np.asarray(q_proj, float), dtype=torch.float32).reshape(-1)
    if q.shape != (9,) or not torch.isfinite(q).all():
        raise ValueError(f"q_proj must be 9 finite joint angles [rad], got {tuple(q.shape)}")
    if x0 is None:
        x = projection.nets["left"].c_mean[:3].detach().float().expand(P, 3).clone()
    else:
        x = torch.as_tensor(np.asarray(x0, float), dtype=torch.float32).reshape(-1, 3).expand(P, 3).clone()
    h = 1e-3  # [m]
    D = torch.cat([torch.zeros(1, 3), h * torch.eye(3)])  # (4, 3): the point and its 3 offsets

    def f(xx):  # (P, K, 3) -> (P, K, 4): left u, v, right u, v
        return projection.project(xx.reshape(-1, 3), q).reshape(xx.shape[0], xx.shape[1], 4)

    lam = 1e-3
    with torch.no_grad():
        for _ in range(int(iters)):
            F = f(x[:, None] + D[None])  # (P, 4 points, 4 residuals)
            r = F[:, 0] - uv_t  # (P, 4)
            J = ((F[:, 1:] - F[:, :1]) / h).transpose(1, 2)  # (P, 4 residuals, 3)
            A = J.transpose(1, 2) @ J  # (P, 3, 3)
            reg = lam * torch.diag_embed(torch.diagonal(A, dim1=1, dim2=2)) + 1e-9 * torch.eye(3)
            step = torch.linalg.solve(A + reg, (J.transpose(1, 2) @ r[..., None]))[..., 0]
            x = x - step
            if float(step.norm(dim=1).max()) < 1e-5:
                break
        err = (f(x[:, None])[:, 0] - uv_t).reshape(P, 2, 2).norm(dim=2).pow(2).mean(1).sqrt().numpy()
    xs = x.numpy().astype(float)
    return (xs[0], float(err[0])) if single else (xs, err.astype(float))


class ReachCheck:
    """Whether a point is in the right arm's reachable space: position-only arm IK (``vmtorch.control.ArmIK``, the
    controller's solver; the torso pitch may lean like the reach suite's) from the rest posture; reachable when the
    palm gets within ``tol_m`` of the point. Used to keep an out-of-reach object (e.g. a same-colour distractor) from
    becoming a motor plan."""

    def __init__(self, q_torso_deg: Any = (15.0, 0.0, 0.0), torso_dofs: Any = (0,), tol_m: float = 0.02,
                 max_iter: int = 100):  # fmt: skip
        from vmtorch.control.arm_ik import ArmIK

        if not float(tol_m) > 0 or int(max_iter) < 1:
            raise ValueError(f"need tol_m > 0 and max_iter >= 1, got {tol_m}, {max_iter}")
        self.ik = ArmIK(torso_dofs=tuple(int(d) for d in torso_dofs))
        self.q_torso = np.radians(np.asarray(q_torso_deg, float))
        self.tol_m, self.max_iter = float(tol_m), int(max_iter)

    def __call__(self, x: Any) -> bool:
        r = self.ik.solve(np.asarray(x, float), None, self.q_torso, self.ik.q_rest, max_iter=self.max_iter)
        return bool(r.position_error_m <= self.tol_m)


def _plans(path: Any) -> list[np.ndarray]:
    """One motor plan (T, 3) or a sequence of them -> list of float (T_k, 3) arrays (checked)."""
    if isinstance(path, (list, tuple)):
        plans = [np.asarray(p, float) for p in path]
    else:
        plans = [np.asarray(path, float)]
    if not plans:
        raise ValueError("path: an empty list of motor plans (pass None when there is no plan)")
    for k, p in enumerate(plans):
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < 1 or not np.isfinite(p).all():
            raise ValueError(f"motor plan {k} must be (T, 3) finite root-frame positions [m], got shape {p.shape}")
    return plans


class AttentionTracker:
    """The peripersonal -> motor plans switch (thesis 5.3.2) as a per-cycle component for the controller loop.

    ``step(images, q_proj, path)`` returns the :class:`StereoPass` of the cycle; ``mode`` is the attention used for
    the *next* cycle. The target estimate per camera is the detection's ``uv`` (None where not found); the controller
    triangulates them like its segmentation centroids.

    Obstacles (thesis 5.3.2: "after the targets (and/or obstacles) are detected"): each object named in
    ``obstacles`` that a pass finds in both images gets a 3-D estimate, the densest cluster of its positives in each
    image triangulated through the learned projection networks (:func:`triangulate_learned`; kept only if the
    reprojection error is at most ``max_reproj_px``). In motor mode every estimated obstacle is a motor plan of its
    own -- a one-point plan at its estimate, the place the planner checks the reach against every cycle and the
    intermediary target of an avoiding reach -- added to the reach plan ``path``: the landscape is the sum of the
    plans' landscapes (each of unit mass). ``last_plans`` holds the plans of the last pass; ``estimates`` the
    obstacles' points.

    Args:
        pipeline: an :class:`AttentionPipeline`; detector: ``histogram`` | ``keypoints``;
        target: name of the target object's model in the detector; robust_px: see :meth:`target_uv`;
        obstacles: names of the obstacles' models in the detector; max_reproj_px: stereo consistency of an estimate;
        reachable: optional ``f(x (3,)) -> bool``, the reachable-space test of an obstacle estimate (an object out of
        the arm's reach is no motor plan; e.g. :class:`ReachCheck`).
    """

    def __init__(self, pipeline: AttentionPipeline, detector: str = "histogram", target: str = "target",
                 robust_px: float | None = None, obstacles: tuple[str, ...] | list[str] = (),
                 max_reproj_px: float = 8.0, reachable=None, bootstrap_windows: int | None = None,
                 bootstrap_cycles: int = 1, cluster_px: float | None = None, history: int = 1):  # fmt: skip
        if detector not in DETECTORS:
            raise ValueError(f"detector must be one of {DETECTORS}, got {detector!r}")
        if robust_px is not None and not float(robust_px) > 0:
            raise ValueError(f"robust_px must be > 0 or None, got {robust_px}")
        if not float(max_reproj_px) > 0:
            raise ValueError(f"max_reproj_px must be > 0, got {max_reproj_px}")
        if target in tuple(obstacles):
            raise ValueError(f"the target {target!r} cannot also be an obstacle")
        self.p, self.detector, self.target = pipeline, detector, target
        self.robust_px = None if robust_px is None else float(robust_px)
        self.obstacles, self.max_reproj_px = tuple(str(o) for o in obstacles), float(max_reproj_px)
        self.reachable = reachable
        if bootstrap_windows is not None and int(bootstrap_windows) < 1:
            raise ValueError(f"bootstrap_windows must be >= 1 or None, got {bootstrap_windows}")
        if int(bootstrap_cycles) < 1:
            raise ValueError(f"bootstrap_cycles must be >= 1, got {bootstrap_cycles}")
        self.bootstrap_windows = None if bootstrap_windows is None else int(bootstrap_windows)
        self.bootstrap_cycles = int(bootstrap_cycles)
        self.cluster_px = None if cluster_px is None else float(cluster_px)
        if int(history) < 1:
            raise ValueError(f"history must be >= 1, got {history}")
        self.n_history = int(history)
        self.reset()

    def reset(self) -> None:
        self.mode, self.n_lost, self.history, self.n_boot = "peripersonal", 0, [], 0
        self.estimates: dict[str, np.ndarray] = {}
        self.last_plans: list[np.ndarray] | None = None
        self.estimate_s = 0.0  # time of the last cycle's obstacle triangulation [s]
        self._rejected: list[np.ndarray] = []  # candidate points found out of reach
        self._accepted: dict[str, list[np.ndarray]] = {}  # the last accepted triangulations per obstacle

    def plans(self, path: Any) -> list[np.ndarray] | None:
        """The motor plans of a cycle: the reach plan ``path`` (T, 3) (or a list of plans given by the controller)
        and a one-point plan per estimated obstacle."""
        if path is None:
            return None
        return [*_plans(path), *(self.estimates[o][None] for o in self.obstacles if o in self.estimates)]

    def step(self, images: np.ndarray, q_proj: Any, path: Any = None) -> StereoPass:
        kind = self.mode if (self.mode != "motor" or path is not None) else "peripersonal"
        self.last_plans = self.plans(path) if kind == "motor" else None
        missing = [o for o in self.obstacles if o not in self.estimates]
        boot = kind == "peripersonal" and bool(missing) and self.bootstrap_windows is not None
        res = self.p.run(images, q_proj, kind, self.detector, self.last_plans,
                         self.bootstrap_windows if boot else None)  # fmt: skip
        seen = [bool(d.get(self.target) is not None and d[self.target].found) for d in res.detections]
        self.history.append(kind)
        self._update_obstacles(res, q_proj)
        self.n_boot += int(kind == "peripersonal")
        done = all(o in self.estimates for o in self.obstacles) or self.n_boot >= self.bootstrap_cycles
        if all(seen) and done:
            self.n_lost = 0
            self.mode = "motor"  # bootstrapped: the planned movement guides the next cycles
        else:
            self.n_lost += 1
            if self.mode == "motor" and self.n_lost >= self.p.s.lost_after:
                self.mode = "peripersonal"
        return res

    def _update_obstacles(self, res: StereoPass, q_proj: Any) -> None:
        """Estimate each obstacle from this pass: its up to 2 densest clusters of positives per image, every
        left x right pair triangulated at once; the pair of least reprojection error is kept if that error is at most
        ``max_reproj_px`` and (with ``reachable``) the point lies in the reachable space."""
        t0 = self.p.clock()
        r = self.cluster_px or self.robust_px or 30.0
        for o in self.obstacles:
            dets = [d.get(o) for d in res.detections]
            if not all(d is not None and d.found and len(d.positives) for d in dets):
                continue
            cl = [clusters(d.positives, r, 2) for d in dets]
            pairs = np.array([[a, b] for a, _ in cl[0] for b, _ in cl[1]])  # (P, 2, 2)
            size = np.array([na + nb for _, na in cl[0] for _, nb in cl[1]])
            xs, errs = triangulate_learned(self.p.proj, pairs, q_proj, self.estimates.get(o))
            # stereo-consistent pairs, the biggest pair of clusters first (a nearer, reachable object gets more
            # windows than a far same-colour one; two different objects can lie on one epipolar line)
            for k in sorted(np.flatnonzero(errs <= self.max_reproj_px), key=lambda k: (-size[k], errs[k])):
                if self._reachable(o, xs[k]):
                    acc = self._accepted.setdefault(o, [])
                    acc.append(xs[k])
                    del acc[: -self.n_history]
                    self.estimates[o] = np.median(np.stack(acc), 0)  # robust to a wrong pairing now and then
                    break
        self.estimate_s = self.p.clock() - t0

    def _reachable(self, name: str, x: np.ndarray, near_m: float = 0.03) -> bool:
        """``reachable(x)``, skipped near the current estimate (checked before) and near a point found out of reach."""
        if self.reachable is None:
            return True
        prev = self.estimates.get(name)
        if prev is not None and np.linalg.norm(x - prev) <= near_m:
            return True
        if any(np.linalg.norm(x - r) <= near_m for r in self._rejected):
            return False
        ok = bool(self.reachable(x))
        if not ok:
            self._rejected.append(np.asarray(x, float))
        return ok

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
