"""LASA loader, trajectory metrics against brute-force references, and the benchmark's plain function."""

from __future__ import annotations

import json
import types

import numpy as np
import pytest

from vmtorch.data import lasa
from vmtorch.experiments.lasa_bench import METRIC_KEYS, dtw_distance, run_lasa_bench, swept_error_area



def test_lasa_has_30_shapes_with_7_demos_ending_at_the_origin():
    names = lasa.lasa_shape_names()
    assert len(names) == 30
    assert {f"Multi_Models_{i}" for i in range(1, 5)} <= set(names)
    assert {"Sshape", "Angle", "heee", "Worm"} <= set(names)
    for name in ("Sshape", "Multi_Models_3"):
        shape = lasa.load_lasa_shape(name)
        assert len(shape.demos) == 7 and shape.dt > 0
        for d in shape.demos:
            assert d.pos.shape == (1000, 2) and d.vel.shape == (1000, 2) and d.t.shape == (1000,)
            assert np.linalg.norm(d.pos[-1]) < 1e-6
            # velocities are the dataset's finite differences of the positions
            np.testing.assert_allclose(d.vel[:-1], np.diff(d.pos, axis=0) / np.diff(d.t)[:, None], atol=1e-6)
        X, Xd = shape.arrays(10, 5)
        assert X.shape == (700, 2) and Xd.shape == (700, 2)
        np.testing.assert_array_equal(X[:100], shape.demos[0].pos[5::10])


def test_lasa_bad_input(monkeypatch):
    with pytest.raises(KeyError, match="unknown LASA shape"):
        lasa.load_lasa_shape("NoSuchShape")
    with pytest.raises(ValueError, match="subsample"):
        lasa.load_lasa_shape("Line").arrays(0)
    # a (fake) dataset whose demos end off the origin: error, or an explicit recorded shift
    demo = types.SimpleNamespace(pos=np.stack([np.linspace(5, 1, 10), np.linspace(3, 2, 10)]),
                                 vel=np.ones((2, 10)), t=np.linspace(0, 1, 10)[None])
    fake = types.SimpleNamespace(NAMES_=["Fake"], DataSet=types.SimpleNamespace(Fake=types.SimpleNamespace(
        dt=0.1, demos=[demo] * 7)))
    monkeypatch.setattr(lasa, "_pylasa", lambda: fake)
    with pytest.raises(ValueError, match="not at the origin"):
        lasa.load_lasa_shape("Fake")
    shape = lasa.load_lasa_shape("Fake", shift_to_target=True)
    np.testing.assert_allclose(shape.shifted_by, np.tile([1.0, 2.0], (7, 1)))
    assert np.allclose(shape.demos[0].pos[-1], 0.0)
    nan_demo = types.SimpleNamespace(pos=demo.pos.copy(), vel=demo.vel, t=demo.t)
    nan_demo.pos[0, 3] = np.nan
    fake.DataSet.Fake.demos = [nan_demo] * 7
    with pytest.raises(ValueError, match="NaN"):
        lasa.load_lasa_shape("Fake", shift_to_target=True)


def _dtw_loop(a, b):
    n, m = len(a), len(b)
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            D[i, j] = np.linalg.norm(a[i - 1] - b[j - 1]) + min(D[i - 1, j], D[i, j - 1], D[i - 1, j - 1])
    return D[n, m]


def test_dtw_matches_a_loop_reference_and_basic_properties():
    rng = np.random.default_rng(0)
    for n, m in ((1, 1), (1, 6), (6, 1), (2, 7), (5, 9), (17, 12), (30, 30)):
        a, b = rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
        assert dtw_distance(a, b) == pytest.approx(_dtw_loop(a, b), rel=1e-12)
    a = rng.normal(size=(20, 2))
    assert dtw_distance(a, a) == 0.0
    assert dtw_distance(a, np.repeat(a, 3, axis=0)) == pytest.approx(0.0, abs=1e-12)  # time warping is free
    with pytest.raises(ValueError):
        dtw_distance(a, np.zeros((0, 2)))


