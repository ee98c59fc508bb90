"""Double-step saccade adaptation (vmtorch.experiments.saccade_adaptation): a short run adapts (the primary landing
error to the jumped target decreases), the exponential fit recovers a known rate constant, the biretinal error
agrees with the gaze sampler's, bad settings fail clearly."""

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from vmtorch.experiments.saccade_adaptation import (GazeSaccade, biretinal_error, fit_exponential,
                                                    run_saccade_adaptation)

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")


def _cfg(tmp_path, *overrides):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose(config_name="saccade_adaptation",
                       overrides=[f"out_dir={tmp_path}", "progress=false", *overrides])


def test_short_adaptation_run_lowers_the_landing_error(tmp_path):
    # a small region of the workspace (4 cm box, narrow start postures): the map adapts there within tens of
    # saccades (over the whole default workspace it takes hundreds)
    metrics, obj = run_saccade_adaptation(_cfg(tmp_path, "n_trials=40", "plot=false", "targets.size=[0.04,0.04,0.04]",
                                               "start.pitch_deg=[-26,-24]", "start.yaw_deg=[-6,-4]",
                                               "start.vergence_deg=[11,12]"))
    err = np.array([r["landing_error_px"] for r in obj["rows"]])
    # before adaptation the gaze lands where the target was: the error is the jump (2.5 cm in y and z, ~20-30 px)
    assert np.median(err[:5]) > 15.0
    assert np.median(err[-15:]) < 0.5 * np.median(err[:10])
    # the landing error to the FIRST target starts small (the map fixates it), i.e. the saccades were accurate
    assert obj["rows"][0]["landing_error_to_first_target_px"] < 10.0
    assert metrics["update_rate"] > 0.9
    assert (tmp_path / "trials.csv").is_file()


def test_exponential_fit_recovers_a_known_rate_constant():
    rng = np.random.default_rng(0)
    n = np.arange(800)
    y = 0.7 + 0.3 * np.exp(-n / 250.0) + rng.normal(0, 0.01, n.size)
    f = fit_exponential(y)
    assert f["ok"] and f["tau"] == pytest.approx(250.0, rel=0.1)
    assert f["y_inf"] == pytest.approx(0.7, abs=0.01) and f["y0"] == pytest.approx(1.0, abs=0.01)


def test_exponential_fit_of_a_straight_line_is_not_ok():
    """A slow linear drift drives tau to its bound; its extrapolated asymptote must not be reported as a fit."""
    n = np.arange(60)
    f = fit_exponential(0.83 + 0.001 * n)
    assert not f["ok"]


def test_biretinal_error_matches_the_gaze_sampler():
    from vmtorch.models.imle_training import sample_gaze_kinematic
    from vmtorch.sim.kinematics import ICubKinematics

    kin = ICubKinematics(dtype=torch.float64)
    d = sample_gaze_kinematic(20, 5, kin=kin)
    xi, z = biretinal_error(kin, torch.as_tensor(d["target"]), torch.as_tensor(d["q_c"]))
    np.testing.assert_allclose(xi.numpy(), d["xi"], atol=1e-9)
    assert (z > 0).all()


def test_open_loop_gaze_ds_saccade_lands_on_its_target():
    """The joint-space gaze DS executes the saccade without any visual input and converges to q_t."""
    from vmtorch.models.cds import JOINT_STATE_REPRESENTATION, load_cds

    sac = GazeSaccade(load_cds("checkpoints/cds_joint.pt", expect_representation=JOINT_STATE_REPRESENTATION))
    q_c = np.radians([-25.0, 0.0, 5.0, -10.0, 2.0, 12.0])
    q_t = np.radians([-15.0, 0.0, -10.0, -5.0, -4.0, 9.0])
    q, n = sac(q_c, q_t)
    assert 5 < n < sac.max_steps and np.abs(q - q_t).max() < 1e-4 and q[1] == 0.0


def test_bad_settings_fail_clearly(tmp_path):
    with pytest.raises(ValueError, match="step.mode"):
        run_saccade_adaptation(_cfg(tmp_path, "n_trials=20", "step.mode=sideways"))
    with pytest.raises(ValueError, match="at least 10"):
        run_saccade_adaptation(_cfg(tmp_path, "n_trials=3"))
