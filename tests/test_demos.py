"""Demonstrations (vmtorch.data.demos): human-like features on the simulated iCub, manifest, loader and its errors."""

import json

import numpy as np
import pytest

from vmtorch.data.demos import DEMO_COLUMNS, demo_statistics, generate_demos, load_demos, save_demos


@pytest.fixture(scope="module")
def demos():
    d, info = generate_demos(2, seed=1, progress=False)
    return d, info


def test_demos_are_human_like(demos):
    ds, info = demos
    assert len(ds) == 2 and info["n_draws"] >= 2
    for d in ds:
        assert np.allclose(np.diff(d.t), 1 / 25)  # 25 Hz
        e, a = np.linalg.norm(d.xi_e, axis=1), np.linalg.norm(d.xi_a, axis=1)
        # everything ends at the attractors (the palm at the grasp pose, the hand in the grasp configuration)
        assert e[-1] < 0.5 and a[-1] < 1e-3 and np.abs(d.xi_h[-1]).max() < 1e-3
        # gaze leads: the retinal error is below 30 % of its start before the palm has covered 10 % of its path
        te = d.t[np.argmax(e < 0.3 * e[0])]
        ta = d.t[np.argmax(a < 0.9 * a[0])]
        assert te < ta
        # bell-shaped transport: one speed peak, well inside the movement, speed rising before and falling after
        sp = np.linalg.norm(d.xi_a_dot, axis=1)
        k = int(np.argmax(sp))
        moving = np.flatnonzero(sp > 0.05 * sp[k])
        assert moving[0] < k < moving[-1]
        assert np.all(np.diff(sp[moving[0]:k + 1]) > -0.05 * sp[k]) and np.all(np.diff(sp[k:moving[-1] + 1]) < 0.05 * sp[k])
        # grip aperture: the fingers open first and close on the object at the end (maximum aperture late)
        ap = np.linalg.norm(d.xi_h[:, 4:8], axis=1)
        tau = (d.t[int(np.argmax(ap))] - d.t[moving[0]]) / (d.t[moving[-1]] - d.t[moving[0]])
        assert 0.4 < tau < 0.95
        assert ap.max() > ap[0] + 0.2
    st = demo_statistics(ds)
    assert st["gaze_lead_ms_median"] > 0


def test_demos_are_seeded():
    a, _ = generate_demos(1, seed=5, progress=False)
    b, _ = generate_demos(1, seed=5, progress=False)
    np.testing.assert_array_equal(a[0].xi_a, b[0].xi_a)
    np.testing.assert_array_equal(a[0].xi_h, b[0].xi_h)


def test_save_load_round_trip_npz_csv(demos, tmp_path):
    ds, info = demos
    out = save_demos(tmp_path / "d", ds, info, config={"seed": 1})
    man = json.loads((out / "manifest.json").read_text())
    assert man["columns"] == DEMO_COLUMNS and man["lengths"] == [d.n for d in ds]
    for src in (out, out / "demos.npz", out / "demos.csv"):
        back = load_demos(src)
        assert len(back) == len(ds)
        for x, y in zip(back, ds):
            np.testing.assert_allclose(x.xi_a, y.xi_a, atol=1e-8)
            np.testing.assert_allclose(x.xi_h_dot, y.xi_h_dot, atol=1e-6)
            np.testing.assert_allclose(x.extra["q_arm"], y.extra["q_arm"], atol=1e-8)


def _write_csv(path, cols: dict):
    names = list(cols)
    np.savetxt(path, np.stack([cols[n] for n in names], 1), delimiter=",", header=",".join(names), comments="")


def _minimal(n=10, demos=(0, 1)):
    cols = {"demo": np.repeat(demos, n).astype(float), "t": np.tile(np.arange(n) * 0.04, len(demos))}
    rng = np.random.default_rng(0)
    for k, d in (("xi_e", 2), ("xi_a", 3), ("xi_h", 9)):
        for i in range(d):
            cols[f"{k}_{i}"] = rng.normal(size=n * len(demos))
    return cols


def test_loader_reads_user_csv_without_velocities(tmp_path):
    cols = _minimal()
    _write_csv(tmp_path / "mine.csv", cols)
    ds = load_demos(tmp_path / "mine.csv")
    assert len(ds) == 2 and ds[0].xi_h.shape == (10, 9)
    np.testing.assert_allclose(ds[1].xi_e_dot, np.gradient(ds[1].xi_e, 0.04, axis=0))


@pytest.mark.parametrize("bad, match", [
    ("nan", "NaN"), ("missing", "lacks the columns"), ("order", "consecutive"), ("rate", "constant rate"),
])
def test_loader_errors(tmp_path, bad, match):
    cols = _minimal()
    if bad == "nan":
        cols["xi_a_1"][3] = np.nan
    elif bad == "missing":
        del cols["xi_h_8"]
    elif bad == "order":
        cols["demo"][:5] = 1  # rows of demo 1 appear before and after demo 0
    elif bad == "rate":
        cols["t"][4] += 0.01
    np.savez(tmp_path / "bad.npz", **cols)
    with pytest.raises(ValueError, match=match):
        load_demos(tmp_path / "bad.npz")
    with pytest.raises(FileNotFoundError):
        load_demos(tmp_path / "nothing.npz")


def test_only_the_default_demo_folder_is_generated_when_missing(tmp_path):
    from vmtorch.data.demos import DEFAULT_DEMOS_DIR, ensure_default_demos

    with pytest.raises(FileNotFoundError, match="not found"):
        ensure_default_demos(tmp_path / "elsewhere")  # a user's wrong path is an error, never silently generated
    assert not (tmp_path / "elsewhere").exists()
    assert ensure_default_demos(tmp_path) == tmp_path.resolve()  # an existing path is returned as it is
    assert DEFAULT_DEMOS_DIR.name == "demos" and DEFAULT_DEMOS_DIR.parent.name == "data"


def test_generate_demos_builds_its_robot_from_the_named_robot_config():
    """The demonstrations' robot comes from ``configs/robot/<robot_config>.yaml`` (not the constructor's defaults):
    an unknown name is a clear error that names it."""
    with pytest.raises(FileNotFoundError, match="robot config 'nao'"):
        generate_demos(1, seed=0, robot_config="nao", progress=False)
