"""Attention-driven visual processing (thesis 5.3.1): thresholding by a pixel budget, and Gibbs sampling of
scanning-window anchors from an attentional landscape.

* :class:`ProcessingBudget` -- the cost of one unit of processing (a pixel, a window) measured at start-up by
  timing a detector on a full image (or on a set of windows); converts a time budget into a number of units.
* :func:`threshold_by_budget` -- the threshold ``d_i`` on the landscape that admits the ``n_pixels`` most salient
  pixels, found by *selection* (``np.partition``, O(N)) instead of a full sort, and the mask ``Lambda >= d_i``.
* :func:`threshold_by_crop_budget` -- the same, but the budget counts the pixels a cropping detector processes (the
  bounding box of the mask, grown by a context margin) instead of the mask's pixels (beyond the thesis).
* :func:`gibbs_sample` -- ``M`` anchors ``(u, v)`` from the landscape seen as a bivariate pmf, by Gibbs sampling
  with inverse-transform sampling of the two conditionals ``Lambda(u | v)``, ``Lambda(v | u)`` (5.3.1 steps 1-6).
  Chains advance together (vectorised); only the rows / columns they visit are cumulated.

Landscapes are (H, W) arrays (numpy or torch, CPU) indexed ``[v, u]``, non-negative and finite. A landscape that
is zero everywhere (nothing to attend, e.g. the peripersonal ellipse outside the image) and a budget of zero
raise :class:`EmptyAttentionError`; the caller's documented fallback is full-image processing.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

__all__ = [
    "EmptyAttentionError",
    "ProcessingBudget",
    "ThresholdResult",
    "threshold_by_budget",
    "threshold_by_crop_budget",
    "gibbs_sample",
    "check_landscape",
    "benchmark_attention",
    "overlay",
]


class EmptyAttentionError(ValueError):
    """Nothing can be attended: the landscape is zero everywhere or the budget admits no pixel / window.
    Fall back to full-image processing."""


def check_landscape(landscape: Any, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Validate a landscape (2-D, finite, >= 0, optionally of image ``shape`` (H, W)); return it as a numpy array.

    Raises ``ValueError`` naming the problem, :class:`EmptyAttentionError` if it is zero everywhere.
    """
    if hasattr(landscape, "detach"):
        landscape = landscape.detach().cpu().numpy()
    a = np.asarray(landscape)
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"a landscape must be a non-empty 2-D array (H, W), got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"a landscape must hold floats, got dtype {a.dtype}")
    if shape is not None and a.shape != tuple(shape):
        raise ValueError(f"landscape shape {a.shape} does not match the image (H, W) = {tuple(shape)}")
    if not np.isfinite(a).all():
        raise ValueError("the landscape holds NaN or inf")
    if (a < 0).any():
        raise ValueError(f"the landscape has negative values (min {a.min():.3g}); it must be >= 0")
    if not (a > 0).any():
        raise EmptyAttentionError("the landscape is zero everywhere: nothing to attend (use full-image processing)")
    return a