def test_swept_error_area_of_known_shapes():
    t = np.linspace(0, 1, 11)
    demo = np.stack([t, np.zeros_like(t)], 1)
    assert swept_error_area(demo, demo + [0.0, 0.5]) == pytest.approx(0.5)  # 1 x 0.5 rectangle
    assert swept_error_area(demo, demo) == 0.0
    tri = np.stack([t, t], 1)  # diverging from the x axis: triangle of area 1/2
    assert swept_error_area(demo, tri) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        swept_error_area(demo, demo[:-1])


def test_bench_plain_function_on_two_shapes_writes_every_file(tmp_path):
    cfg = {"shapes": ["Line", "Multi_Models_2"], "n_components": 3, "subsample": 50, "max_steps": 8,
           "n_random": 6, "em_n_init": 1, "progress": False, "seed": 3, "eps_rel": 2.0, "t_max_factor": 2.0}
    metrics, objects = run_lasa_bench(cfg, out_dir=tmp_path)
    for f in ("results.json", "results.md", "lasa_grid_seds.png", "lasa_grid_gmr.png", "reproductions.npz",
              "metrics.json", "seds_objective_curves.png"):
        assert (tmp_path / f).is_file() and (tmp_path / f).stat().st_size > 0, f
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results) == {"Line", "Multi_Models_2", "mean"}
    for key in [f"{m}_{k}" for m in ("seds", "gmr") for k in METRIC_KEYS]:
        for name in results:
            assert np.isfinite(results[name][key]), (name, key)
        assert results["mean"][key] == pytest.approx(np.mean([results[s][key] for s in ("Line", "Multi_Models_2")]))
    for name in ("Line", "Multi_Models_2"):
        r = results[name]
        assert r["seds_stable"] and r["seds_reach_rate"] == 1.0  # stable by construction: every rollout reaches
        assert 0.0 <= r["gmr_reach_rate"] <= 1.0 and r["seds_dtw"] > 0 and r["seds_sea"] > 0
        assert r["gmr_plan_max_abs_dev"] < 1e-6 * max(1.0, r["gmr_vrmse"])  # GMRPlan == gmr.GMM.predict
    z = np.load(tmp_path / "reproductions.npz")
    for m in ("seds", "gmr"):
        for name in ("Line", "Multi_Models_2"):
            reached = z[f"{m}__{name}__reached"]
            assert reached.shape == (13,)
            trajs = [z[f"{m}__{name}__{i:03d}"] for i in range(13)]
            np.testing.assert_allclose(trajs[0][0], objects["per_shape"][name]["shape"].demos[0].pos[0], atol=1e-4)
            tol = objects["per_shape"][name]["tol"]
            assert all((np.linalg.norm(tr[-1]) <= tol * (1 + 1e-5)) == bool(r) for tr, r in zip(trajs, reached))
    # the npz lets anyone recompute the metrics: the reach rate from the stored trajectories
    assert results["Line"]["seds_reach_rate"] == pytest.approx(z["seds__Line__reached"].mean())
    md = (tmp_path / "results.md").read_text()
    assert "| Line |" in md and "**mean**" in md
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["seds_all_reached"] is True and saved["n_shapes"] == 2 and saved["n_shapes_available"] == 30


def test_bench_bad_config(tmp_path):
    with pytest.raises(ValueError, match="unknown LASA shape"):
        run_lasa_bench({"shapes": ["Nope"], "progress": False}, out_dir=tmp_path)
    with pytest.raises(ValueError, match="n_random"):
        run_lasa_bench({"shapes": ["Line"], "n_random": 0, "progress": False}, out_dir=tmp_path)


@pytest.mark.slow
def test_bench_all_shapes_every_seds_rollout_reaches(tmp_path):
    """The issue's goal: ``shapes=all`` with the default config; every SEDS rollout of every shape reaches."""
    metrics, _ = run_lasa_bench({"shapes": "all", "progress": False}, out_dir=tmp_path)
    assert metrics["n_shapes"] == 30 and metrics["seds_all_reached"] and metrics["seds_all_certified"]
