"""Frames of real reach trials for the attention experiments (thesis 5.4, Tables 5.1-5.4).

The closed-loop CDS controller (:class:`vmtorch.control.CDSController`, imported, not modified) reaches for the red
glass of the reach scene; an obstacle (green) stands in the reachable space beside the glass, and distractors of the
same colours stand on the table *outside the reachable space* (the controller's own arm IK cannot reach them with any
approach yaw; checked for every trial). Every control cycle records, at the moment the controller perceives:

* both 320x240 eye images (the ones the controller segments) and the ground truth of every object in each image
  (bounding box and visible area from pybullet's segmentation mask);
* the "proj" joints (torso 3 + head 6) of that cycle, as measured (the reach suite's arm IK leans the torso; version 1
  of the cache had the configured torso here, up to 13 deg off);
* the palm path the controller would follow from the current state: the CDS rollout (``FrozenCDS.rollout``, batched
  forward simulation) from the cycle's ``(xi_e, xi_a, xi_h)``, mapped to root-frame palm positions with the cycle's
  target estimate and approach yaw (``palm = grasp(c) + Rz(yaw) xi_a``).

Recorded once and cached as ``data/attention/reach_frames.npz`` (not committed); :func:`load_frames` reads it.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from omegaconf import OmegaConf
from vmtorch.utils.config import to_container
from vmtorch.utils.paths import CONFIGS

__all__ = ["record_reach_frames", "record_random_frames", "load_frames", "setup_world", "start_trial", "World",
           "texture_png", "FRAMES_VERSION"]

FRAMES_VERSION = 2  # 2: measured torso joints in q_proj (1 had the configured torso), yaw, target_est
SIDES = ("left", "right")



class _RecordingRobot:
    """Proxy of an ``ICub`` whose ``render`` records the full scene (image + segmentation mask, kept in ``last``) and
    hands the controller an image rendered with the distractors moved out of sight.

    The controller's own vision (full-image colour segmentation, biggest blob) would lock onto a same-colour
    distractor; attended processing is what avoids that, but wiring it into the controller is not this module's
    business, so the controller keeps seeing the scene without the distractors while the recorded frames have them.
    """

    def __init__(self, robot, scene):
        self._robot, self._scene = robot, scene
        self.last: dict[str, Any] = {}
        self.hidden: tuple[str, ...] = ()

    def __getattr__(self, name):
        return getattr(self._robot, name)

    def render(self, side: str, **kw):
        import pybullet as p

        res = self._robot.render(side, with_seg=True)
        self.last[side] = res
        if not self.hidden:
            return res.rgb
        c = self._robot.client
        poses = {n: self._scene.object_pose(n) for n in self.hidden}
        for i, n in enumerate(self.hidden):  # far below the floor, out of every view
            p.resetBasePositionAndOrientation(self._scene.objects[n].body_id, [0.0, 0.0, -50.0 - i], [0, 0, 0, 1],
                                              physicsClientId=c)  # fmt: skip
        try:
            return self._robot.render(side)
        finally:
            for n, (pos, quat) in poses.items():
                p.resetBasePositionAndOrientation(self._scene.objects[n].body_id, pos.tolist(), quat.tolist(),
                                                  physicsClientId=c)  # fmt: skip


def _make_controller_class():
    from vmtorch.control import CDSController

    class RecordingController(CDSController):
        """Records the images, joints and ground truth at every ``perceive`` (one per control cycle)."""

        objects: tuple[str, ...] = ()
        frames: list

        def perceive(self):
            out = super().perceive()
            rec = self.robot  # _RecordingRobot
            gt = {}
            for side in SIDES:
                seg = rec.last[side].seg & ((1 << 24) - 1)  # body id (link index bits stripped)
                boxes = np.full((len(self.objects), 5), -1.0)  # u0, v0, u1, v1, area
                for i, name in enumerate(self.objects):
                    vs, us = np.nonzero(seg == self.scene.objects[name].body_id)
                    if len(us):
                        boxes[i] = us.min(), vs.min(), us.max(), vs.max(), len(us)
                gt[side] = boxes
            self.frames.append({
                "rgb": np.stack([rec.last[s].rgb for s in SIDES]),
                "boxes": np.stack([gt[s] for s in SIDES]),
                "q_proj": np.r_[rec.joints("torso"), rec.joints("head")],  # measured: the arm IK may lean the torso
                "positions": np.stack([self.scene.object_position(n) for n in self.objects]),
            })  # fmt: skip
            return out

        def choose_yaw(self, c, *args, **kw):
            self.yaw = super().choose_yaw(c, *args, **kw)
            return self.yaw

    return RecordingController


def texture_png(rgba, path: str | Path, seed: int = 0, cells: int = 24, v_range=(60, 255), size: int = 192) -> Path:
    """A random block texture of the object's hue and saturation, varying in value (brightness): it keeps the colour
    segmentation and the hue-saturation histograms of the plain colour and gives a keypoint detector corners to
    find (plainly shaded primitives have almost none). Written to ``path`` (PNG)."""
    import cv2

    rng = np.random.default_rng(int(seed))
    rgb = np.clip(np.asarray(rgba, float)[:3] * 255, 0, 255).astype(np.uint8)[None, None]
    h, s_, _ = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[0, 0]
    v = rng.random((int(cells), int(cells)))
    v = cv2.resize(v, (int(size), int(size)), interpolation=cv2.INTER_NEAREST)
    hsv = np.empty((int(size), int(size), 3), np.uint8)
    hsv[..., 0], hsv[..., 1] = h, s_
    hsv[..., 2] = (v_range[0] + (v_range[1] - v_range[0]) * v).astype(np.uint8)
    path = Path(path)
    cv2.imwrite(str(path), cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR))
    return path


def _place(scene, name, spec, pos, robot_reach, texture: Mapping[str, Any] | None = None, tmp: str = "") -> None:
    scene.add_object(name, spec["shape"], spec["size"], pos, spec["rgba"], mass_kg=float(spec.get("mass_kg", 0.05)),
                     role=spec.get("role", ""))  # fmt: skip
    if texture:
        import pybullet as p

        png = texture_png(spec["rgba"], Path(tmp) / f"{name}.png", **dict(texture))
        c = scene.client
        tex = p.loadTexture(str(png), physicsClientId=c)
        p.changeVisualShape(scene.objects[name].body_id, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1],
                            physicsClientId=c)  # fmt: skip
    if robot_reach is not None and robot_reach(scene.object_position(name)):
        raise ValueError(f"distractor {name} at {np.round(scene.object_position(name), 3).tolist()} m is reachable "
                         "by the arm; distractors must stand outside the reachable space")  # fmt: skip


@dataclass
class World:
    """A robot, the scene with the obstacle and distractors, and a controller (see :func:`setup_world`)."""

    robot: Any
    scene: Any
    ctl: Any
    suite: dict
    rec: dict
    names: tuple
    roles: tuple
    tmp: str

    def close(self) -> None:
        self.robot.close()


def setup_world(rec: Mapping[str, Any], cds_ckpt: str, controller_cls=None, hide_distractors: bool = True,
                **controller_kw) -> World:  # fmt: skip
    """Robot, scene (target of ``rec["scene"]``, textured objects, distractors checked unreachable) and a controller
    of class ``controller_cls`` (default: the recording controller) with the reach suite's settings.
    ``hide_distractors``: the controller's images are rendered without the distractors (see :class:`_RecordingRobot`)."""
    import cv2
    import pybullet as p
    from hydra.utils import instantiate

    from vmtorch.models.cds import load_cds
    from vmtorch.sim.robot import robot_from_config

    rec = to_container(rec)
    suite = to_container(OmegaConf.load(CONFIGS / "suite" / f"{rec['suite']}.yaml"))
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    robot = robot_from_config(rec.get("robot") or suite.get("robot") or "icub")  # the recording's, else its suite's
    ctl_cfg = {**dict(suite["controller"]), **dict(rec.get("controller") or {})}
    robot.reset_joints("torso", np.radians(ctl_cfg.get("q_torso_deg", [15.0, 0.0, 0.0])))
    scene = instantiate(OmegaConf.load(CONFIGS / "scene" / f"{rec['scene']}.yaml"), robot=robot)
    vision = to_container(OmegaConf.load(CONFIGS / "vision" / f"{rec['vision']}.yaml"))
    rrobot = _RecordingRobot(robot, scene)
    cls = controller_cls or _make_controller_class()
    ctl = cls(rrobot, scene, load_cds(cds_ckpt), vision, config=ctl_cfg, **controller_kw)
    target = ctl.cfg.target
    reachable = lambda c: ctl.choose_yaw(np.asarray(c, float)) is not None  # noqa: E731
    distractors = dict(rec["distractors"])
    texture = rec.get("texture")
    tmp = tempfile.mkdtemp(prefix="vmtorch_tex_")
    if texture:  # the target of the scene file: textured in place
        png = texture_png(scene.objects[target].rgba, Path(tmp) / "target.png", **dict(texture))
        tex = p.loadTexture(str(png), physicsClientId=scene.client)
        p.changeVisualShape(scene.objects[target].body_id, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1],
                            physicsClientId=scene.client)  # fmt: skip
    for name, spec in distractors.items():
        _place(scene, name, spec, spec["position"], reachable, texture, tmp)
    rrobot.hidden = tuple(distractors) if hide_distractors else ()
    names = (target, "obstacle", *distractors)
    roles = ("target", "obstacle", *[str(sp["role"]) for sp in distractors.values()])
    return World(robot, scene, ctl, suite, rec, names, roles, tmp)


