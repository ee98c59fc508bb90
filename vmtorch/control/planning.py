"""Forward planning ("mental simulation") and obstacle tagging (thesis 3.2.3, Figure 3.4).

Every control cycle the eye-arm part of the learned CDS (eye DS -> eye-arm coupling -> arm DS; the hand DS is
ignored, as in the thesis) is integrated from the current state until the arm state converges. The palm, a point,
follows the predicted path ``grasp(c) + R_yaw xi_a(t)``. Every object that may obstruct the reach is a vertical
:class:`Cylinder` enlarged by ``margin_m`` in radius and in height (the hand is modelled as a point; the thesis
enlarges by 5 cm for a human hand, the iCub's hand is about half as large, so the default is 2.5 cm). An object is
tagged (:func:`tag_obstacle`) as

* ``"certain"``: the predicted path enters the enlarged cylinder (a collision of the palm/fingers);
* ``"likely"``: the enlarged cylinder lies in the slice of the workspace between the predicted path and the
  robot's coronal plane ``x = coronal_x_m`` (the root frame has x backward, so the body is at larger x than the
  workspace): the forearm, which trails from the palm back to the body, would sweep it;
* ``None``: ignored.

The avoidance side (:func:`avoidance_side`) is the side of the obstacle where the collision is predicted: for a
certain collision the side of the obstacle axis on which the predicted path passes (anterior = away from the body,
-x; posterior = towards the body, +x); for a likely collision (the obstacle between the path and the body) the
anterior side, like the human subjects for obstacle positions 1-4 (thesis 2.2.5, Figure 2.3 a). The via-point
(:func:`via_point`) is displaced from the obstacle axis by ``d_safety_m`` along -x (anterior) or +x (posterior), at
the height of the predicted palm where it passes closest (human 0.142 +- 0.01 m, halved for the iCub: 0.071 m).
Several obstacles are tagged in the order in which the predicted path passes them (:func:`plan_obstacles`).
Besides the palm centre, other points of the hand (the fingertips, ``hand_points_m``) can follow the predicted
path with the grasp orientation (:func:`hand_paths`, :func:`tag_hand`): the iCub's open fingers reach 9.5 cm
ahead of the palm centre, four times the margin.

The rollout is done in numpy on the precomputed GMR plans of :class:`~vmtorch.models.cds.FrozenCDS` (three
blocks, a handful of 10-element arrays per step): torch's per-operation overhead would cost ~30 us per block and
step, numpy ~3 us. ``tests/test_planning.py`` checks it against ``FrozenCDS.step``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

__all__ = ["Cylinder", "PlannerConfig", "EyeArmPlanner", "ObstacleTag", "tag_obstacle", "avoidance_side",
           "via_point", "plan_obstacles", "tag_hand", "hand_paths", "palm_path", "segment_point_distance", "benchmark_planning"]

SIDES = ("anterior", "posterior")


@dataclass(frozen=True)
class Cylinder:
    """An upright cylinder: axis at ``(x, y)``, from ``z_bottom`` to ``z_top`` [m], radius [m]."""

    x: float
    y: float
    z_bottom: float
    z_top: float
    radius: float
    name: str = "obstacle"

    def __post_init__(self):
        vals = np.array([self.x, self.y, self.z_bottom, self.z_top, self.radius], float)
        if not np.all(np.isfinite(vals)):
            raise ValueError(f"cylinder {self.name!r} has non-finite geometry {vals}")
        if self.radius <= 0 or self.z_top <= self.z_bottom:
            raise ValueError(f"cylinder {self.name!r} needs radius > 0 and z_top > z_bottom, got radius "
                             f"{self.radius}, z {self.z_bottom}..{self.z_top}")

    @classmethod
    def from_center(cls, center, radius: float, height: float, name: str = "obstacle") -> "Cylinder":
        """From the centre point (3,) of the cylinder (what the scene and the stereo estimate give)."""
        c = np.asarray(center, float)
        if c.shape != (3,):
            raise ValueError(f"cylinder centre must be (3,), got {c.shape}")
        return cls(float(c[0]), float(c[1]), float(c[2] - height / 2), float(c[2] + height / 2), float(radius), name)

    def enlarged(self, margin: float) -> "Cylinder":
        """Grown by ``margin`` in radius and at both ends (thesis: "for both radius and height")."""
        if margin < 0:
            raise ValueError(f"margin must be >= 0, got {margin}")
        return replace(self, z_bottom=self.z_bottom - margin, z_top=self.z_top + margin, radius=self.radius + margin)

    @property
    def axis_xy(self) -> np.ndarray:
        return np.array([self.x, self.y])


@dataclass
class PlannerConfig:
    """Settings of the forward planning and tagging (``configs/suite/obstacle.yaml`` ``planner:``)."""

    dt: float = 0.04  # integration step of the mental simulation [s] (the control period)
    max_steps: int = 150  # at most 6 s of predicted motion
    converge_m: float = 0.003  # stop when |xi_a| and its desired value are below this
    margin_m: float = 0.025  # enlargement of the obstacle cylinders (thesis 5 cm for a human hand, halved)
    d_safety_m: float = 0.071  # via-point distance from the obstacle axis (thesis 0.142 m halved)
    coronal_x_m: float = -0.05  # the robot's coronal plane (front of the torso), root frame x
    likely: bool = True  # tag obstacles between the path and the coronal plane ("likely collision")
    # points of the hand, in the palm frame, that follow the predicted path (with the grasp orientation): the palm
    # centre and the tips of the open fingers, ~9.5 cm ahead of it (measured on the iCub model; a point hand with a
    # 2.5 cm margin misses the fingers, which touched obstacles 8 cm in front of the palm path)
    hand_points_m: tuple = ((0.0, 0.0, 0.0), (0.095, 0.0, 0.0))


@dataclass
class ObstacleTag:
    """Result of tagging one object against one predicted path."""

    name: str
    kind: str | None  # "certain" | "likely" | None (ignored)
    side: str | None  # "anterior" | "posterior" | None
    index: int  # path sample where the palm passes closest to the axis (the order of the obstacles)
    min_distance_m: float  # smallest horizontal distance of the predicted path (segments) from the axis
    closest_point: np.ndarray  # (3,) path point at ``index``

    @property
    def tagged(self) -> bool:
        return self.kind is not None


# ---------------------------------------------------------------------------------------------------- geometry
def segment_point_distance(P: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances from the point q (2,) to the segments ``P[i] -> P[i+1]`` of a polyline P (T, 2), and the
    interpolation parameters s in [0, 1] of the closest points: (T-1,), (T-1,). A single point (T = 1) gives
    one zero-length segment."""
    P = np.asarray(P, float)
    if len(P) == 1:
        P = np.vstack([P, P])
    a, b = P[:-1], P[1:]
    d = b - a
    L2 = (d * d).sum(1)
    s = np.where(L2 > 0, ((q - a) * d).sum(1) / np.where(L2 > 0, L2, 1.0), 0.0).clip(0.0, 1.0)
    c = a + s[:, None] * d
    return np.linalg.norm(c - q, axis=1), s


