"""The virtual-lesion switch (vmtorch.models.cds.CDS.with_lesion) and the lesion experiment's grip profiles."""

import numpy as np
import pytest
import torch

from vmtorch.models.cds import JOINT_STATE_REPRESENTATION, load_cds

CKPT = "checkpoints/cds_joint.pt"


@pytest.fixture(scope="module")
def model():
    return load_cds(CKPT, expect_representation=JOINT_STATE_REPRESENTATION)


def _states(B=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [0.2 * torch.randn(B, d, generator=g, dtype=torch.float64) for d in (6, 7, 9)]


def test_arm_hand_lesion_runs_the_hand_ds_on_its_own(model):
    E, A, H = _states()
    les = model.with_lesion("arm_hand")
    out, ref = les.step(E, A, H, 0.01), model.step(E, A, H, 0.01)
    # independent reference: the hand DS alone, xi_h' = xi_h + alpha_h f_h(xi_h) dt (no desired hand state)
    h1 = H + 0.01 * model.alpha_h * model.hand.velocity_direct(H)
    torch.testing.assert_close(out["xi_h"], h1, rtol=1e-9, atol=1e-10)
    assert float(out["xi_h_des"].detach().abs().max()) == 0.0 and float(ref["xi_h_des"].detach().abs().max()) > 1e-3
    # the master blocks are untouched, and so is the intact model (the lesion is a copy sharing the parameters)
    torch.testing.assert_close(out["xi_a"], ref["xi_a"])
    assert model.lesions == frozenset() and les.arm.mu is model.arm.mu
    fz = les.frozen().step(E, A, H, 0.01)
    torch.testing.assert_close(fz["xi_h"], out["xi_h"].detach(), rtol=1e-9, atol=1e-10)
    assert model.with_lesion("arm_hand").with_lesion().lesions == frozenset()


def test_eye_arm_lesion_and_bad_names(model):
    E, A, H = _states(seed=1)
    out = model.with_lesion("eye_arm").frozen().step(E, A, H, 0.01)
    a1 = A + 0.01 * model.alpha_a * model.arm.velocity_direct(A)
    torch.testing.assert_close(out["xi_a"], a1, rtol=1e-9, atol=1e-10)
    with pytest.raises(ValueError, match="unknown lesion"):
        model.with_lesion("arm_eye")


def test_mga_time_threshold_and_argmax_on_an_exponential_opening():
    """An exponential opening (a DS converging to an open attractor) creeps up until the end of the window: its
    argmax is the end, the threshold definition gives the analytic first time within thr of the opening."""
    from vmtorch.experiments.lesion import _aperture_stats

    t = np.linspace(0.0, 2.0, 2001)
    tau, T, thr = 0.25, 1.5, 0.05
    ap = 0.12 + 0.02 * (1.0 - np.exp(-t / tau))
    st = _aperture_stats("x", ap, t, T, thr)
    opening = 0.02 * (1.0 - np.exp(-T / tau))
    t_ref = -tau * np.log(1.0 - (1.0 - thr) * opening / 0.02)
    assert abs(st["mga_time_x"] - t_ref / T) < 2e-3 and st["mga_time_argmax_x"] == 1.0
    assert abs(st["max_opening_m_x"] - opening) < 1e-12
    # a profile that opens and closes: both definitions find the peak (within the threshold's rise)
    bump = 0.12 + 0.02 * np.sin(np.pi * np.clip(t / 1.2, 0, 1)) ** 2
    sb = _aperture_stats("b", bump, t, T, 0.0)
    assert abs(sb["mga_time_b"] - 0.6 / T) < 1e-3 and sb["mga_time_b"] == sb["mga_time_argmax_b"]
    with pytest.raises(ValueError, match="mga_threshold"):
        from vmtorch.experiments.lesion import grip_profiles

        grip_profiles(None, [], None, None, mga_threshold=1.0)


def test_lesioned_hand_opens_and_peaks_earlier_than_the_coupled_one(model):
    """The shipped checkpoint (hand DS towards the pre-grasp aperture): both hands open from the relaxed start, the
    lesioned one earlier and more steeply (Rand et al. 2000 / thesis Fig. 4.4), the coupled one paced by the arm."""
    from vmtorch.data.demos import ensure_default_demos, load_demos
    from vmtorch.experiments.lesion import GripAperture, grip_profiles, mga_statistics
    from vmtorch.models.cds_joint_training import joint_space_demos
    from vmtorch.sim.hand import hand_posture

    demos = joint_space_demos(load_demos(ensure_default_demos("data/demos")), hand_attractor="mga")[-3:]
    ap = GripAperture()
    try:
        # the aperture of the preset postures: open hand wider than the power grasp (an independent sanity check)
        a = ap(np.stack([hand_posture("open"), hand_posture("power_grasp")]))
        assert a[0] > a[1] + 0.02
        rows = grip_profiles(model, demos, None, ap, duration_s=3.0)
    finally:
        ap.close()
    st = mga_statistics(rows)
    assert st["opening_rate_coupled"] == 1.0 and st["opening_rate_lesioned"] == 1.0 and st["opening_rate_demo"] == 1.0
    assert st["mga_earlier_in_lesioned_rate"] == 1.0
    assert st["mga_time_lesioned"] < st["mga_time_coupled"] - 0.1
    assert 0.5 < st["mga_time_coupled"] <= 1.0
    for r in rows:  # steeper: the lesioned grip is ahead of the coupled one over the first half of the transport
        half = r["t_norm"] <= 0.5
        assert np.all(r["aperture_pct_lesioned"][half] >= r["aperture_pct_coupled"][half] - 1.0)
        # the demonstration itself opens and then closes on the object (its maximum is a real peak)
        assert r["aperture_demo"][-1] < r["aperture_demo"].max() - 0.05