def start_trial(w: World, i: int, seed: int) -> dict:
    """Set up trial ``i`` exactly like the reach suite (``vmtorch.experiments.reach_eval.set_up_trial``: its scenario
    sampler with seed ``seed + i``, the glass on the table or on its support column, the start posture and gaze),
    then stand the obstacle on the table beside the glass; returns the scenario."""
    from vmtorch.experiments.reach_eval import _sample_scenario, set_up_trial

    scene, ctl, rec = w.scene, w.ctl, w.rec
    rng = np.random.default_rng(int(seed) + int(i))
    sc = _sample_scenario(rng, w.suite, perturb=False)
    if "obstacle" in scene.objects:
        scene.remove_object("obstacle")
    c, _ = set_up_trial(ctl, w.robot, scene, sc, w.suite, perturb=False)
    obstacle = dict(rec["obstacle"])
    _place(scene, "obstacle", obstacle["spec"], np.asarray(c[:2]) + np.asarray(obstacle["offset_m"], float), None,
           rec.get("texture"), w.tmp)
    return sc


def record_reach_frames(rec: Mapping[str, Any], cds_ckpt: str, seed: int = 0, progress: bool = True) -> dict:
    """Run ``rec["n_trials"]`` reach trials and return the recorded frames (see the module docstring).

    ``rec`` (``configs/suite/attention.yaml`` ``record:``): n_trials, suite (reach suite for the scenario sampler and
    controller settings; ``controller`` overrides them), scene, vision, texture {seed, cells,
    v_range} (or null: plain colours), every (keep every n-th cycle), obstacle {spec, offset_m}, distractors {name: spec with position},
    plan {dt, n_steps, n_points}.
    Returns a dict of arrays: rgb (N, 2, H, W, 3) uint8, boxes (N, 2, K, 5), q_proj (N, 9) (measured torso +
    head joints), path (N, P, 3), positions (N, K, 3), trial (N,), cycle (N,), xi_a (N, 3), palm (N, 3), yaw (N,)
    (the trial's approach yaw of the plan), target_est (N, 3) (the controller's target estimate of the plan),
    objects (K,) names, roles (K,), outcomes (n_trials,).
    """
    from tqdm.auto import tqdm

    from vmtorch.data.demos import grasp_frame, _rz

    rec = to_container(rec)
    plan = dict(rec["plan"])
    keys = ("rgb", "boxes", "q_proj", "positions", "path", "trial", "cycle", "xi_a", "palm", "yaw", "target_est")
    out: dict[str, list] = {k: [] for k in keys}
    outcomes = []
    names = roles = ()
    for i in tqdm(range(int(rec["n_trials"])), desc="reach trials", disable=not progress):
        # a fresh world per trial: a trial can leave state behind (a lifted or dropped glass)
        w = setup_world(rec, cds_ckpt)
        robot, ctl, names, roles = w.robot, w.ctl, w.names, w.roles
        model = ctl.model
        ctl.objects = names
        try:
            start_trial(w, i, seed)
            ctl.frames = []
            r = ctl.run_trial()
            outcomes.append(r.outcome)
            n = len(r.log.get("t", []))
            if n == 0:
                continue
            if len(ctl.frames) != n:
                raise RuntimeError(f"trial {i}: {len(ctl.frames)} perceived frames for {n} control cycles "
                                   "(the recording expects vision in every cycle: vision_every = 1)")  # fmt: skip
            # the mentally simulated palm path from every cycle's state: one batched CDS rollout
            dt_m = model.dtype
            L = r.log
            roll = ctl.fz.rollout(torch.as_tensor(L["xi_e"], dtype=dt_m), torch.as_tensor(L["xi_a"], dtype=dt_m),
                                  torch.as_tensor(L["xi_h"], dtype=dt_m), float(plan["dt"]), int(plan["n_steps"]))
            idx = np.linspace(0, int(plan["n_steps"]), int(plan["n_points"])).round().astype(int)
            xa = roll.xi_a[:, idx].numpy()  # (n, P, 3)
            Rz = _rz(ctl.yaw)
            for k in range(0, n, max(1, int(rec.get("every", 1)))):
                gk, _ = grasp_frame(L["target_est"][k], ctl.yaw)
                path = gk + xa[k] @ Rz.T  # (P, 3): palm = grasp(c) + Rz xi_a
                f = ctl.frames[k]
                for key in ("rgb", "boxes", "q_proj", "positions"):
                    out[key].append(f[key])
                out["path"].append(path)
                out["trial"].append(i)
                out["cycle"].append(k)
                out["xi_a"].append(L["xi_a"][k])
                out["palm"].append(L["palm"][k])
                out["yaw"].append(float(ctl.yaw))
                out["target_est"].append(np.asarray(L["target_est"][k], float))
        finally:
            robot.close()
    res = {k: np.stack(v) if v else np.zeros(0) for k, v in out.items()}
    res.update(objects=np.array(names), roles=np.array(roles), outcomes=np.array(outcomes),
               version=np.array(FRAMES_VERSION))  # fmt: skip
    return res


