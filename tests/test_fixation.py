"""vmtorch.sim.fixation: head joints that put a point on both optical axes.

Reference: reachable points are made as the fixation points of random head postures (the kinematics'
``fixation_point``); the solution is checked in *pybullet* (camera link poses of the loaded URDF), independent of
the torch kinematics the solver uses.
"""

import numpy as np
import pytest
import torch

from vmtorch.sim.camera import CameraIntrinsics, project_np
from vmtorch.sim.fixation import Fixator, fixate
from vmtorch.sim.joints import limits
from vmtorch.sim.kinematics import ICubKinematics


@pytest.fixture(scope="module")
def kin():
    return ICubKinematics(dtype=torch.float64)


@pytest.fixture(scope="module")
def fixator(kin):
    return Fixator(kin)


@pytest.fixture(scope="module")
def world():
    from vmtorch.data.babbling import SimWorld

    w = SimWorld()
    yield w
    w.close()


def _reachable_points(kin, n, seed):
    """Fixation points of random head postures (neck roll 0, vergence >= 5 deg): reachable by construction."""
    rng = np.random.default_rng(seed)
    lo, hi = limits("head")
    lo, hi = lo * 0.8, hi * 0.8
    q = rng.uniform(lo, hi, size=(n, 6))
    q[:, 1] = 0.0
    q[:, 5] = rng.uniform(np.radians(5), hi[5], size=n)
    qt = torch.zeros(n, 3, dtype=torch.float64)
    pts = kin.fixation_point(qt, torch.as_tensor(q))
    return pts, torch.as_tensor(q)


def _pybullet_errors(world, q_torso, q_head, point):
    world.set("torso", q_torso)
    world.set("head", q_head)
    errs = []
    for side in ("left", "right"):
        uv, z, _ = project_np(point, world.camera(side), CameraIntrinsics())
        assert z > 0
        errs.append(np.hypot(uv[0] - 160.0, uv[1] - 120.0))
    return max(errs)


def test_random_reachable_points_are_fixated_within_half_a_pixel(kin, fixator, world):
    pts, _ = _reachable_points(kin, 16, seed=1)
    res = fixator.solve(pts, torch.zeros(3))  # from the geometric initial guess
    assert res.q_head.shape == (16, 6)
    assert bool(res.success.all()), res.reason
    assert float(res.error_px.max()) < 0.05
    lo, hi = limits("head")
    q = res.q_head.numpy()
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    np.testing.assert_allclose(q[:, 1], 0.0)  # neck roll is kept at 0
    for b in range(16):  # independent check in pybullet
        assert _pybullet_errors(world, np.zeros(3), q[b], pts[b].numpy()) < 0.5


def test_redundancy_split_eyes_take_their_share(kin, fixator):
    # targets in the middle of the workspace: no joint limit is active, so the documented split holds exactly
    pts = torch.tensor([[-0.35, 0.05, 0.30], [-0.30, 0.10, 0.25], [-0.40, -0.05, 0.38]], dtype=torch.float64)
    res = fixator.solve(pts, torch.zeros(3))
    assert bool(res.success.all())
    q = res.q_head.numpy()
    k = 0.3 / 0.7
    np.testing.assert_allclose(q[:, 3], k * q[:, 0], atol=2e-3)  # tilt = k * neck pitch
    np.testing.assert_allclose(q[:, 4], k * q[:, 2], atol=2e-3)  # version = k * neck yaw


def test_start_from_current_posture_and_torso_and_single_point(kin, fixator, world):
    pts, q_true = _reachable_points(kin, 4, seed=2)
    q_torso = torch.tensor([0.2, -0.1, 0.3], dtype=torch.float64)
    # a torso rotation moves the head: make the points reachable for this torso by construction
    pts = kin.fixation_point(q_torso.expand(4, 3), q_true)
    res = fixate(pts[0], q_torso, q_head0=torch.zeros(6), fixator=fixator)  # unbatched in, unbatched out
    assert res.q_head.shape == (6,) and bool(res.success) and res.reason == "ok"
    assert _pybullet_errors(world, q_torso.numpy(), res.q_head.numpy(), pts[0].numpy()) < 0.5
    batched = fixator.solve(pts, q_torso, q_true)
    assert bool(batched.success.all())


def test_unreachable_points_fail_explicitly(fixator):
    pts = torch.tensor(
        [
            [0.30, 0.0, 0.35],  # behind the head
            [-0.08, 0.0, 0.347],  # 2.5 cm in front of the eyes: needs far more than the 45 deg vergence limit
            [-0.3, 0.0, -0.5],  # far below: out of the neck pitch + tilt range
        ],
        dtype=torch.float64,
    )
    res = fixator.solve(pts, torch.zeros(3))
    assert not bool(res.success.any())
    assert all(r in ("behind_camera", "at_joint_limit", "not_converged") for r in res.reason)
    assert res.reason[1] == "at_joint_limit"
    assert bool((res.error_px > 0.05).all())
    lo, hi = limits("head")
    assert np.all(res.q_head.numpy() >= lo - 1e-9) and np.all(res.q_head.numpy() <= hi + 1e-9)


def test_bad_inputs_raise(fixator):
    with pytest.raises(ValueError, match="non-finite"):
        fixator.solve(torch.tensor([np.nan, 0.0, 0.3]), torch.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        fixator.solve(torch.zeros(2), torch.zeros(3))
    with pytest.raises(ValueError, match="torso_pitch"):
        fixator.solve(torch.tensor([-0.3, 0.0, 0.3]), torch.tensor([3.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="eyes_vergence"):
        fixator.solve(torch.tensor([-0.3, 0.0, 0.3]), torch.zeros(3), torch.tensor([0, 0, 0, 0, 0, -0.5]))
    with pytest.raises(ValueError, match="eye_share"):
        Fixator(fixator.kin, eye_share=1.0)
    with pytest.raises(ValueError, match="batch"):
        fixator.solve(torch.zeros(3, 3) + torch.tensor([-0.3, 0.0, 0.3]), torch.zeros(2, 3))


def test_default_fixator_accepts_float64_points():
    """Regression: the default Fixator built float32 kinematics and failed on float64 input (einsum dtype)."""
    import torch

    from vmtorch.sim.fixation import fixate

    r = fixate(torch.tensor([-0.3, 0.1, 0.0], dtype=torch.float64), torch.zeros(3, dtype=torch.float64))
    assert bool(r.success) and float(r.error_px) < 0.5
