"""The gaze and gaze-arm reference-frame maps of thesis 4.3.2 learned with IMLE, and their training tasks.

Gaze map (Eqs. 4.3-4.6). Forward ``xi_g = f_g(Delta q_g)``: the biretinal error (4 px: left u, v, right u, v,
``p_c - p_t``) that a target fixated by ``q_t`` shows at the posture ``q_c = q_t + Delta q_g``. The retinal error
of a displacement also depends on where the head is (the parallax of the neck-driven eye translation depends on the
target depth, the tilt/pan axes turn with the neck), so the IMLE input is ``z = [Delta q_g (5); q_c (5)]`` and the
posture is passed as *context* to the inverse: ``Delta q_g = f_g^-1(xi_g*; q_c)`` (Eq. 4.5), then
``q_t = q_c - Delta q_g`` (Eq. 4.6). Neck roll is 0 in every babbling sample (data sets ``gaze``, ``gaze_arm``),
so the maps use the 5 other head joints (``HEAD_FREE``) and predict neck roll 0.

Gaze-arm map (Eq. 4.7). ``x_t = f_ga(q_t)``: arm joints (7) whose palm is at the point fixated by the head joints
``q_t``. Many arm postures put the palm at one point (7 joints, 3 coordinates), so this is a multi-valued map;
IMLE learns the single-valued direction ``q_t = g(x_t)`` (arm joints -> head joints fixating the palm, data set
``gaze_arm``) and ``f_ga`` is its inverse prediction, every branch weighted, best first.

Data. ``cfg.data`` is a babbling folder (``scripts/babble.py dataset=gaze|gaze_arm``), or ``kinematic`` for the
gaze map: :func:`sample_gaze_kinematic` draws the same fields without the fixation solver (fixation first: ``q_t``
with the babbling's eye/neck split rule, its fixation point from the kinematics, checked by projection; then
``q_c`` with the target visible to both eyes), thousands of samples per second instead of a few.

Which postures ``q_c`` a saccade starts from (``task.kinematic.start``) decides how hard the map is to learn:
``fixation`` (the shipped map) follows the thesis' protocol (4.3.2: the robot fixates a target with its gaze
strategy, the target moves, the robot fixates it again: ``q_c`` is itself a fixation posture of the same eye/neck
split, as after every saccade of the controller); ``random`` starts from any head posture (``q_c = q_t + Delta q``,
what the ``gaze`` babbling data set draws). The map's inputs then fill 6 (fixation) instead of 8-10 (random)
dimensions, and local linear experts reach about 1 px instead of about 2.7 px with the same data; a map trained on
fixation starts flags postures off the split as outside its domain (``in_domain`` False) rather than answering
confidently.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from vmtorch.models.imle import IMLE
from vmtorch.sim.camera import CameraIntrinsics
from vmtorch.sim.joints import limits

__all__ = [
    "HEAD_FREE",
    "GAZE_KIND",
    "GAZE_ARM_KIND",
    "CHECKPOINT_VERSION",
    "sample_gaze_kinematic",
    "gaze_io",
    "gaze_inverse",
    "gaze_arm_io",
    "gaze_arm_inverse",
    "retinal_error_px",
    "load_map",
    "save_map",
    "train_imle_gaze",
    "train_imle_gaze_arm",
]

HEAD_FREE = (0, 2, 3, 4, 5)  # neck_pitch, neck_yaw, eyes_tilt, eyes_version, eyes_vergence (neck roll is 0)
GAZE_KIND = "imle_gaze"
GAZE_ARM_KIND = "imle_gaze_arm"
CHECKPOINT_VERSION = 1


# ----------------------------------------------------------------------------------------------------------
# data
# ----------------------------------------------------------------------------------------------------------
def _intrinsics(camera_cfg: Any | None) -> tuple[CameraIntrinsics, CameraIntrinsics]:
    c = {} if camera_cfg is None else (OmegaConf.to_container(camera_cfg) if isinstance(camera_cfg, DictConfig) else dict(camera_cfg))
    return CameraIntrinsics.from_config(c.get("left")), CameraIntrinsics.from_config(c.get("right"))


def retinal_error_px(kin, target: torch.Tensor, q_head: torch.Tensor, intr=None, q_torso=None) -> torch.Tensor:
    """Pixel distance (B, 2) of a target (B, 3) from the principal point of the left, right camera at q_head (B, 6);
    inf where the target is behind a camera."""
    intr = intr or (CameraIntrinsics(), CameraIntrinsics())
    B = target.shape[0]
    qt = torch.zeros(B, 3, dtype=kin.dtype) if q_torso is None else q_torso.to(kin.dtype)
    out = []
    for side, ii in zip(("left", "right"), intr):
        uv, z = kin.project(target[:, None].to(kin.dtype), qt, q_head.to(kin.dtype), side, ii, return_depth=True)
        e = (uv[:, 0] - torch.tensor([ii.cx, ii.cy], dtype=kin.dtype)).norm(dim=-1)
        out.append(torch.where(z[:, 0] > ii.near, e, torch.full_like(e, float("inf"))))
    return torch.stack(out, 1)


@torch.no_grad()
def sample_gaze_kinematic(
    n: int,
    seed: int,
    kin=None,
    intr: Sequence[CameraIntrinsics] | None = None,
    depth_m: Sequence[float] = (0.15, 0.6),
    dq_max: Sequence[float] = (0.5, 0.6, 0.5, 0.5, 0.35),
    eye_share: float = 0.3,
    split_jitter: Sequence[float] = (0.0, 0.0),
    margin_px: float = 2.0,
    tol_px: float = 0.05,
    start: str = "random",
    chunk: int = 4000,
    progress: bool = False,
    version_sign: float = 1.0,
) -> dict[str, np.ndarray]:
    """Gaze-map samples (fields of the ``gaze`` babbling data set) from the kinematics, without a fixation solver.

    1. ``q_t``: neck pitch, yaw uniform within limits, eyes tilt/version = k * pitch/yaw (``k = eye_share /
       (1 - eye_share)``, the babbling split), vergence uniform in the range that fixates at ``depth_m``; the
       fixation point of ``q_t`` (``ICubKinematics.fixation_point``) is the target (``split_jitter``: uniform
       deviations +- (tilt, version) [rad] from the split, as the babbling's fixations relax it near the limits); kept when it projects within
       ``tol_px`` of both principal points and the joints are within limits.
    2. ``start="random"``: ``q_c = q_t + Delta q``, ``Delta q`` uniform in ``+-dq_max`` (5 free joints, rad);
       ``start="fixation"``: ``q_c`` is the split-rule fixation posture (own ``split_jitter``) of the gaze direction
       ``(pitch, yaw, vergence) + Delta`` of ``q_t``, ``Delta`` uniform in ``+-dq_max[[0, 1, 4]]`` (an earlier
       fixation). Kept within limits, the target in front of and ``margin_px`` inside both images.
       ``xi = p_c - p_t`` (Eq. 4.3), ``dq = q_c - q_t`` (Eq. 4.6).

    ``version_sign``: the split rule's azimuth part is ``version = version_sign * k * yaw``. In this kinematics a
    positive neck yaw and a positive version turn the gaze to OPPOSITE sides (``ICubKinematics.fixation_point``), so
    ``version_sign=-1`` is the documented rule (the eyes take ``eye_share`` of the rotation: azimuths up to
    ``(1 + k) * 0.785`` rad) and ``+1`` (the default, what the maps shipped before were trained with) makes the eyes
    counter-rotate against the neck (azimuths up to ``(1 - k) * 0.785`` = 0.45 rad). Elevation (tilt, pitch) has the
    same sign either way.

    Returns arrays ``xi (n, 4)``, ``dq (n, 6)``, ``q_c (n, 6)``, ``q_t (n, 6)``, ``target (n, 3)``; ``acceptance``.
    """
    from tqdm.auto import tqdm

    from vmtorch.sim.kinematics import ICubKinematics

    if start not in ("random", "fixation"):
        raise ValueError(f"start must be 'random' or 'fixation', got {start!r}")
    kin = kin or ICubKinematics(dtype=torch.float64)
    intr = tuple(intr) if intr is not None else (CameraIntrinsics(), CameraIntrinsics())
    g = torch.Generator().manual_seed(int(seed))
    lo, hi = (torch.as_tensor(a, dtype=torch.float64) for a in limits("head"))
    if float(version_sign) not in (1.0, -1.0):
        raise ValueError(f"version_sign must be 1 or -1, got {version_sign}")
    k = eye_share / (1.0 - eye_share)
    kv = float(version_sign) * k  # version = kv * yaw
    # vergence that fixates at a depth d straight ahead: 2 atan(b/2 / d), b = 0.068 m (iCub baseline)
    v_lo, v_hi = (2 * np.arctan(0.034 / float(depth_m[1])), 2 * np.arctan(0.034 / float(depth_m[0])))
    dq_max_t = torch.as_tensor(dq_max, dtype=torch.float64)
    parts: dict[str, list[torch.Tensor]] = {key: [] for key in ("xi", "dq", "q_c", "q_t", "target")}
    have, drawn = 0, 0
    centre = torch.tensor([[i.cx, i.cy] for i in intr], dtype=torch.float64)  # (2, 2)
    with tqdm(total=n, desc="gaze samples (kinematic)", disable=not progress) as bar:
        while have < n:
            m = chunk
            drawn += m
            u = torch.rand(m, 3, generator=g, dtype=torch.float64)
            pitch_hi = torch.minimum(hi[0], hi[3] / k)
            pitch_lo = torch.maximum(lo[0], lo[3] / k)
            v_yaw = (lo[4] / kv, hi[4] / kv) if kv > 0 else (hi[4] / kv, lo[4] / kv)  # yaw keeping version in limits
            yaw_hi, yaw_lo = torch.minimum(hi[2], v_yaw[1]), torch.maximum(lo[2], v_yaw[0])
            pitch = pitch_lo + (pitch_hi - pitch_lo) * u[:, 0]
            yaw = yaw_lo + (yaw_hi - yaw_lo) * u[:, 1]
            verg = v_lo + (v_hi - v_lo) * u[:, 2]
            jit = (2 * torch.rand(m, 2, generator=g, dtype=torch.float64) - 1) * torch.as_tensor(split_jitter)
            q_t = torch.stack([pitch, torch.zeros_like(pitch), yaw, k * pitch + jit[:, 0], kv * yaw + jit[:, 1], verg], 1)
            ok_t = ((q_t >= lo) & (q_t <= hi)).all(1)  # (m, 6) fixating head joints
            zeros3 = torch.zeros(m, 3, dtype=torch.float64)
            target, valid = kin.fixation_point(zeros3, q_t, on_parallel="nan", return_valid=True)
            ok = ok_t & valid & torch.isfinite(target).all(1)
            target = torch.nan_to_num(target)
            ok &= (retinal_error_px(kin, target, q_t, intr) < tol_px).all(1)
            dq5 = (2 * torch.rand(m, 5, generator=g, dtype=torch.float64) - 1) * dq_max_t
            dq = torch.zeros(m, 6, dtype=torch.float64)
            if start == "fixation":  # q_c: the fixation posture (same split rule) of an earlier gaze direction
                jit_c = (2 * torch.rand(m, 2, generator=g, dtype=torch.float64) - 1) * torch.as_tensor(split_jitter)
                pc, yc, vc = pitch + dq5[:, 0], yaw + dq5[:, 1], verg + dq5[:, 4]
                q_c = torch.stack([pc, torch.zeros_like(pc), yc, k * pc + jit_c[:, 0], kv * yc + jit_c[:, 1], vc], 1)
                dq = q_c - q_t
            else:
                dq[:, list(HEAD_FREE)] = dq5
                q_c = q_t + dq
            ok &= ((q_c >= lo) & (q_c <= hi)).all(1)
            px = []
            for side, ii in zip(("left", "right"), intr):
                uv, z = kin.project(target[:, None], zeros3, q_c, side, ii, return_depth=True)
                uv, z = uv[:, 0], z[:, 0]
                ok &= (z > ii.near) & (uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] <= ii.width - 0.5 - margin_px)
                ok &= (uv[:, 1] >= -0.5 + margin_px) & (uv[:, 1] <= ii.height - 0.5 - margin_px)
                px.append(uv)
            px = torch.stack(px, 1)  # (m, 2, 2)
            xi = (centre[None] - px).reshape(m, 4)
            for key, val in (("xi", xi), ("dq", dq), ("q_c", q_c), ("q_t", q_t), ("target", target)):
                parts[key].append(val[ok])
            have += int(ok.sum())
            bar.update(min(int(ok.sum()), n - have + int(ok.sum())))
    out = {key: torch.cat(v)[:n].numpy() for key, v in parts.items()}
    out["acceptance"] = np.array(have / drawn)
    return out


def load_gaze_data(cfg: DictConfig) -> dict[str, np.ndarray]:
    """The gaze data set named by ``cfg.data``: a babbling folder, or ``kinematic`` (``cfg.task.kinematic``)."""
    if str(cfg.data) == "kinematic":
        kc = cfg.task.kinematic
        return sample_gaze_kinematic(
            int(kc.n_samples), int(cfg.seed), intr=_intrinsics(cfg.task.get("camera")), depth_m=list(kc.depth_m),
            dq_max=list(kc.dq_max), eye_share=float(kc.eye_share), split_jitter=list(kc.get("split_jitter", [0, 0])),
            start=str(kc.get("start", "random")), progress=bool(cfg.task.get("progress", False)),
            version_sign=float(kc.get("version_sign", 1.0)),
        )  # fmt: skip
    arrays = load_babbling(cfg.data, ["xi", "dq", "q_c", "q_t", "target", "q_torso"], "gaze",
                           bool(cfg.task.get("allow_incomplete", False)))  # fmt: skip
    if np.abs(arrays["q_torso"]).max() > 0:
        raise ValueError(f"{cfg.data}: the gaze map is learned with the torso at zero; this folder has torso motion")
    return arrays


def load_babbling(folder, names: Sequence[str], dataset: str, allow_incomplete: bool = False) -> dict[str, np.ndarray]:
    """Fields of a babbling folder (``vmtorch.data.shards.load_arrays``); ``allow_incomplete`` reads the finished
    shards of a folder that is still being written (each shard is complete or absent, see ``shards``)."""
    from vmtorch.data.shards import fields_from_manifest, load_arrays, read_manifest, read_shard

    manifest = read_manifest(folder, require_complete=not allow_incomplete)
    if manifest["dataset"] != dataset:
        raise ValueError(f"{folder} holds the {manifest['dataset']!r} data set, expected {dataset!r}")
    if manifest.get("status") == "complete":
        return load_arrays(folder, names=list(names))[0]
    fields = fields_from_manifest(manifest)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in names}
    for entry in manifest["shards"]:
        if not entry.get("done"):
            continue
        arrays, meta = read_shard(Path(folder) / entry["file"], fields)
        if meta.get("fingerprint") != manifest["fingerprint"]:
            raise ValueError(f"{folder}/{entry['file']} belongs to another configuration than the manifest")
        for k in names:
            parts[k].append(arrays[k])
    if not parts[names[0]]:
        raise ValueError(f"{folder} has no finished shard yet")
    return {k: np.concatenate(v) for k, v in parts.items()}


def gaze_io(dq: np.ndarray | torch.Tensor, q_c, xi, context: Sequence[int] = HEAD_FREE) -> tuple[torch.Tensor, torch.Tensor]:
    """IMLE input ``z = [dq_free (5); q_c[context] (c)]`` (N, 5 + c) and output ``x = xi`` (N, 4).

    ``context``: head-joint indices of the posture ``q_c`` given to the map (default the 5 free joints; ``[]``
    is the thesis' ``xi = f_g(dq)`` without posture)."""
    dq, q_c, xi = (torch.as_tensor(a, dtype=torch.float64) for a in (dq, q_c, xi))
    if dq.shape[-1] != 6 or q_c.shape[-1] != 6 or xi.shape[-1] != 4:
        raise ValueError(f"gaze_io needs dq (N, 6), q_c (N, 6), xi (N, 4); got {dq.shape}, {q_c.shape}, {xi.shape}")
    f = list(HEAD_FREE)
    return torch.cat([dq[:, f], q_c[:, list(context)]], 1), xi


def gaze_inverse(model: IMLE, xi, q_c, refine_steps: int = 0, context: Sequence[int] = HEAD_FREE):
    """Eq. 4.5-4.6: head displacement ``dq`` (B, 6) for the biretinal error ``xi`` (B, 4) at the posture ``q_c``
    (B, 6), the target joints ``q_t = q_c - dq`` (B, 6) and the full :class:`InversePrediction`.
    ``context``: the posture joints the map was trained with (:func:`gaze_io`)."""
    xi = torch.as_tensor(xi, dtype=torch.float64)
    q_c = torch.as_tensor(q_c, dtype=torch.float64)
    if xi.ndim == 1:
        xi, q_c = xi[None], q_c[None]
    if q_c.shape[-1] != 6:
        raise ValueError(f"q_c must have 6 head joints, got shape {tuple(q_c.shape)}")
    if float(q_c[:, 1].abs().max()) > 1e-9:
        raise ValueError("the gaze map was learned with neck roll 0; q_c has a non-zero neck roll")
    ctx = q_c[:, list(context)] if len(context) else None
    inv = model.predict_inverse(xi, context=ctx, refine_steps=refine_steps, with_residual=False)
    dq = torch.zeros(xi.shape[0], 6, dtype=torch.float64)
    dq[:, list(HEAD_FREE)] = inv.best
    return dq, q_c - dq, inv


def gaze_arm_io(q_arm, q_head) -> tuple[torch.Tensor, torch.Tensor]:
    """IMLE input ``z = q_arm`` (N, 7), output ``x = q_head_free`` (N, 5) (the direction that is a function)."""
    q_arm, q_head = (torch.as_tensor(a, dtype=torch.float64) for a in (q_arm, q_head))
    if q_arm.shape[-1] != 7 or q_head.shape[-1] != 6:
        raise ValueError(f"gaze_arm_io needs q_arm (N, 7), q_head (N, 6); got {q_arm.shape}, {q_head.shape}")
    return q_arm, q_head[:, list(HEAD_FREE)]


def gaze_arm_inverse(model: IMLE, q_t, refine_steps: int = 2):
    """Eq. 4.7: arm joints ``x_t`` (B, 7) for fixated head joints ``q_t`` (B, 6): the best IMLE inverse solution,
    and the :class:`InversePrediction` with every branch."""
    q_t = torch.as_tensor(q_t, dtype=torch.float64)
    if q_t.ndim == 1:
        q_t = q_t[None]
    if q_t.shape[-1] != 6:
        raise ValueError(f"q_t must have 6 head joints, got shape {tuple(q_t.shape)}")
    inv = model.predict_inverse(q_t[:, list(HEAD_FREE)], refine_steps=refine_steps, with_residual=False)
    return inv.best, inv


# ----------------------------------------------------------------------------------------------------------
# checkpoints
# ----------------------------------------------------------------------------------------------------------
def save_map(path: str | Path, kind: str, model: IMLE, task_cfg: dict, extra: dict | None = None) -> Path:
    from vmtorch.utils import save_checkpoint

    # compact form (parameters in float32, statistics rebuilt on load): shipped checkpoints stay small
    sd = {f"model.{k}": v for k, v in model.compact_state_dict().items()}
    return save_checkpoint(path, kind, sd, config={"model": model.hparams, "task": task_cfg},
                           version=CHECKPOINT_VERSION, extra=extra)  # fmt: skip


def load_map(path: str | Path, kind: str) -> tuple[IMLE, dict]:
    """(model, payload) of an ``imle_gaze`` / ``imle_gaze_arm`` checkpoint (kind and version checked)."""
    from vmtorch.utils import load_checkpoint

    payload = load_checkpoint(path, kind=kind, version=CHECKPOINT_VERSION)
    model = IMLE(**payload["config"]["model"])
    sd = {k[len("model."):]: v for k, v in payload["state_dict"].items() if k.startswith("model.")}
    model.load_compact_state_dict(sd)
    return model, payload


# ----------------------------------------------------------------------------------------------------------
# tasks
# ----------------------------------------------------------------------------------------------------------
def _output_dir(cfg: DictConfig) -> Path:
    from vmtorch.models.training import output_dir

    return Path(output_dir(cfg))


def _ckpt_path(cfg: DictConfig) -> Path:
    name = cfg.get("ckpt_name") or f"{cfg.task.name}.pt"
    return Path(cfg.ckpt_dir) / name


def _split(n: int, n_test: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    if not 0 < n_test < n:
        raise ValueError(f"need 0 < n_test < n samples, got n_test={n_test}, n={n}")
    perm = np.random.default_rng(seed).permutation(n)
    return perm[n_test:], perm[:n_test]


def _model(t: DictConfig, d: int, D: int) -> IMLE:
    hp = OmegaConf.to_container(t.imle, resolve=True)
    return IMLE(d, D, **hp)


def _curve_plot(path: Path, curve: list[dict], key: str, ylabel: str, goal: float | None) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    n = [c["n_seen"] for c in curve]
    ax.plot(n, [c[key] for c in curve], "o-", label="median")
    if f"{key}_p90" in curve[0]:
        ax.plot(n, [c[f"{key}_p90"] for c in curve], "s--", label="90th percentile")
    if goal is not None:
        ax.axhline(goal, color="k", lw=0.8, ls=":", label=f"goal {goal}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("samples seen")
    ax.set_ylabel(ylabel)
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def evaluate_gaze_kinematic(
    model: IMLE, kin, data: dict, idx: np.ndarray, refine_steps: int, intr=None, context: Sequence[int] = HEAD_FREE
) -> dict:
    """Residual retinal error (px, per eye) after one saccade to the IMLE solution, on the torch kinematics."""
    xi = torch.as_tensor(data["xi"][idx])
    q_c = torch.as_tensor(data["q_c"][idx])
    target = torch.as_tensor(data["target"][idx])
    _, q_t, inv = gaze_inverse(model, xi, q_c, refine_steps, context)
    lo, hi = (torch.as_tensor(a) for a in limits("head"))
    q_cmd = torch.minimum(torch.maximum(q_t, lo), hi)  # the position controller saturates at the limits
    err = retinal_error_px(kin, target, q_cmd, intr)  # (B, 2)
    e = err.flatten()
    return {
        "fixation_error_px_median": float(e.median()),
        "fixation_error_px_p90": float(e.quantile(0.9)),
        "out_of_limits_rate": float(((q_t < lo) | (q_t > hi)).any(1).double().mean()),
        "in_domain_rate": float(inv.in_domain.double().mean()),
    }


def train_imle_gaze(cfg: DictConfig) -> tuple[dict, dict]:
    """Task ``imle_gaze``: the gaze map (Eqs. 4.3-4.6) from ``cfg.data``, learning curve, checkpoint."""
    from vmtorch.sim.kinematics import ICubKinematics

    t = cfg.task
    out = _output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = load_gaze_data(cfg)
    t_data = time.perf_counter() - t0
    n = data["xi"].shape[0]
    tr, te = _split(n, int(t.n_test), int(cfg.seed))
    ctx = [int(c) for c in t.context_joints]
    Z, X = gaze_io(data["dq"][tr], data["q_c"][tr], data["xi"][tr], ctx)
    model = _model(t, Z.shape[1], X.shape[1])
    kin = ICubKinematics(dtype=torch.float64)
    intr = _intrinsics(t.get("camera"))
    ev_idx = te[: int(t.n_curve_eval)]
    curve, t_fit = _fit_with_curve(
        model, Z, X, t, lambda: evaluate_gaze_kinematic(model, kin, data, ev_idx, int(t.refine_steps), intr, ctx)
    )
    final = evaluate_gaze_kinematic(model, kin, data, te, int(t.refine_steps), intr, ctx)
    metrics = {
        "n_train": int(len(tr)), "n_test": int(len(te)), "n_experts": model.K, "fit_s": t_fit, "data_s": t_data,
        **{f"test_{k}": v for k, v in final.items()},
    }  # fmt: skip
    (out / "learning_curve.json").write_text(json.dumps(curve, indent=1))
    _curve_plot(out / "learning_curve.png", curve, "fixation_error_px_median", "retinal error after saccade [px]", 2.0)
    ckpt = None
    if t.get("save_checkpoint", True):
        task_cfg = OmegaConf.to_container(t, resolve=True)
        ckpt = save_map(_ckpt_path(cfg), GAZE_KIND, model, task_cfg,
                        extra={"data": str(cfg.data), "seed": int(cfg.seed), "curve": curve})  # fmt: skip
    return metrics, {"model": model, "curve": curve, "checkpoint": ckpt, "data": data, "test_idx": te}


def evaluate_gaze_arm_kinematic(model: IMLE, kin, q_head: np.ndarray, palm: np.ndarray, refine_steps: int) -> dict:
    """Palm position error (m) of the predicted arm joints vs the fixated point (the palm of the sample)."""
    q_arm, inv = gaze_arm_inverse(model, torch.as_tensor(q_head), refine_steps)
    lo, hi = (torch.as_tensor(a) for a in limits("arm"))
    q_cmd = torch.minimum(torch.maximum(q_arm, lo), hi)
    B = q_cmd.shape[0]
    p = kin.palm(torch.zeros(B, 3, dtype=torch.float64), q_cmd)[:, :3, 3]
    e = (p - torch.as_tensor(palm)).norm(dim=1)
    return {
        "reach_error_m_median": float(e.median()),
        "reach_error_m_p90": float(e.quantile(0.9)),
        "out_of_limits_rate": float(((q_arm < lo) | (q_arm > hi)).any(1).double().mean()),
        "in_domain_rate": float(inv.in_domain.double().mean()),
        "n_solutions_mean": float(inv.n_solutions.double().mean()),
    }


def train_imle_gaze_arm(cfg: DictConfig) -> tuple[dict, dict]:
    """Task ``imle_gaze_arm``: the gaze-arm map (Eq. 4.7) from a ``gaze_arm`` babbling folder."""
    from vmtorch.sim.kinematics import ICubKinematics

    t = cfg.task
    out = _output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    data = load_babbling(cfg.data, ["q_arm", "q_head", "palm", "q_torso"], "gaze_arm", bool(t.get("allow_incomplete")))
    if np.abs(data["q_torso"]).max() > 0:
        raise ValueError("the gaze-arm map is learned with the torso at zero; this folder has torso motion")
    n = data["q_arm"].shape[0]
    tr, te = _split(n, int(t.n_test), int(cfg.seed))
    Z, X = gaze_arm_io(data["q_arm"][tr], data["q_head"][tr])
    model = _model(t, Z.shape[1], X.shape[1])
    kin = ICubKinematics(dtype=torch.float64)
    ev = te[: int(t.n_curve_eval)]
    curve, t_fit = _fit_with_curve(
        model, Z, X, t,
        lambda: evaluate_gaze_arm_kinematic(model, kin, data["q_head"][ev], data["palm"][ev], int(t.refine_steps)),
    )  # fmt: skip
    final = evaluate_gaze_arm_kinematic(model, kin, data["q_head"][te], data["palm"][te], int(t.refine_steps))
    metrics = {"n_train": int(len(tr)), "n_test": int(len(te)), "n_experts": model.K, "fit_s": t_fit,
               **{f"test_{k}": v for k, v in final.items()}}  # fmt: skip
    (out / "learning_curve.json").write_text(json.dumps(curve, indent=1))
    _curve_plot(out / "learning_curve.png", curve, "reach_error_m_median", "palm error [m]", 0.015)
    ckpt = None
    if t.get("save_checkpoint", True):
        task_cfg = OmegaConf.to_container(t, resolve=True)
        ckpt = save_map(_ckpt_path(cfg), GAZE_ARM_KIND, model, task_cfg,
                        extra={"data": str(cfg.data), "seed": int(cfg.seed), "curve": curve})  # fmt: skip
    return metrics, {"model": model, "curve": curve, "checkpoint": ckpt}


def _fit_with_curve(model, Z, X, t, evaluate) -> tuple[list[dict], float]:
    """Online-EM fit of ``model`` with a learning curve: ``evaluate()`` every ``t.curve_every`` samples seen and
    at the end. Returns the curve rows and the fit time (s, including the evaluations during the fit)."""
    curve: list[dict] = []

    def on_curve(n_seen: int) -> None:
        curve.append({"n_seen": n_seen, "n_experts": model.K, **evaluate()})

    t1 = time.perf_counter()
    model.fit(Z, X, batch_size=int(t.batch_size), epochs=int(t.epochs), progress=bool(t.get("progress", False)),
              callback=on_curve, callback_every=int(t.curve_every))  # fmt: skip
    t_fit = time.perf_counter() - t1
    if not curve or curve[-1]["n_seen"] != int(model.n_seen):
        on_curve(int(model.n_seen))
    return curve, t_fit
