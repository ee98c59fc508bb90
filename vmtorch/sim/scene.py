"""The scene around the simulated iCub: a table in front of the robot, coloured objects, perturbations.

Objects are iCub-sized (the thesis halves human dimensions, e.g. the safety margin 0.142 m -> 0.071 m): the
target wine glass and the obstacle champagne glass are upright cylinders (about 4 cm x 10 cm and 3 cm x 12 cm),
the babbling ball a 4 cm sphere. Their colours are saturated and far apart in hue so that HSV segmentation
separates them (``configs/scene/*.yaml`` states each colour; the robot itself is desaturated by
``vmtorch.sim.urdf``, the table is a low-saturation grey-brown).

Placement is validated, never corrected: an object overlapping the robot, sunk into the table, or (if it has
mass) not standing over the table top raises ``ValueError``. Positions are object centres in the root (= world)
frame; a 2D position ``(x, y)`` places the object standing on the table top.

A perturbation (``add_perturbation``) moves an object once the palm (origin of ``r_palm``) comes within a
distance of the object's centre; it is checked on every physics step of ``Scene.step`` and by
``check_perturbations`` (call it after kinematic moves with ``reset_joints``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import pybullet as p

from vmtorch.utils.config import to_container

__all__ = ["Scene", "SceneObject", "Perturbation", "external_view"]

SHAPES = ("cylinder", "sphere", "box")


def _vec(name: str, v: Any, n: int | Sequence[int]) -> np.ndarray:
    ns = (n,) if isinstance(n, int) else tuple(n)
    a = np.asarray(to_container(v), dtype=np.float64)
    if a.ndim != 1 or a.shape[0] not in ns:
        raise ValueError(f"{name} must be a vector of length {' or '.join(map(str, ns))}, got {a.tolist()}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


@dataclass
class SceneObject:
    """One rigid object. ``size``: cylinder (radius, height), sphere (radius,), box (sx, sy, sz) in metres."""

    name: str
    shape: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    mass_kg: float
    body_id: int
    role: str = ""

    @property
    def half_height(self) -> float:
        if self.shape == "cylinder":
            return self.size[1] / 2
        return self.size[0] if self.shape == "sphere" else self.size[2] / 2

    @property
    def footprint_radius(self) -> float:
        """Radius of the horizontal circle enclosing the object (boxes: half diagonal)."""
        if self.shape == "box":
            return float(np.hypot(self.size[0], self.size[1]) / 2)
        return float(self.size[0])


@dataclass
class Perturbation:
    obj: str
    trigger_distance_m: float
    new_position: np.ndarray  # the position it jumped to once fired (an alternative's, if one was used)
    fired: bool = False
    fired_at_step: int | None = None
    alternatives: list = field(default_factory=list)  # fall-back positions (validated like new_position)
    clearance_m: float | str | None = None  # a position nearer than this to any robot link at firing time is
    # skipped; "pre_jump": nearer than the object was just before the jump (the jump must not bring it closer)
    alternative_used: int = 0  # 0: new_position itself, k: alternatives[k - 1]
    clear: bool = True  # False: no candidate kept clearance_m, the first valid one was used
    trigger: str = "distance"  # "distance": 3D palm - object centre; "horizontal": palm - object axis in (x, y)


class Scene:
    """A table and objects in the pybullet client of an :class:`vmtorch.sim.robot.ICub`.

    Args:
        robot: the robot (its client hosts the scene).
        table: ``{center_xy: [x, y], size: [depth_x, width_y], top_z: z, thickness, rgba, friction}``.
        objects: ``{name: {shape, size, position, rgba, mass_kg, friction, role}}`` added at construction.
        perturbations: list of ``{obj, trigger_distance_m, new_position}``.
        floor_z: height [m] of an invisible static floor plane (default -0.6: the standing iCub's soles are about
            0.6 m below the root frame; the legs themselves are removed from the model), so that an object knocked
            off the table lands instead of falling forever (it used to report lifts of -58 m); None: no floor.
            It has no visual shape: camera images are unchanged.
    """

    def __init__(
        self,
        robot,
        table: Mapping[str, Any] | None = None,
        objects: Mapping[str, Mapping[str, Any]] | None = None,
        perturbations: Sequence[Mapping[str, Any]] | None = None,
        floor_z: float | None = -0.6,
    ) -> None:
        self.robot = robot
        self.client = robot.client
        t = dict(center_xy=(-0.35, 0.0), size=(0.44, 0.8), top_z=-0.05, thickness=0.03,
                 rgba=(0.55, 0.5, 0.45, 1.0), friction=0.8)  # fmt: skip
        table = to_container(table) or {}
        unknown = set(table) - set(t)
        if unknown:
            raise ValueError(f"unknown table keys {sorted(unknown)}; expected a subset of {sorted(t)}")
        t.update(table)
        self.table_center_xy = _vec("table.center_xy", t["center_xy"], 2)
        self.table_size = _vec("table.size", t["size"], 2)
        self.table_top_z = float(t["top_z"])
        if np.any(self.table_size <= 0) or t["thickness"] <= 0:
            raise ValueError(f"table size and thickness must be positive, got {t['size']}, {t['thickness']}")
        fz = None if floor_z is None else float(floor_z)
        if fz is not None and (not np.isfinite(fz) or fz >= self.table_top_z - float(t["thickness"])):
            raise ValueError(f"floor_z = {floor_z} must be finite and below the table ({self.table_top_z} m top)")
        half = np.r_[self.table_size / 2, t["thickness"] / 2]
        center = np.r_[self.table_center_xy, self.table_top_z - t["thickness"] / 2]
        c = self.client
        self.table_id = p.createMultiBody(
            0.0, p.createCollisionShape(p.GEOM_BOX, halfExtents=half.tolist(), physicsClientId=c),
            p.createVisualShape(p.GEOM_BOX, halfExtents=half.tolist(), rgbaColor=list(t["rgba"]), physicsClientId=c),
            basePosition=center.tolist(), physicsClientId=c,
        )  # fmt: skip
        p.changeDynamics(self.table_id, -1, lateralFriction=float(t["friction"]), physicsClientId=c)
        clear = self._robot_contacts(self.table_id)
        if clear:
            p.removeBody(self.table_id, physicsClientId=c)
            raise ValueError(f"the table overlaps the robot (link {clear[0]}); move it away from the robot")
        self.table_rgba = tuple(float(v) for v in t["rgba"])
        self.floor_z, self.floor_id = fz, None
        if fz is not None:
            self.floor_id = p.createMultiBody(
                0.0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), -1, basePosition=[0.0, 0.0, fz],
                physicsClientId=c)  # fmt: skip
            # a body without a visual shape is drawn from its collision shape: make that drawing fully transparent
            p.changeVisualShape(self.floor_id, -1, rgbaColor=[1, 1, 1, 0], physicsClientId=c)
        self.objects: dict[str, SceneObject] = {}
        self.perturbations: list[Perturbation] = []
        self.n_steps = 0
        self.palm_side = "right"  # the palm whose distance fires the perturbations (a second arm: "left")
        for name, spec in (to_container(objects) or {}).items():
            self.add_object(name, **spec)
        for spec in to_container(perturbations) or []:
            self.add_perturbation(**spec)

    # ---------------------------------------------------------------------------------------------- geometry
    @property
    def table_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` of the table top in x, y (each (2,))."""
        return self.table_center_xy - self.table_size / 2, self.table_center_xy + self.table_size / 2

    def _penetrating(self, body_a: int, body_b: int, tol: float = 5e-4) -> list[int]:
        """Links of ``body_a`` that penetrate ``body_b`` by more than ``tol`` metres (pybullet closest points)."""
        pts = p.getClosestPoints(body_a, body_b, 0.0, physicsClientId=self.client)
        return sorted({pt[3] for pt in pts if pt[8] < -tol})

    def _robot_contacts(self, body: int) -> list[str]:
        names = {i: n for n, i in self.robot._link_index.items()}
        return [names.get(i, str(i)) for i in self._penetrating(self.robot.id, body)]

    def set_table_height(self, top_z: float) -> None:
        """Move the table (kinematically) so that its top is at ``top_z`` [m] (e.g. a table height varied per trial).
        Objects are not moved: place them again (``move_object`` with ``(x, y)``). Raises ``ValueError`` (and
        leaves the table where it was) when the table would overlap the robot."""
        top_z = float(top_z)
        if not np.isfinite(top_z):
            raise ValueError(f"top_z must be finite, got {top_z}")
        if self.floor_z is not None and top_z <= self.floor_z + 0.05:
            raise ValueError(f"a table top at z = {top_z:.3f} would sink to the floor (floor_z = {self.floor_z})")
        pos, orn = p.getBasePositionAndOrientation(self.table_id, physicsClientId=self.client)
        new = [pos[0], pos[1], pos[2] + top_z - self.table_top_z]
        p.resetBasePositionAndOrientation(self.table_id, new, orn, physicsClientId=self.client)
        hit = self._robot_contacts(self.table_id)
        if hit:
            p.resetBasePositionAndOrientation(self.table_id, pos, orn, physicsClientId=self.client)
            raise ValueError(f"a table top at z = {top_z:.3f} overlaps the robot (links {hit})")
        self.table_top_z = top_z

    def robot_contacts(self, what: str, distance: float = 0.0) -> dict[str, float]:
        """Robot links within ``distance`` [m] of the object ``what`` (a scene object name or ``"table"``):
        ``{link name: smallest signed distance [m]}`` (negative: penetration; pybullet closest points, so it
        works after kinematic resets too). Empty when nothing is that close."""
        body = self.table_id if what == "table" else self._get(what).body_id
        names = {i: n for n, i in self.robot._link_index.items()}
        out: dict[str, float] = {}
        for pt in p.getClosestPoints(self.robot.id, body, float(distance), physicsClientId=self.client):
            n = names.get(pt[3], str(pt[3]))
            out[n] = min(out.get(n, np.inf), float(pt[8]))
        return out

    def _resolve_position(self, obj: SceneObject, position: Any) -> np.ndarray:
        pos = _vec(f"position of {obj.name}", position, (2, 3))
        if pos.shape[0] == 2:
            pos = np.r_[pos, self.table_top_z + obj.half_height]
        return pos

    def _on_table(self, obj: SceneObject, pos: np.ndarray) -> bool:
        lo, hi = self.table_bounds
        r = obj.footprint_radius
        return bool(np.all(pos[:2] - r >= lo) and np.all(pos[:2] + r <= hi))

    def _validate(self, obj: SceneObject, pos: np.ndarray) -> None:
        where = np.round(pos, 4).tolist()
        lo, hi = self.table_bounds
        if obj.mass_kg > 0 and not self._on_table(obj, pos):
            raise ValueError(
                f"object {obj.name!r} at {where} is outside the table (x in [{lo[0]:.3f}, {hi[0]:.3f}], y in "
                f"[{lo[1]:.3f}, {hi[1]:.3f}], footprint radius {obj.footprint_radius:.3f} m): it would fall "
                "(use mass_kg: 0 for a free-floating object)"
            )
        over_table = bool(np.all(pos[:2] >= lo) and np.all(pos[:2] <= hi))
        if self._penetrating(self.table_id, obj.body_id) or (over_table and pos[2] < self.table_top_z):
            raise ValueError(
                f"object {obj.name!r} at {where} intersects or is under the table (bottom z = "
                f"{pos[2] - obj.half_height:.4f}, table top z = {self.table_top_z:.4f}); give (x, y) to stand it "
                "on the table"
            )
        hit = self._robot_contacts(obj.body_id)
        if hit:
            raise ValueError(f"object {obj.name!r} at {where} is inside the robot (links {hit})")

    # ---------------------------------------------------------------------------------------------- objects
    def add_object(
        self,
        name: str,
        shape: str,
        size: Sequence[float],
        position: Sequence[float],
        rgba: Sequence[float],
        mass_kg: float = 0.05,
        friction: float = 1.0,
        role: str = "",
    ) -> SceneObject:
        """Add a rigid object; ``position`` is its centre (3,) or ``(x, y)`` to stand it on the table.

        Shapes and sizes (metres): ``cylinder`` (radius, height) upright, ``sphere`` (radius,), ``box``
        (sx, sy, sz). ``mass_kg = 0`` makes it static (free-floating, e.g. a babbling ball held in space).
        Raises ``ValueError`` for a duplicate name, a bad shape/size/colour, or an invalid placement.
        """
        if name in self.objects:
            raise ValueError(f"object {name!r} already exists")
        if shape not in SHAPES:
            raise ValueError(f"unknown shape {shape!r}; expected one of {SHAPES}")
        n = {"cylinder": 2, "sphere": 1, "box": 3}[shape]
        size_a = _vec(f"size of {name}", size, n)
        if np.any(size_a <= 0):
            raise ValueError(f"size of {name} must be positive, got {size_a.tolist()}")
        rgba_a = _vec(f"rgba of {name}", rgba, (3, 4))
        rgba_a = np.r_[rgba_a, 1.0] if rgba_a.shape[0] == 3 else rgba_a
        if np.any(rgba_a < 0) or np.any(rgba_a > 1):
            raise ValueError(f"rgba of {name} must be in [0, 1], got {rgba_a.tolist()}")
        if not np.isfinite(mass_kg) or mass_kg < 0:
            raise ValueError(f"mass_kg of {name} must be >= 0, got {mass_kg}")
        c = self.client
        if shape == "cylinder":
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=size_a[0], height=size_a[1], physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=size_a[0], length=size_a[1], rgbaColor=rgba_a.tolist(),
                                      physicsClientId=c)  # fmt: skip
        elif shape == "sphere":
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=size_a[0], physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=size_a[0], rgbaColor=rgba_a.tolist(), physicsClientId=c)
        else:
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=(size_a / 2).tolist(), physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=(size_a / 2).tolist(), rgbaColor=rgba_a.tolist(),
                                      physicsClientId=c)  # fmt: skip
        obj = SceneObject(name, shape, tuple(size_a.tolist()), tuple(rgba_a.tolist()), float(mass_kg), -1, role)
        pos = self._resolve_position(obj, position)
        obj.body_id = p.createMultiBody(float(mass_kg), col, vis, basePosition=pos.tolist(), physicsClientId=c)
        p.changeDynamics(obj.body_id, -1, lateralFriction=float(friction), spinningFriction=0.002,
                         rollingFriction=0.0001, physicsClientId=c)  # fmt: skip
        try:
            self._validate(obj, pos)
        except ValueError:
            p.removeBody(obj.body_id, physicsClientId=c)
            raise
        self.objects[name] = obj
        return obj

    def _get(self, name: str) -> SceneObject:
        if name not in self.objects:
            raise ValueError(f"unknown object {name!r}; the scene has {sorted(self.objects)}")
        return self.objects[name]

    def move_object(self, name: str, position: Sequence[float]) -> np.ndarray:
        """Teleport an object (upright, at rest) to ``position`` (3,) or ``(x, y)`` on the table; validated like
        ``add_object`` (an invalid target leaves the object where it was). Returns the new centre (3,)."""
        obj = self._get(name)
        pos = self._resolve_position(obj, position)
        old_pos, old_orn = p.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client)
        p.resetBasePositionAndOrientation(obj.body_id, pos.tolist(), [0, 0, 0, 1], physicsClientId=self.client)
        try:
            self._validate(obj, pos)
        except ValueError:
            p.resetBasePositionAndOrientation(obj.body_id, old_pos, old_orn, physicsClientId=self.client)
            raise
        p.resetBaseVelocity(obj.body_id, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        return pos

    def remove_object(self, name: str) -> None:
        obj = self._get(name)
        p.removeBody(obj.body_id, physicsClientId=self.client)
        del self.objects[name]
        self.perturbations = [q for q in self.perturbations if q.obj != name]

    def object_position(self, name: str) -> np.ndarray:
        """Centre of an object (3,) in the root frame."""
        return np.array(p.getBasePositionAndOrientation(self._get(name).body_id, physicsClientId=self.client)[0])

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Centre (3,) and orientation quaternion xyzw (4,) of an object."""
        pos, quat = p.getBasePositionAndOrientation(self._get(name).body_id, physicsClientId=self.client)
        return np.array(pos), np.array(quat)

    def object_color(self, name: str) -> tuple[float, float, float, float]:
        return self._get(name).rgba

    # ---------------------------------------------------------------------------------------------- dynamics
    def add_perturbation(self, obj: str, trigger_distance_m: float, new_position: Sequence[float],
                         alternatives: Sequence[Sequence[float]] = (), clearance_m: float | None = None,
                         trigger: str = "distance") -> Perturbation:
        """Move ``obj`` to ``new_position`` ((3,) or (x, y) on the table) once the palm comes within
        ``trigger_distance_m`` of its centre. Fires once; checked on every ``step`` (and ``check_perturbations``).
        The new position is validated now against the table (and against the robot when it fires).

        ``clearance_m``: at firing time a position closer than this to any robot link (the approaching fingers) is
        skipped for the next of ``alternatives`` (same validation); without one that keeps the clearance, the first
        valid candidate is used and ``Perturbation.clear`` is False. A position inside the robot is always skipped
        when alternatives are given (without them it raises, as before).

        ``trigger``: ``"distance"`` (default) the 3D distance palm - object centre, ``"horizontal"`` the distance
        palm - object axis in the table plane (a hand passing over a tall object reaches it too)."""
        o = self._get(obj)
        if trigger not in ("distance", "horizontal"):
            raise ValueError(f"trigger must be 'distance' or 'horizontal', got {trigger!r}")
        if not np.isfinite(trigger_distance_m) or trigger_distance_m <= 0:
            raise ValueError(f"trigger_distance_m must be positive, got {trigger_distance_m}")
        if clearance_m is not None and clearance_m != "pre_jump" and not (
                isinstance(clearance_m, (int, float)) and np.isfinite(clearance_m) and clearance_m > 0):
            raise ValueError(f"clearance_m must be a positive distance or 'pre_jump', got {clearance_m!r}")
        cands = []
        for k, position in enumerate([new_position, *alternatives]):
            pos = self._resolve_position(o, position)
            if o.mass_kg > 0 and not self._on_table(o, pos):
                what = "perturbation target" if k == 0 else f"perturbation alternative {k}"
                raise ValueError(f"{what} {np.round(pos, 4).tolist()} of {obj!r} is outside the table")
            cands.append(pos)
        pert = Perturbation(obj, float(trigger_distance_m), cands[0], alternatives=cands[1:],
                            clearance_m=clearance_m if clearance_m in (None, "pre_jump") else float(clearance_m),
                            trigger=trigger)
        self.perturbations.append(pert)
        return pert

    def robot_distance(self, name: str, max_m: float = 1.0) -> float:
        """Smallest surface distance [m] between the object ``name`` and any robot link (``max_m`` if farther)."""
        pts = p.getClosestPoints(self.robot.id, self._get(name).body_id, max_m, physicsClientId=self.client)
        return float(min((pt[8] for pt in pts), default=max_m))

    def _fire(self, q: Perturbation) -> None:
        """Jump ``q.obj`` to the first candidate (new position, then the alternatives) that is valid and keeps
        ``q.clearance_m`` from the robot (see :meth:`add_perturbation`)."""
        if not q.alternatives and q.clearance_m is None:
            self.move_object(q.obj, q.new_position)
            return
        first_valid, body = None, self._get(q.obj).body_id
        need = self.robot_distance(q.obj) if q.clearance_m == "pre_jump" else q.clearance_m
        for k, pos in enumerate([q.new_position, *q.alternatives]):
            try:
                self.move_object(q.obj, pos)
            except ValueError:
                continue
            first_valid = (k, pos) if first_valid is None else first_valid
            if need is None or not p.getClosestPoints(self.robot.id, body, need - 1e-9, physicsClientId=self.client):
                q.new_position, q.alternative_used, q.clear = np.asarray(pos, float), k, True
                return
        if first_valid is None:
            raise ValueError(f"no perturbation position of {q.obj!r} is valid at firing time (all inside the robot)")
        k, pos = first_valid
        self.move_object(q.obj, pos)
        q.new_position, q.alternative_used, q.clear = np.asarray(pos, float), k, False

    def check_perturbations(self) -> list[str]:
        """Fire every pending perturbation whose trigger distance the palm has reached; returns their objects."""
        fired = []
        pending = [q for q in self.perturbations if not q.fired]
        if not pending:
            return fired
        palm, _ = self.robot.palm_pose() if self.palm_side == "right" else self.robot.palm_pose(side=self.palm_side)
        for q in pending:
            d = palm - self.object_position(q.obj)
            if np.linalg.norm(d[:2] if q.trigger == "horizontal" else d) <= q.trigger_distance_m:
                self._fire(q)
                q.fired, q.fired_at_step = True, self.n_steps
                fired.append(q.obj)
        return fired

    def step(self, n: int = 1) -> list[str]:
        """Advance the physics ``n`` steps, checking perturbations after each; returns the objects moved."""
        fired = []
        for _ in range(int(n)):
            self.robot.step(1)
            self.n_steps += 1
            fired += self.check_perturbations()
        return fired


def external_view(
    client: int,
    width: int = 640,
    height: int = 480,
    target=(-0.2, 0.05, 0.05),
    distance: float = 1.0,
    yaw_deg: float = -130.0,
    pitch_deg: float = -25.0,
    fov_deg: float = 45.0,
    renderer: int = p.ER_TINY_RENDERER,
) -> np.ndarray:
    """An RGB picture (H, W, 3) uint8 of the world from an external camera (pybullet yaw/pitch/distance)."""
    V = p.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw_deg, pitch_deg, 0.0, 2, physicsClientId=client)
    P = p.computeProjectionMatrixFOV(fov_deg, width / height, 0.02, 10.0, physicsClientId=client)
    _, _, rgba, _, _ = p.getCameraImage(width, height, V, P, renderer=renderer, flags=p.ER_NO_SEGMENTATION_MASK,
                                        physicsClientId=client)  # fmt: skip
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
