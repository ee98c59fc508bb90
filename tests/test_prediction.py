"""The TMS-like efference-copy pulse (thesis 4.4.4): the offset reaches the eye-arm coupling only, the arm deviates,
the gaze does not, and the reach still converges."""

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from vmtorch.experiments.prediction import efference_pulse, run_prediction
from vmtorch.models.cds import JOINT_STATE_REPRESENTATION, load_cds

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")


def test_pulse_window_and_zero_pulse_is_the_intact_model():
    e = efference_pulse(2, 10, 0.01, [0, 0, 0, 0.1, 0.2, 0], onset_s=0.03, duration_s=0.02)
    assert e.shape == (2, 10, 6)
    assert e[:, 3:5, 4].eq(0.2).all() and e[:, :3].abs().sum() == 0 and e[:, 5:].abs().sum() == 0
    m = load_cds("checkpoints/cds_joint.pt", expect_representation=JOINT_STATE_REPRESENTATION).frozen()
    g = torch.Generator().manual_seed(0)
    x0 = [0.2 * torch.randn(3, d, generator=g, dtype=torch.float64) for d in (6, 7, 9)]
    a = m.rollout(*x0, 0.01, 10)
    b = m.rollout(*x0, 0.01, 10, efference=torch.zeros(3, 10, 6, dtype=torch.float64))
    torch.testing.assert_close(a.xi_h, b.xi_h)
    c = m.rollout(*x0, 0.01, 10, efference=efference_pulse(3, 10, 0.01, [0, 0, 0, 0.1, 0.1, 0], 0.03, 0.02))
    torch.testing.assert_close(c.xi_e, a.xi_e)  # the gaze itself is not perturbed
    assert (c.xi_a[:, :4] - a.xi_a[:, :4]).abs().max() == 0  # nothing before the pulse ...
    assert (c.xi_a[:, 5] - a.xi_a[:, 5]).abs().max() > 1e-4  # ... the arm deviates after it
    with pytest.raises(ValueError, match="efference"):
        m.rollout(*x0, 0.01, 10, efference=torch.zeros(3, 9, 6, dtype=torch.float64))
    with pytest.raises(ValueError, match="6 head-joint"):
        efference_pulse(1, 5, 0.01, [0.1, 0.1], 0.0, 0.01)


def test_prediction_run_perturbs_the_arm_not_the_gaze(tmp_path):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        cfg = compose(config_name="tms_prediction", overrides=[f"out_dir={tmp_path}", "duration_s=2.0"])
    m, _ = run_prediction(cfg)
    assert m["gaze_deviation_max_rad"] == 0.0
    assert m["palm_deviation_max_m"] > 2e-3 and m["arm_deviation_max_rad"] > 0.01
    assert m["palm_deviation_final_m"] < 1e-3  # stable DS: the perturbed reach still ends at the target
    assert (tmp_path / "tms_prediction.png").is_file()
