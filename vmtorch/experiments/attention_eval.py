"""Motor-primed attention on frames of real reach trials: thesis Tables 5.1-5.4, recall and false positives, the
peripersonal -> motor plans switch, Figures 5.2 / 5.5 / 5.6.

``python scripts/evaluate.py suite=attention`` or ``python scripts/attention_timing.py`` (same function).

Frames (``vmtorch.experiments.attention_record``): CDS reach trials with the textured red glass (target), a green
flute (obstacle) beside it and same-colour distractors outside the reachable space; per frame both 320x240 images,
the proj joints, the planned palm path and the objects' ground-truth boxes (pybullet segmentation).

For every frame, both detectors (hue-saturation histogram windows; SIFT keypoints) run in three modes: ``full``
(the whole image, the baseline), ``peripersonal`` and ``motor`` attention (:class:`vmtorch.vision.attention_tracker.
AttentionPipeline`), each timed per stage (the minimum of ``timing_repeats`` runs per frame, then the median over
frames; one thread). Speed-up = median full-image time / median attended time (both cameras).

Detection quality per (mode, detector), over the object instances visible in an image (at least ``min_area_px``
pixels): an object is *detected* when the detector of its colour reports a detection with at least one positive
(a window whose histogram matches / a matched keypoint) inside the object's box grown by ``tol_px``.
``recall_rate_<object>_<mode>_<detector>`` = detected / visible target (obstacle) instances;
``false_positive_rate_<mode>_<detector>`` = detected / visible distractor instances (same-colour objects the arm
cannot reach: a detection there is a false positive for the reach). ``target_error_px_median_<mode>_<detector>``:
distance of the detector's target estimate (weighted mean of its positives) from the centre of the target's box.

Where the keypoint time goes: ``keypoint_{full,detect,flat}_ms`` and ``keypoint_{area,extrema,descriptor}_share``
(:func:`sift_cost_breakdown`); whether the start-up per-pixel cost predicts each attended pass when applied to the
mask's or to the processed crop's pixels: ``keypoint_cost_ratio_{mask,crop}_<mode>``, with
``keypoint_{mask,crop,process}_fraction_<mode>`` (:func:`_cost_model`; ``random_`` prefix for the random postures).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from vmtorch.utils.config import to_container
from vmtorch.utils.timing import fix_heap_allocator
from vmtorch.utils.paths import CONFIGS

__all__ = ["evaluate_attention", "build_detectors", "object_hits", "attention_overlay_demo", "get_frames",
           "get_random_frames", "reach_plans", "sift_cost_breakdown"]

log = logging.getLogger(__name__)

MODES = ("full", "peripersonal", "motor")
DETS = ("histogram", "keypoints")
STAGES = ("infer", "landscape", "select", "process")



def get_frames(s: Mapping[str, Any], seed: int, progress: bool = True) -> dict[str, np.ndarray]:
    """The cached frames ``s["frames"]``, recorded first when missing (or ``rerecord``)."""
    from vmtorch.experiments.attention_record import load_frames, record_reach_frames

    path = Path(s["frames"])
    if s.get("rerecord") or not path.is_file():
        d = record_reach_frames(s["record"], s["cds_ckpt"], seed=seed, progress=progress)
        if len(d["rgb"]) == 0:
            raise RuntimeError(f"the reach trials recorded no frame (outcomes {d['outcomes'].tolist()})")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **d)
    return load_frames(path)


def _template(frames, i: int, k: int, side: int = 0, pad: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """RGB crop of object k in frame i (its box + pad) and the mask of its saturated pixels."""
    import cv2

    u0, v0, u1, v1, area = frames["boxes"][i, side, k]
    if area <= 0:
        raise ValueError(f"object {frames['objects'][k]} is not visible in frame {i}: no template")
    img = frames["rgb"][i, side]
    H, W = img.shape[:2]
    u0, v0 = max(0, int(u0) - pad), max(0, int(v0) - pad)
    u1, v1 = min(W, int(u1) + 1 + pad), min(H, int(v1) + 1 + pad)
    crop = np.ascontiguousarray(img[v0:v1, u0:u1])
    sat = cv2.cvtColor(crop, cv2.COLOR_RGB2HSV)[..., 1] >= 100
    return crop, sat.astype(np.uint8) * 255


def build_detectors(frames, d: Mapping[str, Any], template_frame: int = 0):
    """Histogram and keypoint detectors of the target and the obstacle, from their crops in ``template_frame``."""
    from vmtorch.vision.detectors import HistogramDetector, MultiHistogramDetector, MultiKeypointDetector

    h, kp = dict(d["histogram"]), dict(d["keypoints"])
    hist, tpl = {}, {}
    for obj in ("target", "obstacle"):
        k = [str(r) for r in frames["roles"]].index(obj)
        crop, mask = _template(frames, template_frame, k)
        hist[obj] = HistogramDetector.from_template(crop, bins=tuple(h["bins"]), mask=mask, window=int(h["window"]),
                                                    stride=int(h["full_stride"]), threshold=float(h["threshold"]))
        tpl[obj] = crop
    kpd = MultiKeypointDetector(tpl, method=kp["method"], ratio=float(kp["ratio"]), min_matches=int(kp["min_matches"]),
                                margin=int(kp.get("margin", 0)), region=str(kp.get("region", "mask")),
                                **dict(kp.get("options") or {}))  # fmt: skip
    return MultiHistogramDetector(hist), kpd


def object_hits(det, box: np.ndarray, tol_px: float, min_points: int = 1) -> bool:
    """Whether a :class:`~vmtorch.vision.detectors.Detection` reports the object of ``box`` (u0, v0, u1, v1, ...):
    a detection with at least ``min_points`` positives inside the box grown by ``tol_px``.

    The suite uses ``min_points = 1`` for the histogram windows (each positive window is a detection of its own) and
    ``min_points = min_matches`` for the keypoint detector: the evidence for an object must lie on the object. (With
    one keypoint, a full image "detected" the glass whenever the matches on the same-textured distractors carried
    the detection over ``min_matches`` -- 32 % of the visible glasses in the 21:40 frames.)"""
    if int(min_points) < 1:
        raise ValueError(f"min_points must be >= 1, got {min_points}")
    if not det.found or len(det.positives) < int(min_points):
        return False
    u0, v0, u1, v1 = (float(b) for b in box[:4])
    p = det.positives
    inside = (p[:, 0] >= u0 - tol_px) & (p[:, 0] <= u1 + tol_px) & (p[:, 1] >= v0 - tol_px) & (p[:, 1] <= v1 + tol_px)
    return int(inside.sum()) >= int(min_points)


def _like(frames, s) -> list[str | None]:
    """For every object: the detector model that would report it (target / obstacle colour)."""
    dis = dict(s["record"]["distractors"])
    out = []
    for name, role in zip(frames["objects"], frames["roles"]):
        role = str(role)
        out.append(role if role in ("target", "obstacle") else str(dis[str(name)]["like"]))
    return out


def evaluate_attention(cfg: DictConfig) -> tuple[dict, dict]:
    """Suite ``attention`` (module docstring). Returns (metrics, objects)."""
    import cv2
    from tqdm.auto import tqdm

    from vmtorch.models.attention import load_attention
    from vmtorch.models.projection import load_projection
    from vmtorch.utils.runs import run_output_dir
    from vmtorch.vision.attention_tracker import AttentionPipeline, AttentionTracker

    s = to_container(cfg.suite)
    seed = int(cfg.seed)
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    fixed_heap = bool(s.get("fix_allocator", True)) and fix_heap_allocator()  # vmtorch.utils.timing: no page faults
    load0 = _load_average()
    out_dir = run_output_dir(cfg, "attention")
    out_dir.mkdir(parents=True, exist_ok=True)
    frames = get_frames(s, seed, bool(s.get("progress", True)))
    n_all = len(frames["rgb"])
    n = n_all if s.get("max_frames") is None else min(n_all, int(s["max_frames"]))
    if n < 1:
        raise ValueError("no frames to evaluate")
    att, proj = load_attention(s["attention_ckpt"]), load_projection(s["projection_ckpt"])
    hist, kp = build_detectors(frames, s["detectors"], int(s.get("template_frame", 0)))
    pipe = AttentionPipeline(att, proj, hist, kp, s["attention"], seed=seed)
    n_pix = pipe.measure_budget(frames["rgb"][0, 0])
    like = _like(frames, s)
    roles = [str(r) for r in frames["roles"]]
    tol = dict(s["tol_px"])
    min_area = float(s["min_area_px"])
    reps = max(1, int(s["timing_repeats"]))
    combos = [(m, d) for d in DETS for m in MODES]
    times = {c: {st: [] for st in STAGES} for c in combos}
    totals = {c: [] for c in combos}
    hits = {c: {r: [0, 0] for r in ("target", "obstacle", "distractor")} for c in combos}
    err = {c: [] for c in combos}
    fallback = {c: 0 for c in combos}
    n_oor = 0
    stride20 = []  # full-image histogram time at stride = window (tiling): the cheapest full scan
    h20 = _stride_variant(hist, int(s["detectors"]["histogram"]["window"]))
    keep = {}  # a few passes for the figures
    fig_frames = _figure_frames(frames, n)
    min_pts = {"histogram": 1, "keypoints": int(s["detectors"]["keypoints"]["min_matches"])}
    # the motor plans of every frame: the reach plan of the hand and the obstacles the histogram tracker estimated in
    # the trial's earlier cycles (its peripersonal -> motor switch, run first over each trial's frames)
    pl = dict(s.get("plans") or {})
    tpipe = AttentionPipeline(att, proj, hist, None, s["attention"], seed=seed)
    source = str(pl.get("obstacle_estimate", "controller"))
    plans_of, tracker = _tracker_trials(frames, n, tpipe, AttentionTracker, s, roles, tol, min_area, source)
    if pl.get("obstacles") and pl.get("tracked_variant", True) and source == "controller":  # the tracker's own
        tpipe = AttentionPipeline(att, proj, hist, None, s["attention"], seed=seed)
        plans_tr, tracked = _tracker_trials(frames, n, tpipe, AttentionTracker, s, roles, tol, min_area, "tracker")
        tracker.update({k.replace("tracker_", "tracker_tracked_", 1) if k.startswith("tracker_") else f"tracked_{k}": v
                        for k, v in tracked.items()})  # fmt: skip
        combos += [("motor_tracked", d) for d in DETS]
        for c in combos[-2:]:
            times[c], totals[c], err[c], fallback[c] = {st: [] for st in STAGES}, [], [], 0
            hits[c] = {r: [0, 0] for r in ("target", "obstacle", "distractor")}
    per_frame = {c: [] for c in combos}  # per frame: role -> (hits, visible), for the budget curve
    area = {c: [] for c in combos}  # keypoint passes: (crop pixels, mask pixels), both cameras
    for i in tqdm(range(n), desc="attention frames", disable=not s.get("progress", True)):
        imgs, q = frames["rgb"][i], frames["q_proj"][i]
        for c in combos:
            best = None
            kind, path = (("motor", plans_tr[i]) if c[0] == "motor_tracked" else (c[0], plans_of[i]))
            for _ in range(reps):
                r = pipe.run(imgs, q, kind, c[1], path)
                best = r if best is None or r.total_s < best.total_s else best
            best_t = best.times_s
            for st in STAGES:
                times[c][st].append(best_t[st])
            totals[c].append(sum(best_t.values()))
            fallback[c] += int(any(best.fallback))
            if c[1] == "keypoints":  # what the SIFT pass processed (both cameras), for the cost-model check
                area[c].append((sum(best.crop_px), sum(int(m.sum()) if m is not None else int(im.shape[0] * im.shape[1])
                                                       for m, im in zip(best.masks, imgs))))  # fmt: skip
            if c == ("peripersonal", "histogram"):
                n_oor += int(best.out_of_range)
            fh = _frame_hits(frames, i, best, roles, like, float(tol[c[1]]), min_pts[c[1]], min_area, err[c])
            per_frame[c].append(fh)
            for key, (h, m_) in fh.items():
                hits[c][key][0] += h
                hits[c][key][1] += m_
            if i in fig_frames:
                keep[(i, c)] = best
        t20 = []
        for _ in range(reps):
            t0 = _now()
            for j in range(2):
                h20.detect(imgs[j])
            t20.append(_now() - t0)
        stride20.append(min(t20))
    metrics: dict[str, Any] = {"n_frames": n, "n_frames_recorded": n_all,
                               "n_trials": int(len(np.unique(frames["trial"][:n]))),
                               "trial_outcomes": ",".join(str(o) for o in frames["outcomes"]),
                               "keypoint_pixel_budget": int(n_pix), "heap_allocator_fixed": fixed_heap,
                               "head_out_of_range_rate": n_oor / n}  # fmt: skip
    med = lambda a: float(np.median(a)) * 1e3  # noqa: E731  ms
    for c in combos:
        tag = f"{c[0]}_{c[1]}"
        for st in STAGES:
            metrics[f"{st}_ms_{tag}"] = med(times[c][st])
        metrics[f"total_ms_{tag}"] = med(totals[c])
        metrics[f"fallback_rate_{tag}"] = fallback[c] / n
        for r in ("target", "obstacle"):
            h, m = hits[c][r]
            metrics[f"recall_rate_{r}_{tag}"] = h / m if m else float("nan")
        h, m = hits[c]["distractor"]
        metrics[f"false_positive_rate_{tag}"] = h / m if m else float("nan")
        metrics[f"target_error_px_median_{tag}"] = float(np.median(err[c])) if err[c] else float("nan")
    metrics["n_visible_target"] = hits[combos[0]]["target"][1]
    metrics["n_visible_obstacle"] = hits[combos[0]]["obstacle"][1]
    metrics["n_visible_distractor"] = hits[combos[0]]["distractor"][1]
    metrics["total_ms_full_histogram_stride_window"] = med(stride20)
    metrics.update(_cost_model(area, times, combos, pipe, frames["rgb"].shape[2] * frames["rgb"].shape[3]))
    if s.get("cost_breakdown", True):
        must = [k for k, r in enumerate(roles) if r in ("target", "obstacle")]  # what a pass must find
        metrics.update(sift_cost_breakdown(frames["rgb"][:n:3, 0], kp.detector, reps, frames["boxes"][:n:3, 0][:, must],
                                           float(tol["keypoints"])))  # fmt: skip
    for m in ("peripersonal", "motor", "motor_tracked"):
        for d in DETS:
            if (m, d) not in combos:
                continue
            metrics[f"speedup_{m}_{d}"] = metrics[f"total_ms_full_{d}"] / metrics[f"total_ms_{m}_{d}"]
            for r in ("target", "obstacle"):
                full = metrics[f"recall_rate_{r}_full_{d}"]
                metrics[f"recall_ratio_{r}_{m}_{d}"] = metrics[f"recall_rate_{r}_{m}_{d}"] / full if full else float("nan")
        if (m, "histogram") in combos:
            metrics[f"speedup_{m}_histogram_vs_stride_window"] = (metrics["total_ms_full_histogram_stride_window"]
                                                                 / metrics[f"total_ms_{m}_histogram"])  # fmt: skip
    metrics.update(tracker)
    if s.get("random"):  # the thesis' peripersonal protocol (Fig. 5.6(a-b)): random posture, objects anywhere in reach
        metrics.update(_random_protocol(s, att, pipe, tol, min_pts, min_area, reps, out_dir))
    curve = None
    if s.get("curve"):  # recall vs speed-up over the budget (every k-th frame, one timing run per pass)
        curve = _budget_curve(frames, n, s, att, proj, hist, kp, pipe, plans_of, per_frame, totals, roles, like, tol,
                              min_pts, min_area, seed)  # fmt: skip
        (out_dir / "budget_curve.json").write_text(json.dumps(curve, indent=1))
    # other work on the machine slows the passes unevenly (shared caches): the timings of a loaded run are suspect
    metrics["load_average_start"], metrics["load_average_end"] = load0, _load_average()
    if max(load0, metrics["load_average_end"]) > 1.5:
        log.warning("load average %.1f / %.1f during the attention timings: other processes share the CPUs, the "
                    "stage times and speed-ups are not those of a quiet machine", load0, metrics["load_average_end"])
    metrics = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in metrics.items()}
    metrics = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in metrics.items()}
    tables = _tables(metrics)
    metrics = {k: v for k, v in metrics.items() if v is not None}  # undefined rates (no instance) are left out
    (out_dir / "attention_tables.md").write_text(tables)
    if s.get("plot", True):
        _figures(frames, keep, fig_frames, out_dir, pipe)
        _cost_figure(area, times, combos, pipe, out_dir / "fig_keypoint_cost.png")
        if curve is not None:
            _curve_figure(curve, out_dir / "fig_budget_curve.png")
    return metrics, {"tables": tables, "frames": n}


def sift_cost_breakdown(images: np.ndarray, detector, repeats: int = 3, object_boxes: np.ndarray | None = None,
                        tol_px: float = 0.0) -> dict[str, float]:  # fmt: skip
    """Where a full-image keypoint pass spends its time, over ``images`` (N, H, W, 3) RGB: ``detectAndCompute`` on the
    image, ``detect`` only (no descriptors), and ``detect`` on a flat grey image of the same size (the scale space and
    the extrema scan with no keypoint: the part that scales with the area alone). Keys (medians over the images, ms
    per image, thread CPU time, fastest of ``repeats``): ``keypoint_full_ms``, ``keypoint_detect_ms``,
    ``keypoint_flat_ms``, ``keypoint_n_keypoints``; the shares of ``keypoint_full_ms``: ``keypoint_area_share`` (flat),
    ``keypoint_extrema_share`` (detect - flat: refinement and orientation of the keypoints), ``keypoint_descriptor_share``
    (full - detect) and ``keypoint_descriptor_us_per_keypoint``.

    With ``object_boxes`` (N, K, >= 4) the ground-truth boxes ``u0, v0, u1, v1`` of the objects a pass must find
    (a box with u0 < 0 is not in view), grown by ``tol_px``: ``keypoint_object_share``, the median fraction of the
    image's keypoints inside the boxes; ``keypoint_object_area_fraction``, the boxes' share of the pixels; and
    ``keypoint_object_cost_bound``, the share of the full-image time that a pass processing exactly those boxes would
    still take by this breakdown (area share x area fraction + keypoint shares x object share): an oracle's bound,
    which no attention that must find those objects can beat."""
    import cv2

    def fastest(f) -> float:
        ts = []
        for _ in range(max(1, int(repeats))):
            t0 = _now()
            f()
            ts.append(_now() - t0)
        return min(ts)

    if object_boxes is not None and len(object_boxes) != len(images):
        raise ValueError(f"object_boxes has {len(object_boxes)} rows for {len(images)} images")
    rows, obj = [], []
    for i, img in enumerate(images):
        g = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
        flat = np.full_like(g, int(np.median(g)))
        kps = detector.detect(g, None)
        rows.append((fastest(lambda: detector.detectAndCompute(g, None)), fastest(lambda: detector.detect(g, None)),
                     fastest(lambda: detector.detect(flat, None)), len(kps)))  # fmt: skip
        if object_boxes is not None:
            inside = np.zeros(g.shape, bool)
            for b in np.asarray(object_boxes[i], float):
                if b[0] < 0:
                    continue
                v0, v1 = max(0, int(b[1] - tol_px)), min(g.shape[0], int(np.ceil(b[3] + tol_px)) + 1)
                u0, u1 = max(0, int(b[0] - tol_px)), min(g.shape[1], int(np.ceil(b[2] + tol_px)) + 1)
                inside[v0:v1, u0:u1] = True
            pts = np.array([k.pt for k in kps], float).reshape(-1, 2).astype(int)
            on = inside[pts[:, 1], pts[:, 0]].mean() if len(pts) else float("nan")
            obj.append((on, inside.mean()))
    full, det, flat, nk = (np.asarray(c, float) for c in zip(*rows))
    out = {}
    if obj:
        on, area = (np.asarray(c, float) for c in zip(*obj))
        a_sh, k_sh = flat / full, (full - flat) / full  # area-driven and keypoint-driven shares per image
        out = {"keypoint_object_share": float(np.nanmedian(on)), "keypoint_object_area_fraction": float(np.median(area)),
               "keypoint_object_cost_bound": float(np.nanmedian(a_sh * area + k_sh * on))}  # fmt: skip
    return {**out, "keypoint_full_ms": float(np.median(full)) * 1e3, "keypoint_detect_ms": float(np.median(det)) * 1e3,
            "keypoint_flat_ms": float(np.median(flat)) * 1e3, "keypoint_n_keypoints": float(np.median(nk)),
            "keypoint_area_share": float(np.median(flat / full)),
            "keypoint_extrema_share": float(np.median((det - flat) / full)),
            "keypoint_descriptor_share": float(np.median((full - det) / full)),
            "keypoint_descriptor_us_per_keypoint": float(np.median((full - det) / np.maximum(nk, 1))) * 1e6}


def _cost_model(area, times, combos, pipe, hw: int) -> dict[str, float]:
    """Does the start-up cost model predict the keypoint passes' time (thesis 5.3.1: "estimate cost per pixel")?

    Per attended keypoint pass, the prediction is ``unit_cost x pixels`` (the per-pixel cost measured at start-up on a
    full image, ``AttentionPipeline.measure_budget``), once with the mask's pixels (what the thesis' budget counts) and
    once with the crop's pixels (what the cropping detector processes: the mask's bounding box, grown by its margin).
    Keys per mode: ``keypoint_cost_ratio_{mask,crop}_<mode>`` = median over frames of predicted / measured
    ``process`` time (1 = exact), ``keypoint_{mask,crop}_fraction_<mode>`` = median share of the image pixels
    (both cameras), ``keypoint_process_fraction_<mode>`` = median process time / the full image's median."""
    out: dict[str, float] = {}
    if pipe.budget is None:
        return out
    unit = pipe.budget.unit_cost_s
    full = float(np.median(times[("full", "keypoints")]["process"]))
    for c in combos:
        if c[1] != "keypoints" or not area[c]:
            continue
        a = np.asarray(area[c], float)  # (n, 2): crop, mask pixels
        t = np.asarray(times[c]["process"], float)
        ok = t > 0
        out[f"keypoint_cost_ratio_crop_{c[0]}"] = float(np.median(unit * a[ok, 0] / t[ok]))
        out[f"keypoint_cost_ratio_mask_{c[0]}"] = float(np.median(unit * a[ok, 1] / t[ok]))
        out[f"keypoint_crop_fraction_{c[0]}"] = float(np.median(a[:, 0])) / (2 * hw)
        out[f"keypoint_mask_fraction_{c[0]}"] = float(np.median(a[:, 1])) / (2 * hw)
        out[f"keypoint_process_fraction_{c[0]}"] = float(np.median(t)) / full if full > 0 else float("nan")
    return out


