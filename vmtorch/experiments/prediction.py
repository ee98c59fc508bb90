"""The model's testable prediction (thesis 4.4.4): a TMS-like pulse on the gaze efference copy perturbs the reach.

In the model the eye-arm coupling (dentate-interpositus) reads the efference copy of the gaze motor state (from the
oculomotor vermis / caudal fastigial nucleus). A brief perturbation of that copy -- not of the eyes themselves --
during a visually guided reach should therefore show up in the ARM's kinematics. Here: for every demonstration's
start state, the joint-space CDS (``checkpoints/cds_joint.pt``) is rolled out twice (kinematic plant), once intact
and once with an offset ``pulse.amplitude_rad`` (6 head joints) added to the gaze state that the eye-arm coupling
reads during ``[onset_s, onset_s + duration_s)`` (``CDS.rollout(efference=...)``); the gaze itself is not
changed. The arm joints ``x_t + xi_a`` go through the forward kinematics (torso ``q_torso_deg``) to the palm.

Metrics (medians over the start states): ``palm_deviation_max_m`` (largest palm distance between the two
rollouts), ``arm_deviation_max_rad``, ``deviation_peak_after_pulse_s`` (time of the largest deviation after the
pulse onset), ``palm_speed_change_max_m_s``, ``gaze_deviation_max_rad`` (0: the pulse leaves the gaze alone),
``hand_deviation_max_rad`` (the hand follows the perturbed arm through the arm-hand coupling), and the final palm
deviation (``palm_deviation_final_m``: the reach still converges, the DS are stable). Plot ``tms_prediction.png``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig

__all__ = ["efference_pulse", "run_prediction"]


def efference_pulse(B: int, n_steps: int, h: float, amplitude, onset_s: float, duration_s: float,
                    dtype=torch.float64) -> torch.Tensor:
    """(B, n_steps, 6) efference offsets: ``amplitude`` during ``[onset_s, onset_s + duration_s)``, else 0."""
    a = torch.as_tensor(np.asarray(amplitude, float), dtype=dtype)
    if a.shape != (6,):
        raise ValueError(f"pulse.amplitude_rad must give 6 head-joint offsets, got {list(np.asarray(amplitude))}")
    if duration_s <= 0 or onset_s < 0:
        raise ValueError(f"need onset_s >= 0 and duration_s > 0, got {onset_s}, {duration_s}")
    t = torch.arange(n_steps, dtype=dtype) * h
    on = ((t >= onset_s) & (t < onset_s + duration_s)).to(dtype)
    return on[None, :, None] * a[None, None, :].expand(B, n_steps, 6)


def run_prediction(cfg: DictConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """Entry point of ``scripts/tms_prediction.py`` (``configs/tms_prediction.yaml``); module docstring."""
    from hydra.utils import to_absolute_path

    from vmtorch.data.demos import ensure_default_demos, load_demos
    from vmtorch.models.cds import JOINT_STATE_REPRESENTATION, load_cds
    from vmtorch.models.cds_joint_training import joint_space_demos
    from vmtorch.sim.kinematics import ICubKinematics
    from vmtorch.utils.runs import run_output_dir

    model = load_cds(to_absolute_path(str(cfg.ckpt)), expect_representation=JOINT_STATE_REPRESENTATION)
    demos = joint_space_demos(load_demos(ensure_default_demos(to_absolute_path(str(cfg.demos)))))
    h = float(cfg.dt) / max(1, int(cfg.substeps))
    n = int(np.ceil(float(cfg.duration_s) / h))
    B = len(demos)
    x0 = [torch.as_tensor(np.stack([getattr(d, k)[0] for d in demos]), dtype=model.dtype)
          for k in ("xi_e", "xi_a", "xi_h")]
    p = cfg.pulse
    eff = efference_pulse(B, n, h, list(p.amplitude_rad), float(p.onset_s), float(p.duration_s), model.dtype)
    fz = model.frozen()
    ctrl = fz.rollout(*x0, h, n)
    tms = fz.rollout(*x0, h, n, efference=eff)
    kin = ICubKinematics(dtype=torch.float64)
    q_torso = torch.as_tensor(np.radians(list(cfg.q_torso_deg)), dtype=torch.float64)
    x_t = torch.as_tensor(np.stack([d.extra["x_t"] for d in demos]))  # (B, 7)

    def palm(r):  # (B, n+1, 3)
        q = (x_t[:, None] + r.xi_a).reshape(-1, 7)
        with torch.no_grad():
            P = kin.palm(q_torso.expand(q.shape[0], 3), q)[:, :3, 3]
        return P.reshape(B, n + 1, 3).numpy()

    pc, pt = palm(ctrl), palm(tms)
    t = np.arange(n + 1) * h
    dpalm = np.linalg.norm(pt - pc, axis=2)  # (B, n+1)
    darm = (tms.xi_a - ctrl.xi_a).norm(dim=2).numpy()
    dhand = (tms.xi_h - ctrl.xi_h).norm(dim=2).numpy()
    dgaze = (tms.xi_e - ctrl.xi_e).norm(dim=2).numpy()
    speed = lambda P: np.linalg.norm(np.diff(P, axis=1), axis=2) / h  # noqa: E731
    sc, st = speed(pc), speed(pt)
    after = t >= float(p.onset_s)
    peak_t = t[after][np.argmax(dpalm[:, after], axis=1)] - float(p.onset_s)
    metrics = {
        "n_reaches": B, "pulse_onset_s": float(p.onset_s), "pulse_duration_s": float(p.duration_s),
        "pulse_amplitude_rad_norm": float(np.linalg.norm(list(p.amplitude_rad))),
        "palm_deviation_max_m": float(np.median(dpalm.max(1))),
        "palm_deviation_max_m_p90": float(np.quantile(dpalm.max(1), 0.9)),
        "arm_deviation_max_rad": float(np.median(darm.max(1))),
        "hand_deviation_max_rad": float(np.median(dhand.max(1))),
        "gaze_deviation_max_rad": float(np.max(dgaze)),
        "deviation_peak_after_pulse_s": float(np.median(peak_t)),
        "palm_speed_change_max_m_s": float(np.median(np.abs(st - sc).max(1))),
        "palm_deviation_final_m": float(np.median(dpalm[:, -1])),
    }
    out = run_output_dir(cfg, "tms_prediction")
    out.mkdir(parents=True, exist_ok=True)
    if cfg.get("plot", True):
        _plot(out / "tms_prediction.png", t, pc, pt, sc, st, dpalm, dgaze, p)
    print(f"[tms_prediction] pulse of {metrics['pulse_amplitude_rad_norm']:.2f} rad on the gaze efference copy: palm "
          f"deviates by {100 * metrics['palm_deviation_max_m']:.1f} cm (median max), gaze unchanged "
          f"({metrics['gaze_deviation_max_rad']:.1e} rad)")
    return metrics, {"control": ctrl, "tms": tms, "palm_control": pc, "palm_tms": pt, "out_dir": out}


def _plot(path, t, pc, pt, sc, st, dpalm, dgaze, p) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    on, off = float(p.onset_s), float(p.onset_s) + float(p.duration_s)
    ts = t[1:]
    for i in range(min(6, len(sc))):
        axes[0].plot(ts, sc[i], "C0", lw=1, alpha=0.6, label="intact" if i == 0 else None)
        axes[0].plot(ts, st[i], "C3--", lw=1, alpha=0.8, label="TMS-like pulse" if i == 0 else None)
    axes[0].set_ylabel("palm speed [m/s]")
    axes[1].plot(t, 100 * np.median(dpalm, 0), "C3", lw=2, label="palm (median)")
    axes[1].fill_between(t, 100 * np.quantile(dpalm, 0.1, 0), 100 * np.quantile(dpalm, 0.9, 0), color="C3", alpha=0.2)
    axes[1].plot(t, 100 * np.median(dgaze, 0), "k:", label="gaze (unchanged)")
    axes[1].set_ylabel("deviation from intact: palm [cm], gaze [rad/100]")
    i = int(np.argmax(dpalm.max(1)))
    axes[2].plot(pc[i, :, 1], pc[i, :, 0], "C0", label="intact")
    axes[2].plot(pt[i, :, 1], pt[i, :, 0], "C3--", label="pulse")
    k = (t >= on) & (t < off)
    axes[2].plot(pt[i, k, 1], pt[i, k, 0], "C3", lw=4, alpha=0.5, label="during the pulse")
    axes[2].set_xlabel("palm y [m]")
    axes[2].set_ylabel("palm x [m]")
    axes[2].set_title("top view, largest effect", fontsize=9)
    for ax in axes[:2]:
        ax.axvspan(on, off, color="0.8", alpha=0.6)
        ax.set_xlabel("t [s]")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.suptitle(f"prediction (thesis 4.4.4): a {1000 * float(p.duration_s):.0f} ms pulse on the gaze efference copy "
                 f"at {1000 * on:.0f} ms perturbs the arm, not the gaze")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
