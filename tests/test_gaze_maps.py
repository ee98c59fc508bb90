"""Gaze / gaze-arm maps (thesis 4.3.2): the kinematic sampler against pybullet, train -> checkpoint -> evaluate round
trips on tiny configs, bad inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from vmtorch.models.imle_training import (
    GAZE_KIND,
    gaze_inverse,
    gaze_io,
    load_map,
    sample_gaze_kinematic,
)
from vmtorch.sim.camera import CameraIntrinsics, project_np
from vmtorch.utils import CheckpointError

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")



@pytest.mark.parametrize("start", ["random", "fixation"])
def test_kinematic_gaze_samples_match_pybullet(start):
    """q_t fixates the target and xi is the target's retinal error at q_c, both measured in pybullet."""
    from vmtorch.sim.robot import ICub

    d = sample_gaze_kinematic(30, seed=3, chunk=500, start=start)
    assert d["xi"].shape == (30, 4) and d["dq"].shape == (30, 6)
    assert np.allclose(d["dq"], d["q_c"] - d["q_t"]) and np.all(d["dq"][:, 1] == 0)
    intr = CameraIntrinsics()
    c = np.array([intr.cx, intr.cy])
    with ICub() as robot:
        for b in range(30):
            robot.reset_joints("head", d["q_t"][b])
            for side in ("left", "right"):
                uv, z, _ = project_np(d["target"][b], robot.camera_pose(side), intr)
                assert z > 0 and np.linalg.norm(uv - c) < 0.06
            robot.reset_joints("head", d["q_c"][b])
            px = [project_np(d["target"][b], robot.camera_pose(s), intr)[0] for s in ("left", "right")]
            assert np.allclose(d["xi"][b], (c[None] - np.stack(px)).reshape(4), atol=1e-3)  # pybullet: float32
    # seeded
    assert np.array_equal(sample_gaze_kinematic(5, seed=3, chunk=500, start=start)["xi"], d["xi"][:5])


def test_fixation_start_postures_follow_the_gaze_strategy():
    """start=fixation: q_c is itself a fixation posture of the split rule (an earlier saccade's end point), so its
    optical axes meet at a point that projects onto both principal points; start=random: q_c is any posture."""
    from vmtorch.sim.kinematics import ICubKinematics

    k = 0.3 / 0.7  # eye_share 0.3
    d = sample_gaze_kinematic(300, seed=4, chunk=2000, start="fixation", split_jitter=(0.0, 0.0))
    for q in (d["q_c"], d["q_t"]):
        assert np.allclose(q[:, 3], k * q[:, 0]) and np.allclose(q[:, 4], k * q[:, 2]) and np.all(q[:, 1] == 0)
    kin = ICubKinematics(dtype=torch.float64)
    q_c = torch.as_tensor(d["q_c"])
    p, ok = kin.fixation_point(torch.zeros(300, 3, dtype=torch.float64), q_c, on_parallel="nan", return_valid=True)
    assert bool(ok.all())
    from vmtorch.models.imle_training import retinal_error_px

    assert float(retinal_error_px(kin, p, q_c).max()) < 0.05
    r = sample_gaze_kinematic(300, seed=4, chunk=2000, start="random", split_jitter=(0.0, 0.0))
    assert np.abs(r["q_c"][:, 3] - k * r["q_c"][:, 0]).max() > 0.1  # arbitrary postures off the split
    with pytest.raises(ValueError, match="start"):
        sample_gaze_kinematic(5, seed=0, start="anywhere")


def _compose(config_name: str, overrides: list[str]):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose(config_name=config_name, overrides=overrides)