def _cost_figure(area, times, combos, pipe, path: Path) -> None:
    """Measured SIFT process time per pass (both cameras) against the start-up cost model's prediction from the mask's
    pixels (left) and from the processed crop's pixels (right); the diagonal is an exact model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if pipe.budget is None:
        return
    unit = pipe.budget.unit_cost_s * 1e3
    fig, ax = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for a, k, name in zip(ax, (1, 0), ("mask pixels (the thesis' budget)", "crop pixels (what SIFT processes)")):
        top = 0.0
        for c, col in zip([c for c in combos if c[1] == "keypoints"], ("k", "tab:blue", "tab:red", "tab:orange")):
            xy = np.asarray(area[c], float)
            if not len(xy):
                continue
            x, y = unit * xy[:, k], np.asarray(times[c]["process"]) * 1e3
            a.scatter(x, y, s=6, color=col, alpha=0.5, label=c[0])
            top = max(top, x.max(), y.max())
        a.plot([0, top], [0, top], "k:", lw=0.8)
        a.set_xlabel("predicted [ms] = start-up cost per pixel x pixels")
        a.set_title(name, fontsize=9)
        a.legend(fontsize=8, loc="upper left")
    ax[0].set_ylabel("measured SIFT time per stereo pass [ms]")
    fig.suptitle("Keypoint budget: does the per-pixel cost model predict the attended pass?", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _frame_hits(frames, i, res, roles, like, tol: float, min_points: int, min_area: float, err: list | None = None
                ) -> dict[str, tuple[int, int]]:  # fmt: skip
    """role (target / obstacle / distractor) -> (detected, visible) instances of frame i in a pass' detections; the
    target's localisation errors are appended to ``err``."""
    out = {r: [0, 0] for r in ("target", "obstacle", "distractor")}
    for j in range(2):
        boxes = frames["boxes"][i, j]
        for k, role in enumerate(roles):
            if boxes[k, 4] < min_area:
                continue
            det = res.detections[j][like[k]]
            key = role if role in ("target", "obstacle") else "distractor"
            out[key][0] += int(object_hits(det, boxes[k], tol, min_points))
            out[key][1] += 1
            if err is not None and role == "target" and det.found:
                centre = 0.5 * (boxes[k, :2] + boxes[k, 2:4])
                err.append(float(np.linalg.norm(det.uv - centre)))
    return {k: (v[0], v[1]) for k, v in out.items()}


