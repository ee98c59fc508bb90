"""The eye/neck split rule shared by the gaze map's saccade targets and the gaze-arm data's fixations: the sign of
its azimuth part (``version_sign``), in the kinematic sampler and in the fixation solver."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vmtorch.models.imle_training import sample_gaze_kinematic
from vmtorch.sim.fixation import Fixator
from vmtorch.sim.kinematics import ICubKinematics

F64 = torch.float64
K = 0.3 / 0.7  # eye_share 0.3


def _azimuth(kin, q) -> np.ndarray:
    """Azimuth of the fixation point seen from the head (radians, positive to the robot's right)."""
    p = kin.fixation_point(torch.zeros(len(q), 3, dtype=F64), torch.as_tensor(q, dtype=F64))
    return np.arctan2(p[:, 1].numpy(), -p[:, 0].numpy())


def test_neck_yaw_and_version_turn_the_gaze_to_opposite_sides():
    """The fact behind version_sign: so ``version = +k yaw`` counter-rotates the eyes, ``-k yaw`` shares the turn."""
    kin = ICubKinematics(dtype=F64)
    rest = [0, 0, 0, 0, 0, 0.3]
    az = _azimuth(kin, [rest, [0, 0, 0.3, 0, 0, 0.3], [0, 0, 0, 0, 0.3, 0.3]])
    assert az[1] < az[0] - 0.2 and az[2] > az[0] + 0.2
    yaw = 0.5
    share, counter = _azimuth(kin, [[0, 0, yaw, 0, -K * yaw, 0.3], [0, 0, yaw, 0, K * yaw, 0.3]])
    neck_only = _azimuth(kin, [[0, 0, yaw, 0, 0, 0.3]])[0]
    assert abs(share) > abs(neck_only) > abs(counter)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_sampler_postures_follow_the_signed_rule(sign):
    d = sample_gaze_kinematic(400, seed=5, chunk=2000, start="fixation", version_sign=sign)
    for q in (d["q_t"], d["q_c"]):
        assert np.allclose(q[:, 3], K * q[:, 0]) and np.allclose(q[:, 4], sign * K * q[:, 2])
    with pytest.raises(ValueError, match="version_sign"):
        sample_gaze_kinematic(5, seed=0, version_sign=0.5)


def test_the_shared_turn_reaches_further_than_the_counter_rotation():
    kin = ICubKinematics(dtype=F64)
    az = {s: np.abs(_azimuth(kin, sample_gaze_kinematic(600, seed=6, chunk=3000, version_sign=s)["q_t"])).max()
          for s in (1.0, -1.0)}  # fmt: skip
    assert az[-1.0] > 0.8 and az[-1.0] > az[1.0] + 0.25


def test_fixator_exact_split_holds_the_rule_or_fails_at_a_limit():
    kin = ICubKinematics(dtype=F64)
    g = torch.Generator().manual_seed(2)
    pts = torch.stack([-0.25 - 0.15 * torch.rand(12, generator=g, dtype=F64),   # in front
                       -0.05 + 0.3 * torch.rand(12, generator=g, dtype=F64),    # mostly to the right (the arm's side)
                       0.05 + 0.3 * torch.rand(12, generator=g, dtype=F64)], 1)  # fmt: skip
    soft = Fixator(kin, version_sign=-1.0).solve(pts, torch.zeros(3))
    exact = Fixator(kin, version_sign=-1.0, exact_split=True).solve(pts, torch.zeros(3))
    assert bool(soft.success.all())  # the soft split relaxes where the rule leaves the limits
    q, ok = exact.q_head.numpy(), exact.success.numpy()
    assert ok.sum() >= 6 and float(exact.error_px[exact.success].max()) < 0.05
    assert np.allclose(q[ok, 3], K * q[ok, 0], atol=1e-12) and np.allclose(q[ok, 4], -K * q[ok, 2], atol=1e-12)
    assert all(exact.reason[b] == "at_joint_limit" for b in np.flatnonzero(~ok))
    qs = soft.q_head.numpy()  # where the rule is feasible, the soft split finds it too
    assert np.allclose(qs[ok, 4], -K * qs[ok, 2], atol=2e-3)
    with pytest.raises(ValueError, match="version_sign"):
        Fixator(kin, version_sign=2.0)
