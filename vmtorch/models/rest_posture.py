"""Rest posture for obstacle avoidance: ``P(q, x)`` and ``E[q | x]`` by GMR (thesis 3.2.3).

``q`` (5) = torso pitch, torso yaw, shoulder roll, shoulder pitch (the joints that contribute most to obstacle
avoidance, thesis 3.2.3) and the elbow [rad]; ``x`` (3) = palm position in the root frame [m]. The elbow is an
addition to the thesis' four joints: the iCub's forearm is long relative to its arm and its height over an
obstacle the palm passes in front of is set mostly by the elbow flexion (position-only IK at a via-point 7.1 cm in
front of a 12 cm obstacle: clearance +1.5 cm with the elbow rest at 20 deg, contact with the default 60 deg). A Gaussian mixture over
``[q, x]`` is fitted by EM (:class:`vmtorch.models.gmm.GaussianMixture`) on the obstacle demonstrations
(:mod:`vmtorch.data.obstacle_demos`); every control cycle the controller asks :meth:`RestPosture.predict` for the
posterior mean ``E[q | x]`` at the palm and hands it to the arm IK as its secondary task. The module also carries
the passing hand configuration (9 hand motors, mean over the demonstrations at the point closest to the obstacle).

Checkpoint kind ``"rest_posture"`` (:func:`save_rest_posture` / :func:`load_rest_posture`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from vmtorch.models.gmm import GaussianMixture, GMRPlan

__all__ = ["RestPosture", "Q_NAMES", "save_rest_posture", "load_rest_posture", "fit_rest_posture_task",
           "CHECKPOINT_KIND", "CHECKPOINT_VERSION"]

CHECKPOINT_KIND = "rest_posture"
CHECKPOINT_VERSION = 1
Q_NAMES = ("torso_pitch", "torso_yaw", "shoulder_roll", "shoulder_pitch", "elbow")
NQ = len(Q_NAMES)


class RestPosture(nn.Module):
    """``P(q, x)`` over 8 features ``[q (5), x (3)]`` and the passing hand configuration (module docstring)."""

    def __init__(self, gmm: GaussianMixture, passing_hand):
        super().__init__()
        if not isinstance(gmm, GaussianMixture) or gmm.n_features != NQ + 3 or len(gmm.batch_shape) != 0:
            raise ValueError(f"the rest-posture model needs an unbatched GaussianMixture over {NQ + 3} features [q({NQ}), x(3)], "
                             f"got {gmm!r}")
        ph = torch.as_tensor(np.asarray(passing_hand, float), dtype=gmm.means.dtype)
        if ph.shape != (9,):
            raise ValueError(f"passing_hand must have 9 motors, got {tuple(ph.shape)}")
        self.gmm = gmm
        self.register_buffer("passing_hand_", ph)
        self._plan = None

    @property
    def passing_hand(self) -> np.ndarray:
        return self.passing_hand_.numpy().copy()

    def predict(self, x) -> np.ndarray:
        """``E[q | x]``: palm position (3,) or (N, 3) -> (5,) or (N, 5) [rad] (GMR, Eq. 3.5-3.6)."""
        X = np.asarray(x, float)
        one = X.ndim == 1
        X = X.reshape(-1, 3)
        if not np.all(np.isfinite(X)):
            raise ValueError(f"palm position must be finite, got {X.tolist()}")
        if self._plan is None:
            g = self.gmm
            with torch.no_grad():
                self._plan = GMRPlan.build(g.log_priors, g.means, g.scale_tril, [NQ, NQ + 1, NQ + 2])
        with torch.no_grad():
            q = self._plan(torch.as_tensor(X, dtype=self.gmm.means.dtype), check=False).numpy()
        return q[0] if one else q


def save_rest_posture(path, model: RestPosture, config: dict | None = None, extra: dict | None = None):
    from vmtorch.utils import save_checkpoint

    cfg = {"model": {"gmm": model.gmm.model_config(), "q_names": list(Q_NAMES), "x": "palm_root_m"},
           **({"run": config} if config is not None else {})}
    return save_checkpoint(path, CHECKPOINT_KIND, model.state_dict(), cfg, CHECKPOINT_VERSION, extra)


def load_rest_posture(path) -> RestPosture:
    """Load a :class:`RestPosture` (CheckpointError for another kind or version)."""
    from vmtorch.utils import load_checkpoint

    payload = load_checkpoint(path, kind=CHECKPOINT_KIND, version=CHECKPOINT_VERSION)
    c = dict(payload["config"]["model"]["gmm"])
    dtype = getattr(torch, c.pop("dtype"))
    gmm = GaussianMixture(c.pop("n_components"), c.pop("n_features"), batch_shape=c.pop("batch_shape"), dtype=dtype, **c)
    model = RestPosture(gmm, np.zeros(9))
    model.load_state_dict(payload["state_dict"])
    return model


def fit_rest_posture_task(cfg) -> tuple[dict, dict]:
    """Task ``rest_posture`` (``configs/task/rest_posture.yaml``): run the obstacle demonstrations on the iCub
    (or load ``data=<demos.npz>``), fit ``P(q, x)`` by EM, write ``<ckpt_dir>/rest_posture.pt``, report the
    held-out GMR error of ``E[q | x]`` against the demonstrated postures (demos split by ``test_every``)."""
    from omegaconf import OmegaConf

    from vmtorch.data.obstacle_demos import generate_obstacle_demos, load_obstacle_demos, save_obstacle_demos
    from vmtorch.models.training import checkpoint_path, output_dir

    t = cfg.task
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    if str(cfg.data) == "generate":
        demos = generate_obstacle_demos(OmegaConf.to_container(t.demos, resolve=True), seed=int(cfg.seed))
        save_obstacle_demos(out / "obstacle_demos.npz", demos)
    else:
        from hydra.utils import to_absolute_path

        demos = load_obstacle_demos(to_absolute_path(str(cfg.data)))
    q, x, d = demos["q"], demos["x"], demos["demo"]
    test = (d % int(t.test_every)) == 0 if int(t.test_every) > 0 else np.zeros(len(d), bool)
    train = ~test
    X = torch.as_tensor(np.hstack([q, x])[train], dtype=torch.float64)
    gmm = GaussianMixture(int(t.n_components), NQ + 3, dtype=torch.float64, reg_covar=float(t.reg_covar),
                          max_iter=int(t.max_iter), n_init=int(t.n_init))
    gmm.fit(X, seed=int(cfg.seed))
    model = RestPosture(gmm, demos["passing_hand"])
    metrics = {"n_demos": int(len(np.unique(d))), "n_samples": int(train.sum()),
               "fit_log_likelihood": float(gmm.fit_log_likelihood_)}
    if test.any():
        err = np.degrees(np.abs(model.predict(x[test]) - q[test]))
        metrics.update({f"test_abs_err_deg_{n}": float(np.median(err[:, i])) for i, n in enumerate(Q_NAMES)})
        metrics["n_test_samples"] = int(test.sum())
    path = checkpoint_path(cfg, "rest_posture.pt")
    path.parent.mkdir(parents=True, exist_ok=True)
    save_rest_posture(path, model, OmegaConf.to_container(t, resolve=True))
    metrics.update({f"passing_hand_deg_{i}": float(v) for i, v in enumerate(np.degrees(model.passing_hand))})
    print(f"[rest_posture] {metrics}")
    return metrics, {"model": model, "checkpoint": str(path)}