def palm_path(xi_a_path: np.ndarray, grasp_pos: np.ndarray, yaw: float) -> np.ndarray:
    """Palm positions (T, 3) of arm states (T, 3) in the target frame: ``grasp + R_yaw xi_a``."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.asarray(grasp_pos, float)[None] + np.asarray(xi_a_path, float) @ R.T


def tag_obstacle(path: np.ndarray, cyl: Cylinder, margin_m: float, coronal_x_m: float, likely: bool = True) -> ObstacleTag:
    """Tag ``cyl`` against the predicted palm path (T, 3) (module docstring).

    certain: some segment of the path comes within ``radius + margin`` of the axis (horizontally) at a height
    inside ``[z_bottom - margin, z_top + margin]`` (the height interpolated along the segment).
    likely: some path point ``p`` with ``|p_y - y| <= radius + margin`` and a height inside the enlarged
    cylinder lies in front of the axis (``p_x < x``) while the axis is in front of the coronal plane
    (``x < coronal_x_m``): the cylinder is in the slice between the path and the body.
    """
    path = np.asarray(path, float)
    if path.ndim != 2 or path.shape[1] != 3 or len(path) < 1 or not np.all(np.isfinite(path)):
        raise ValueError(f"path must be a finite (T, 3) array with T >= 1, got shape {path.shape}")
    E = cyl.enlarged(margin_m)
    q = cyl.axis_xy
    dist, s = segment_point_distance(path[:, :2], q)
    P = path if len(path) > 1 else np.vstack([path, path])
    z = P[:-1, 2] + s * (P[1:, 2] - P[:-1, 2])
    in_height = (z >= E.z_bottom) & (z <= E.z_top)
    hit = (dist <= E.radius) & in_height
    i_seg = int(np.argmin(np.where(in_height, dist, np.inf))) if in_height.any() else int(np.argmin(dist))
    idx = min(i_seg + int(s[i_seg] >= 0.5), len(path) - 1)
    closest = P[i_seg] + s[i_seg] * (P[i_seg + 1] - P[i_seg])
    min_d = float(dist[i_seg])
    kind = None
    if hit.any():
        kind = "certain"
        i_seg = int(np.flatnonzero(hit)[np.argmin(dist[hit])])
        idx = min(i_seg + int(s[i_seg] >= 0.5), len(path) - 1)
        closest = P[i_seg] + s[i_seg] * (P[i_seg + 1] - P[i_seg])
        min_d = float(dist[i_seg])
    elif likely and cyl.x < coronal_x_m:
        zin = (path[:, 2] >= E.z_bottom) & (path[:, 2] <= E.z_top)
        slab = (np.abs(path[:, 1] - cyl.y) <= E.radius) & zin & (path[:, 0] < cyl.x)
        if slab.any():
            kind = "likely"
            cand = np.flatnonzero(slab)
            idx = int(cand[np.argmin(np.abs(path[cand, 1] - cyl.y))])
            closest = path[idx]
    side = avoidance_side(kind, closest, cyl)
    return ObstacleTag(cyl.name, kind, side, idx, min_d, np.asarray(closest, float))


def avoidance_side(kind: str | None, closest_point: np.ndarray, cyl: Cylinder) -> str | None:
    """The side where the collision is predicted: "anterior" (-x, away from the body) or "posterior" (+x).

    certain: the side of the axis on which the predicted path passes closest (a path through the axis itself,
    ``p_x == x``, goes anterior: the forearm trails posterior of the palm); likely: anterior (module docstring).
    """
    if kind is None:
        return None
    if kind == "likely":
        return "anterior"
    if kind != "certain":
        raise ValueError(f"unknown tag kind {kind!r}")
    return "anterior" if float(closest_point[0]) <= cyl.x else "posterior"


def via_point(cyl: Cylinder, side: str, d_safety_m: float, z: float) -> np.ndarray:
    """Via-point (3,): the obstacle axis displaced by ``d_safety_m`` along -x (anterior) / +x (posterior), at
    height z (the predicted palm height where it passes the obstacle)."""
    if side not in SIDES:
        raise ValueError(f"side must be one of {SIDES}, got {side!r}")
    if not d_safety_m > 0:
        raise ValueError(f"d_safety_m must be > 0, got {d_safety_m}")
    sgn = -1.0 if side == "anterior" else 1.0
    return np.array([cyl.x + sgn * d_safety_m, cyl.y, float(z)])


_SEVERITY = {"certain": 2, "likely": 1, None: 0}


def tag_hand(paths: Sequence[np.ndarray], cyl: Cylinder, cfg: PlannerConfig) -> ObstacleTag:
    """Tag ``cyl`` against the paths (T, 3) of several points of the hand (the palm first): the most severe tag
    (certain > likely > ignored; ties go to the earlier path, the palm)."""
    tags = [tag_obstacle(p, cyl, cfg.margin_m, cfg.coronal_x_m, cfg.likely) for p in paths]
    t = max(tags, key=lambda t: _SEVERITY[t.kind])  # max keeps the first of equal keys
    if t is not tags[0] and t.kind == "certain":
        # the via-point displaces the palm: the side is where the palm passes the axis (fingers 9.5 cm ahead of a
        # palm passing behind the obstacle reach into it from behind: avoid posteriorly, with the flexed hand)
        t = replace(t, side=avoidance_side("certain", tags[0].closest_point, cyl))
    return t


def hand_paths(palm: np.ndarray, rotation: np.ndarray, points: Sequence) -> list[np.ndarray]:
    """Paths (T, 3) of hand points given in the palm frame, the palm (T, 3) moving with a fixed ``rotation``."""
    R = np.asarray(rotation, float)
    return [np.asarray(palm, float) + R @ np.asarray(p, float) for p in points]


def plan_obstacles(path, cylinders: Sequence[Cylinder], cfg: PlannerConfig) -> list[ObstacleTag]:
    """Tags of all cylinders, in the order in which the predicted path passes them (tagged first by path
    order, then the ignored ones). ``path``: the palm path (T, 3) or a list of hand-point paths (palm first)."""
    paths = [path] if isinstance(path, np.ndarray) else list(path)
    tags = [tag_hand(paths, c, cfg) for c in cylinders]
    return sorted(tags, key=lambda t: (not t.tagged, t.index))


# ---------------------------------------------------------------------------------------------------- rollout
class _Plan:
    """numpy copy of a :class:`~vmtorch.models.gmm.GMRPlan` for one query (same maths as ``GMRPlan.__call__``)."""

    def __init__(self, plan):
        Wz, cz = plan.Wz.numpy().astype(float), plan.cz.numpy()[:, 0].astype(float)
        Wm, cm = plan.Wm.numpy().astype(float), plan.cm.numpy()[:, 0].astype(float)
        self.lc = plan.log_const.numpy()[:, 0].astype(float)
        self.K = len(self.lc)
        self.din, self.dout = len(plan.in_idx), len(plan.out_idx)
        # the whitened inputs and the regression means of all components in one product (a call is a handful of
        # tiny numpy operations, so their count is what costs: ~30 % faster than two products)
        self.nz = self.K * self.din
        self.W, self.c = np.vstack([Wz, Wm]), np.concatenate([cz, cm])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        y = self.W.dot(x) + self.c
        z = y[: self.nz].reshape(self.K, self.din)
        a = self.lc - 0.5 * (z * z).sum(1)
        h = np.exp(a - a.max())
        return h.dot(y[self.nz:].reshape(self.K, self.dout)) / h.sum()

    def batch(self, X: np.ndarray) -> np.ndarray:
        """The same for (N, din) queries at once: (N, dout)."""
        Y = X @ self.W.T + self.c
        z = Y[:, : self.nz].reshape(len(X), self.K, self.din)
        a = self.lc - 0.5 * (z * z).sum(2)
        h = np.exp(a - a.max(1, keepdims=True))
        h /= h.sum(1, keepdims=True)
        return np.einsum("nk,nkd->nd", h, Y[:, self.nz:].reshape(len(X), self.K, self.dout))


class EyeArmPlanner:
    """Mental simulation of the eye-arm part of a CDS (module docstring).

    Args:
        model: a :class:`~vmtorch.models.cds.CDS` or its :class:`~vmtorch.models.cds.FrozenCDS`.
        config: :class:`PlannerConfig` or a mapping of its fields.
    """

    def __init__(self, model, config=None):
        from vmtorch.models.cds import CDS

        fz = model.frozen() if isinstance(model, CDS) else model
        if not hasattr(fz, "plans"):
            raise TypeError(f"EyeArmPlanner needs a CDS or FrozenCDS, got {type(model).__name__}")
        self.cfg = config if isinstance(config, PlannerConfig) else PlannerConfig(**dict(config or {}))
        if self.cfg.dt <= 0 or self.cfg.max_steps < 1:
            raise ValueError(f"planner needs dt > 0 and max_steps >= 1, got {self.cfg.dt}, {self.cfg.max_steps}")
        self.eye, self.eye_arm, self.arm = (_Plan(fz.plans[k]) for k in ("eye", "eye_arm", "arm"))
        self.psi_e = fz.psi_e
        self.chunk_steps = 16  # eye states integrated ahead per batch (at most this many unused at convergence)
        self.alpha_a, self.beta_a = fz.alpha_a, fz.beta_a

    def _psi(self, xi_e: np.ndarray) -> np.ndarray:
        """The coupling's input from eye states (..., 2): (..., 1) or (..., 2)."""
        if self.psi_e == "norm":
            return np.sqrt((xi_e * xi_e).sum(-1, keepdims=True) + 1e-24)
        if self.psi_e == "horizontal":
            return xi_e[..., 0:1]
        if self.psi_e == "vertical":
            return xi_e[..., 1:2]
        return xi_e

    def rollout(self, xi_e0, xi_a0) -> tuple[np.ndarray, np.ndarray]:
        """Integrate eye DS, eye-arm coupling and arm DS (Algorithm 1 without the hand) from (2,), (3,) until
        ``|xi_a|`` and ``|xi_a~|`` are below ``converge_m`` or ``max_steps``: arm states (T, 3) and eye states
        (T, 2), the start included."""
        e = np.asarray(xi_e0, float).reshape(2).copy()
        a = np.asarray(xi_a0, float).reshape(3).copy()
        if not (np.all(np.isfinite(e)) and np.all(np.isfinite(a))):
            raise ValueError(f"planner start states must be finite, got xi_e {e}, xi_a {a}")
        dt, tol = self.cfg.dt, self.cfg.converge_m
        # The eye DS does not depend on the arm: its states are integrated first, in chunks, and the eye-arm
        # coupling is evaluated for a whole chunk in one batched call; only the arm DS is stepped one by one.
        # Same states as the interleaved loop of FrozenCDS.step (tests/test_planning.py), a third fewer calls.
        A, E = [a.copy()], [e.copy()]
        a_des_chunk, base = np.zeros((0, 3)), 0
        for k in range(self.cfg.max_steps):
            if k - base == len(a_des_chunk):  # the next chunk of eye states and their desired arm states
                n = min(self.chunk_steps, self.cfg.max_steps - k)
                for _ in range(n):
                    e = e + self.eye(e) * dt
                    E.append(e)
                a_des_chunk, base = self.beta_a * self.eye_arm.batch(self._psi(np.array(E[k + 1:]))), k
            a_des = a_des_chunk[k - base]
            a = a + self.alpha_a * self.arm(a - a_des) * dt
            A.append(a)  # a new array every step
            if a @ a < tol * tol and a_des @ a_des < tol * tol:
                break
        return np.array(A), np.array(E[: len(A)])


