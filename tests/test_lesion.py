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


def _min_jerk(t, t_s, D, L):
    """Positions (T, 3) of a minimum-jerk movement of length L from t_s to t_s + D along a fixed 3D direction."""
    tau = np.clip((t - t_s) / D, 0.0, 1.0)
    s = L * (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)
    return s[:, None] * (np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5]))[None]


def test_palm_speed_window_finds_onset_and_offset_of_a_bell_shaped_speed_profile():
    """Minimum-jerk reach (bell-shaped speed 30 tau^2 (1 - tau)^2 L/D) between rests: the threshold crossings have a
    closed form, for a fraction of the peak and for a fixed speed; a second sub-movement moves the offset to its end."""
    from vmtorch.experiments.lesion import movement_window

    t = np.linspace(0.0, 2.0, 2001)
    t_s, D, L = 0.4, 1.0, 0.3
    w = movement_window(t, _min_jerk(t, t_s, D, L), frac=0.05)
    tau = (1 - np.sqrt(1 - 4 * np.sqrt(0.05 / 16))) / 2  # 30 tau^2 (1-tau)^2 = 0.05 * 30 / 16
    assert abs(w["onset_s"] - (t_s + tau * D)) < 1e-3 and abs(w["offset_s"] - (t_s + (1 - tau) * D)) < 1e-3
    assert abs(w["peak_s"] - (t_s + D / 2)) < 1e-3 and abs(w["peak_m_s"] - 1.875 * L / D) < 1e-3
    assert w["onset_found"] and w["offset_found"]
    v_abs = 0.01  # m/s: 30 tau^2 (1-tau)^2 L/D = v_abs
    tau_a = (1 - np.sqrt(1 - 4 * np.sqrt(v_abs * D / (30 * L)))) / 2
    wa = movement_window(t, _min_jerk(t, t_s, D, L), abs_m_s=v_abs)
    assert abs(wa["onset_s"] - (t_s + tau_a * D)) < 1e-3 and abs(wa["offset_s"] - (t_s + (1 - tau_a) * D)) < 1e-3
    # a corrective sub-movement after a pause: the movement ends when the palm stays slow (end of the second one)
    P2 = _min_jerk(t, t_s, 0.6, L) + _min_jerk(t, 1.2, 0.5, 0.05)
    w2 = movement_window(t, P2, frac=0.05)
    tau2 = (1 - np.sqrt(1 - 4 * np.sqrt(0.05 * 1.875 * (L / 0.6) / (30 * 0.05 / 0.5)))) / 2
    assert abs(w2["offset_s"] - (1.2 + (1 - tau2) * 0.5)) < 1e-3
    # a path moving from its first sample: onset at the start, flagged
    w3 = movement_window(t[1000:], _min_jerk(t, t_s, D, L)[1000:], frac=0.05)
    assert w3["onset_s"] == t[1000] and not w3["onset_found"] and w3["offset_found"]
    with pytest.raises(ValueError, match="does not move"):
        movement_window(t, np.zeros((len(t), 3)) + 0.1, frac=0.05)
    with pytest.raises(ValueError, match="does not move"):
        movement_window(t, _min_jerk(t, t_s, D, L), abs_m_s=1.0)
    with pytest.raises(ValueError, match="palm_speed_frac"):
        movement_window(t, _min_jerk(t, t_s, D, L), frac=1.5)


def test_closed_loop_mga_timing_on_synthetic_logs():
    """closed_loop_profiles on trial logs with a known palm path and aperture: the argmax MGA in the palm-speed
    base is the analytic normalised time; the statistics pair the conditions by trial."""
    from vmtorch.experiments.lesion import closed_loop_profiles, closed_loop_statistics

    t = np.arange(0, 2.0, 0.04)
    t_s, D, L = 0.2, 1.2, 0.2
    tau = (1 - np.sqrt(1 - 4 * np.sqrt(0.05 / 16))) / 2
    on, off = t_s + tau * D, t_s + (1 - tau) * D

    def trial(i, t_peak):
        ap = 0.12 + 0.02 * np.exp(-0.5 * ((t - t_peak) / 0.15) ** 2)
        xa = np.exp(-t / 0.3)[:, None] * np.ones((1, 7))
        return {"trial": i, "outcome": "success",
                "log": {"t": t, "palm": _min_jerk(t, t_s, D, L), "grip_aperture_m": ap, "xi_a_q": xa}}

    t_c, t_l = on + 0.7 * (off - on), on + 0.4 * (off - on)
    cou = closed_loop_profiles([trial(0, t_c), trial(1, t_c), {"trial": 2, "outcome": "timeout"}])
    les = closed_loop_profiles([trial(0, t_l), trial(1, t_l)])
    assert len(cou) == 2 and len(les) == 2
    assert abs(cou[0]["mga_time_argmax_palm_speed"] - 0.7) < 0.04 and abs(les[0]["mga_time_argmax_palm_speed"] - 0.4) < 0.04
    st = closed_loop_statistics(cou, les)
    assert abs(st["closed_loop_mga_shift_fraction_argmax_palm_speed"] - 0.3) < 0.06
    assert st["closed_loop_mga_earlier_in_lesioned_argmax_rate_palm_speed"] == 1.0 and st["closed_loop_n_coupled"] == 2
    with pytest.raises(ValueError, match="grip_aperture_m"):
        closed_loop_profiles([{"trial": 0, "outcome": "success", "log": {"t": t}}])


def test_shipped_model_lesioned_hand_peaks_earlier_under_both_time_bases(model):
    """Both normalisations (palm speed onset..offset -- the human studies' -- and the joint-space arm error) give
    the lesioned MGA earlier than the coupled one for the held-out start states; the demonstrations' own MGA lies
    in the human range (~60-75 % of the movement) in the palm-speed base, where their delayed arm onset is found."""
    from vmtorch.data.demos import ensure_default_demos, load_demos
    from vmtorch.experiments.lesion import TIME_BASES, GripAperture, grip_profiles, mga_statistics
    from vmtorch.models.cds_joint_training import joint_space_demos

    demos = joint_space_demos(load_demos(ensure_default_demos("data/demos")), hand_attractor="mga")[-3:]
    ap = GripAperture()
    try:
        rows = grip_profiles(model, demos, None, ap, duration_s=3.0, time_base="palm_speed")
    finally:
        ap.close()
    for base in TIME_BASES:
        st = mga_statistics(rows, base)
        assert st[f"mga_earlier_in_lesioned_rate_{base}"] == 1.0, base
        assert st[f"mga_time_lesioned_{base}"] < st[f"mga_time_coupled_{base}"] - 0.1, base
    for r in rows:
        assert r["onset_s_demo"] > 0.1 and r["offset_s_demo"] > r["onset_s_demo"] + 0.5
        assert 0.5 < r["mga_time_argmax_demo_palm_speed"] < 0.85
        assert r["mga_time_coupled"] == r["mga_time_coupled_palm_speed"] and r["time_base"] == "palm_speed"
    with pytest.raises(ValueError, match="time_base"):
        grip_profiles(model, demos, None, None, time_base="wrist")
