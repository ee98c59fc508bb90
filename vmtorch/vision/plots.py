"""Figures of the vision pipeline: camera views with the detected blobs, log-polar views, stereo accuracy."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vmtorch.vision.segmentation import Blob, LogPolarSegmenter  # noqa: E402

__all__ = ["plot_stereo_views", "plot_stereo_accuracy", "plot_motion"]

_COLOURS = {"target": "#00e5ff", "obstacle": "#ffea00", "ball": "#76ff03"}


def _blob_contour(blob: Blob, segmenter, shape: tuple[int, int]) -> list[np.ndarray]:
    """Contours (in camera pixels) of a blob's mask, inverse-warped from log-polar if needed."""
    if not blob.found or blob.mask is None:
        return []
    mask = blob.mask.astype(np.uint8) * 255
    if isinstance(segmenter, LogPolarSegmenter):
        mask = segmenter.to_cartesian(mask)
    if mask.shape != shape:
        return []
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return [c[:, 0, :] for c in contours]


def plot_stereo_views(
    path: str | Path,
    images: Sequence[np.ndarray],
    blobs: Sequence[Mapping[str, Blob]],
    truth_px: Sequence[Mapping[str, np.ndarray]],
    segmenter,
    title: str = "",
    show_logpolar: bool = True,
) -> Path:
    """Left and right eye images with each object's detected blob (contour, ``+`` centroid) and the exact
    projection of its true centre (``x``); below, the log-polar images the segmentation works on.

    Args:
        images: ``(left, right)`` RGB ``(H, W, 3)``.
        blobs: per eye, ``{object name: Blob}``.
        truth_px: per eye, ``{object name: (2,) pixel}`` of the true position (missing names are not drawn).
        segmenter: the segmenter used (log-polar views are drawn when it is a ``LogPolarSegmenter``).
    """
    lp = show_logpolar and isinstance(segmenter, LogPolarSegmenter)
    rows = 2 if lp else 1
    fig, axes = plt.subplots(rows, 2, figsize=(10, 4.2 * rows), squeeze=False)
    for k, side in enumerate(("left", "right")):
        ax = axes[0, k]
        img = images[k]
        ax.imshow(img)
        h, w = img.shape[:2]
        ax.plot([w / 2], [h / 2], marker="+", color="white", ms=8, mew=0.8, alpha=0.7)
        for name, blob in blobs[k].items():
            col = _COLOURS.get(name, "#ff00ff")
            for c in _blob_contour(blob, segmenter, (h, w)):
                ax.plot(np.r_[c[:, 0], c[:1, 0]], np.r_[c[:, 1], c[:1, 1]], color=col, lw=1.2)
            if blob.found:
                ax.plot(blob.u, blob.v, marker="+", color=col, ms=14, mew=2.0, label=f"{name}: blob centroid")
            else:
                ax.text(4, 12 + 14 * list(blobs[k]).index(name), f"{name}: NOT FOUND", color=col, fontsize=9)
            t = truth_px[k].get(name)
            if t is not None:
                ax.plot(t[0], t[1], marker="x", color="black", ms=8, mew=1.5)
        ax.set_title(f"{side} eye")
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
        if k == 0:
            handles, labels = ax.get_legend_handles_labels()
            handles.append(plt.Line2D([], [], marker="x", color="black", ls="", mew=1.5))
            labels.append("true centre (exact projection)")
            ax.legend(handles, labels, loc="lower left", fontsize=7, framealpha=0.8)
        if lp:
            ax2 = axes[1, k]
            ax2.imshow(segmenter.to_logpolar(img), aspect="auto")
            for name, blob in blobs[k].items():
                if blob.found and blob.mask is not None:
                    ax2.contour(blob.mask.astype(float), levels=[0.5], colors=[_COLOURS.get(name, "#ff00ff")],
                                linewidths=1.5)  # fmt: skip
            w_lp, h_lp = segmenter.logpolar_size
            ax2.set_title(f"{side} eye, {w_lp}x{h_lp} log-polar image (blob outlined)", fontsize=10)
            ax2.set_xlabel("log radius bin")
            ax2.set_ylabel("angle bin")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_stereo_accuracy(
    path: str | Path,
    error_m: np.ndarray,
    eccentricity_rad: np.ndarray,
    distance_m: np.ndarray,
    found: np.ndarray,
    label: str = "log-polar",
    reference: tuple[np.ndarray, str] | None = None,
    occluded: np.ndarray | None = None,
) -> Path:
    """3D error vs. eccentricity and vs. distance, and its distribution, over the stereo placements."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    e_mm = 1e3 * error_m
    ecc = np.degrees(eccentricity_rad)
    series = [(e_mm, label, "tab:blue")]
    if reference is not None:
        series.append((1e3 * reference[0], reference[1], "tab:orange"))
    for e, lab, col in series:
        ok = np.isfinite(e)
        axes[0].scatter(ecc[ok], e[ok], s=12, color=col, label=lab, alpha=0.8)
        axes[1].scatter(distance_m[ok], e[ok], s=12, color=col, label=lab, alpha=0.8)
        if ok.any():
            axes[2].hist(e[ok], bins=min(20, max(5, ok.sum() // 2)), color=col, alpha=0.6, label=lab)
            axes[2].axvline(np.median(e[ok]), color=col, ls="--", lw=1)
    for ax in axes[:2]:
        ax.axhline(10.0, color="red", lw=0.8, ls=":", label="1 cm target")
        ax.set_ylabel("3D error [mm]")
        ax.set_ylim(bottom=0)
    axes[0].set_xlabel("eccentricity of the object from the gaze [deg]")
    axes[1].set_xlabel("distance from the eyes [m]")
    axes[2].set_xlabel("3D error [mm] (dashed: median)")
    axes[2].set_ylabel("placements")
    axes[0].legend(fontsize=8)
    n_occ = 0 if occluded is None else int(np.sum(occluded))
    n_miss = int((~found).sum()) - n_occ
    fig.suptitle(
        f"Stereo triangulation of a sphere over {len(found)} random placements "
        f"({n_miss} missed, {n_occ} occluded by the robot and not scored)",
        fontsize=10,
    )
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_motion(path: str | Path, motion: Mapping[str, object]) -> Path:
    """Snapshots of the robot from an external camera during a motion (top) and the joint trajectories (bottom).

    ``motion``: ``t`` (T,) s, ``head`` (T, 6) and ``arm`` (T, 7) rad, ``frames`` [(t, rgb)], ``settled_step``.
    """
    from vmtorch.sim.joints import GROUPS

    frames = list(motion.get("frames", []))
    n = max(1, len(frames))
    fig = plt.figure(figsize=(3.2 * max(n, 3), 6.4))
    gs = fig.add_gridspec(2, max(n, 2), height_ratios=[1.1, 1.0])
    for k, (t, img) in enumerate(frames):
        ax = fig.add_subplot(gs[0, k])
        ax.imshow(img)
        ax.set_title(f"t = {t:.2f} s", fontsize=9)
        ax.axis("off")
    half = max(n, 2) // 2
    for j, (group, sl) in enumerate((("head", slice(0, half)), ("arm", slice(half, max(n, 2))))):
        ax = fig.add_subplot(gs[1, sl])
        q = np.degrees(np.asarray(motion[group]))
        for i, name in enumerate(GROUPS[group]):
            ax.plot(motion["t"], q[:, i], lw=1.2, label=name)
        if group == "head" and "torso" in motion:
            for i, name in enumerate(GROUPS["torso"]):
                ax.plot(motion["t"], np.degrees(np.asarray(motion["torso"]))[:, i], lw=1.2, ls="--", label=name)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"{'torso (dashed) and head' if group == 'head' else group} joints [deg]")
        ax.legend(fontsize=6, ncol=2, loc="best")
        ax.grid(alpha=0.3)
    settled = motion.get("settled_step")
    fig.suptitle(
        "Head fixates the target, arm moves to the pre-reach posture (position control with speed limits)"
        + ("" if settled is None else f"; settled at t = {float(motion['t'][settled]):.2f} s"),
        fontsize=10,
    )
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
