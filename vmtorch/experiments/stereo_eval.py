"""Stereo-vision accuracy over random object placements (issue 2, section 3; thesis Sec. 3.2.4).

Protocol (seeded, ``cfg.seed``):

1. Draw object positions uniformly in a box in front of the robot (``workspace_box_m``, root frame) and keep
   those at ``distance_range_m`` (default 0.2-0.5 m) from the midpoint of the two eyes and above the table.
2. Point the head at the object with a random gaze offset: the fixation point is the object position moved
   perpendicular to the line of sight by ``dist * tan(ecc)``, ``ecc ~ U(0, max_eccentricity_deg)``; the neck
   takes a random pitch and yaw (``neck_pitch_deg``, ``neck_yaw_deg``) and the eyes fixate the point
   (:func:`point_eyes`, simple geometry; draws that need eye joints beyond their limits are rejected). So the
   object lands anywhere from the fovea to the periphery of both images, as during a saccade.
3. Keep the placement only if the object (its whole disc plus ``margin_px``) is inside both images, by exact
   projection with the robot's camera poses.
4. Move the object there, render both eyes, segment the object in each image, triangulate the two centroids
   with the camera poses, and compare with the true centre.

Timings: ``stereo_vision_ms`` is segmenting both images plus triangulating (what the control loop pays per
cycle; the thesis budget is ~10 ms for both cameras), the fastest of ``timing_repeats`` runs per placement;
rendering is timed separately (``render_ms``, per eye, one run).
A placement where the object is not found in one image counts against ``detection_rate`` and is left out of the
error statistics (the count is in the metrics: nothing is dropped silently).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pybullet as p
from tqdm import tqdm

from vmtorch.vision.segmentation import Blob, ColorSpec
from vmtorch.vision.stereo import DegenerateStereoError, triangulate

__all__ = [
    "Placement",
    "StereoEvalResult",
    "point_eyes",
    "sample_placements",
    "evaluate_stereo",
    "stereo_metrics",
    "run_stereo_eval",
]


@dataclass
class Placement:
    """One object placement and the head configuration looking at it."""

    point_root: np.ndarray  # (3,) object centre, root frame [m]
    q_head: np.ndarray  # (6,) head joints [rad]
    eccentricity_rad: float  # gaze offset drawn: angle object-vs-fixation point seen from the eyes' midpoint
    distance_m: float  # distance of the object from the midpoint of the eyes


@dataclass
class StereoEvalResult:
    """Per-placement outcome of :func:`evaluate_stereo` (arrays over placements)."""

    placements: list[Placement]
    found: np.ndarray  # (N,) bool, blob found in both images, triangulation well posed and not occluded
    point_est: np.ndarray  # (N, 3) estimates, NaN where not found
    error_m: np.ndarray  # (N,) Euclidean 3D error, NaN where not found
    pixel_error_px: np.ndarray  # (N, 2) centroid vs exact projection of the centre (left, right), NaN if missing
    reprojection_error_px: np.ndarray  # (N,)
    stereo_ms: np.ndarray  # (N,) segment both + triangulate
    render_ms: np.ndarray  # (N, 2) render of each eye
    occluded: np.ndarray  # (N,) bool, object hidden by another body in an eye (left out of the error statistics)
    images: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # first few (left, right) renders
    blobs: list[tuple[Blob, Blob]] = field(default_factory=list)


def point_eyes(
    eye_poses: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    aim: np.ndarray,
    q_neck: np.ndarray,
    intrinsics: Sequence[Any],
    tol_px: float = 0.05,
    max_iter: int = 12,
) -> tuple[np.ndarray, bool, float]:
    """Eye joints (tilt, version, vergence) that put ``aim`` on both optical axes, for a given neck.

    Simple geometry, iterated: each eye turns by the angle under which it sees the point,
    ``d_pan = atan((u - cx) / fx)`` (positive pan turns towards image right, the robot's +y) and
    ``d_tilt = atan((cy - v) / fy)`` (positive tilt looks up; the common tilt takes the mean of the two
    eyes), then ``version = (pan_l + pan_r) / 2`` and ``vergence = pan_l - pan_r`` (``joints.eye_motors``). The
    eyes rotate about their optical centres, so this converges in 2-3 iterations; the small offset of the
    tilt axis is what the iterations absorb.

    Args:
        eye_poses: ``q_head (6,) -> (T_left, T_right)``; only called with joints inside the limits.
        aim: ``(3,)`` point to fixate (root frame).
        q_neck: ``(3,)`` neck joints (pitch, roll, yaw) kept fixed.
        intrinsics: ``(left, right)`` ``CameraIntrinsics``.
    Returns:
        ``(q_head (6,), success, error_px)``; success is False when the eye joints would leave their limits,
        the point is behind an eye, or the pixel error stays above ``tol_px``.
    """
    from vmtorch.sim.joints import limits

    lo, hi = limits("head")
    q = np.zeros(6)
    q[:3] = q_neck
    pan = np.zeros(2)
    err = np.inf
    for _ in range(max_iter):
        q[4], q[5] = pan.mean(), pan[0] - pan[1]
        if np.any(q < lo) or np.any(q > hi):
            return q, False, err
        Ts = eye_poses(q)
        d_pan, d_tilt, errs = np.zeros(2), np.zeros(2), []
        for k, (T, intr) in enumerate(zip(Ts, intrinsics)):
            pc = T[:3, :3].T @ (aim - T[:3, 3])
            if pc[2] <= 0:
                return q, False, np.inf
            u, v = intr.fx * pc[0] / pc[2] + intr.cx, intr.fy * pc[1] / pc[2] + intr.cy
            errs.append(np.hypot(u - intr.cx, v - intr.cy))
            d_pan[k] = np.arctan((u - intr.cx) / intr.fx)
            d_tilt[k] = np.arctan((intr.cy - v) / intr.fy)
        err = max(errs)
        if err < tol_px:
            return q, True, err
        pan += d_pan
        q[3] += d_tilt.mean()
    return q, False, err


def _interval(cfg: Mapping[str, Any], key: str) -> tuple[float, float]:
    lo, hi = (float(v) for v in cfg[key])
    if not lo < hi:
        raise ValueError(f"{key} must be an increasing pair, got {[lo, hi]}")
    return lo, hi


def sample_placements(
    n: int,
    cfg: Mapping[str, Any],
    rng: np.random.Generator,
    eye_poses: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    intrinsics: Sequence[Any],
    object_radius_m: float,
    eye_midpoint: np.ndarray,
    table_top_z_m: float | None = None,
) -> tuple[list[Placement], dict[str, int]]:
    """Draw ``n`` placements visible in both eyes (see the module docstring).

    Args:
        n: number of placements wanted.
        cfg: ``workspace_box_m`` ({x, y, z}: [lo, hi]), ``distance_range_m``, ``max_eccentricity_deg``,
            ``neck_pitch_deg``, ``neck_yaw_deg`` (ranges of the random neck; roll is 0), ``margin_px``,
            ``max_draws``.
        rng: seeded generator.
        eye_poses: ``q_head (6,) -> (T_left, T_right)`` camera poses (4, 4) for that head configuration.
        intrinsics: ``(left, right)`` ``CameraIntrinsics``.
        object_radius_m: radius of the (spherical) object, for the visibility margin and the table clearance.
        eye_midpoint: ``(3,)`` midpoint of the eyes (distances are measured from there).
        table_top_z_m: objects must clear this height (None: no table).
    Returns:
        the placements and counters of the rejections (``draws``, ``rejected_distance``, ``rejected_fixation``,
        ``rejected_visibility``).
    Raises:
        RuntimeError: fewer than ``n`` placements after ``max_draws`` candidate draws (the box, distances and
            head limits are inconsistent).
    """
    box = cfg["workspace_box_m"]
    lo = np.array([_interval(box, k)[0] for k in "xyz"])
    hi = np.array([_interval(box, k)[1] for k in "xyz"])
    d_lo, d_hi = _interval(cfg, "distance_range_m")
    max_ecc = np.radians(float(cfg["max_eccentricity_deg"]))
    margin_px = float(cfg.get("margin_px", 2.0))
    max_draws = int(cfg.get("max_draws", 50 * n + 200))
    pitch_lo, pitch_hi = np.radians(_interval(cfg, "neck_pitch_deg"))
    yaw_lo, yaw_hi = np.radians(_interval(cfg, "neck_yaw_deg"))
    counts = {"draws": 0, "rejected_distance": 0, "rejected_fixation": 0, "rejected_visibility": 0}
    out: list[Placement] = []
    batch = max(16, 2 * n)
    while len(out) < n:
        if counts["draws"] >= max_draws:
            raise RuntimeError(
                f"only {len(out)} of {n} stereo placements after {counts['draws']} draws ({counts}); "
                "check workspace_box_m, distance_range_m and the head joint limits"
            )
        X = rng.uniform(lo, hi, size=(batch, 3))  # (B, 3)
        counts["draws"] += batch
        dist = np.linalg.norm(X - eye_midpoint, axis=1)
        ok = (dist >= d_lo) & (dist <= d_hi)
        if table_top_z_m is not None:
            ok &= X[:, 2] >= table_top_z_m + object_radius_m + 0.005
        counts["rejected_distance"] += int((~ok).sum())
        X, dist = X[ok], dist[ok]
        if len(X) == 0:
            continue
        # Gaze offset perpendicular to the line of sight: the object ends up at eccentricity ecc.
        los = (X - eye_midpoint) / dist[:, None]  # (B, 3) unit lines of sight
        rand = rng.normal(size=X.shape)
        perp = rand - (rand * los).sum(1, keepdims=True) * los
        perp /= np.linalg.norm(perp, axis=1, keepdims=True)
        ecc = rng.uniform(0.0, max_ecc, size=len(X))
        aim = X + (dist * np.tan(ecc))[:, None] * perp  # (B, 3)
        for i in range(len(X)):
            neck = np.array([rng.uniform(pitch_lo, pitch_hi), 0.0, rng.uniform(yaw_lo, yaw_hi)])
            q_head, success, _ = point_eyes(eye_poses, aim[i], neck, intrinsics)
            if not success:
                counts["rejected_fixation"] += 1
                continue
            T_l, T_r = eye_poses(q_head)
            visible = True
            for T, intr in ((T_l, intrinsics[0]), (T_r, intrinsics[1])):
                R, t = T[:3, :3], T[:3, 3]
                pc = R.T @ (X[i] - t)  # camera frame
                if pc[2] <= intr.near + object_radius_m:
                    visible = False
                    break
                u = intr.fx * pc[0] / pc[2] + intr.cx
                v = intr.fy * pc[1] / pc[2] + intr.cy
                r_px = intr.fx * object_radius_m / pc[2] + margin_px
                if not (r_px - 0.5 <= u <= intr.width - 0.5 - r_px and r_px - 0.5 <= v <= intr.height - 0.5 - r_px):
                    visible = False
                    break
            if not visible:
                counts["rejected_visibility"] += 1
                continue
            out.append(Placement(X[i].copy(), q_head.copy(), float(ecc[i]), float(dist[i])))
            if len(out) == n:
                break
    return out, counts


def evaluate_stereo(
    placements: Sequence[Placement],
    set_head: Callable[[np.ndarray], None],
    eye_poses: Callable[[], tuple[np.ndarray, np.ndarray]],
    render: Callable[[str], Any],
    place_object: Callable[[np.ndarray], None],
    segmenters: Mapping[str, Any],
    spec: ColorSpec,
    intrinsics: Sequence[Any],
    min_ray_angle_rad: float = 1e-3,
    keep_images: int = 0,
    progress: bool = True,
    object_id: int | None = None,
    object_radius_m: float | None = None,
    min_visible_fraction: float = 0.85,
    timing_repeats: int = 1,
) -> dict[str, StereoEvalResult]:
    """Render each placement once, then segment and triangulate it with every segmenter (module docstring).

    Args:
        placements: from :func:`sample_placements`.
        set_head: ``q_head (6,) -> None`` puts the robot's head there (kinematic reset).
        eye_poses: ``() -> (T_left, T_right)`` the current camera poses (4, 4) reported by the robot.
        render: ``side -> (H, W, 3) uint8`` renders one eye, or a ``RenderResult`` with ``rgb`` and ``seg``
            (pybullet segmentation mask); with ``seg``, ``object_id`` and ``object_radius_m`` the object's visible
            pixels are compared with the area of its projected disc, and placements where it is hidden by more
            than ``1 - min_visible_fraction`` in either eye are flagged ``occluded`` (reported, and left out of
            the error statistics like missed detections).
        place_object: ``point (3,) -> None`` moves the object's centre there.
        segmenters: ``{label: LogPolarSegmenter | FullImageSegmenter}``, all scored on the same renders.
        spec: colour of the object.
        intrinsics: ``(left, right)`` ``CameraIntrinsics``.
        keep_images: keep the renders and blobs of the first ``keep_images`` placements (for plots).
        timing_repeats: run the vision step this many times per placement and keep the fastest time (on a
            shared machine the minimum is the least disturbed by other processes; results are identical).
    Returns:
        ``{label: StereoEvalResult}``.
    """
    if not segmenters:
        raise ValueError("no segmenter given")
    if int(timing_repeats) < 1:
        raise ValueError(f"timing_repeats must be >= 1, got {timing_repeats}")
    n = len(placements)
    render_ms = np.full((n, 2), np.nan)
    occluded = np.zeros(n, bool)
    acc = {
        lab: dict(found=np.zeros(n, bool), est=np.full((n, 3), np.nan), err=np.full(n, np.nan),
                  pix=np.full((n, 2), np.nan), reproj=np.full(n, np.nan), ms=np.full(n, np.nan), images=[], blobs=[])
        for lab in segmenters
    }  # fmt: skip
    for i, pl in enumerate(tqdm(placements, desc="stereo placements", disable=not progress, leave=False)):
        set_head(pl.q_head)
        place_object(pl.point_root)
        T_l, T_r = eye_poses()
        imgs = []
        for k, side in enumerate(("left", "right")):
            t0 = time.perf_counter()
            out = render(side)
            render_ms[i, k] = 1e3 * (time.perf_counter() - t0)
            if hasattr(out, "rgb"):
                if out.seg is not None and object_id is not None and object_radius_m is not None:
                    T, intr = (T_l, intrinsics[0]) if k == 0 else (T_r, intrinsics[1])
                    z = float((T[:3, :3].T @ (pl.point_root - T[:3, 3]))[2])
                    disc_px = np.pi * (intr.fx * object_radius_m / z) * (intr.fy * object_radius_m / z)
                    visible = np.count_nonzero((out.seg & ((1 << 24) - 1)) == object_id)
                    occluded[i] |= visible < min_visible_fraction * disc_px
                out = out.rgb
            imgs.append(out)
        for lab, segmenter in segmenters.items():
            a = acc[lab]
            best = np.inf
            for _ in range(int(timing_repeats)):  # identical results each time; the minimum is the least disturbed
                t0 = time.perf_counter()
                b_l = segmenter.segment(imgs[0], spec)
                b_r = segmenter.segment(imgs[1], spec)
                ok = b_l.found and b_r.found
                if ok:
                    try:
                        st = triangulate(b_l.uv, b_r.uv, T_l, T_r, intrinsics[0], intrinsics[1], min_ray_angle_rad)
                    except DegenerateStereoError:
                        ok = False
                best = min(best, time.perf_counter() - t0)
            a["ms"][i] = 1e3 * best
            for k, (b, T, intr) in enumerate(((b_l, T_l, intrinsics[0]), (b_r, T_r, intrinsics[1]))):
                if b.found:
                    pc = T[:3, :3].T @ (pl.point_root - T[:3, 3])
                    uv_true = np.array([intr.fx * pc[0] / pc[2] + intr.cx, intr.fy * pc[1] / pc[2] + intr.cy])
                    a["pix"][i, k] = np.linalg.norm(b.uv - uv_true)
            if ok and not occluded[i]:
                a["found"][i] = True
                a["est"][i] = st.point_root
                a["err"][i] = np.linalg.norm(st.point_root - pl.point_root)
                a["reproj"][i] = float(st.reprojection_error_px)
            if i < keep_images:
                a["images"].append((imgs[0], imgs[1]))
                a["blobs"].append((b_l, b_r))
    return {
        lab: StereoEvalResult(
            list(placements), a["found"], a["est"], a["err"], a["pix"], a["reproj"], a["ms"], render_ms,
            occluded, a["images"], a["blobs"],
        )  # fmt: skip
        for lab, a in acc.items()
    }


def stereo_metrics(res: StereoEvalResult, prefix: str = "") -> dict[str, float]:
    """Flat metrics (units in the key names) of a :class:`StereoEvalResult`."""
    n = len(res.found)
    m: dict[str, float] = {
        f"{prefix}n_placements": n,
        f"{prefix}n_detected": int(res.found.sum()),
        f"{prefix}n_occluded": int(res.occluded.sum()),
        # detections over the placements where the object was not occluded
        f"{prefix}detection_rate": float(res.found.sum() / max(1, n - int(res.occluded.sum()))),
        f"{prefix}stereo_vision_ms_median": float(np.nanmedian(res.stereo_ms)),
        f"{prefix}render_ms_median": float(np.nanmedian(res.render_ms)),
    }
    if res.found.any():
        e = res.error_m[res.found]
        m.update(
            {
                f"{prefix}triangulation_error_m_median": float(np.median(e)),
                f"{prefix}triangulation_error_m_p90": float(np.percentile(e, 90)),
                f"{prefix}triangulation_error_m_max": float(np.max(e)),
                f"{prefix}centroid_error_px_median": float(np.nanmedian(res.pixel_error_px)),
                f"{prefix}reprojection_error_px_median": float(np.nanmedian(res.reprojection_error_px)),
            }
        )
        # Log-polar acuity falls with eccentricity: the error near the fovea (< 5 deg from the gaze) and in the
        # periphery (>= 10 deg), where there are placements.
        ecc = np.degrees([pl.eccentricity_rad for pl in res.placements])
        for name, sel in (("foveal", ecc < 5.0), ("peripheral", ecc >= 10.0)):
            sel = sel & res.found
            if sel.any():
                m[f"{prefix}{name}_triangulation_error_m_median"] = float(np.median(res.error_m[sel]))
                m[f"{prefix}{name}_n_placements"] = int(sel.sum())
    return m


def run_stereo_eval(
    robot: Any,
    cfg: Mapping[str, Any],
    segmenters: Mapping[str, Any] | Any,
    spec: ColorSpec,
    seed: int,
    hide_bodies: Sequence[int] = (),
    table_top_z_m: float | None = None,
    keep_images: int = 0,
    progress: bool = True,
) -> tuple[dict[str, float], dict[str, StereoEvalResult]]:
    """The whole protocol on a :class:`vmtorch.sim.robot.ICub` (module docstring); returns ``(metrics, result)``.

    A visual-only sphere (``object_radius_m``, ``object_rgba``; no collision, so physics is untouched) is the
    object. ``hide_bodies`` (e.g. the scene's glasses) are moved out of the way during the evaluation and put
    back afterwards, as are the head joints. The torso stays where it is.

    Args:
        robot: the simulated iCub.
        cfg: the ``stereo_eval`` block of ``configs/demo.yaml`` (see :func:`sample_placements` for the keys, plus
            ``n_placements``, ``object_radius_m``, ``object_rgba``, ``min_visible_fraction``,
            ``min_ray_angle_rad``).
        segmenters: ``{label: segmenter}`` scored on the same renders (or one segmenter, labelled ``main``); the
            metrics of the first carry no prefix, the others are prefixed ``<label>_``.
        spec: the object's colour class.
        seed: seeds the placements.
        table_top_z_m: objects are kept above this height (None: no table constraint).
    """
    if not isinstance(segmenters, Mapping):
        segmenters = {"main": segmenters}
    n = int(cfg["n_placements"])
    if n < 1:
        raise ValueError(f"n_placements must be >= 1, got {n}")
    radius = float(cfg["object_radius_m"])
    if not radius > 0:
        raise ValueError(f"object_radius_m must be > 0, got {radius}")
    client = robot.client
    rgba = [float(c) for c in cfg["object_rgba"]]
    vis = p.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=rgba, physicsClientId=client)
    body = p.createMultiBody(baseMass=0.0, baseVisualShapeIndex=vis, basePosition=[0, 0, -10], physicsClientId=client)
    stash = {b: p.getBasePositionAndOrientation(b, physicsClientId=client) for b in hide_bodies}
    q_head0 = robot.joints("head")
    intr = (robot.intrinsics["left"], robot.intrinsics["right"])
    try:
        for k, b in enumerate(stash):
            p.resetBasePositionAndOrientation(b, [10.0 + k, 10.0, -10.0], [0, 0, 0, 1], physicsClientId=client)
        mid = 0.5 * (robot.camera_pose("left")[:3, 3] + robot.camera_pose("right")[:3, 3])

        def eye_poses(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            robot.reset_joints("head", q)
            return robot.camera_pose("left"), robot.camera_pose("right")

        rng = np.random.default_rng(int(seed))
        placements, counts = sample_placements(n, cfg, rng, eye_poses, intr, radius, mid, table_top_z_m)
        results = evaluate_stereo(
            placements,
            set_head=lambda q: robot.reset_joints("head", q),
            eye_poses=lambda: (robot.camera_pose("left"), robot.camera_pose("right")),
            render=lambda side: robot.render(side, with_seg=True),
            place_object=lambda x: p.resetBasePositionAndOrientation(body, x, [0, 0, 0, 1], physicsClientId=client),
            segmenters=segmenters,
            spec=spec,
            intrinsics=intr,
            min_ray_angle_rad=float(cfg.get("min_ray_angle_rad", 1e-3)),
            keep_images=keep_images,
            progress=progress,
            object_id=body,
            object_radius_m=radius,
            min_visible_fraction=float(cfg.get("min_visible_fraction", 0.85)),
            timing_repeats=int(cfg.get("timing_repeats", 1)),
        )
    finally:
        p.removeBody(body, physicsClientId=client)
        for b, (pos, orn) in stash.items():
            p.resetBasePositionAndOrientation(b, pos, orn, physicsClientId=client)
        robot.reset_joints("head", q_head0)
    metrics: dict[str, float] = {}
    shared = ("n_placements", "n_occluded", "render_ms_median")  # same renders for every segmenter
    for k, (lab, res) in enumerate(results.items()):
        m = stereo_metrics(res)
        metrics.update(m if k == 0 else {f"{lab}_{key}": v for key, v in m.items() if key not in shared})
    metrics.update({f"placement_{k}": int(v) for k, v in counts.items()})
    return metrics, results