@dataclass(frozen=True)
class ProcessingBudget:
    """Cost per unit of processing, measured at start-up (thesis 5.3.1: "estimate cost per pixel").

    Attributes:
        unit_cost_s: seconds per unit (pixel or window); measured_s: median time of the measured call;
        n_units: units processed by that call.
    """

    unit_cost_s: float
    measured_s: float
    n_units: int

    @classmethod
    def measure(cls, process: Callable[..., Any], *args: Any, n_units: int, repeats: int = 5, warmup: int = 1,
                clock: Callable[[], float] = time.perf_counter) -> "ProcessingBudget":  # fmt: skip
        """Time ``process(*args)`` (median of ``repeats`` after ``warmup`` calls) and divide by ``n_units``, e.g.
        a detector on a full image with ``n_units = H * W``. ``clock``: the timer (e.g. ``time.thread_time`` for
        CPU time)."""
        if int(n_units) < 1:
            raise ValueError(f"n_units must be >= 1, got {n_units}")
        if int(repeats) < 1:
            raise ValueError(f"repeats must be >= 1, got {repeats}")
        for _ in range(int(warmup)):
            process(*args)
        ts = []
        for _ in range(int(repeats)):
            t0 = clock()
            process(*args)
            ts.append(clock() - t0)
        med = float(np.median(ts))
        if not med > 0:
            raise ValueError("the measured processing time is zero: timer resolution too coarse, measure more units")
        return cls(unit_cost_s=med / int(n_units), measured_s=med, n_units=int(n_units))

    def units(self, budget_s: float) -> int:
        """How many units fit into ``budget_s`` seconds (floor)."""
        if not (budget_s >= 0 and np.isfinite(budget_s)):
            raise ValueError(f"budget_s must be a finite number >= 0, got {budget_s}")
        return int(budget_s // self.unit_cost_s)


@dataclass
class ThresholdResult:
    """threshold: ``d_i``; mask: (H, W) bool, ``Lambda >= d_i``; n_selected: ``mask.sum()``; limited_by_support:
    True when the budget exceeded the pixels with non-zero saliency (then all of those are selected)."""

    threshold: float
    mask: np.ndarray
    n_selected: int
    limited_by_support: bool


def threshold_by_budget(landscape: Any, n_pixels: int, subsample: int = 1) -> ThresholdResult:
    """Threshold ``d_i`` admitting the ``n_pixels`` most salient pixels of a landscape, and the mask (5.3.1).

    The threshold is the ``n_pixels``-th largest value, found by selection (``np.partition``, linear time) -- the
    thesis sorted 4800 subsampled pixels with Quick Sort. ``subsample = s > 1`` estimates it on the ``[::s, ::s]``
    grid with ``n_pixels / s^2`` pixels (faster, approximate count). Pixels of zero saliency are never selected:
    if the budget is larger than the support, the whole support is selected (``limited_by_support``). Ties at the
    threshold are all kept, so ``n_selected`` can exceed ``n_pixels`` by the number of tied values.

    Raises:
        EmptyAttentionError: ``n_pixels < 1`` (zero budget) or a landscape that is zero everywhere.
        ValueError: bad landscape (see :func:`check_landscape`) or ``subsample < 1``.
    """
    a = check_landscape(landscape)
    n_pixels = int(n_pixels)
    if n_pixels < 1:
        raise EmptyAttentionError(f"a budget of {n_pixels} pixels admits nothing (use full-image processing)")
    s = int(subsample)
    if s < 1:
        raise ValueError(f"subsample must be >= 1, got {subsample}")
    grid = a[::s, ::s] if s > 1 else a
    flat = grid.ravel()
    k = max(1, int(round(n_pixels / (s * s))))
    n_pos = int(np.count_nonzero(flat))
    if n_pos == 0:  # the subsampling grid missed a small support
        raise EmptyAttentionError(f"the landscape is zero on the subsample={s} grid; use a finer subsample")
    limited = k >= n_pos
    if limited:
        d = float(flat[flat > 0].min())
    else:
        d = float(np.partition(flat, flat.size - k)[flat.size - k])  # k-th largest value, O(N) selection
    mask = a >= d
    return ThresholdResult(threshold=d, mask=mask, n_selected=int(mask.sum()), limited_by_support=limited)


def threshold_by_crop_budget(landscape: Any, n_pixels: int, margin: int = 0, fill: bool = False) -> ThresholdResult:
    """The lowest threshold ``d_i`` whose mask ``Lambda >= d_i`` has a bounding box, grown by ``margin`` px and clipped
    to the image, of at most ``n_pixels`` pixels (an option beyond the thesis' :func:`threshold_by_budget`).

    A keypoint detector that runs on the mask's bounding box (``MultiKeypointDetector(crop=True)``) builds its scale
    space on the whole box, so its cost grows with the box's area, not with the mask's pixel count; this budget counts
    what is processed. The box of ``Lambda >= d`` is the rows whose maximum is ``>= d`` by the columns whose maximum is
    ``>= d``, so its area only changes at those maxima: a binary search over them (no sort of the image). Pixels of
    zero saliency are never selected; if the support's box fits, the whole support is (``limited_by_support``).

    ``fill`` (beyond the thesis): when the support's box fits with budget to spare (a motor-plans landscape, whose
    kernels have compact support), the box is grown on all sides (clipped to the image) by the most pixels that still
    fit, and the mask is that whole box: the unused budget goes to the pixels nearest the support (the zero-saliency
    pixels all tie; the thesis leaves them out). An object the plan's kernels cut, e.g. an obstacle taller than the
    kernel around its one-point plan, is then seen whole.

    Raises:
        EmptyAttentionError: ``n_pixels < 1``, a landscape that is zero everywhere, or a budget smaller than the
            grown box of the single most salient pixel.
        ValueError: bad landscape or ``margin < 0``.
    """
    a = check_landscape(landscape)
    n, g = int(n_pixels), int(margin)
    if n < 1:
        raise EmptyAttentionError(f"a budget of {n_pixels} pixels admits nothing (use full-image processing)")
    if g < 0:
        raise ValueError(f"margin must be >= 0 px, got {margin}")
    H, W = a.shape
    rmax, cmax = a.max(1), a.max(0)
    cand = np.unique(np.concatenate([rmax[rmax > 0], cmax[cmax > 0]]))  # ascending: where the box changes

    def area(d: float) -> int:
        rows, cols = np.flatnonzero(rmax >= d), np.flatnonzero(cmax >= d)
        return (min(H, rows[-1] + 1 + g) - max(0, rows[0] - g)) * (min(W, cols[-1] + 1 + g) - max(0, cols[0] - g))

    if area(cand[-1]) > n:
        raise EmptyAttentionError(f"a crop budget of {n} px is smaller than the {area(cand[-1])} px box of the most "
                                  f"salient pixel grown by {g} px (use full-image processing)")  # fmt: skip
    lo, hi = 0, len(cand) - 1  # area(cand[hi]) <= n; the smallest such index
    while lo < hi:
        mid = (lo + hi) // 2
        if area(cand[mid]) <= n:
            hi = mid
        else:
            lo = mid + 1
    limited = lo == 0
    # every pixel above the next lower box-changing value lies in the box of cand[lo] (its row and column maxima
    # are >= cand[lo]): the largest mask with that box
    mask = a > 0 if limited else a > cand[lo - 1]
    if limited and fill:
        rows, cols = np.flatnonzero(rmax > 0), np.flatnonzero(cmax > 0)

        def grown(e: int) -> tuple[int, int, int, int]:
            return (max(0, rows[0] - e), min(H, rows[-1] + 1 + e), max(0, cols[0] - e), min(W, cols[-1] + 1 + e))

        def grown_area(e: int) -> int:
            v0, v1, u0, u1 = grown(e + g)
            return (v1 - v0) * (u1 - u0)

        lo_e, hi_e = 0, max(H, W)  # grown_area(0) <= n: the largest e that still fits
        while lo_e < hi_e:
            mid = (lo_e + hi_e + 1) // 2
            if grown_area(mid) <= n:
                lo_e = mid
            else:
                hi_e = mid - 1
        v0, v1, u0, u1 = grown(lo_e)
        mask = np.zeros_like(mask)
        mask[v0:v1, u0:u1] = True
        return ThresholdResult(threshold=0.0, mask=mask, n_selected=int(mask.sum()), limited_by_support=True)
    return ThresholdResult(threshold=float(a[mask].min()), mask=mask, n_selected=int(mask.sum()),
                           limited_by_support=limited)


def _inverse_cdf(rows: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Inverse-transform draws from C discrete distributions: ``rows`` (C, K) non-negative weights (each with
    mass), ``r`` (C,) uniforms in [0, 1) -> (C,) indices ``i`` with ``F(i - 1) <= r F(K - 1) < F(i)``.

    ``(F <= x).sum()`` is ``searchsorted(F, x, side="right")`` row by row, vectorised; zero-weight entries are
    never chosen (their CDF equals the previous one, which is <= x)."""
    F = np.cumsum(rows, axis=1, dtype=np.float64)  # (C, K)
    x = r * F[:, -1]  # (C,)
    return np.minimum((F <= x[:, None]).sum(1), rows.shape[1] - 1)  # guard for r -> 1 rounding only


def gibbs_sample(landscape: Any, n_samples: int, rng: np.random.Generator | int = 0, n_chains: int = 1,
                 burn_in: int = 0, thin: int = 1, max_overlap: float | None = None, window: int = 20
                 ) -> np.ndarray:  # fmt: skip
    """Scanning-window anchors from a landscape by Gibbs sampling, thesis 5.3.1 (steps 1-6).

    Each chain starts from ``v_0`` drawn from the marginal of v (step 1), then alternates ``u_j ~ Lambda(u |
    v_{j-1})`` (step 3) and ``v_j ~ Lambda(v | u_j)`` (step 4) by inverse-transform sampling of the conditional
    CDFs. Since ``(u_1, v_0)`` is then an exact draw from the landscape, the chain is stationary from its first
    state; successive states of one chain are correlated (``thin`` keeps every thin-th state, ``burn_in`` discards
    the first ones). ``n_chains`` chains advance together, vectorised: each step gathers the C needed rows
    (columns) and inverts their cumulative sums at once. Only the rows and columns the chains visit are summed,
    O(M (H + W)) per call instead of the O(H W) of full look-up tables (which cost more than 50 samples).

    ``max_overlap`` (an option beyond the thesis; None: the thesis' sampler above): windows of side ``window``
    centred on the anchors, placed inside the image like the histogram detector places them
    (:meth:`vmtorch.vision.detectors.HistogramDetector.corners`), may share at most this fraction of a window's area
    with any other window of the call. 50 anchors of a peaked landscape otherwise pile up near its mode and many
    windows are processed twice. After each stored anchor the landscape (a copy) is set to zero at every anchor
    whose window would overlap that anchor's window by more (*inhibition of return* within one call), and the one
    chain goes on sampling the inhibited landscape, so every stored anchor is admissible and no draw is rejected.
    A conditional that the inhibition emptied restarts the chain from the marginal of v. Returns fewer than M anchors
    only when the landscape's support cannot hold more such windows. One chain only.

    Args:
        landscape: (H, W) non-negative landscape ``[v, u]`` (need not be normalised).
        n_samples: M anchors; rng: numpy Generator or a seed.
        max_overlap: None, or the largest shared fraction of a window's area in [0, 1); window: the window side [px].
    Returns:
        (M, 2) int64 anchors ``(u, v)`` [px], gathered chain by chain.
    Raises:
        EmptyAttentionError: M < 1 or a landscape that is zero everywhere; ValueError: bad landscape or settings.
    """
    M, C = int(n_samples), int(n_chains)
    if M < 1:
        raise EmptyAttentionError(f"n_samples = {n_samples}: a budget of zero windows admits nothing")
    if C < 1 or int(thin) < 1 or int(burn_in) < 0:
        raise ValueError(f"need n_chains >= 1, thin >= 1, burn_in >= 0; got {n_chains}, {thin}, {burn_in}")
    a = check_landscape(landscape)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(int(rng))
    if max_overlap is not None:
        f, w = float(max_overlap), int(window)
        if not 0.0 <= f < 1.0:
            raise ValueError(f"max_overlap must be in [0, 1) (a fraction of the window area) or None, got {max_overlap}")
        if not 1 <= w <= min(a.shape):
            raise ValueError(f"window must be 1..{min(a.shape)} px for a {a.shape[1]}x{a.shape[0]} landscape, got {window}")
        if C != 1:
            raise ValueError(f"max_overlap samples one chain (the windows of one call inhibit each other), got n_chains={C}")
        return _gibbs_distinct(a, M, rng, f, w, int(burn_in), int(thin))
    per_chain = -(-M // C)  # ceil
    n_steps = int(burn_in) + per_chain * int(thin)
    R = rng.random((n_steps, 2, C))  # all uniforms at once
    marg_v = a.sum(1, dtype=np.float64)  # (H,) marginal of v (unnormalised)
    v = _inverse_cdf(np.broadcast_to(marg_v, (C, marg_v.size)), rng.random(C))  # step 1: v_0 ~ p(v), (C,)
    out = np.empty((per_chain, C, 2), dtype=np.int64)
    if C == 1:  # the thesis' single chain: scalar searchsorted on one row / column CDF per step (fewer numpy calls)
        Wm, Hm = a.shape[1] - 1, a.shape[0] - 1
        r = R[:, :, 0].tolist()  # Python floats: no numpy scalar indexing in the loop
        cs = np.cumsum
        vi, pts = int(v[0]), []
        for j in range(n_steps):
            F = cs(a[vi])  # (W,) step 3: u ~ Lambda(u | v), in the landscape's dtype
            ui = min(int(F.searchsorted(r[j][0] * F[-1], "right")), Wm)
            F = cs(a[:, ui])  # (H,) step 4: v ~ Lambda(v | u) (a strided column: as fast as a transposed copy's row)
            vi = min(int(F.searchsorted(r[j][1] * F[-1], "right")), Hm)
            if j >= burn_in and (j - burn_in) % thin == thin - 1:
                pts.append((ui, vi))  # step 5
        return np.array(pts[:M], dtype=np.int64).reshape(-1, 2)
    k = 0
    for j in range(n_steps):
        u = _inverse_cdf(a[v], R[j, 0])  # step 3: (C,) from the rows v, (C, W)
        v = _inverse_cdf(a[:, u].T, R[j, 1])  # step 4: (C,) from the columns u, (C, H)
        if j >= burn_in and (j - burn_in) % thin == thin - 1:
            out[k, :, 0], out[k, :, 1] = u, v  # step 5
            k += 1
    return out.transpose(1, 0, 2).reshape(-1, 2)[:M]  # (M, 2), chain-major


def _gibbs_distinct(a: np.ndarray, M: int, rng: np.random.Generator, f: float, w: int, burn_in: int, thin: int
                    ) -> np.ndarray:  # fmt: skip
    """:func:`gibbs_sample` with ``max_overlap = f`` (one chain, inhibition of return; see there)."""
    H, W = a.shape
    a = a.copy()  # the inhibited copy (the caller's landscape is not changed); columns are read strided (no
    # transposed copy to keep in step: 50 strided column sums cost less than inhibiting a second array)
    h = w // 2
    cu_all = np.clip(np.arange(W) - h, 0, W - w)  # the window's left edge for each anchor u (detector placement)
    cv_all = np.clip(np.arange(H) - h, 0, H - w)
    thr = f * w * w  # largest admissible shared area [px^2]
    d = w - np.abs(np.arange(1 - w, w))  # shared columns (rows) at anchor offsets -(w-1) .. w-1 away from the border
    keep_in = (np.multiply.outer(d, d) <= thr).astype(a.dtype)  # (2w-1, 2w-1) the interior inhibition stencil
    fill = not keep_in.any()  # (max_overlap below one pixel row: the whole square is inhibited, a plain fill)
    u_lo, u_hi, v_lo, v_hi = w + h, W - w - 1 + h - (w - 1), w + h, H - w - 1 + h - (w - 1)

    def inhibit(ui: int, vi: int) -> None:
        # anchors whose window shares more than thr px with the window of (ui, vi): overlap = ou(u') ov(v')
        if u_lo <= ui <= u_hi and v_lo <= vi <= v_hi:  # every window within w - 1 px is placed unclipped
            if fill:
                a[vi - w + 1 : vi + w, ui - w + 1 : ui + w] = 0.0
            else:
                a[vi - w + 1 : vi + w, ui - w + 1 : ui + w] *= keep_in
            return
        cu, cv = cu_all[ui], cv_all[vi]
        c0, c1 = cu_all.searchsorted(cu - w + 1, "left"), cu_all.searchsorted(cu + w - 1, "right")
        r0, r1 = cv_all.searchsorted(cv - w + 1, "left"), cv_all.searchsorted(cv + w - 1, "right")
        ou = w - np.abs(cu_all[c0:c1] - cu)  # (c1 - c0,) shared columns
        ov = w - np.abs(cv_all[r0:r1] - cv)
        a[r0:r1, c0:c1] *= np.multiply.outer(ov, ou) <= thr  # (r1 - r0, c1 - c0) keep

    n_r = 2 * (burn_in + M * thin) + 8
    R, k = rng.random(n_r).tolist(), 0  # the uniforms, drawn at once (more if restarts use them up)

    def uniform() -> float:
        nonlocal R, k
        if k == len(R):
            R, k = rng.random(n_r).tolist(), 0
        k += 1
        return R[k - 1]

    def restart() -> int | None:  # v from the marginal of the inhibited landscape (None: nothing left)
        F = a.sum(1).cumsum()
        tot = float(F[-1])
        return None if not tot > 0 else min(int(F.searchsorted(uniform() * tot, "right")), H - 1)

    vi = restart()
    pts: list[tuple[int, int]] = []
    j = 0
    while len(pts) < M and vi is not None:
        F = a[vi].cumsum()  # step 3: u ~ Lambda(u | v) on the inhibited landscape
        tot = float(F[-1])
        if not tot > 0:  # the inhibition emptied this row
            vi = restart()
            continue
        ui = min(int(F.searchsorted(uniform() * tot, "right")), W - 1)
        F = a[:, ui].cumsum()  # step 4: v ~ Lambda(v | u); the column holds (ui, vi) > 0
        vi = min(int(F.searchsorted(uniform() * float(F[-1]), "right")), H - 1)
        if j >= burn_in and (j - burn_in) % thin == thin - 1:
            pts.append((ui, vi))  # step 5: admissible, since Lambda(ui, vi) > 0 after all earlier inhibitions
            inhibit(ui, vi)
        j += 1
    return np.array(pts, dtype=np.int64).reshape(-1, 2)


def _median_ms(fn: Callable[[], Any], repeats: int, warmup: int = 5) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(int(repeats)):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e3)


# A reach seen by a head looking down at the table (neck pitch -0.5, eyes tilt -0.4, version 0.2, vergence 0.1 rad):
# a straight 50-point palm path from (-0.22, 0.12, 0.03) to (-0.32, -0.02, 0.10) m projects inside both images.
_BENCH_Q = (0.0, 0.0, 0.0, -0.5, 0.0, 0.0, -0.4, 0.2, 0.1)
_BENCH_PATH = ((-0.22, 0.12, 0.03), (-0.32, -0.02, 0.10))


def benchmark_attention(attention_ckpt: str = "checkpoints/attention.pt",
                        projection_ckpt: str = "checkpoints/projection.pt", repeats: int = 200, n_windows: int = 50,
                        pixel_fraction: float = 0.3, seed: int = 0) -> dict[str, float]:  # fmt: skip
    """Median times [ms] of the attention stages for ONE 320x240 image (thesis Tables 5.1-5.4 report both cameras):
    inferring the peripersonal parameters (both cameras), the peripersonal landscape (Eq. 5.4-5.5) and its balanced
    mixture (Eq. 5.10, pi = 0.2), projecting a 50-point palm path through both cameras, the motor-plans landscape
    (Eq. 5.7-5.9), 50 Gibbs anchors (one chain as in the thesis, 10 parallel chains, and one chain with windows
    that share no pixel, ``max_overlap=0``), and thresholding at 30 %
    of the pixels (full selection and the thesis' 4800-pixel subsample).

    ``python -c "from vmtorch.vision.attention import benchmark_attention as b; print(b())"``
    """
    import torch

    from vmtorch.models.attention import gaussian_landscape, kernel_landscape, load_attention
    from vmtorch.models.projection import load_projection

    from vmtorch.utils.timing import fix_heap_allocator

    torch.set_num_threads(1)
    fix_heap_allocator()  # as the attention suite: no page faults from the allocator's history in the timings
    att, proj = load_attention(attention_ckpt), load_projection(projection_ckpt)
    rng = np.random.default_rng(int(seed))
    lo, hi = att.q_min.numpy(), att.q_max.numpy()
    q_in = torch.as_tensor(lo + (hi - lo) * rng.random(att.n_in), dtype=torch.float32)[None]  # (1, 9) torso + head
    q = torch.tensor(_BENCH_Q)
    a, b = (torch.tensor(p) for p in _BENCH_PATH)
    path = a + (b - a) * torch.linspace(0, 1, 50)[:, None]  # (50, 3)
    out: dict[str, float] = {}
    with torch.no_grad():
        mu, L = att(q_in)
        out["infer_peripersonal_stereo_ms"] = _median_ms(lambda: att(q_in), repeats)
        out["landscape_peripersonal_ms"] = _median_ms(lambda: gaussian_landscape(mu[0, 0], L[0, 0]), repeats)
        out["landscape_balanced_ms"] = _median_ms(lambda: gaussian_landscape(mu[0, 0], L[0, 0], mix=0.2), repeats)
        out["project_path_stereo_ms"] = _median_ms(lambda: proj.project(path, q), repeats)
        uv = proj.project(path, q)[:, 0]  # (50, 2) left camera
        out["landscape_motor_ms"] = _median_ms(lambda: kernel_landscape(uv), repeats)
    lam_p = gaussian_landscape(mu[0, 0], L[0, 0], mix=0.2).numpy()
    lam_m = kernel_landscape(uv).numpy()
    for name, lam in (("peripersonal", lam_p), ("motor", lam_m)):
        out[f"gibbs_{n_windows}_{name}_ms"] = _median_ms(lambda: gibbs_sample(lam, n_windows, rng), repeats)
        out[f"gibbs_{n_windows}_{name}_10chains_ms"] = _median_ms(
            lambda: gibbs_sample(lam, n_windows, rng, n_chains=10), repeats)  # fmt: skip
        out[f"gibbs_{n_windows}_{name}_distinct_ms"] = _median_ms(
            lambda: gibbs_sample(lam, n_windows, rng, max_overlap=0.0, window=20), repeats)  # fmt: skip
        k = int(pixel_fraction * lam.size)
        out[f"threshold_{name}_ms"] = _median_ms(lambda: threshold_by_budget(lam, k), repeats)
        out[f"threshold_{name}_subsample4_ms"] = _median_ms(lambda: threshold_by_budget(lam, k, 4), repeats)
    return out


def overlay(image_rgb: np.ndarray, landscape: Any, anchors: np.ndarray | None = None, window: int = 20,
            path_uv: np.ndarray | None = None, alpha: float = 0.6) -> np.ndarray:  # fmt: skip
    """The thesis' figure style (Figs. 5.2, 5.5, 5.6): the landscape as a reddish blend over the image, the
    scanning windows at ``anchors`` (M, 2) as blue squares, the projected plan ``path_uv`` (T, 2) as a white line.
    Returns a new RGB uint8 image (H, W, 3)."""
    import cv2

    if not (isinstance(image_rgb, np.ndarray) and image_rgb.dtype == np.uint8 and image_rgb.ndim == 3):
        raise ValueError("image must be an RGB uint8 array (H, W, 3)")
    lam = check_landscape(landscape, image_rgb.shape[:2])
    w = (alpha * lam / lam.max())[..., None]  # (H, W, 1) in [0, alpha]
    red = np.zeros_like(image_rgb, dtype=np.float64)
    red[..., 0] = 255.0
    out = np.clip((1 - w) * image_rgb + w * red, 0, 255).astype(np.uint8)
    if path_uv is not None and len(path_uv) > 1:
        pts = np.round(np.asarray(path_uv, dtype=float)).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], False, (255, 255, 255), 1, cv2.LINE_AA)
    if anchors is not None:
        h = window // 2
        for u, v in np.asarray(anchors, dtype=int):
            cv2.rectangle(out, (int(u) - h, int(v) - h), (int(u) + h - 1, int(v) + h - 1), (40, 80, 255), 1)
    return out
