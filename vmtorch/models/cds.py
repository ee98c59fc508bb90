"""Coupled Dynamical Systems (CDS) for eye-arm-hand coordination (thesis 3.2.2, Algorithm 1).

Five blocks, control flowing master -> slave only::

    eye DS  P(xi_e_dot, xi_e)  ->  eye-arm coupling P(Psi_e(xi_e), xi_a)  ->  arm DS  P(xi_a_dot, xi_a)
            ->  arm-hand coupling P(Psi_a(xi_a), xi_h)  ->  hand DS  P(xi_h_dot, xi_h)

The three DS are SEDS models (:class:`vmtorch.models.seds.SEDS`, globally asymptotically stable at 0 by
construction); the two couplings are Gaussian mixtures fitted by EM (:class:`vmtorch.models.gmm.GaussianMixture`)
over ``[Psi(master), slave]``. One step of Algorithm 1 (time step ``dt``)::

    xi_e  <- xi_e + f_e(xi_e) dt                                             (Eq. 3.5, eye DS)
    xi_a~ = beta_a E[xi_a | Psi_e(xi_e)]                                     (GMR of the eye-arm coupling)
    xi_a  <- xi_a + alpha_a f_a(xi_a - xi_a~) dt                             (arm DS on the offset)
    xi_h~ = beta_h E[xi_h | Psi_a(xi_a)]                                     (GMR of the arm-hand coupling)
    xi_h  <- xi_h + alpha_h f_h(xi_h - xi_h~) dt                             (hand DS)

``alpha`` scales the slave's speed, ``beta`` the amplitude of its desired state (thesis: both 1). Coupling
functions ``Psi`` (3.3.1): ``norm`` (``|xi|``, the thesis' choice), ``horizontal`` (``xi^1``), ``vertical``
(``xi^2``) and ``full`` (``xi`` itself).

States (``vmtorch.data.demos``): ``xi_e`` (2) retinal error in the right camera [px], ``xi_a`` (3) palm minus
grasp position in the target frame [m], ``xi_h`` (9) hand motors minus the grasp configuration [rad]
(:data:`STATE_REPRESENTATION`, chapter 3). The state dimensions follow the blocks: the joint-space CDS of chapter 4
(:data:`JOINT_STATE_REPRESENTATION`, dims (6, 7, 9): head joints minus the gaze target joints, arm joints minus
the reach target joints, hand motors minus the grasp configuration; ``vmtorch.models.cds_joint_training``) is the
same class with ``full`` couplings.

Virtual lesions (thesis 4.4.2): :meth:`CDS.with_lesion` returns a model whose named coupling block is removed
(its desired slave state is 0, so the slave DS runs on its own). The efference copy of the gaze state that the
eye-arm coupling reads can be perturbed per step (``efference=`` of :meth:`CDS.step`, the TMS-like pulse of the
prediction in 4.4.4).

:meth:`CDS.step` / :meth:`CDS.rollout` are batched over B scenes and differentiable with respect to every GMM
parameter and alpha/beta (they go through :func:`vmtorch.models.gmm.gmr`); :meth:`CDS.frozen` returns a
:class:`FrozenCDS` with precomputed :class:`~vmtorch.models.gmm.GMRPlan` s (same maths, no parameter gradients)
for the control loop and for high-throughput kinematic rollouts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from vmtorch.models.gmm import GaussianMixture, GMRPlan, gmr
from vmtorch.models.seds import SEDS

__all__ = ["CDS", "FrozenCDS", "CDSRollout", "COUPLINGS", "LESIONS", "coupling", "coupling_dim",
           "STATE_REPRESENTATION", "JOINT_STATE_REPRESENTATION", "save_cds", "load_cds", "CHECKPOINT_KIND",
           "CHECKPOINT_VERSION"]

CHECKPOINT_KIND = "cds"
CHECKPOINT_VERSION = 1
COUPLINGS = ("norm", "horizontal", "vertical", "full")
# What the state vectors mean; stored in checkpoints and checked when a controller loads one.
STATE_REPRESENTATION = {
    "xi_e": "retinal_error_right_camera_px",
    "xi_a": "palm_minus_grasp_target_frame_m",
    "xi_h": "hand_motors_minus_grasp_rad",
    "dims": [2, 3, 9],
}
# The joint-space CDS of thesis 4.3.3 (Algorithm 2).
JOINT_STATE_REPRESENTATION = {
    "xi_e": "head_joints_minus_gaze_target_joints_rad",
    "xi_a": "arm_joints_minus_reach_target_joints_rad",
    "xi_h": "hand_motors_minus_grasp_rad",
    "dims": [6, 7, 9],
}
LESIONS = ("eye_arm", "arm_hand")  # coupling blocks that a virtual lesion can remove


def coupling_dim(name: str, d: int) -> int:
    """Dimension of ``Psi(xi)`` for a state of dimension d."""
    if name not in COUPLINGS:
        raise ValueError(f"unknown coupling function {name!r}; expected one of {COUPLINGS}")
    return d if name == "full" else 1


def coupling(name: str, xi: torch.Tensor) -> torch.Tensor:
    """Coupling function ``Psi`` (thesis 3.3.1): xi (B, d) -> (B, m). ``horizontal``/``vertical`` pick the first /
    second coordinate (the horizontal / vertical retinal coordinate of ``xi_e``)."""
    if name == "norm":
        # sqrt(|xi|^2 + tiny): differentiable at xi = 0 (the attractor), |error| <= 1e-12
        return torch.sqrt((xi * xi).sum(-1, keepdim=True) + 1e-24)
    if name == "horizontal":
        return xi[..., 0:1]
    if name == "vertical":
        if xi.shape[-1] < 2:
            raise ValueError("the vertical coupling needs a state of dimension >= 2")
        return xi[..., 1:2]
    if name == "full":
        return xi
    raise ValueError(f"unknown coupling function {name!r}; expected one of {COUPLINGS}")


def _check_lesions(lesions) -> frozenset:
    bad = [b for b in lesions if b not in LESIONS]
    if bad:
        raise ValueError(f"unknown lesion {bad}; the coupling blocks that can be removed are {LESIONS}")
    return frozenset(lesions)


def _check(name: str, x: torch.Tensor, d: int) -> None:
    if not isinstance(x, torch.Tensor) or x.ndim != 2 or x.shape[-1] != d:
        shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
        raise ValueError(f"{name} must have shape (B, {d}), got {shape}")


@dataclass
class CDSRollout:
    """Trajectories of a batched rollout: (B, T+1, d) each, plus the desired slave states (B, T, d)."""

    xi_e: torch.Tensor
    xi_a: torch.Tensor
    xi_h: torch.Tensor
    xi_a_des: torch.Tensor
    xi_h_des: torch.Tensor
    dt: float


class CDS(nn.Module):
    """The five-block CDS (module docstring).

    Args:
        eye, arm, hand: SEDS models of dimension ``dims`` (default 2, 3, 9).
        eye_arm: GaussianMixture over ``[Psi_e(xi_e) (m_e), xi_a (d_a)]``.
        arm_hand: GaussianMixture over ``[Psi_a(xi_a) (m_a), xi_h (d_h)]``.
        psi_e, psi_a: coupling function names (:data:`COUPLINGS`).
        alpha_a, beta_a, alpha_h, beta_h: slave speed / amplitude factors (trainable parameters).
        dims: state dimensions (d_e, d_a, d_h); default: those of the three DS blocks.
        state_representation: what the states mean (stored in checkpoints); default
            :data:`STATE_REPRESENTATION` for dims (2, 3, 9), :data:`JOINT_STATE_REPRESENTATION` for (6, 7, 9).
        lesions: coupling blocks removed (:data:`LESIONS`; see :meth:`with_lesion`).
    """

    def __init__(self, eye: SEDS, arm: SEDS, hand: SEDS, eye_arm: GaussianMixture, arm_hand: GaussianMixture,
                 psi_e: str = "norm", psi_a: str = "norm", alpha_a: float = 1.0, beta_a: float = 1.0,
                 alpha_h: float = 1.0, beta_h: float = 1.0, dims=None, state_representation: dict | None = None,
                 lesions=()):
        super().__init__()
        for name, m in (("eye", eye), ("arm", arm), ("hand", hand)):
            if not isinstance(m, SEDS):
                raise ValueError(f"the {name} DS must be a SEDS, got {m!r}")
        dims = (eye.dim, arm.dim, hand.dim) if dims is None else tuple(int(d) for d in dims)
        if len(dims) != 3:
            raise ValueError(f"dims must hold the three state dimensions (eye, arm, hand), got {dims}")
        for name, m, d in (("eye", eye, dims[0]), ("arm", arm, dims[1]), ("hand", hand, dims[2])):
            if m.dim != d:
                raise ValueError(f"the {name} DS must be a SEDS of dimension {d}, got {m!r}")
        self.dims = dims
        if state_representation is None:
            known = {(2, 3, 9): STATE_REPRESENTATION, (6, 7, 9): JOINT_STATE_REPRESENTATION}
            state_representation = known.get(dims, {"dims": list(dims)})
        if list(state_representation.get("dims", [])) != list(dims):
            raise ValueError(f"state_representation {state_representation} does not match dims {list(dims)}")
        self.state_representation = dict(state_representation)
        self.lesions = _check_lesions(lesions)
        de, da, dh = dims
        self.me, self.ma = coupling_dim(psi_e, de), coupling_dim(psi_a, da)
        for name, g, f in (("eye_arm", eye_arm, self.me + da), ("arm_hand", arm_hand, self.ma + dh)):
            if not isinstance(g, GaussianMixture) or g.n_features != f or len(g.batch_shape) != 0:
                raise ValueError(f"the {name} coupling must be an unbatched GaussianMixture over {f} features "
                                 f"(Psi then slave state), got {g!r}")
        dtypes = {p.dtype for p in (eye.mu, arm.mu, hand.mu, eye_arm.means, arm_hand.means)}
        if len(dtypes) != 1:
            raise ValueError(f"all five blocks must share one dtype, got {sorted(map(str, dtypes))}")
        self.eye, self.arm, self.hand, self.eye_arm, self.arm_hand = eye, arm, hand, eye_arm, arm_hand
        self.psi_e, self.psi_a = psi_e, psi_a
        dt = eye.mu.dtype
        for n, v in (("alpha_a", alpha_a), ("beta_a", beta_a), ("alpha_h", alpha_h), ("beta_h", beta_h)):
            setattr(self, n, nn.Parameter(torch.tensor(float(v), dtype=dt)))

    @property
    def dtype(self) -> torch.dtype:
        return self.eye.mu.dtype

    def with_lesion(self, *blocks: str) -> "CDS":
        """Virtual lesion (thesis 4.4.2): a copy sharing every parameter whose coupling ``blocks`` (``"arm_hand"``,
        ``"eye_arm"``) are removed: their desired slave state is 0, so the slave DS evolves on its own towards its
        attractor. ``with_lesion()`` gives the intact model back."""
        import copy

        out = copy.copy(self)  # shallow: the same sub-modules and parameters
        out.__dict__ = dict(self.__dict__)
        out.lesions = _check_lesions(blocks)
        return out

    # ------------------------------------------------------------------ the blocks (differentiable)
    def desired_arm(self, xi_e: torch.Tensor) -> torch.Tensor:
        """``beta_a E[xi_a | Psi_e(xi_e)]``: xi_e (B, d_e) -> (B, d_a) (0 under an ``eye_arm`` lesion)."""
        if "eye_arm" in self.lesions:
            return xi_e.new_zeros(xi_e.shape[0], self.dims[1])
        g = self.eye_arm
        x = coupling(self.psi_e, xi_e)
        return self.beta_a * gmr(g.log_priors, g.means, g.scale_tril, list(range(self.me)), x)

    def desired_hand(self, xi_a: torch.Tensor) -> torch.Tensor:
        """``beta_h E[xi_h | Psi_a(xi_a)]``: xi_a (B, d_a) -> (B, d_h) (0 under an ``arm_hand`` lesion)."""
        if "arm_hand" in self.lesions:
            return xi_a.new_zeros(xi_a.shape[0], self.dims[2])
        g = self.arm_hand
        x = coupling(self.psi_a, xi_a)
        return self.beta_h * gmr(g.log_priors, g.means, g.scale_tril, list(range(self.ma)), x)

    def step(self, xi_e: torch.Tensor, xi_a: torch.Tensor, xi_h: torch.Tensor, dt: float,
             efference: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """One cycle of Algorithm 1 for B scenes: (B, d_e), (B, d_a), (B, d_h) -> dict of next states, desired slave
        states and velocities (all (B, .)). Differentiable in every parameter.

        ``efference`` (B, d_e): an offset added to the efference copy of the gaze state that the eye-arm coupling
        reads (the gaze itself is not changed): the TMS-like perturbation of thesis 4.4.4."""
        self._check_states(xi_e, xi_a, xi_h)
        xi_e_dot = self.eye(xi_e)
        xi_e = xi_e + xi_e_dot * dt
        xi_a_des = self.desired_arm(xi_e if efference is None else xi_e + efference)
        xi_a_dot = self.alpha_a * self.arm(xi_a - xi_a_des)
        xi_a = xi_a + xi_a_dot * dt
        xi_h_des = self.desired_hand(xi_a)
        xi_h_dot = self.alpha_h * self.hand(xi_h - xi_h_des)
        xi_h = xi_h + xi_h_dot * dt
        return {"xi_e": xi_e, "xi_a": xi_a, "xi_h": xi_h, "xi_a_des": xi_a_des, "xi_h_des": xi_h_des,
                "xi_e_dot": xi_e_dot, "xi_a_dot": xi_a_dot, "xi_h_dot": xi_h_dot}

    def _check_states(self, xi_e, xi_a, xi_h) -> None:
        for n, x, d in zip(("xi_e", "xi_a", "xi_h"), (xi_e, xi_a, xi_h), self.dims):
            _check(n, x, d)
        if not (xi_e.shape[0] == xi_a.shape[0] == xi_h.shape[0]):
            raise ValueError(f"batch sizes differ: {xi_e.shape[0]}, {xi_a.shape[0]}, {xi_h.shape[0]}")

    def rollout(self, xi_e0: torch.Tensor, xi_a0: torch.Tensor, xi_h0: torch.Tensor, dt: float, n_steps: int,
                efference=None) -> CDSRollout:
        """Kinematic plant (the commanded states are reached): iterate :meth:`step` ``n_steps`` times for B scenes.
        ``efference``: None, or (B, n_steps, d_e) offsets of the gaze efference copy per step (:meth:`step`).
        Differentiable (use :meth:`frozen` for speed when no gradient is needed)."""
        return _rollout(self.step, xi_e0, xi_a0, xi_h0, dt, n_steps, self.dims, efference)

    @torch.no_grad()
    def frozen(self) -> "FrozenCDS":
        """Fast copy for control and throughput (precomputed GMR plans); rebuild after changing parameters."""
        return FrozenCDS(self)

    # ------------------------------------------------------------------ checkpoints
    def model_config(self) -> dict[str, Any]:
        return {
            "eye": self.eye.model_config(), "arm": self.arm.model_config(), "hand": self.hand.model_config(),
            "eye_arm": self.eye_arm.model_config(), "arm_hand": self.arm_hand.model_config(),
            "psi_e": self.psi_e, "psi_a": self.psi_a, "state_representation": self.state_representation,
        }


def _rollout(step, xi_e0, xi_a0, xi_h0, dt, n_steps, dims=(2, 3, 9), efference=None) -> CDSRollout:
    if int(n_steps) < 0 or not dt > 0:
        raise ValueError(f"need n_steps >= 0 and dt > 0, got {n_steps}, {dt}")
    if efference is not None and tuple(efference.shape) != (xi_e0.shape[0], int(n_steps), dims[0]):
        raise ValueError(f"efference must have shape (B, n_steps, d_e) = {(xi_e0.shape[0], int(n_steps), dims[0])}, "
                         f"got {tuple(efference.shape)}")
    es, as_, hs, ad, hd = [xi_e0], [xi_a0], [xi_h0], [], []
    e, a, h = xi_e0, xi_a0, xi_h0
    for i in range(int(n_steps)):
        out = step(e, a, h, dt) if efference is None else step(e, a, h, dt, efference=efference[:, i])
        e, a, h = out["xi_e"], out["xi_a"], out["xi_h"]
        es.append(e), as_.append(a), hs.append(h), ad.append(out["xi_a_des"]), hd.append(out["xi_h_des"])
    empty = lambda d: xi_e0.new_zeros(xi_e0.shape[0], 0, d)  # noqa: E731
    return CDSRollout(
        xi_e=torch.stack(es, 1), xi_a=torch.stack(as_, 1), xi_h=torch.stack(hs, 1),
        xi_a_des=torch.stack(ad, 1) if ad else empty(dims[1]), xi_h_des=torch.stack(hd, 1) if hd else empty(dims[2]),
        dt=float(dt),
    )


class FrozenCDS:
    """:class:`CDS` with precomputed GMR plans (one matmul per block and query batch); same ``step``/``rollout``
    API and results (to rounding), no gradients with respect to the parameters."""

    def __init__(self, cds: CDS):
        with torch.no_grad():
            self.plans = {
                "eye": cds.eye.frozen(), "arm": cds.arm.frozen(), "hand": cds.hand.frozen(),
                "eye_arm": GMRPlan.build(cds.eye_arm.log_priors, cds.eye_arm.means, cds.eye_arm.scale_tril,
                                         list(range(cds.me))),
                "arm_hand": GMRPlan.build(cds.arm_hand.log_priors, cds.arm_hand.means, cds.arm_hand.scale_tril,
                                          list(range(cds.ma))),
            }
            self.alpha_a, self.beta_a = float(cds.alpha_a), float(cds.beta_a)
            self.alpha_h, self.beta_h = float(cds.alpha_h), float(cds.beta_h)
        self.psi_e, self.psi_a, self.dtype = cds.psi_e, cds.psi_a, cds.dtype
        self.dims, self.lesions = cds.dims, cds.lesions

    @torch.no_grad()
    def step(self, xi_e: torch.Tensor, xi_a: torch.Tensor, xi_h: torch.Tensor, dt: float, check: bool = True,
             efference: torch.Tensor | None = None):
        """See :meth:`CDS.step`; ``check=False`` skips the input validation (hot loop)."""
        if check:
            for n, x, d in zip(("xi_e", "xi_a", "xi_h"), (xi_e, xi_a, xi_h), self.dims):
                _check(n, x, d)
            for n, x in (("xi_e", xi_e), ("xi_a", xi_a), ("xi_h", xi_h)):
                if x.dtype != self.dtype:
                    raise ValueError(f"{n} dtype {x.dtype} differs from the model dtype {self.dtype}")
                if not torch.isfinite(x).all():
                    raise ValueError(f"{n} contains NaN/inf")
        P = self.plans
        xi_e_dot = P["eye"](xi_e, check=False)
        xi_e = xi_e + xi_e_dot * dt
        if "eye_arm" in self.lesions:
            xi_a_des = xi_a.new_zeros(xi_a.shape)
        else:
            xi_copy = xi_e if efference is None else xi_e + efference  # efference copy read by the coupling
            xi_a_des = self.beta_a * P["eye_arm"](coupling(self.psi_e, xi_copy), check=False)
        xi_a_dot = self.alpha_a * P["arm"](xi_a - xi_a_des, check=False)
        xi_a = xi_a + xi_a_dot * dt
        if "arm_hand" in self.lesions:
            xi_h_des = xi_h.new_zeros(xi_h.shape)
        else:
            xi_h_des = self.beta_h * P["arm_hand"](coupling(self.psi_a, xi_a), check=False)
        xi_h_dot = self.alpha_h * P["hand"](xi_h - xi_h_des, check=False)
        xi_h = xi_h + xi_h_dot * dt
        return {"xi_e": xi_e, "xi_a": xi_a, "xi_h": xi_h, "xi_a_des": xi_a_des, "xi_h_des": xi_h_des,
                "xi_e_dot": xi_e_dot, "xi_a_dot": xi_a_dot, "xi_h_dot": xi_h_dot}

    @torch.no_grad()
    def rollout(self, xi_e0, xi_a0, xi_h0, dt: float, n_steps: int, efference=None) -> CDSRollout:
        for n, x, d in zip(("xi_e0", "xi_a0", "xi_h0"), (xi_e0, xi_a0, xi_h0), self.dims):
            _check(n, x, d)
        return _rollout(lambda e, a, h, d, efference=None: self.step(e, a, h, d, check=False, efference=efference),
                        xi_e0, xi_a0, xi_h0, dt, n_steps, self.dims, efference)


def save_cds(path, model: CDS, config: dict | None = None, extra: dict | None = None):
    """Self-describing checkpoint (kind ``"cds"``): the five blocks' state_dicts + their configs + alpha/beta."""
    from vmtorch.utils import save_checkpoint

    cfg = {"model": model.model_config(), **({"run": config} if config is not None else {})}
    return save_checkpoint(path, CHECKPOINT_KIND, model.state_dict(), cfg, CHECKPOINT_VERSION, extra)


