"""Babbling generators: what one sample of each data set is (thesis 4.3.2, 5.2.1, 5.2.2).

Five data sets, each a :class:`BabblingGenerator` registered under its name (``configs/dataset/<name>.yaml``):

``gaze`` (thesis 4.3.2, Eq. 4.3-4.6)
    The robot looks somewhere (``q_c``: random head joints, neck roll 0), a target appears at a random visible
    place (a pixel uniform in the image of a randomly chosen eye and a depth uniform along its ray; it must be
    visible to the other eye too), and the fixation helper finds the head joints ``q_t`` that fixate it with both
    eyes. Stored: the biretinal error ``xi = p_c - p_t`` (Eq. 4.3; left u, v then right u, v; px) and the joint
    displacement ``dq = q_c - q_t`` (Eq. 4.6; 6, rad), plus ``q_c``, ``q_t``, the target pixels and position.
``gaze_arm`` (thesis 4.3.2, Eq. 4.7)
    Random right-arm joints (uniform within limits), the palm centre from the simulator, and the head joints that
    fixate it. Samples whose palm cannot be fixated within the head limits are redrawn and counted.
``projection`` (thesis 5.2.1, Fig. 5.3)
    Torso + neck + eye joints (9) uniform within limits and a ball uniform in a box around the reachable space;
    the ball's pixel position in both images from segmenting the rendered images (``pixels_from: render``) or
    from the exact pinhole projection (``pixels_from: exact``), with visibility flags.
``peripersonal`` (thesis 5.2.2, Fig. 5.4)
    Arm joints uniform within limits -> palm position read from the simulator.
``attention`` (thesis 5.2.2, Eq. 5.2-5.3, Fig. 5.5)
    Head joints (6, torso fixed or random) -> the peripersonal cloud (the first ``cloud_size`` samples of the
    ``peripersonal`` data set with seed ``cloud_seed``, in front of the body: x <= ``cloud_x_max_m``) projected
    into each camera, summarised by its mean and the lower Cholesky factor of its 2D covariance,
    ``lambda = [mu_u, mu_v, L11, L21, L22]`` (Eq. 5.3).
    The uniform arm babbling also reaches beside the head, so the summary uses the cloud points at least
    ``min_depth_m`` in front of the camera; postures with less than ``min_in_front`` of the cloud in front, or
    less than ``min_in_image`` of it inside the image, are redrawn (and counted).
    Optional torso ranges (default off = the fixed torso): ``torso_lo_deg``/``torso_hi_deg`` draw each posture's
    torso uniformly (the torso moves the cameras), ``cloud_torso_lo_deg``/``cloud_torso_hi_deg`` give each cloud
    point its own torso (the hand's reachable space with the torso lean, fixed in the root frame);
    ``cloud_frame: chest`` moves the cloud with the chest instead (its projection then ignores the torso).

A generator draws in two phases so that the expensive part can be batched: ``propose(rng)`` (one draw, cheap,
may raise :class:`Rejected`) and ``complete(proposals)`` (a batch, e.g. the fixation solver; each item becomes a
sample or a :class:`Rejected`). A rejected sample is redrawn from its own random stream, so the result does not
depend on batching or workers (see :mod:`vmtorch.data.runner`).

The simulator is reached through :class:`SimWorld`: one :class:`vmtorch.sim.robot.ICub` (its own pybullet
DIRECT client, posed with ``reset_joints``) and, for ``projection``, the babbling :class:`vmtorch.sim.scene.Scene`.
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from vmtorch.data.runner import BabblingError, Rejected
from vmtorch.data.shards import Field, sample_rng
from vmtorch.sim.camera import CameraIntrinsics, project_np
from vmtorch.sim.joints import GROUPS, limits

__all__ = [
    "GENERATORS",
    "BabblingGenerator",
    "SimWorld",
    "generator_class",
    "make_generator",
    "GazeGenerator",
    "GazeArmGenerator",
    "ProjectionGenerator",
    "PeripersonalGenerator",
    "AttentionGenerator",
]

GENERATORS: dict[str, type["BabblingGenerator"]] = {}


def register(cls):
    GENERATORS[cls.name] = cls
    return cls


def generator_class(name: str) -> type["BabblingGenerator"]:
    if name not in GENERATORS:
        raise BabblingError(f"unknown babbling dataset {name!r}; expected one of {sorted(GENERATORS)}")
    return GENERATORS[name]


def make_generator(name: str, cfg: Mapping[str, Any], camera_cfg: Mapping[str, Any] | None = None):
    """Instantiate the generator ``name`` with its dataset config (``name`` key allowed) and camera config."""
    cfg = {k: v for k, v in dict(cfg).items() if k != "name"}
    return generator_class(name)(cfg, camera_cfg or {})


def _intrinsics(camera_cfg: Mapping[str, Any] | None) -> tuple[CameraIntrinsics, CameraIntrinsics]:
    camera_cfg = dict(camera_cfg or {})
    unknown = set(camera_cfg) - {"left", "right"}
    if unknown:
        raise BabblingError(f"camera config has unknown keys {sorted(unknown)}; expected 'left' and 'right'")
    return CameraIntrinsics.from_config(camera_cfg.get("left")), CameraIntrinsics.from_config(camera_cfg.get("right"))


def _box(values: Any, name: str) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    if a.shape != (3, 2) or not np.isfinite(a).all() or (a[:, 0] > a[:, 1]).any():
        raise BabblingError(f"{name} must be [[x_lo, x_hi], [y_lo, y_hi], [z_lo, z_hi]] (m), got {values}")
    return a


# ---------------------------------------------------------------------------------------------------------------
# simulator adapter
# ---------------------------------------------------------------------------------------------------------------


class SimWorld:
    """The simulated iCub (:class:`vmtorch.sim.robot.ICub`, its own pybullet DIRECT client) posed kinematically
    (``reset_joints``), with an optional :class:`vmtorch.sim.scene.Scene` (babbling ball, table).

    Args:
        intrinsics: ``(left, right)`` camera intrinsics used for rendering.
        scene: a ``configs/scene/*.yaml`` mapping (``_target_`` ignored) or None.
    """

    def __init__(self, intrinsics: Sequence[CameraIntrinsics] | None = None, scene: Mapping[str, Any] | None = None):
        from vmtorch.sim.robot import ICub

        intr = None if intrinsics is None else {"left": intrinsics[0].to_dict(), "right": intrinsics[1].to_dict()}
        self.robot = ICub(client=None, intrinsics=intr)
        self.client = self.robot.client
        self.scene = None
        if scene is not None:
            from vmtorch.sim.scene import Scene

            self.scene = Scene(self.robot, **{k: v for k, v in dict(scene).items() if k != "_target_"})

    def set(self, group: str, q: np.ndarray) -> None:
        """Pose a joint group (radians, group order); checked against the limits, never clamped."""
        self.robot.reset_joints(group, q)

    def palm(self) -> np.ndarray:
        """(3,) centre of the right palm (``r_palm`` origin), root frame, metres."""
        return self.robot.palm_pose()[0]

    def camera(self, side: str) -> np.ndarray:
        """(4, 4) ``T_root_cam`` of the ``side`` eye (optical frame: z forward, x right, y down)."""
        return self.robot.camera_pose(side)

    def render(self, side: str) -> np.ndarray:
        """(H, W, 3) uint8 RGB image of the ``side`` eye."""
        return self.robot.render(side)

    def close(self) -> None:
        self.robot.close()


# ---------------------------------------------------------------------------------------------------------------
# base class
# ---------------------------------------------------------------------------------------------------------------


class BabblingGenerator:
    """Base class: ``fields`` declares the arrays, ``propose``/``complete`` draw samples (module docstring).

    ``default_io`` names the default (inputs, targets) fields of :class:`vmtorch.data.datasets.BabblingDataset`.
    ``defaults`` lists every config key with its default; unknown keys raise (a typo must not be ignored).
    """

    name: ClassVar[str] = ""
    fields: ClassVar[dict[str, Field]] = {}
    default_io: ClassVar[tuple[tuple[str, ...], tuple[str, ...]]] = ((), ())
    defaults: ClassVar[dict[str, Any]] = {}

    def __init__(self, cfg: Mapping[str, Any], camera_cfg: Mapping[str, Any]):
        self.cfg = self.resolve(cfg)
        self.intr = _intrinsics(camera_cfg)
        self.world = SimWorld(self.intr, scene=self.cfg.get("scene"))

    @classmethod
    def resolve(cls, cfg: Mapping[str, Any]) -> dict[str, Any]:
        cfg = {k: v for k, v in dict(cfg).items() if k not in ("name", "datamodule")}
        unknown = set(cfg) - set(cls.defaults)
        if unknown:
            raise BabblingError(f"{cls.name}: unknown config keys {sorted(unknown)}; known: {sorted(cls.defaults)}")
        return {**cls.defaults, **cfg}

    @classmethod
    def describe(cls, cfg: Mapping[str, Any], camera_cfg: Mapping[str, Any]) -> dict[str, Any]:
        """Robot/camera configuration recorded in the manifest and hashed into the fingerprint."""
        from vmtorch.sim.urdf import build_icub_urdf

        left, right = _intrinsics(camera_cfg)
        return {
            "generator": cls.resolve(cfg),
            "robot": {
                "urdf": build_icub_urdf().name,
                "joint_groups": {g: list(GROUPS[g]) for g in ("torso", "head", "arm")},
                "limits_rad": {g: [lim.tolist() for lim in limits(g)] for g in ("torso", "head", "arm")},
            },
            "camera": {"left": left.to_dict(), "right": right.to_dict()},
        }

    def propose(self, rng: np.random.Generator) -> dict[str, Any]:  # pragma: no cover - abstract
        raise NotImplementedError

    def complete(self, proposals: list[dict[str, Any]]) -> list[dict[str, np.ndarray] | Rejected]:
        return proposals

    def close(self) -> None:
        self.world.close()

    # --- helpers ------------------------------------------------------------------------------------------------

    def _uniform(self, rng: np.random.Generator, group: str) -> np.ndarray:
        lo, hi = limits(group)
        return rng.uniform(lo, hi)

    def _torso(self, rng: np.random.Generator) -> np.ndarray:
        mode = self.cfg.get("torso", "zero")
        if mode == "zero":
            return np.zeros(3)
        if mode == "uniform":
            return self._uniform(rng, "torso")
        raise BabblingError(f"{self.name}: torso must be 'zero' or 'uniform', got {mode!r}")

    def _project(self, point: np.ndarray, side: str) -> tuple[np.ndarray, float]:
        """Exact pixel (2,) and depth of a root-frame point in the current ``side`` camera."""
        intr = self.intr[0 if side == "left" else 1]
        uv, z, _ = project_np(point, self.world.camera(side), intr)
        return uv, float(z)

    def _fixator(self):
        import torch

        from vmtorch.sim.fixation import Fixator
        from vmtorch.sim.kinematics import ICubKinematics

        fc = dict(self.cfg["fixation"])
        # optional Fixator keys (version_sign: the split's azimuth sign; exact_split): not in the defaults, so the
        # data sets (and fingerprints) of configs that do not set them stay as they were
        known = set(_FIX_DEFAULTS) | {"version_sign", "exact_split", "exact_weight"}
        unknown = set(fc) - known
        if unknown:
            raise BabblingError(f"{self.name}: unknown fixation keys {sorted(unknown)}; known: {sorted(known)}")
        return Fixator(ICubKinematics(dtype=torch.float64), intrinsics=self.intr, **{**_FIX_DEFAULTS, **fc})

    def _check_fixation(self, q_torso: np.ndarray, q_head: np.ndarray, point: np.ndarray) -> float:
        """Largest distance (px) of the point's projections from the principal points in the *simulator*, an
        independent check of the fixation solved on the torch kinematics."""
        self.world.set("torso", q_torso)
        self.world.set("head", q_head)
        err = 0.0
        for side, intr in zip(("left", "right"), self.intr):
            uv, z = self._project(point, side)
            if z <= 0:
                return float("inf")
            err = max(err, float(np.hypot(uv[0] - intr.cx, uv[1] - intr.cy)))
        return err

    def _fixate_batch(self, proposals: list[dict], q0_key: str | None) -> list[dict | Rejected]:
        import torch

        if not proposals:
            return []
        P = torch.tensor(np.stack([pr["point"] for pr in proposals]), dtype=torch.float64)
        Qt = torch.tensor(np.stack([pr["q_torso"] for pr in proposals]), dtype=torch.float64)
        Q0 = None if q0_key is None else torch.tensor(np.stack([pr[q0_key] for pr in proposals]), dtype=torch.float64)
        res = self.fixator.solve(P, Qt, Q0)
        out: list[dict | Rejected] = []
        for b, pr in enumerate(proposals):
            if not bool(res.success[b]):
                out.append(Rejected(f"fixation_{res.reason[b]}"))
                continue
            q_head = res.q_head[b].numpy()
            err = self._check_fixation(pr["q_torso"], q_head, pr["point"])
            if err > float(self.cfg["check_tol_px"]):
                out.append(Rejected("fixation_check_failed"))
                continue
            out.append({**pr, "q_fix": q_head, "check_px": err})
        return out


_FIX_DEFAULTS = {"eye_share": 0.3, "split_weight": 0.1, "tol_px": 0.05, "max_iter": 40}
_HEAD = ", ".join(GROUPS["head"])
_ARM = ", ".join(GROUPS["arm"])
_TORSO = ", ".join(GROUPS["torso"])


# ---------------------------------------------------------------------------------------------------------------
# gaze
# ---------------------------------------------------------------------------------------------------------------


@register
class GazeGenerator(BabblingGenerator):
    """Thesis 4.3.2 gaze map data: biretinal error (Eq. 4.3) <-> head joint displacement (Eq. 4.6)."""

    name = "gaze"
    fields = {
        "xi": Field((4,), "px", "biretinal error p_c - p_t (Eq. 4.3): left u, left v, right u, right v (Eq. 4.3 "
                    "stacks right first; vmtorch orders every stereo field left, right)"),  # fmt: skip
        "dq": Field((6,), "rad", f"head joint displacement q_c - q_t (Eq. 4.6) that fixates the target: {_HEAD}"),
        "q_c": Field((6,), "rad", f"head joints before the saccade: {_HEAD}"),
        "q_t": Field((6,), "rad", f"head joints fixating the target (neck roll 0): {_HEAD}"),
        "q_torso": Field((3,), "rad", f"torso joints: {_TORSO}"),
        "px_target": Field((4,), "px", "target pixel at q_c: left u, left v, right u, right v"),
        "target": Field((3,), "m", "target position in the root frame"),
        "check_px": Field((1,), "px", "fixation error at q_t measured in the simulator (independent check)"),
    }
    default_io = (("xi",), ("dq",))
    defaults = {
        "torso": "zero",
        "neck_roll_zero": True,
        "depth_m": [0.15, 0.6],
        "margin_px": 2.0,
        "check_tol_px": 0.5,
        "fixation": dict(_FIX_DEFAULTS),
    }

    def __init__(self, cfg, camera_cfg):
        super().__init__(cfg, camera_cfg)
        self.fixator = self._fixator()
        d = np.asarray(self.cfg["depth_m"], dtype=float)
        if d.shape != (2,) or not (0 < d[0] < d[1]):
            raise BabblingError(f"gaze: depth_m must be [near, far] with 0 < near < far, got {self.cfg['depth_m']}")

    def propose(self, rng):
        q_torso = self._torso(rng)
        q_c = self._uniform(rng, "head")
        if self.cfg["neck_roll_zero"]:
            q_c[1] = 0.0
        self.world.set("torso", q_torso)
        self.world.set("head", q_c)
        sides = ("left", "right")
        k = int(rng.integers(2))  # the eye in whose image the target is drawn
        intr = self.intr[k]
        m = float(self.cfg["margin_px"])
        u = rng.uniform(-0.5 + m, intr.width - 0.5 - m)
        v = rng.uniform(-0.5 + m, intr.height - 0.5 - m)
        z = rng.uniform(*self.cfg["depth_m"])
        p_cam = np.array([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z, 1.0])
        target = (self.world.camera(sides[k]) @ p_cam)[:3]
        px = np.zeros((2, 2))
        for j, side in enumerate(sides):
            uv, depth = self._project(target, side)
            ij = self.intr[j]
            inside = (depth > ij.near) and (-0.5 + m <= uv[0] <= ij.width - 0.5 - m) and (
                -0.5 + m <= uv[1] <= ij.height - 0.5 - m
            )
            if not inside:
                raise Rejected("target_not_visible")
            px[j] = uv
        return {"point": target, "q_torso": q_torso, "q_c": q_c, "px": px}

    def complete(self, proposals):
        out = []
        for pr in self._fixate_batch(proposals, q0_key="q_c"):
            if isinstance(pr, Rejected):
                out.append(pr)
                continue
            c = np.array([[i.cx, i.cy] for i in self.intr])  # (2, 2) principal points
            out.append({
                "xi": (c - pr["px"]).reshape(4),
                "dq": pr["q_c"] - pr["q_fix"],
                "q_c": pr["q_c"],
                "q_t": pr["q_fix"],
                "q_torso": pr["q_torso"],
                "px_target": pr["px"].reshape(4),
                "target": pr["point"],
                "check_px": np.array([pr["check_px"]]),
            })  # fmt: skip
        return out


# ---------------------------------------------------------------------------------------------------------------
# gaze_arm
# ---------------------------------------------------------------------------------------------------------------


@register
class GazeArmGenerator(BabblingGenerator):
    """Thesis 4.3.2 gaze-arm map data (Eq. 4.7): arm joints <-> head joints fixating the palm."""

    name = "gaze_arm"
    fields = {
        "q_arm": Field((7,), "rad", f"right arm joints: {_ARM}"),
        "q_head": Field((6,), "rad", f"head joints fixating the palm centre (neck roll 0): {_HEAD}"),
        "q_torso": Field((3,), "rad", f"torso joints: {_TORSO}"),
        "palm": Field((3,), "m", "palm centre (r_palm origin) in the root frame"),
        "check_px": Field((1,), "px", "fixation error measured in the simulator (independent check)"),
    }
    default_io = (("q_head",), ("q_arm",))
    defaults = {"torso": "zero", "check_tol_px": 0.5, "fixation": dict(_FIX_DEFAULTS)}

    def __init__(self, cfg, camera_cfg):
        super().__init__(cfg, camera_cfg)
        self.fixator = self._fixator()

    def propose(self, rng):
        q_torso = self._torso(rng)
        q_arm = self._uniform(rng, "arm")
        self.world.set("torso", q_torso)
        self.world.set("arm", q_arm)
        palm = self.world.palm()
        # Cheap pre-test before the fixation solver: a palm behind the plane of the eyes (head at rest, optical
        # axes parallel) is out of the gaze range of the head (neck yaw 45 deg + version 30 deg < 90 deg).
        self.world.set("head", np.zeros(6))
        mid = 0.5 * (self.world.camera("left")[:3, 3] + self.world.camera("right")[:3, 3])
        if float(self.world.camera("left")[:3, 2] @ (palm - mid)) <= 0.0:
            raise Rejected("palm_behind_eyes")
        return {"point": palm, "q_torso": q_torso, "q_arm": q_arm}

    def complete(self, proposals):
        out = []
        for pr in self._fixate_batch(proposals, q0_key=None):
            if isinstance(pr, Rejected):
                out.append(pr)
                continue
            out.append({
                "q_arm": pr["q_arm"], "q_head": pr["q_fix"], "q_torso": pr["q_torso"], "palm": pr["point"],
                "check_px": np.array([pr["check_px"]]),
            })  # fmt: skip
        return out


# ---------------------------------------------------------------------------------------------------------------
# projection
# ---------------------------------------------------------------------------------------------------------------


def _hsv_ranges_from_rgba(rgba: Sequence[float], dh: int = 10) -> list:
    """OpenCV HSV thresholds around the hue of a saturated colour: H +- dh (wrapping), S >= 120, V >= 40."""
    import cv2

    rgb = np.uint8([[np.clip(np.asarray(rgba[:3], dtype=float) * 255.0, 0, 255)]])
    h, sat, _ = (int(v) for v in cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[0, 0])
    if sat < 150:
        raise BabblingError(f"the ball colour {list(rgba)} is not saturated enough for HSV segmentation (S={sat})")
    lo, hi = h - dh, h + dh
    if lo < 0:
        return [[[0, 120, 40], [hi, 255, 255]], [[180 + lo, 120, 40], [179, 255, 255]]]
    if hi > 179:
        return [[[lo, 120, 40], [179, 255, 255]], [[0, 120, 40], [hi - 180, 255, 255]]]
    return [[[lo, 120, 40], [hi, 255, 255]]]


@register
class ProjectionGenerator(BabblingGenerator):
    """Thesis 5.2.1 projection data: torso-neck-eye joints (9) + ball position (3) -> stereo pixels (4)."""

    name = "projection"
    fields = {
        "q_proj": Field((9,), "rad", f"torso + head joints: {', '.join(GROUPS['proj'])}"),
        "ball": Field((3,), "m", "ball centre in the root frame"),
        "px": Field((4,), "px", "ball pixel (left u, v, right u, v) from pixels_from; NaN where not visible",
                    allow_nan=True),  # fmt: skip
        "visible": Field((2,), "1", "ball seen by the left, right camera (1) or not (0)"),
        "px_exact": Field((4,), "px", "exact pinhole projection of the ball centre (left u, v, right u, v); the "
                          "segmented centroid is the centre of the ball's elliptical image, off by the perspective "
                          "offset (sub-pixel far from the eyes, a few px for a ball ~10 cm from an eye)"),
    }
    default_io = (("q_proj", "ball"), ("px",))
    defaults = {
        "pixels_from": "render",
        "require_visible": "both",
        "ball_box_m": [[-0.45, -0.1], [-0.1, 0.4], [-0.03, 0.45]],
        "ball_object": "ball",
        "min_eye_distance_m": 0.1,
        "ball_hsv_ranges": None,
        "arm_deg": [-30.0, 30.0, 0.0, 45.0, 0.0, 0.0, 0.0],
        "segmentation": {"method": "full", "open_kernel_px": 0, "close_kernel_px": 0, "min_area_px": 4.0},
        "scene": None,
    }

    def __init__(self, cfg, camera_cfg):
        super().__init__(cfg, camera_cfg)
        from vmtorch.vision.segmentation import ColorSpec, build_segmenter

        c = self.cfg
        if c["pixels_from"] not in ("render", "exact"):
            raise BabblingError(f"projection: pixels_from must be 'render' or 'exact', got {c['pixels_from']!r}")
        if c["require_visible"] not in ("both", "any"):
            raise BabblingError(f"projection: require_visible must be 'both' or 'any', got {c['require_visible']!r}")
        scene = self.world.scene
        if scene is None or c["ball_object"] not in scene.objects:
            raise BabblingError(
                f"projection: the scene must hold the babbling ball {c['ball_object']!r} (configs/scene/babbling.yaml)"
            )
        self.ball = scene.objects[c["ball_object"]]
        if self.ball.shape != "sphere":
            raise BabblingError(f"projection: scene object {c['ball_object']!r} is a {self.ball.shape}, not a sphere")
        self.radius = float(self.ball.size[0])
        self.box = _box(c["ball_box_m"], "projection.ball_box_m")
        self.world.set("arm", np.radians(np.asarray(c["arm_deg"], dtype=float)))
        hsv = c["ball_hsv_ranges"] if c["ball_hsv_ranges"] is not None else _hsv_ranges_from_rgba(self.ball.rgba)
        self.spec = ColorSpec.from_config("ball", {"hsv_ranges": hsv})
        self.segmenter = build_segmenter(dict(c["segmentation"]))

    @classmethod
    def describe(cls, cfg, camera_cfg):
        d = super().describe(cfg, camera_cfg)
        c = cls.resolve(cfg)
        if c["ball_hsv_ranges"] is None and c["scene"] is not None:
            ball = (c["scene"].get("objects") or {}).get(c["ball_object"], {})
            if "rgba" in ball:
                d["ball_hsv_ranges"] = _hsv_ranges_from_rgba(ball["rgba"])
        return d

    def _visible_exact(self, uv: np.ndarray, z: float, intr: CameraIntrinsics) -> bool:
        """In front and the whole ball disc (radius ~ f r / z px, plus 1 px) inside the image."""
        if z <= intr.near + self.radius:
            return False
        m = max(intr.fx, intr.fy) * self.radius / z + 1.0
        return (-0.5 + m <= uv[0] <= intr.width - 0.5 - m) and (-0.5 + m <= uv[1] <= intr.height - 0.5 - m)

    def _segment(self, side: str, intr: CameraIntrinsics) -> tuple[bool, np.ndarray]:
        blob = self.segmenter.segment(self.world.render(side), self.spec)
        if not blob.found:
            return False, np.full(2, np.nan)
        mk = blob.mask  # a blob cut by the image border has a biased centroid: not visible
        if mk is not None and mk.shape == (intr.height, intr.width):
            if mk[0].any() or mk[-1].any() or mk[:, 0].any() or mk[:, -1].any():
                return False, np.full(2, np.nan)
        return True, np.asarray(blob.uv, dtype=float)

    def _place(self, ball: np.ndarray) -> None:
        import pybullet as p

        scene, robot = self.world.scene, self.world.robot
        lo, hi = scene.table_bounds
        over = bool(np.all(ball[:2] >= lo - self.radius) and np.all(ball[:2] <= hi + self.radius))
        if over and ball[2] - self.radius < scene.table_top_z:
            raise Rejected("ball_in_table")
        c = self.world.client
        p.resetBasePositionAndOrientation(self.ball.body_id, ball.tolist(), [0, 0, 0, 1], physicsClientId=c)
        pts = p.getClosestPoints(robot.id, self.ball.body_id, 0.0, physicsClientId=c)
        if any(pt[8] < 0.0 for pt in pts):
            raise Rejected("ball_inside_robot")
        try:
            scene.move_object(self.ball.name, ball)  # the scene's own validation (never expected to fail here)
        except ValueError as err:
            raise Rejected("ball_placement_invalid") from err

    def propose(self, rng):
        q = self._uniform(rng, "proj")
        ball = rng.uniform(self.box[:, 0], self.box[:, 1])
        self.world.set("proj", q)
        self._place(ball)
        px = np.full((2, 2), np.nan)
        exact = np.zeros((2, 2))
        vis = np.zeros(2)
        in_view = np.zeros(2, dtype=bool)
        for j, side in enumerate(("left", "right")):
            if np.linalg.norm(ball - self.world.camera(side)[:3, 3]) < float(self.cfg["min_eye_distance_m"]):
                raise Rejected("ball_too_close")
            uv, z = self._project(ball, side)
            exact[j] = uv
            in_view[j] = self._visible_exact(uv, z, self.intr[j])
        need = 2 if self.cfg["require_visible"] == "both" else 1
        if in_view.sum() < need:  # cheap test first: no rendering for a ball that is out of view anyway
            raise Rejected("ball_out_of_view")
        for j, side in enumerate(("left", "right")):
            if not in_view[j]:
                continue
            if self.cfg["pixels_from"] == "exact":
                vis[j], px[j] = 1.0, exact[j]
            else:
                found, c = self._segment(side, self.intr[j])
                if found:
                    vis[j], px[j] = 1.0, c
        if vis.sum() < need:
            raise Rejected("ball_not_segmented")  # in view but hidden (by the arm, the table) or cut by the border
        return {"q_proj": q, "ball": ball, "px": px.reshape(4), "visible": vis, "px_exact": exact.reshape(4)}


# ---------------------------------------------------------------------------------------------------------------
# peripersonal
# ---------------------------------------------------------------------------------------------------------------


def _palm_samples(world: SimWorld, q_torso: np.ndarray, q_arm: np.ndarray) -> np.ndarray:
    world.set("torso", q_torso)
    world.set("arm", q_arm)
    return world.palm()


@register
class PeripersonalGenerator(BabblingGenerator):
    """Thesis 5.2.2 peripersonal space: uniformly sampled arm joints -> palm positions (the reachable cloud)."""

    name = "peripersonal"
    fields = {
        "q_arm": Field((7,), "rad", f"right arm joints, uniform within limits: {_ARM}"),
        "palm": Field((3,), "m", "palm centre (r_palm origin) in the root frame"),
        "q_torso": Field((3,), "rad", f"torso joints: {_TORSO}"),
    }
    default_io = (("q_arm",), ("palm",))
    defaults = {"torso": "zero"}

    def propose(self, rng):
        q_torso = self._torso(rng)
        q_arm = self._uniform(rng, "arm")
        return {"q_arm": q_arm, "palm": _palm_samples(self.world, q_torso, q_arm), "q_torso": q_torso}


# ---------------------------------------------------------------------------------------------------------------
# attention
# ---------------------------------------------------------------------------------------------------------------


@register
class AttentionGenerator(BabblingGenerator):
    """Thesis 5.2.2 attentional landscape data: head joints -> Gaussian summary of the projected cloud (Eq. 5.3)."""

    name = "attention"
    _lam = "mu_u, mu_v, L11, L21, L22 of the projected peripersonal cloud (Eq. 5.3; Sigma = L L^T, L11, L22 > 0)"
    fields = {
        "q_head": Field((6,), "rad", f"head joints, uniform within limits: {_HEAD}"),
        "q_torso": Field((3,), "rad", f"torso joints: {_TORSO}"),
        "lambda_left": Field((5,), "px", "left camera: " + _lam),
        "lambda_right": Field((5,), "px", "right camera: " + _lam),
        "in_front": Field((2,), "1", "fraction of the cloud at depth >= min_depth_m (used for lambda): left, right"),
        "in_image": Field((2,), "1", "fraction of the cloud projecting inside the left, right image"),
    }
    default_io = (("q_head",), ("lambda_left", "lambda_right"))
    defaults = {
        "torso": "zero",
        "cloud_size": 2000,
        "cloud_seed": 0,
        "cloud_x_max_m": 0.0,
        "min_depth_m": 0.1,
        "min_in_front": 0.5,
        "min_in_image": 0.05,
        "torso_deg": None,  # fixed torso [deg] for the cloud and every posture (overrides torso), e.g. the reach lean
        # posture torso uniform in [torso_lo_deg, torso_hi_deg] (3 values each, within the limits; overrides torso and
        # torso_deg for the postures): the torso leans the cameras (the network input is then torso + head)
        "torso_lo_deg": None,
        "torso_hi_deg": None,
        # cloud = the hand's reachable space with the torso too: cloud point i draws its torso uniformly in
        # [cloud_torso_lo_deg, cloud_torso_hi_deg] (after its arm joints, same stream); None: the fixed torso above
        "cloud_torso_lo_deg": None,
        "cloud_torso_hi_deg": None,
        # root: the cloud stays fixed in the root frame (a posture's torso moves only the cameras); chest: the cloud
        # moves with the chest like the arm, so the torso leaves its projection unchanged (the thesis' head-only case)
        "cloud_frame": "root",
        "head_lo_deg": None,  # narrower head range [deg] (6 values, within the joint limits); None: the limits
        "head_hi_deg": None,
        "stats": "front",  # summary over the cloud points in front of the camera (front) or inside the image (image)
    }
    # optional keys, not in the defaults (the data sets and fingerprints of configs that do not set them stay as they
    # were): cloud_z_band_m [z_lo, z_hi] root-frame heights [m], keep only the cloud points in this band (e.g. just
    # above a table, where objects standing on it are; beyond the thesis, whose cloud is the whole reachable space)
    optional = {"cloud_z_band_m": None}

    @classmethod
    def resolve(cls, cfg: Mapping[str, Any]) -> dict[str, Any]:
        cfg = dict(cfg)
        opt = {k: cfg.pop(k) for k in list(cfg) if k in cls.optional}
        return {**super().resolve(cfg), **{k: v for k, v in opt.items() if v is not None}}

    def __init__(self, cfg, camera_cfg):
        super().__init__(cfg, camera_cfg)
        if self.cfg["stats"] not in ("front", "image"):
            raise BabblingError(f"attention: stats must be 'front' or 'image', got {self.cfg['stats']!r}")
        td = self.cfg["torso_deg"]
        self.q_torso_fixed = None if td is None else np.radians(np.asarray(td, float).reshape(3))
        self.torso_range = self._torso_range("torso_lo_deg", "torso_hi_deg")
        self.cloud_torso_range = self._torso_range("cloud_torso_lo_deg", "cloud_torso_hi_deg")
        lo, hi = limits("head")
        self.head_lo = lo if self.cfg["head_lo_deg"] is None else np.maximum(lo, np.radians(self.cfg["head_lo_deg"]))
        self.head_hi = hi if self.cfg["head_hi_deg"] is None else np.minimum(hi, np.radians(self.cfg["head_hi_deg"]))
        if self.head_lo.shape != (6,) or self.head_hi.shape != (6,) or np.any(self.head_lo >= self.head_hi):
            raise BabblingError(f"attention: empty head range {np.degrees(self.head_lo)} .. {np.degrees(self.head_hi)} deg")
        n = int(self.cfg["cloud_size"])
        if n < 3:
            raise BabblingError(f"attention: cloud_size must be >= 3, got {n}")
        # The cloud = palm positions of samples [0, n) of the peripersonal data set with seed cloud_seed and the
        # torso at zero: same per-sample streams and the same draw as PeripersonalGenerator.propose.
        lo, hi = limits("arm")
        seed = int(self.cfg["cloud_seed"])
        t_cloud = np.zeros(3) if self.q_torso_fixed is None else self.q_torso_fixed
        if self.cfg["cloud_frame"] not in ("root", "chest"):
            raise BabblingError(f"attention: cloud_frame must be 'root' or 'chest', got {self.cfg['cloud_frame']!r}")
        cloud, chest = [], []
        for i in range(n):
            r = sample_rng(seed, i)
            q_arm = r.uniform(lo, hi)  # the draw of PeripersonalGenerator.propose
            q_t = t_cloud if self.cloud_torso_range is None else r.uniform(*self.cloud_torso_range)
            cloud.append(_palm_samples(self.world, q_t, q_arm))
            T = np.linalg.inv(self.world.robot.link_pose("chest"))  # root -> chest at this point's torso
            chest.append(T[:3, :3] @ cloud[-1] + T[:3, 3])
        cloud = np.stack(cloud)  # (N, 3)
        # Peripersonal space = the reachable points in front of the body (the uniform arm babbling also reaches
        # beside and behind the torso, x > 0, where nothing is looked at).
        keep = cloud[:, 0] <= float(self.cfg["cloud_x_max_m"])
        band = self.cfg.get("cloud_z_band_m")
        if band is not None:
            z_lo, z_hi = (float(v) for v in band)
            if not z_lo < z_hi:
                raise BabblingError(f"attention: cloud_z_band_m must be [z_lo, z_hi] with z_lo < z_hi, got {band}")
            keep &= (cloud[:, 2] >= z_lo) & (cloud[:, 2] <= z_hi)
        self.cloud = cloud[keep]
        self.cloud_chest = np.stack(chest)[keep]  # (N, 3) the same points in the chest frame
        if len(self.cloud) < 3:
            raise BabblingError(f"attention: only {len(self.cloud)} cloud points with x <= cloud_x_max_m"
                                + ("" if band is None else f" in the height band cloud_z_band_m {band}"))

    def _torso_range(self, lo_key: str, hi_key: str) -> tuple[np.ndarray, np.ndarray] | None:
        lo_d, hi_d = self.cfg[lo_key], self.cfg[hi_key]
        if lo_d is None and hi_d is None:
            return None
        if lo_d is None or hi_d is None:
            raise BabblingError(f"attention: set both {lo_key} and {hi_key} (or neither)")
        lo, hi = (np.radians(np.asarray(v, float).reshape(-1)) for v in (lo_d, hi_d))
        tlo, thi = limits("torso")
        ok = lo.shape == hi.shape == (3,) and np.all(lo <= hi) and np.all(lo >= tlo - 1e-9) and np.all(hi <= thi + 1e-9)
        if not ok:
            raise BabblingError(
                f"attention: {lo_key}/{hi_key} must be 3 values each with lo <= hi within the torso limits "
                f"{np.degrees(tlo).tolist()} .. {np.degrees(thi).tolist()} deg, got {lo_d}, {hi_d}"
            )
        return lo, hi

    def propose(self, rng):
        if self.torso_range is not None:
            q_torso = rng.uniform(*self.torso_range)
        else:
            q_torso = self._torso(rng) if self.q_torso_fixed is None else self.q_torso_fixed.copy()
        q_head = rng.uniform(self.head_lo, self.head_hi)  # = _uniform(rng, "head") without a narrower range
        return self.summarise(q_torso, q_head)

    def summarise(self, q_torso: np.ndarray, q_head: np.ndarray) -> dict[str, np.ndarray]:
        """One sample for the posture (``q_torso`` (3,), ``q_head`` (6,) [rad]): the cloud's Gaussian summary per
        camera (raises :class:`Rejected` like a draw would)."""
        self.world.set("torso", q_torso)
        self.world.set("head", q_head)
        cloud = self.cloud
        if self.cfg["cloud_frame"] == "chest":
            T = self.world.robot.link_pose("chest")
            cloud = self.cloud_chest @ T[:3, :3].T + T[:3, 3]
        lam, front, inside = [], [], []
        for side, intr in zip(("left", "right"), self.intr):
            uv, z, vis = project_np(cloud, self.world.camera(side), intr)  # (N, 2), (N,), (N,)
            ok = z >= float(self.cfg["min_depth_m"])  # (N,) points clearly in front of the camera
            front.append(ok.mean())
            inside.append(vis.mean())
            if ok.mean() < float(self.cfg["min_in_front"]):
                raise Rejected("cloud_behind_camera")
            if vis.mean() < float(self.cfg["min_in_image"]):
                raise Rejected("cloud_out_of_view")
            if self.cfg["stats"] == "image":  # the visible part of the peripersonal space
                ok = ok & vis
                if ok.sum() < 3:
                    raise Rejected("cloud_out_of_view")
            mu = uv[ok].mean(0)  # (2,)
            # Sigma = L L^T (Eq. 5.3): numpy's Cholesky gives the lower factor with a positive diagonal.
            L = np.linalg.cholesky(np.cov(uv[ok].T))  # (2, 2)
            lam.append(np.array([mu[0], mu[1], L[0, 0], L[1, 0], L[1, 1]]))
        return {"q_head": q_head, "q_torso": q_torso, "lambda_left": lam[0], "lambda_right": lam[1],
                "in_front": np.array(front), "in_image": np.array(inside)}  # fmt: skip

    @classmethod
    def describe(cls, cfg, camera_cfg):
        d = super().describe(cfg, camera_cfg)
        c = cls.resolve(cfg)
        d["cloud"] = (
            f"palm positions of samples [0, {c['cloud_size']}) of dataset=peripersonal seed={c['cloud_seed']} "
            f"with x <= {c['cloud_x_max_m']} m"
            + ("" if c["cloud_torso_lo_deg"] is None else
               f", torso of each point uniform in {c['cloud_torso_lo_deg']} .. {c['cloud_torso_hi_deg']} deg")
        )
        return d