def test_gaze_train_checkpoint_evaluate_round_trip(tmp_path):
    from vmtorch.experiments.evaluate import evaluate
    from vmtorch.models.training import train

    cfg = _compose("train", [
        "task=imle_gaze", "data=kinematic", f"ckpt_dir={tmp_path}", f"out_dir={tmp_path / 'train'}",
        "task.kinematic.n_samples=1700", "task.n_test=100", "task.n_curve_eval=40", "task.curve_every=500",
        "task.progress=false", "seed=1", "task.kinematic.dq_max=[0.3,0.3,0.3,0.3,0.2]", "task.kinematic.split_jitter=[0,0]",
    ])  # fmt: skip  # a small domain: the map must learn it from 1.6k samples
    metrics, objects = train(cfg)
    assert (tmp_path / "imle_gaze.pt").is_file() and (tmp_path / "train" / "learning_curve.png").is_file()
    curve = objects["curve"]
    assert [c["n_seen"] for c in curve] == [500, 1000, 1500, 1600]
    # the map learns: error after one saccade shrinks with samples seen and is far below the initial error
    assert curve[-1]["fixation_error_px_median"] < curve[0]["fixation_error_px_median"]
    assert metrics["test_fixation_error_px_median"] < 25.0
    model, payload = load_map(tmp_path / "imle_gaze.pt", GAZE_KIND)
    assert model.K == metrics["n_experts"] and payload["config"]["task"]["name"] == "imle_gaze"
    with pytest.raises(CheckpointError, match="imle_gaze_arm"):
        load_map(tmp_path / "imle_gaze.pt", "imle_gaze_arm")
    # evaluate in pybullet: same model, kinematic targets of another seed
    ecfg = _compose("evaluate", [
        "suite=gaze", f"ckpt={tmp_path / 'imle_gaze.pt'}", f"out_dir={tmp_path / 'eval'}", "suite.n_targets=30",
        "seed=7", "suite.plot=false",
    ])  # fmt: skip
    em, eo = evaluate(ecfg)
    assert (tmp_path / "eval" / "metrics.json").is_file()
    assert em["n_targets"] == 30 and em["fixation_error_px_median"] < 25.0
    assert em["initial_error_px_median"] > 4 * em["fixation_error_px_median"]
    # pybullet measurement vs the map applied directly (torch kinematics): same saccade targets
    r = eo["result"]
    _, q_t, _ = gaze_inverse(model, torch.as_tensor(r["xi"]), torch.as_tensor(r["q_c"]))
    assert np.allclose(q_t.numpy(), r["q_t"], atol=1e-9)
    # adaptation suite on the same checkpoint: the real iCub's intrinsics make the sim-trained map worse
    acfg = _compose("evaluate", [
        "suite=gaze_adapt", f"ckpt={tmp_path / 'imle_gaze.pt'}", f"out_dir={tmp_path / 'adapt'}", "suite.n_test=40",
        "suite.eval_at=[0,200]", "suite.plot=false",
    ])  # fmt: skip
    am, _ = evaluate(acfg)
    assert am["adapted_error_px_at_0"] > am["sim_robot_error_px_median"]
    assert {"adapted_error_px_at_200", "scratch_error_px_at_200"} <= set(am)


def test_gaze_arm_inverse_checks_inputs():
    from vmtorch.models.imle import IMLE
    from vmtorch.models.imle_training import gaze_arm_inverse, gaze_arm_io

    with pytest.raises(ValueError, match="gaze_arm_io"):
        gaze_arm_io(np.zeros((3, 6)), np.zeros((3, 6)))
    m = IMLE(7, 5)
    with pytest.raises(ValueError, match="6 head joints"):
        gaze_arm_inverse(m, torch.zeros(2, 5))
    with pytest.raises(RuntimeError, match="no experts"):
        gaze_arm_inverse(m, torch.zeros(2, 6))