def load_cds(path, expect_representation: dict | None = None) -> CDS:
    """Load a :class:`CDS` written by :func:`save_cds`.

    Raises ``CheckpointError`` for a wrong kind/version and ``ValueError`` when the checkpoint's state
    representation differs from ``expect_representation`` (default :data:`STATE_REPRESENTATION`, the chapter-3
    CDS; pass :data:`JOINT_STATE_REPRESENTATION` for the joint-space CDS).
    """
    from vmtorch.utils import load_checkpoint

    payload = load_checkpoint(path, kind=CHECKPOINT_KIND, version=CHECKPOINT_VERSION)
    mc = payload["config"]["model"]
    want = STATE_REPRESENTATION if expect_representation is None else expect_representation
    if mc.get("state_representation") != want:
        raise ValueError(f"checkpoint {path} uses the state representation {mc.get('state_representation')}, "
                         f"but {want} is expected: retrain it on demonstrations in this representation")

    def seds(c):
        return SEDS(c["n_components"], c["dim"], eps=c["eps"], dtype=getattr(torch, c["dtype"]))

    def gm(c):
        c = dict(c)
        dtype = getattr(torch, c.pop("dtype"))
        return GaussianMixture(c.pop("n_components"), c.pop("n_features"), batch_shape=c.pop("batch_shape"), dtype=dtype, **c)

    rep = mc["state_representation"]
    model = CDS(seds(mc["eye"]), seds(mc["arm"]), seds(mc["hand"]), gm(mc["eye_arm"]), gm(mc["arm_hand"]),
                psi_e=mc["psi_e"], psi_a=mc["psi_a"], dims=rep["dims"], state_representation=rep)
    model.load_state_dict(payload["state_dict"])
    return model
