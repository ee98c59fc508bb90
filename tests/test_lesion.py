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


def test_grip_profiles_coupled_open_lesioned_do_not(model):
    from vmtorch.data.demos import ensure_default_demos, load_demos
    from vmtorch.experiments.lesion import GripAperture, grip_profiles, mga_statistics
    from vmtorch.models.cds_joint_training import joint_space_demos
    from vmtorch.sim.hand import hand_posture

    demos = joint_space_demos(load_demos(ensure_default_demos("data/demos")))[-3:]
    ap = GripAperture()
    try:
        # the aperture of the preset postures: open hand wider than the power grasp (an independent sanity check)
        a = ap(np.stack([hand_posture("open"), hand_posture("power_grasp")]))
        assert a[0] > a[1] + 0.02
        rows = grip_profiles(model, demos, hand_posture("power_grasp"), ap, duration_s=2.0)
    finally:
        ap.close()
    st = mga_statistics(rows)
    assert st["opening_rate_coupled"] == 1.0 and st["opening_rate_demo"] == 1.0
    assert st["mga_time_lesioned"] < st["mga_time_coupled"]
    assert 0.5 < st["mga_time_coupled"] <= 1.0