def get_random_frames(s: Mapping[str, Any], att, progress: bool = True) -> dict[str, np.ndarray]:
    """The cached random-posture frames ``s["random"]["frames"]`` (recorded first when missing or ``rerecord``): the
    posture range is the attention network's training range, reachability the tracker's arm IK test."""
    from vmtorch.experiments.attention_record import load_frames, record_random_frames

    rnd = dict(s["random"])
    path = Path(rnd["frames"])
    if rnd.get("rerecord") or not path.is_file():
        d = record_random_frames(s["record"], rnd, s["cds_ckpt"], att.q_min.numpy(), att.q_max.numpy(),
                                 _reach_check(s), float(s["min_area_px"]), progress)  # fmt: skip
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **d)
    return load_frames(path)


def _random_protocol(s, att, pipe, tol, min_pts, min_area, reps: int, out_dir: Path) -> dict[str, Any]:
    """Peripersonal attention against the full image on the random-posture frames (:func:`get_random_frames`), both
    detectors, timed and scored like the reach frames. Keys ``random_*`` (the same names as the reach frames' keys
    after the prefix); a figure ``fig_random.png`` of a few frames (like Fig. 5.6(a-b))."""
    from tqdm.auto import tqdm

    fr = get_random_frames(s, att, bool(s.get("progress", True)))
    n = len(fr["rgb"])
    like, roles = _like(fr, s), [str(r) for r in fr["roles"]]
    combos = [(m, d) for d in DETS for m in ("full", "peripersonal")]
    tot = {c: [] for c in combos}
    proc = {c: {"process": []} for c in combos}
    area = {c: [] for c in combos}  # keypoint passes: (crop, mask) pixels, both cameras
    hits = {c: {r: [0, 0] for r in ("target", "obstacle", "distractor")} for c in combos}
    keep = {}
    shown = set(np.linspace(0, n - 1, min(4, n)).round().astype(int).tolist())
    n_oor = 0
    for i in tqdm(range(n), desc="random-posture frames", disable=not s.get("progress", True)):
        for c in combos:
            best = None
            for _ in range(reps):
                r = pipe.run(fr["rgb"][i], fr["q_proj"][i], c[0], c[1])
                best = r if best is None or r.total_s < best.total_s else best
            tot[c].append(best.total_s)
            proc[c]["process"].append(best.times_s["process"])
            if c[1] == "keypoints":
                area[c].append((sum(best.crop_px), sum(int(m.sum()) if m is not None else int(im.shape[0] * im.shape[1])
                                                       for m, im in zip(best.masks, fr["rgb"][i]))))  # fmt: skip
            n_oor += int(c == ("peripersonal", "histogram") and best.out_of_range)
            for key, (h, m_) in _frame_hits(fr, i, best, roles, like, float(tol[c[1]]), min_pts[c[1]], min_area).items():
                hits[c][key][0] += h
                hits[c][key][1] += m_
            if i in shown and c[0] == "peripersonal":
                keep[(i, c)] = best
    m: dict[str, Any] = {"random_n_frames": n, "random_n_draws": int(fr["n_draws"]),
                         "random_head_out_of_range_rate": n_oor / n}  # fmt: skip
    for c in combos:
        tag = f"{c[0]}_{c[1]}"
        m[f"random_total_ms_{tag}"] = float(np.median(tot[c])) * 1e3
        for r in ("target", "obstacle"):
            h, v = hits[c][r]
            m[f"random_recall_rate_{r}_{tag}"] = h / v if v else float("nan")
        h, v = hits[c]["distractor"]
        m[f"random_false_positive_rate_{tag}"] = h / v if v else float("nan")
    for r in ("target", "obstacle", "distractor"):
        m[f"random_n_visible_{r}"] = hits[combos[0]][r][1]
    hw = fr["rgb"].shape[2] * fr["rgb"].shape[3]
    m.update({f"random_{k}": v for k, v in _cost_model(area, proc, combos, pipe, hw).items()})
    for d in DETS:
        m[f"random_speedup_peripersonal_{d}"] = m[f"random_total_ms_full_{d}"] / m[f"random_total_ms_peripersonal_{d}"]
        for r in ("target", "obstacle"):
            full = m[f"random_recall_rate_{r}_full_{d}"]
            m[f"random_recall_ratio_{r}_peripersonal_{d}"] = (m[f"random_recall_rate_{r}_peripersonal_{d}"] / full
                                                             if full else float("nan"))  # fmt: skip
    if s.get("plot", True) and keep:
        _random_figure(fr, keep, sorted(shown), out_dir / "fig_random.png")
    return m


