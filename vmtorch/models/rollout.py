"""Batched integration of autonomous dynamical systems ``xi_dot = f(xi)`` (thesis Eq. 3.1, Algorithm 1).

``rollout`` integrates many start states at once with explicit Euler (what the thesis' CDS loop does:
``xi <- xi + f(xi) dt``) or classical RK4, and stops each trajectory individually once it is within ``tol``
of the attractor (the origin of the target frame). Finished trajectories are frozen (their remaining
entries repeat the final state) and no longer evaluated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch


@dataclass
class Rollout:
    """Result of :func:`rollout`.

    traj: (B, T+1, d) states at ``t = 0, dt, ..., T dt``; after a trajectory stops, its last state is repeated.
    reached: (B,) bool, the trajectory came within ``tol`` of the attractor.
    n_steps: (B,) int, index of the first state within ``tol`` (``T`` for trajectories that never reached).
    dt: step in time units.
    """

    traj: torch.Tensor
    reached: torch.Tensor
    n_steps: torch.Tensor
    dt: float

    @property
    def times(self) -> torch.Tensor:
        """(T+1,) sample times."""
        return torch.arange(self.traj.shape[1], dtype=self.traj.dtype, device=self.traj.device) * self.dt

    def trajectory(self, i: int) -> torch.Tensor:
        """The i-th trajectory up to (and including) its stopping state: (n_steps[i] + 1, d)."""
        return self.traj[i, : int(self.n_steps[i]) + 1]


def _step(f: Callable, x: torch.Tensor, dt: float, method: str) -> torch.Tensor:
    if method == "euler":
        return x + dt * f(x)
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


@torch.no_grad()
def rollout(
    ds: Callable[[torch.Tensor], torch.Tensor],
    x0: torch.Tensor,
    dt: float,
    n_steps: int | None = None,
    t_max: float | None = None,
    method: str = "euler",
    tol: float | None = None,
    attractor: torch.Tensor | None = None,
    diverge_norm: float | None = None,
) -> Rollout:
    """Integrate ``xi_dot = ds(xi)`` from a batch of start states.

    Args:
        ds: callable (B, d) -> (B, d) (a :class:`~vmtorch.models.seds.SEDS`, or any wrapped regressor).
        x0: (B, d) start states.
        dt: time step (> 0).
        n_steps / t_max: horizon, exactly one of them (``n_steps = ceil(t_max / dt)``).
        method: ``"euler"`` or ``"rk4"``.
        tol: stop a trajectory once ``|xi - attractor| <= tol`` (None: never stop early).
        attractor: (d,) default the origin.
        diverge_norm: optionally stop (as not reached) trajectories whose norm exceeds this value, so that an
            unstable model cannot overflow.

    Returns:
        :class:`Rollout`.
    """
    if not isinstance(x0, torch.Tensor) or x0.ndim != 2:
        raise ValueError(f"x0 must be a (B, d) tensor, got {getattr(x0, 'shape', type(x0))}")
    if not torch.isfinite(x0).all():
        raise ValueError("x0 contains NaN/inf")
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if (n_steps is None) == (t_max is None):
        raise ValueError("give exactly one of n_steps and t_max")
    if n_steps is None:
        n_steps = int(math.ceil(float(t_max) / dt))
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    if method not in ("euler", "rk4"):
        raise ValueError(f"method must be 'euler' or 'rk4', got {method!r}")
    if tol is not None and not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol}")
    B, d = x0.shape
    dev = x0.device
    center = torch.zeros(d, dtype=x0.dtype, device=dev) if attractor is None else attractor.to(x0).reshape(d)
    traj = torch.empty(B, n_steps + 1, d, dtype=x0.dtype, device=x0.device)
    traj[:, 0] = x0
    stop = torch.full((B,), n_steps, dtype=torch.long, device=dev)
    reached = torch.zeros(B, dtype=torch.bool, device=dev)
    active = torch.ones(B, dtype=torch.bool, device=dev)
    if tol is not None:
        done0 = (x0 - center).norm(dim=-1) <= tol
        reached |= done0
        stop[done0] = 0
        active &= ~done0
    x = x0.clone()
    for t in range(1, n_steps + 1):
        idx = active.nonzero().squeeze(-1)
        if idx.numel() == 0:
            traj[:, t:] = x.unsqueeze(1)
            break
        if idx.numel() == B:  # nobody finished yet: no gather/scatter
            xa = _step(ds, x, dt, method)
        else:
            xa = _step(ds, x[idx], dt, method)
        if not torch.isfinite(xa).all():
            raise FloatingPointError(f"the dynamical system returned NaN/inf at step {t}")
        if idx.numel() == B:
            x = xa
        else:
            x[idx] = xa
        traj[:, t] = x
        if tol is not None:
            hit = (xa - center).norm(dim=-1) <= tol
            reached[idx[hit]] = True
            stop[idx[hit]] = t
            active[idx[hit]] = False
        if diverge_norm is not None:
            far = xa.norm(dim=-1) > diverge_norm
            stop[idx[far]] = t
            active[idx[far]] = False
    return Rollout(traj=traj, reached=reached, n_steps=stop, dt=float(dt))