def record_random_frames(rec: Mapping[str, Any], rnd: Mapping[str, Any], cds_ckpt: str, q_lo: Any, q_hi: Any,
                         reachable, min_area_px: float = 30.0, progress: bool = True) -> dict:  # fmt: skip
    """Frames of the thesis' peripersonal detection experiment (5.4, Fig. 5.6(a-b)): "the robot adopts a random
    configuration, and the object adopts a random position within the reachable space". No reach, no motor plan.

    The scene of :func:`setup_world` (textured glass, the distractors outside the reachable space); per draw ``k``
    (generator seeded ``rnd["seed"] + k``): the glass and the obstacle at independent positions drawn uniformly on the
    table region ``rnd["xy_lo"]``..``rnd["xy_hi"]`` and kept when ``reachable(centre)`` (e.g. the tracker's arm IK
    test :class:`vmtorch.vision.attention_tracker.ReachCheck`) and at least ``min_separation_m`` from each other and
    from the distractors; the torso + head joints (9, ``q_proj``) uniform in ``[q_lo, q_hi]`` (the attention network's
    training range: its "random configuration"); the arm at its rest posture. A draw is kept when the glass or the
    obstacle shows at least ``min_area_px`` pixels in one image (only visible instances are scored), until
    ``rnd["n_frames"]`` frames (at most ``max_draws_per_frame`` draws each on average).

    Returns the keys of :func:`record_reach_frames` that apply (rgb, boxes, q_proj, positions, trial = the draw,
    objects, roles) plus ``n_draws`` and ``version``. Raises ``ValueError`` if a distractor is ``reachable``."""
    from tqdm.auto import tqdm

    rec, rnd = to_container(rec), to_container(rnd)
    w = setup_world(rec, cds_ckpt)
    robot, scene = w.robot, w.scene
    target = w.ctl.cfg.target
    q_lo, q_hi = np.asarray(q_lo, float), np.asarray(q_hi, float)
    if q_lo.shape != (9,) or q_hi.shape != (9,) or (q_hi < q_lo).any():
        raise ValueError(f"q_lo / q_hi must be 9 torso + head joint bounds with q_lo <= q_hi, got {q_lo}, {q_hi}")
    lo, hi = np.asarray(rnd["xy_lo"], float), np.asarray(rnd["xy_hi"], float)
    sep, n_frames = float(rnd["min_separation_m"]), int(rnd["n_frames"])
    if n_frames < 1 or not (hi > lo).all() or sep < 0:
        raise ValueError(f"random frames: need n_frames >= 1, xy_hi > xy_lo, min_separation_m >= 0; got {rnd}")
    out: dict[str, list] = {k: [] for k in ("rgb", "boxes", "q_proj", "positions", "trial")}
    try:
        if "obstacle" not in scene.objects:
            _place(scene, "obstacle", rec["obstacle"]["spec"], scene.object_position(target)[:2] + 0.1, None,
                   rec.get("texture"), w.tmp)  # fmt: skip
        fixed = [scene.object_position(n)[:2] for n in w.names[2:]]
        for n in w.names[2:]:
            if reachable(scene.object_position(n)):
                raise ValueError(f"distractor {n} is reachable by the given test: not a false-positive probe")
        k, max_draws = 0, int(rnd.get("max_draws_per_frame", 20)) * n_frames
        bar = tqdm(total=n_frames, desc="random-posture frames", disable=not progress)
        while len(out["rgb"]) < n_frames:
            if k >= max_draws:
                raise RuntimeError(f"{k} draws gave only {len(out['rgb'])} frames with a visible object")
            rng = np.random.default_rng(int(rnd["seed"]) + k)
            k += 1
            placed: list[np.ndarray] = []
            for name in (target, "obstacle"):
                for _ in range(200):
                    xy = lo + (hi - lo) * rng.random(2)
                    if any(np.linalg.norm(xy - o) < sep for o in (*fixed, *placed)):
                        continue
                    try:
                        c = scene.move_object(name, xy)
                    except ValueError:  # not a valid place on the table (the scene's check)
                        continue
                    if reachable(c):
                        placed.append(xy)
                        break
                else:
                    raise RuntimeError(f"no reachable position for {name} in 200 tries: check xy_lo / xy_hi")
            q = q_lo + (q_hi - q_lo) * rng.random(9)
            robot.reset_joints("torso", q[:3])
            robot.reset_joints("head", q[3:])
            imgs, boxes = [], []
            for side in SIDES:
                res = robot.render(side, with_seg=True)
                seg = res.seg & ((1 << 24) - 1)
                b = np.full((len(w.names), 5), -1.0)
                for i, name in enumerate(w.names):
                    vs, us = np.nonzero(seg == scene.objects[name].body_id)
                    if len(us):
                        b[i] = us.min(), vs.min(), us.max(), vs.max(), len(us)
                imgs.append(res.rgb)
                boxes.append(b)
            boxes = np.stack(boxes)
            if not (boxes[:, :2, 4] >= float(min_area_px)).any():  # neither the glass nor the obstacle in view
                continue
            out["rgb"].append(np.stack(imgs))
            out["boxes"].append(boxes)
            out["q_proj"].append(np.r_[robot.joints("torso"), robot.joints("head")])
            out["positions"].append(np.stack([scene.object_position(n) for n in w.names]))
            out["trial"].append(k - 1)
            bar.update(1)
        bar.close()
    finally:
        w.close()
    res = {key: np.stack(v) for key, v in out.items()}
    res.update(objects=np.array(w.names), roles=np.array(w.roles), n_draws=np.array(k), version=np.array(FRAMES_VERSION))
    return res


def load_frames(path: str | Path) -> dict[str, np.ndarray]:
    """Load a frames cache written by :func:`record_reach_frames` + ``np.savez_compressed`` (checks the version)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recorded reach frames at {path}")
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    if int(d.get("version", -1)) != FRAMES_VERSION:
        raise ValueError(f"{path}: frames cache version {d.get('version')} != {FRAMES_VERSION}; delete it to re-record")
    return d