def _random_figure(fr, keep, shown, path: Path) -> None:
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vmtorch.vision.attention import overlay

    fig, ax = plt.subplots(2, len(shown), figsize=(3.4 * len(shown), 5.6), squeeze=False)
    for b, i in enumerate(shown):
        for a, det in enumerate(DETS):
            r = keep[(i, ("peripersonal", det))]
            img = fr["rgb"][i, 0]
            o = img
            if r.landscapes is not None and r.landscapes[0].any():
                o = overlay(img, r.landscapes[0], r.anchors[0])
                if r.masks[0] is not None:
                    cs, _ = cv2.findContours(r.masks[0].astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                    cv2.drawContours(o, cs, -1, (255, 255, 0), 1)
                    for d in r.detections[0].values():
                        for u, v in d.positives.astype(int):
                            cv2.circle(o, (int(u), int(v)), 3, (40, 80, 255), 1)
            ax[a, b].imshow(o)
            ax[a, b].set_title(f"random posture {i}: peripersonal / {det}", fontsize=8)
            ax[a, b].axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _budget_curve(frames, n, s, att, proj, hist, kp, pipe, plans_of, per_frame, totals, roles, like, tol, min_pts,
                  min_area, seed) -> dict:  # fmt: skip
    """Recall (as a fraction of the full image's on the same frames) and speed-up of the attended passes for several
    budgets: windows per image (histogram) and pixel fractions (keypoints); every ``curve.every``-th frame."""
    from tqdm.auto import tqdm

    from vmtorch.vision.attention_tracker import AttentionPipeline

    cv = dict(s["curve"])
    idx = list(range(0, n, max(1, int(cv.get("every", 3)))))
    reps = max(1, int(cv.get("repeats", 1)))
    out_reps = {"repeats": reps}
    sweeps = {"histogram": ("n_windows", [int(v) for v in cv["n_windows"]]),
              "keypoints": ("pixel_fraction", [float(v) for v in cv["pixel_fraction"]])}  # fmt: skip
    out: dict[str, Any] = {"frames": len(idx), "every": int(cv.get("every", 3)), **out_reps}
    for det, (key, values) in sweeps.items():
        full_ms = float(np.median([totals[("full", det)][i] for i in idx])) * 1e3
        full = {r: sum(per_frame[("full", det)][i][r][0] for i in idx) for r in ("target", "obstacle", "distractor")}
        vis = {r: sum(per_frame[("full", det)][i][r][1] for i in idx) for r in ("target", "obstacle", "distractor")}
        rows = []
        for v in tqdm(values, desc=f"budget curve {det}", disable=not s.get("progress", True)):
            # one budget for both kinds along the sweep (motor_pixel_fraction off)
            cp = AttentionPipeline(att, proj, hist, kp, {**dict(s["attention"]), key: v, "motor_pixel_fraction": None},
                                   seed=seed)
            cp.budget = pipe.budget
            cp.set_budget_fractions(cp.s.pixel_fraction, cp.s.motor_pixel_fraction)  # as measure_budget does
            for kind in ("peripersonal", "motor"):
                hit = {r: 0 for r in full}
                ms, used = [], []
                for i in idx:
                    r = min((cp.run(frames["rgb"][i], frames["q_proj"][i], kind, det, plans_of[i]) for _ in range(reps)),
                            key=lambda p: p.total_s)  # the fastest of ``curve.repeats`` runs (its detections are scored)
                    ms.append(r.total_s * 1e3)
                    used += [len(a) for a in r.anchors if a is not None]  # fewer when distinct windows fill the support
                    for role, (h, _) in _frame_hits(frames, i, r, roles, like, float(tol[det]), min_pts[det],
                                                    min_area).items():  # fmt: skip
                        hit[role] += h
                rows.append({"kind": kind, key: v, "n_units": int(cp.n_pixels) if det == "keypoints" else v,
                             "windows_per_image_mean": float(np.mean(used)) if used else None,
                             "total_ms": float(np.median(ms)), "speedup": full_ms / float(np.median(ms)),
                             **{f"recall_ratio_{r}": hit[r] / full[r] if full[r] else None for r in ("target", "obstacle")},
                             "false_positive_rate": hit["distractor"] / vis["distractor"] if vis["distractor"] else None})
        out[det] = {"budget": key, "full_ms": full_ms, "rows": rows,
                    "full_recall": {r: full[r] / vis[r] if vis[r] else None for r in full}}  # fmt: skip
    return out


def _curve_figure(curve: Mapping[str, Any], path: Path) -> None:
    """Recall (fraction of full-image) against speed-up over the budget, both detectors and kinds of attention."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    thesis = {("peripersonal", "histogram"): 2.4, ("peripersonal", "keypoints"): 1.6, ("motor", "histogram"): 3.1,
              ("motor", "keypoints"): 1.7}  # fmt: skip
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    for a, det in zip(ax, ("histogram", "keypoints")):
        c = curve[det]
        for kind, col in (("peripersonal", "tab:blue"), ("motor", "tab:red")):
            rows = [r for r in c["rows"] if r["kind"] == kind]
            x = [r["speedup"] for r in rows]
            for obj, ls in (("target", "-"), ("obstacle", "--")):
                y = [r[f"recall_ratio_{obj}"] for r in rows]
                a.plot(x, y, ls, color=col, marker="o", label=f"{kind}, {obj}")
            for r, xx in zip(rows, x):
                a.annotate(f"{r[c['budget']]:g}", (xx, r["recall_ratio_target"]), fontsize=7, xytext=(3, 3),
                           textcoords="offset points")  # fmt: skip
            a.axvline(thesis[(kind, det)], color=col, lw=0.8, ls=":")
        a.axhline(0.95, color="k", lw=0.8, ls=":")
        a.set_xlabel("speed-up vs full image (median total, both cameras)")
        a.set_ylabel("recall / full-image recall")
        name = "histogram windows (label: windows per image)" if det == "histogram" else \
            "SIFT (label: budget, fraction of the full-image time)"
        a.set_title(f"{name}\n{curve['frames']} frames; dotted: thesis speed-ups, 95 %", fontsize=9)
        a.set_ylim(0, 1.1)
        a.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _load_average() -> float:
    """The 1-minute load average (NaN where the OS has none)."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return float("nan")


def _now() -> float:
    import time

    return time.thread_time()  # CPU time, like the pipeline's stages (AttentionPipeline clock="cpu")


def _stride_variant(hist, stride: int):
    from vmtorch.vision.detectors import HistogramDetector, MultiHistogramDetector

    dets = {}
    for n, d in hist.detectors.items():
        dets[n] = HistogramDetector(d.model, window=d.window, stride=stride, threshold=d.threshold)
    return MultiHistogramDetector(dets)


def _shown_trial(frames, n: int) -> int:
    """The first successful trial among the first n frames (else the first trial): the one the figures show."""
    trials = np.unique(frames["trial"][:n])
    ok = [t for t in trials if str(frames["outcomes"][int(t)]) == "success"]
    return int(ok[0] if ok else trials[0])


def _figure_frames(frames, n: int) -> list[int]:
    """Frames of the shown trial for the figures: its start, middle and last recorded cycle."""
    idx = np.flatnonzero(frames["trial"][:n] == _shown_trial(frames, n))
    return sorted({int(idx[0]), int(idx[len(idx) // 2]), int(idx[-1])})


def reach_plans(frames, s: Mapping[str, Any]) -> list[np.ndarray]:
    """The reach plan of every frame: the planned path of the hand point ``s["plans"]["hand_point"]`` (``grasp``: the
    grasp centre, where the closed hand holds the glass axis; ``palm``: the recorded palm path itself)."""
    from vmtorch.vision.attention_tracker import hand_plan

    hp = str(dict(s.get("plans") or {}).get("hand_point", "grasp"))
    if hp == "palm":
        return [np.asarray(p, float) for p in frames["path"]]
    if hp != "grasp":
        raise ValueError(f"plans.hand_point must be 'grasp' or 'palm', got {hp!r}")
    return [hand_plan(p, float(y)) for p, y in zip(frames["path"], frames["yaw"])]


def _reach_check(s: Mapping[str, Any]):
    """The tracker's reachable-space test with the torso settings of the recorded trials' controller."""
    from vmtorch.vision.attention_tracker import ReachCheck

    rec = dict(s["record"])
    ctl = dict(to_container(OmegaConf.load(CONFIGS / "suite" / f"{rec['suite']}.yaml"))["controller"])
    ctl.update(dict(rec.get("controller") or {}))
    return ReachCheck(ctl.get("q_torso_deg", (15.0, 0.0, 0.0)), ctl.get("torso_dofs") or ())


def _tracker_trials(frames, n, pipe, Tracker, s, roles, tol, min_area, source: str = "controller"
                    ) -> tuple[list, dict]:  # fmt: skip
    """Run the peripersonal -> motor switch over each trial's frames (histogram detector). Returns the motor plans of
    every frame and metrics: the cycle of the switch, the target / obstacle recall of the tracked passes, the
    obstacle plans' availability and error (against the simulator's position).

    The motor plans are the reach plan and one-point plans of the obstacles ``s["plans"]["obstacles"]``. ``source``:
    ``controller`` -- the obstacle's position in the recorded scene stands in for the controller's obstacle estimate
    (the recorded CDSController estimates none; the obstacle controller of chapter 3 gets it from its full-image
    segmentation), like the reach plan, which comes from the controller's target estimate; ``tracker`` -- the
    tracker's own stereo estimates from its attended detections, *before* that frame (self-contained)."""
    pl = dict(s.get("plans") or {})
    names = tuple(pl.get("obstacles") or ())
    if source not in ("controller", "tracker"):
        raise ValueError(f"source must be 'controller' or 'tracker', got {source!r}")
    objects = [str(o) for o in frames["objects"]]
    for o in names:
        if o not in objects:
            raise ValueError(f"plans.obstacles: no object {o!r} in the recorded frames (have {objects})")
    reach = reach_plans(frames, s)
    if source == "controller":
        reach = [[r, *(frames["positions"][i, objects.index(o)][None] for o in names)] for i, r in enumerate(reach)]
    obstacles = names if source == "tracker" else ()
    out, switch, n_motor, tot_ms, est_ms, est_err = {}, [], 0, [], [], []
    hit = {"target": [0, 0], "obstacle": [0, 0]}
    k_of = {r: roles.index(r) for r in ("target", "obstacle") if r in roles}
    plans_of: list = [None] * n
    n_est = 0
    reach_check = _reach_check(s) if obstacles and pl.get("reach_check", True) else None
    for t in np.unique(frames["trial"][:n]):
        tr = Tracker(pipe, "histogram", "target", obstacles=obstacles, max_reproj_px=float(pl.get("max_reproj_px", 8.0)),
                     reachable=reach_check, bootstrap_windows=pl.get("bootstrap_windows"),
                     bootstrap_cycles=int(pl.get("bootstrap_cycles", 1)), cluster_px=pl.get("cluster_px"),
                     history=int(pl.get("history", 1)))  # fmt: skip
        for i in np.flatnonzero(frames["trial"][:n] == t):
            plans_of[i] = tr.plans(reach[i])  # what the tracker knows before this cycle
            n_est += int(len(plans_of[i]) > 1)
            r = tr.step(frames["rgb"][i], frames["q_proj"][i], reach[i])
            tot_ms.append((r.total_s + tr.estimate_s) * 1e3)
            est_ms.append(tr.estimate_s * 1e3)
            n_motor += int(r.kind == "motor")
            for name, k in k_of.items():
                for j in range(2):
                    b = frames["boxes"][i, j, k]
                    if b[4] >= min_area:
                        hit[name][1] += 1
                        hit[name][0] += int(object_hits(r.detections[j][name], b, float(tol["histogram"])))
            if len(plans_of[i]) > 1 and "obstacle" in k_of:  # the obstacle plan used in this frame vs the scene
                est_err.append(float(np.linalg.norm(plans_of[i][1][0] - frames["positions"][i, k_of["obstacle"]])))
        hist = tr.history
        switch.append(hist.index("motor") if "motor" in hist else -1)
    out["tracker_switch_cycle_median"] = float(np.median(switch))
    out["tracker_motor_rate"] = n_motor / n
    for name, (h, m) in hit.items():
        out[f"tracker_recall_rate_{name}"] = h / m if m else float("nan")
    out["tracker_total_ms_median"] = float(np.median(tot_ms))
    out["tracker_obstacle_estimate_ms_median"] = float(np.median(est_ms))
    out["motor_obstacle_plan_rate"] = n_est / n  # frames whose motor plans include an obstacle estimate
    out["obstacle_estimate_error_m_median"] = float(np.median(est_err)) if est_err else float("nan")
    return plans_of, out


def _tables(m: Mapping[str, Any]) -> str:
    """Tables 5.1-5.4 (ms, both cameras, medians) with the thesis' numbers for comparison."""
    thesis = {("peripersonal", "histogram"): (0, 35.5, 7, 26.5, 69, 168, 2.4),
              ("peripersonal", "keypoints"): (0, 35.5, 6.5, 280, 322, 515.5, 1.6),
              ("motor", "histogram"): (1, 18, 7, 28, 54, 168, 3.1),
              ("motor", "keypoints"): (1, 18, 6.5, 281, 306.5, 515.5, 1.7)}  # fmt: skip
    lines = [f"# Attention timing (thesis Tables 5.1-5.4), {m['n_frames']} frames of {m['n_trials']} reach trials, "
             "both cameras, medians [ms]\n"]  # fmt: skip
    for num, ((kind, det), th) in enumerate(thesis.items(), 1):
        tag = f"{kind}_{det}"
        sel = "sampling" if det == "histogram" else "thresholding"
        lines += [f"\n## Table 5.{num}: {kind} attention, {det} detector\n",
                  f"| | infer | landscape | {sel} | sparse processing | total | full image | speed-up |",
                  "|---|---|---|---|---|---|---|---|",
                  "| ours | " + " | ".join(f"{m[f'{st}_ms_{tag}']:.2f}" for st in STAGES)
                  + f" | {m[f'total_ms_{tag}']:.2f} | {m[f'total_ms_full_{det}']:.2f} | {m[f'speedup_{tag}']:.1f}x |",
                  "| thesis | " + " | ".join(str(v) for v in th[:6]) + f" | {th[6]}x |",
                  "",
                  f"recall target {m[f'recall_rate_target_{tag}']:.3f} (full {m[f'recall_rate_target_full_{det}']:.3f}), "
                  f"obstacle {_f(m[f'recall_rate_obstacle_{tag}'])} (full {_f(m[f'recall_rate_obstacle_full_{det}'])}), "
                  f"false positives {_f(m[f'false_positive_rate_{tag}'])} (full {_f(m[f'false_positive_rate_full_{det}'])})"]  # fmt: skip
    lines += ["\n## Recall (target / obstacle) and false positives on the distractors\n",
              "| | histogram | keypoints |", "|---|---|---|"]
    for kind in ("full", "peripersonal", "motor", "motor_tracked"):
        if f"recall_rate_target_{kind}_histogram" not in m:
            continue
        cells = [f"{_f(m[f'recall_rate_target_{kind}_{d}'])} / {_f(m[f'recall_rate_obstacle_{kind}_{d}'])}, "
                 f"FP {_f(m[f'false_positive_rate_{kind}_{d}'])}" for d in ("histogram", "keypoints")]
        lines.append(f"| {kind} | " + " | ".join(cells) + " |")
    if "random_n_frames" in m:  # the thesis' peripersonal protocol (Fig. 5.6(a-b)), next to the reach frames
        lines += [f"\n## Random posture, objects at random reachable positions ({m['random_n_frames']} frames; "
                  "thesis Fig. 5.6(a-b) protocol)\n",
                  "| | histogram | keypoints |", "|---|---|---|"]  # fmt: skip
        for kind in ("full", "peripersonal"):
            cells = [f"{_f(m.get(f'random_recall_rate_target_{kind}_{d}'))} / "
                     f"{_f(m.get(f'random_recall_rate_obstacle_{kind}_{d}'))}, "
                     f"FP {_f(m.get(f'random_false_positive_rate_{kind}_{d}'))}, "
                     f"{m[f'random_total_ms_{kind}_{d}']:.2f} ms" for d in ("histogram", "keypoints")]  # fmt: skip
            lines.append(f"| {kind} | " + " | ".join(cells) + " |")
        lines.append("| speed-up | " + " | ".join(f"{m[f'random_speedup_peripersonal_{d}']:.2f}x"
                                                 for d in ("histogram", "keypoints")) + " |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _f(v) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def _figures(frames, keep, fig_frames, out_dir: Path, pipe) -> None:
    """fig_5_2.png (motor landscape, windows, plan; both cameras), fig_5_5.png (peripersonal landscapes),
    fig_5_6.png (the four combinations over the first trial: start, middle, end)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vmtorch.vision.attention import overlay

    def ov(i, c, j):
        r = keep[(i, c)]
        img = frames["rgb"][i, j]
        if r.landscapes is None or not r.landscapes[j].any():
            return img
        lam = r.landscapes[j]
        anchors = r.anchors[j]
        o = overlay(img, lam, anchors, path_uv=None if r.path_uv is None else r.path_uv[j])
        if r.masks[j] is not None:  # the thresholded region's outline
            import cv2

            cs, _ = cv2.findContours(r.masks[j].astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(o, cs, -1, (255, 255, 0), 1)
            for d in r.detections[j].values():
                for u, v in d.positives.astype(int):
                    cv2.circle(o, (int(u), int(v)), 3, (40, 80, 255), 1)
        return o

    mid = fig_frames[len(fig_frames) // 2]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.9))
    for j, side in enumerate(("left", "right")):
        ax[j].imshow(ov(mid, ("motor", "histogram"), j))
        ax[j].set_title(f"{side} camera: motor plans landscape, 50 windows, plan")
        ax[j].axis("off")
    fig.tight_layout()
    fig.savefig(out_dir / "fig_5_2.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(len(fig_frames), 2, figsize=(10, 3.8 * len(fig_frames)), squeeze=False)
    for r_, i in enumerate(fig_frames):
        for j in range(2):
            ax[r_, j].imshow(ov(i, ("peripersonal", "keypoints"), j))
            ax[r_, j].set_title(f"frame {i} {('left', 'right')[j]}: peripersonal landscape (3 sigma), top pixels")
            ax[r_, j].axis("off")
    fig.tight_layout()
    fig.savefig(out_dir / "fig_5_5.png", dpi=90)
    plt.close(fig)
    combos = [("peripersonal", "histogram"), ("peripersonal", "keypoints"), ("motor", "histogram"), ("motor", "keypoints")]
    fig, ax = plt.subplots(len(combos), len(fig_frames), figsize=(4.2 * len(fig_frames), 3.3 * len(combos)),
                           squeeze=False)  # fmt: skip
    for a, c in enumerate(combos):
        for b, i in enumerate(fig_frames):
            ax[a, b].imshow(ov(i, c, 0))
            ax[a, b].set_title(f"{c[0]} / {c[1]}, cycle {int(frames['cycle'][i])}", fontsize=9)
            ax[a, b].axis("off")
    fig.tight_layout()
    fig.savefig(out_dir / "fig_5_6.png", dpi=90)
    plt.close(fig)


def attention_overlay_demo(out_dir: str | Path = "outputs/demo_attention", frames_path: str | None = None,
                           n_frames: int = 6, seed: int = 0) -> dict:  # fmt: skip
    """``make demo`` part: the attention overlay during a reach (peripersonal bootstrap, then motor plans).

    Uses the cached trial frames of ``configs/suite/attention.yaml`` if present, else records one short reach
    (2 s of the controller, every 5th cycle). Writes ``attention_reach.png`` (a strip of left-camera overlays:
    landscape, scanning windows, projected plan, detected target) and returns a small summary.
    """
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vmtorch.models.attention import load_attention
    from vmtorch.models.projection import load_projection
    from vmtorch.vision.attention import overlay
    from vmtorch.vision.attention_tracker import AttentionPipeline, AttentionTracker

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    s = to_container(OmegaConf.load(CONFIGS / "suite" / "attention.yaml"))
    s["frames"] = frames_path or s["frames"]
    if not Path(s["frames"]).is_file():
        s["frames"] = str(Path(out_dir) / "short_reach_frames.npz")
        s["record"].update(n_trials=1, every=5, controller={"timeout_s": 2.0})
    frames = get_frames(s, seed, progress=False)
    idx = np.flatnonzero(frames["trial"] == _shown_trial(frames, len(frames["trial"])))
    att, proj = load_attention(s["attention_ckpt"]), load_projection(s["projection_ckpt"])
    hist, kp = build_detectors(frames, s["detectors"])
    tracker = AttentionTracker(AttentionPipeline(att, proj, hist, kp, s["attention"], seed=seed), "histogram")
    objects = [str(o) for o in frames["objects"]]
    obst = [objects.index(o) for o in (dict(s.get("plans") or {}).get("obstacles") or ())]
    reach = [[r, *(frames["positions"][i, k][None] for k in obst)]  # the suite's motor plans (obstacle: the scene's)
             for i, r in enumerate(reach_plans(frames, s))]  # fmt: skip
    shown = set(np.linspace(0, len(idx) - 1, min(n_frames, len(idx))).round().astype(int).tolist())
    tiles, modes = [], []
    for m, i in enumerate(idx):
        r = tracker.step(frames["rgb"][i], frames["q_proj"][i], reach[i])
        modes.append(r.kind)
        if m in shown:
            img = frames["rgb"][i, 0]
            o = img if r.landscapes is None or not r.landscapes[0].any() else \
                overlay(img, r.landscapes[0], r.anchors[0], path_uv=None if r.path_uv is None else r.path_uv[0])
            uv = tracker.target_uv(r)[0]
            if uv is not None:
                cv2.drawMarker(o, (int(uv[0]), int(uv[1])), (255, 255, 0), cv2.MARKER_CROSS, 12, 2)
            tiles.append((o, f"cycle {int(frames['cycle'][i])}: {r.kind}, {r.total_s * 1e3:.1f} ms"))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(1, len(tiles), figsize=(3.3 * len(tiles), 2.9), squeeze=False)
    for a, (o, title) in zip(ax[0], tiles):
        a.imshow(o)
        a.set_title(title, fontsize=8)
        a.axis("off")
    fig.tight_layout()
    fig.savefig(out_dir / "attention_reach.png", dpi=100)
    plt.close(fig)
    summary = {"n_cycles": int(len(idx)), "switch_cycle": modes.index("motor") if "motor" in modes else -1,
               "figure": str(out_dir / "attention_reach.png")}  # fmt: skip
    (out_dir / "attention_demo.json").write_text(json.dumps(summary, indent=1))
    return summary