def test_gaze_map_bad_inputs(tmp_path):
    from vmtorch.models.imle import IMLE

    d = sample_gaze_kinematic(300, seed=0, chunk=2000)
    Z, X = gaze_io(d["dq"], d["q_c"], d["xi"])
    assert Z.shape == (300, 10) and X.shape == (300, 4)
    m = IMLE(10, 4, sigma0=0.5).fit(Z, X, batch_size=50)
    q_c = torch.as_tensor(d["q_c"][:2])
    with pytest.raises(ValueError, match="neck roll"):
        gaze_inverse(m, torch.zeros(2, 4), q_c + torch.tensor([0, 0.1, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="NaN"):
        gaze_inverse(m, torch.tensor([[float("nan"), 0, 0, 0]] * 2), q_c)
    with pytest.raises(ValueError, match="gaze_io"):
        gaze_io(d["dq"][:, :5], d["q_c"], d["xi"])
    # a retinal error no babbling sample ever had (10 image widths) is flagged, not answered confidently
    q0 = torch.as_tensor(d["q_c"][[0, 0]])
    _, _, inv = gaze_inverse(m, torch.tensor([[3000.0, 0, 3000.0, 0], list(d["xi"][0])]), q0)
    assert not bool(inv.in_domain[0]) and bool(inv.in_domain[1])


def test_speed_bench_imle_section_runs(tmp_path):
    """The ``imle`` section of scripts/bench_speed.py on a tiny run (shipped maps, 8 babbled targets, short sweeps):
    every solver answers, the metrics the issue names are there, the accuracies are the palm errors measured in
    pybullet, and the matched points follow their definition (cheapest setting at most as far off as IMLE)."""
    import json

    from vmtorch.data.runner import babble
    from vmtorch.experiments.imle_bench import bench_imle, matched_point

    bcfg = _compose("babble", ["dataset=gaze_arm", "n_samples=8", "shard_size=8", "seed=3", f"out_dir={tmp_path / 'ga'}",
                               "progress=false", "plot=false"])  # fmt: skip
    babble(bcfg)
    cfg = _compose("bench_speed", ["sections=[imle]", "repeats=1", f"imle.targets={tmp_path / 'ga'}",
                                   "imle.n_single=4", "imle.n_batched=4", "imle.pk.num_retries=1",
                                   "imle.pybullet_sweep.max_iter=[1,100]", "imle.pybullet_sweep.residual_m=[0.01]",
                                   "imle.pk_sweep.max_iterations=[1]", "imle.pk_sweep.num_retries=[1]",
                                   "imle.n_candidates_sweep=[4]", f"imle.out_dir={tmp_path / 'out'}"])  # fmt: skip
    metrics, rows = bench_imle(cfg, cfg.imle)
    for key in ("imle_vs_pybullet_ik_speedup", "imle_vs_pk_ik_speedup", "imle_vs_pybullet_ik_100it_speedup",
                "imle_vs_pk_ik_default_speedup", "imle_gaze_single_ms", "imle_reach_error_m_median"):  # fmt: skip
        assert np.isfinite(metrics[key]) and metrics[key] > 0, key
    assert metrics["imle_pk_ik_reach_error_m_median"] < 0.01  # the numerical solver reaches the exact target
    assert metrics["imle_pybullet_ik_it1_reach_error_m_median"] > 0.05  # one iteration does not
    assert metrics["imle_reach_error_m_median"] < 0.1
    e_imle = metrics["imle_reach_error_m_median"]
    if metrics["imle_pybullet_ik_matched_found"]:
        assert metrics["imle_pybullet_ik_matched_reach_error_m_median"] <= e_imle
    assert metrics["imle_vs_pybullet_ik_speedup"] == pytest.approx(
        metrics["imle_pybullet_ik_matched_single_ms"] / metrics["imle_single_ms"])
    assert metrics["imle_vs_pybullet_ik_speedup_numpy_api"] == pytest.approx(
        metrics["imle_pybullet_ik_matched_single_ms"] / metrics["imle_numpy_single_ms"])
    assert metrics["imle_numpy_nc16_reach_error_m_median"] == pytest.approx(e_imle)  # the same answers, both APIs
    assert np.isfinite(metrics["imle_numpy_nc4_reach_error_m_median"])
    assert len(rows) == 1 + 2 + 1 + 3 + 1 + 2 + 4 + 2
    curve = json.loads((tmp_path / "out" / "imle_ik_curve.json").read_text())
    assert len(curve["pybullet"]) == 3 and (tmp_path / "out" / "imle_ik_curve.png").is_file()
    # the definition of the matched point, on a made-up curve
    pts = [{"ms": 1.0, "err_m": 0.03}, {"ms": 2.0, "err_m": 0.009}, {"ms": 5.0, "err_m": 0.004}, {"ms": 3.0, "err_m": 0.01}]
    assert matched_point(pts, 0.01) == (pts[1], True)  # the cheapest of those at most 1 cm off
    assert matched_point(pts, 0.001) == (pts[2], False)  # none as accurate: the most accurate, flagged
    with pytest.raises(ValueError, match="at least one"):
        matched_point([], 0.01)


def test_demo_gaze_saccades_with_the_shipped_map(tmp_path):
    """The make-demo entry point: the shipped gaze map fixates kinematic targets (pybullet) to a few pixels."""
    from vmtorch.experiments.gaze_eval import demo_gaze_saccades

    m = demo_gaze_saccades(tmp_path, n_targets=8, seed=1)
    assert m["imle_demo_n_targets"] == 8 and (tmp_path / "imle_saccades.png").is_file()
    assert m["imle_demo_initial_error_px_median"] > 10 * m["imle_demo_fixation_error_px_median"]
    assert m["imle_demo_fixation_error_px_median"] < 4.0