def benchmark_planning(model, n_obstacles: int = 1, n_calls: int = 200, seed: int = 0, config=None) -> dict:
    """Time of one cycle's forward planning + tagging (ms; median, p90 over ``n_calls`` random starts), and side
    by side the same number of steps of the torch reference (``FrozenCDS.rollout``, one scene, all five blocks:
    what the planner would cost without its numpy eye-arm path). One thread."""
    import torch

    from vmtorch.models.cds import CDS

    rng = np.random.default_rng(seed)
    planner = EyeArmPlanner(model, config)
    fz = model.frozen() if isinstance(model, CDS) else model
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    cyls = [Cylinder.from_center([-0.3 + 0.03 * i, 0.15, 0.01], 0.015, 0.12, f"o{i}") for i in range(n_obstacles)]
    times, steps, ref = [], [], []
    for _ in range(n_calls):
        e0 = rng.normal(0, 30, 2)
        a0 = np.array([rng.uniform(0.02, 0.06), rng.uniform(0.07, 0.2), rng.uniform(0.02, 0.05)])
        t0 = time.perf_counter()
        A, _ = planner.rollout(e0, a0)
        path = palm_path(A, np.array([-0.3, 0.1, 0.0]), 0.0)
        plan_obstacles(hand_paths(path, np.eye(3), planner.cfg.hand_points_m), cyls, planner.cfg)
        times.append(1000 * (time.perf_counter() - t0))
        steps.append(len(A))
        t0 = time.perf_counter()
        dt = fz.dtype
        fz.rollout(torch.as_tensor(e0[None], dtype=dt), torch.as_tensor(a0[None], dtype=dt),
                   torch.zeros(1, 9, dtype=dt), planner.cfg.dt, len(A) - 1)
        ref.append(1000 * (time.perf_counter() - t0))
    torch.set_num_threads(prev)
    return {"planning_ms_median": float(np.median(times)), "planning_ms_p90": float(np.percentile(times, 90)),
            "torch_rollout_ms_median": float(np.median(ref)),
            "planning_steps_median": float(np.median(steps)), "n_obstacles": n_obstacles}
