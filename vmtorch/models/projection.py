"""Learned projection of workspace points to the image planes (thesis 5.2.1, Eq. 5.1).

``p_i = f_i(c)``, ``c = [x; q]`` (12): a root-frame point ``x`` (3, m) and the "proj" joints ``q`` (9, rad: torso 3 +
head 6, ``docs/conventions.md``) -> the pixel ``p_i`` (2, px) in camera ``i`` (left, right). The thesis found two
hidden layers of 25 tanh units with a linear output layer best (grid search, 5.2.1); inputs and outputs are
normalised to zero mean and unit variance. Here the normalisation statistics are registered buffers of the module,
so ``state_dict()`` carries them and the network is a plain function of raw units.

:class:`ProjectionNet` is one camera's ``f_i``; :class:`StereoProjectionNet` holds both and projects point sets
(e.g. a planned palm path, Eq. 5.6) through both cameras in one call. The exact kinematic + pinhole reference is
:meth:`vmtorch.sim.kinematics.ICubKinematics.projection_map`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from torch import nn

from vmtorch.utils import CheckpointError, load_checkpoint, save_checkpoint

__all__ = [
    "ProjectionNet",
    "StereoProjectionNet",
    "make_mlp",
    "save_projection",
    "load_projection",
    "PROJECTION_KIND",
    "PROJECTION_VERSION",
]

PROJECTION_KIND = "projection"
PROJECTION_VERSION = 1
SIDES = ("left", "right")

_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "sigmoid": nn.Sigmoid, "elu": nn.ELU, "gelu": nn.GELU}


def make_mlp(n_in: int, n_out: int, hidden: Sequence[int], activation: str = "tanh") -> nn.Sequential:
    """Feed-forward net ``n_in -> hidden... -> n_out``: ``activation`` after every hidden layer, linear output."""
    if activation not in _ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; expected one of {sorted(_ACTIVATIONS)}")
    hidden = [int(h) for h in hidden]
    if any(h < 1 for h in hidden):
        raise ValueError(f"hidden layer sizes must be >= 1, got {hidden}")
    layers: list[nn.Module] = []
    d = int(n_in)
    for h in hidden:
        layers += [nn.Linear(d, h), _ACTIVATIONS[activation]()]
        d = h
    layers.append(nn.Linear(d, int(n_out)))
    return nn.Sequential(*layers)


def _check_tensor(name: str, t: Any, last: int) -> None:
    if not isinstance(t, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor (..., {last}), got {type(t).__name__}")
    if t.ndim < 1 or t.shape[-1] != last:
        raise ValueError(f"{name} must have shape (..., {last}), got {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name} holds NaN or inf values")


class ProjectionNet(nn.Module):
    """One camera's learned projection map ``f_i`` (thesis Eq. 5.1): ``c = [x (3, m); q (9, rad)] -> p (2, px)``.

    Args:
        hidden: hidden layer sizes (thesis best: ``(25, 25)``).
        activation: hidden transfer function (thesis: ``tanh``; the output layer is linear).
    Buffers:
        c_mean, c_std (12,), p_mean, p_std (2,): normalisation (zero mean, unit variance, thesis 5.2.1), set from the
        training split by :meth:`fit_normalization`; c_min, c_max (12,): the training range (:meth:`out_of_range`).
    """

    n_in = 12
    n_out = 2

    def __init__(self, hidden: Sequence[int] = (25, 25), activation: str = "tanh"):
        super().__init__()
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = str(activation)
        self.net = make_mlp(self.n_in, self.n_out, self.hidden, self.activation)
        self.register_buffer("c_mean", torch.zeros(self.n_in))
        self.register_buffer("c_std", torch.ones(self.n_in))
        self.register_buffer("p_mean", torch.zeros(self.n_out))
        self.register_buffer("p_std", torch.ones(self.n_out))
        self.register_buffer("c_min", torch.full((self.n_in,), -float("inf")))
        self.register_buffer("c_max", torch.full((self.n_in,), float("inf")))

    @torch.no_grad()
    def fit_normalization(self, C: torch.Tensor, P: torch.Tensor, min_std: float = 1e-6) -> None:
        """Set the normalisation buffers from training inputs ``C`` (N, 12) and pixels ``P`` (N, 2)."""
        _check_tensor("C", C, self.n_in)
        _check_tensor("P", P, self.n_out)
        if C.ndim != 2 or P.ndim != 2 or C.shape[0] != P.shape[0] or C.shape[0] < 2:
            raise ValueError(f"need C (N, 12) and P (N, 2) with the same N >= 2, got {tuple(C.shape)}, {tuple(P.shape)}")
        C, P = C.to(self.c_mean), P.to(self.p_mean)
        self.c_mean.copy_(C.mean(0))
        self.c_std.copy_(C.std(0).clamp_min(min_std))  # a constant input column (e.g. torso fixed) stays finite
        self.p_mean.copy_(P.mean(0))
        self.p_std.copy_(P.std(0).clamp_min(min_std))
        self.c_min.copy_(C.min(0).values)
        self.c_max.copy_(C.max(0).values)

    def normalized(self, c: torch.Tensor) -> torch.Tensor:
        """Network output in normalised pixel units (..., 2) for raw inputs ``c`` (..., 12) (the training loss)."""
        return self.net((c - self.c_mean) / self.c_std)

    def forward(self, c: torch.Tensor) -> torch.Tensor:
        """Pixels ``p`` (..., 2) of ``c = [x; q]`` (..., 12), Eq. 5.1. Raw units in and out."""
        return self.normalized(c) * self.p_std + self.p_mean

    def loss(self, c: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """Training loss: mean squared error in normalised pixel units (thesis 5.2.1, MSE on normalised data)."""
        return ((self.normalized(c) - (p - self.p_mean) / self.p_std) ** 2).mean()

    def out_of_range(self, c: torch.Tensor, tol: float = 0.0) -> torch.Tensor:
        """(...,) bool: inputs with any entry outside the training range ``[c_min - tol, c_max + tol]``."""
        return ((c < self.c_min - tol) | (c > self.c_max + tol)).any(-1)


class StereoProjectionNet(nn.Module):
    """Both cameras' projection networks ``f_left``, ``f_right`` (Eq. 5.1), with a batched point projection (Eq. 5.6).

    ``nets["left"]``, ``nets["right"]`` are :class:`ProjectionNet`; their architectures may differ.
    """

    def __init__(self, hidden: Sequence[int] = (25, 25), activation: str = "tanh",
                 right_hidden: Sequence[int] | None = None):  # fmt: skip
        super().__init__()
        self.nets = nn.ModuleDict({
            "left": ProjectionNet(hidden, activation),
            "right": ProjectionNet(hidden if right_hidden is None else right_hidden, activation),
        })  # fmt: skip

    def __getitem__(self, side: str) -> ProjectionNet:
        if side not in SIDES:
            raise KeyError(f"side must be 'left' or 'right', got {side!r}")
        return self.nets[side]

    def project(self, points: torch.Tensor, q: torch.Tensor, check_range: bool = False) -> torch.Tensor:
        """Pixels of root-frame points in both cameras, Eq. 5.6.

        Args:
            points: (N, 3) or (B, N, 3) root-frame points [m] (e.g. a planned palm path).
            q: (9,) or (B, 9) "proj" joints [rad] (torso 3 + head 6), one configuration per batch row.
            check_range: raise ``ValueError`` if any input lies outside the training range.
        Returns:
            (N, 2, 2) or (B, N, 2, 2): ``[..., n, camera (left, right), (u, v)]``.
        """
        _check_tensor("points", points, 3)
        _check_tensor("q", q, 9)
        single = points.ndim == 2
        if single != (q.ndim == 1) or points.ndim not in (2, 3) or (not single and q.shape[0] != points.shape[0]):
            raise ValueError(f"points (N, 3) go with q (9,), points (B, N, 3) with q (B, 9); got "
                             f"{tuple(points.shape)} and {tuple(q.shape)}")  # fmt: skip
        P = points[None] if single else points  # (B, N, 3)
        Q = q[None] if single else q  # (B, 9)
        ref = self.nets["left"].c_mean
        C = torch.cat([P, Q[:, None, :].expand(-1, P.shape[1], -1)], -1).to(ref)  # (B, N, 12)
        out = []
        for side in SIDES:
            net = self.nets[side]
            if check_range:
                bad = net.out_of_range(C)
                if bad.any():
                    b, n = (int(i) for i in bad.nonzero()[0])
                    raise ValueError(f"projection input (batch {b}, point {n}) is outside the {side} network's "
                                     f"training range; c = {C[b, n].tolist()}")  # fmt: skip
            out.append(net(C))  # (B, N, 2)
        uv = torch.stack(out, -2)  # (B, N, 2, 2)
        return uv[0] if single else uv


def save_projection(path: str | Path, model: StereoProjectionNet, config: Mapping[str, Any] | None = None,
                    extra: Mapping[str, Any] | None = None) -> Path:  # fmt: skip
    """Checkpoint of kind ``projection`` (both cameras); the architecture goes into the config."""
    cfg = dict(config or {})
    cfg["architecture"] = {side: {"hidden": list(model[side].hidden), "activation": model[side].activation}
                           for side in SIDES}  # fmt: skip
    return save_checkpoint(path, PROJECTION_KIND, model.state_dict(), cfg, PROJECTION_VERSION, extra)


def load_projection(path: str | Path, map_location: str = "cpu") -> StereoProjectionNet:
    """Load a ``projection`` checkpoint written by :func:`save_projection` (raises ``CheckpointError``)."""
    payload = load_checkpoint(path, kind=PROJECTION_KIND, version=PROJECTION_VERSION, map_location=map_location)
    arch = payload["config"].get("architecture")
    if not arch or set(arch) != set(SIDES):
        raise CheckpointError(f"{path}: projection checkpoint without an architecture for both cameras")
    if arch["left"]["activation"] != arch["right"]["activation"]:
        raise CheckpointError(f"{path}: the two cameras' networks use different activations")
    model = StereoProjectionNet(arch["left"]["hidden"], arch["left"]["activation"], arch["right"]["hidden"])
    model.load_state_dict(payload["state_dict"])
    return model.eval()
