"""Quick-look figure of a babbling folder (written by ``scripts/babble.py`` into the Hydra run dir)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vmtorch.data.shards import load_arrays

__all__ = ["plot_babbling"]


def _ellipse(mu: np.ndarray, L: np.ndarray, sigma: float = 3.0, n: int = 100) -> np.ndarray:
    """Points (n, 2) of the sigma-ellipse ``sigma L D + mu`` (thesis Eq. 5.5)."""
    t = np.linspace(0, 2 * np.pi, n)
    return (sigma * L @ np.stack([np.cos(t), np.sin(t)])).T + mu


def plot_babbling(folder: str | Path, out_png: str | Path, max_points: int = 5000) -> Path:
    """Dataset-specific overview: the reachable cloud (Fig. 5.4), ellipses of the attention data (Fig. 5.5),
    pixels of targets/balls, and the spread of the joint fields (degrees)."""
    import matplotlib.pyplot as plt

    a, man = load_arrays(folder)
    name = man["dataset"]
    n = min(len(a["sample_index"]), max_points)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    intr = man["setup"]["camera"]
    W, H = intr["left"]["width"], intr["left"]["height"]

    def image_axes(ax, title):
        ax.set_xlim(-0.5, W - 0.5)
        ax.set_ylim(H - 0.5, -0.5)
        ax.set_aspect("equal")
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
        ax.set_title(title)

    if name in ("peripersonal", "gaze_arm"):
        P = a["palm"][:n]
        for ax, (i, j), lab in zip(axes[:2], [(0, 1), (0, 2)], ["XY", "XZ"]):
            ax.scatter(P[:, i], P[:, j], s=2, alpha=0.5)
            ax.set_xlabel("xyz"[i] + " [m]")
            ax.set_ylabel("xyz"[j] + " [m]")
            ax.set_aspect("equal")
            ax.set_title(f"palm positions ({lab}, root frame)")
    elif name == "gaze":
        for ax, j, side in zip(axes[:2], (0, 1), ("left", "right")):
            ax.scatter(a["px_target"][:n, 2 * j], a["px_target"][:n, 2 * j + 1], s=3, alpha=0.5)
            image_axes(ax, f"target pixels at q_c, {side} eye")
    elif name == "projection":
        vis = a["visible"][:n]
        for ax, j, side in zip(axes[:2], (0, 1), ("left", "right")):
            ok = vis[:, j] > 0
            ax.scatter(a["px"][:n, 2 * j][ok], a["px"][:n, 2 * j + 1][ok], s=3, alpha=0.5)
            image_axes(ax, f"ball pixels, {side} camera")
    elif name == "attention":
        for ax, side in zip(axes[:2], ("left", "right")):
            lam = a[f"lambda_{side}"]
            for b in range(min(8, len(lam))):
                L = np.array([[lam[b, 2], 0.0], [lam[b, 3], lam[b, 4]]])
                e = _ellipse(lam[b, :2], L)
                ax.plot(e[:, 0], e[:, 1], lw=1)
                ax.plot(*lam[b, :2], "+")
            ax.add_patch(plt.Rectangle((-0.5, -0.5), W, H, fill=False, color="k"))
            ax.set_aspect("equal")
            ax.invert_yaxis()
            ax.set_title(f"3-sigma ellipses of the projected cloud (Eq. 5.5), {side}")
    joint_fields = [k for k, f in man["fields"].items() if f["unit"] == "rad"]
    cols, labels = [], []
    for k in joint_fields:
        v = np.degrees(a[k][:n].reshape(n, -1))
        cols += list(v.T)
        labels += [f"{k}[{i}]" for i in range(v.shape[1])]
    if cols:
        axes[2].boxplot(cols, vert=True)
        axes[2].set_xticks(range(1, len(labels) + 1), labels, rotation=90, fontsize=6)
        axes[2].set_ylabel("deg")
        axes[2].set_title("joint fields")
    rej = ", ".join(f"{k}: {v}" for k, v in man["rejected"].items()) or "none"
    fig.suptitle(f"{name}: {man['n_samples']} samples, seed {man['seed']}; rejected draws: {rej}", fontsize=9)
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
