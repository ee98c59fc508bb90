"""Babbling: determinism for a seed (1 and 2 workers), resumption without duplicates, exactly n valid samples,
clear errors; each generator's samples checked against an independent reference (torch kinematics for values
read from pybullet, pybullet for values solved on the kinematics, exact projection for segmented pixels)."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from vmtorch.data.runner import BabblingError, babble
from vmtorch.data.shards import ManifestError, ShardError, load_arrays, read_manifest, shard_path


CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _cfg(out, name="peripersonal", n=60, seed=0, workers=1, shard_size=20, **kw):
    ds = {"name": name, **kw.pop("dataset", {})}
    return {"dataset": ds, "n_samples": n, "seed": seed, "workers": workers, "shard_size": shard_size,
            "out_dir": str(out), "progress": False, **kw}  # fmt: skip


@pytest.fixture(scope="module")
def kin():
    from vmtorch.sim.kinematics import ICubKinematics

    return ICubKinematics(dtype=torch.float64)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted peripersonal run (60 samples, 3 shards, 1 worker)."""
    out = tmp_path_factory.mktemp("ref")
    metrics, _ = babble(_cfg(out))
    return out, metrics, load_arrays(out)[0]


# ----------------------------------------------------------------------------------------------- the runner


def test_same_seed_same_arrays_with_one_and_two_workers(reference, tmp_path):
    _, _, ref = reference
    metrics, _ = babble(_cfg(tmp_path / "w2", workers=2))
    assert metrics["workers"] == 2 and metrics["complete"]
    two = load_arrays(tmp_path / "w2")[0]
    assert set(two) == set(ref)
    for k in ref:
        np.testing.assert_array_equal(two[k], ref[k], err_msg=k)
    other = load_arrays(babble(_cfg(tmp_path / "s1", seed=1, n=20))[1]["out_dir"])[0]
    assert not np.allclose(other["q_arm"], ref["q_arm"][:20])  # another seed, other samples


def test_interrupted_run_resumes_without_duplicates(reference, tmp_path):
    _, _, ref = reference
    out = tmp_path / "resume"
    m1, _ = babble(_cfg(out, max_new_shards=1))  # "interrupted" after one shard
    assert not m1["complete"] and m1["n_samples_written"] == 20
    with pytest.raises(ManifestError, match="partial babbling folder"):
        load_arrays(out)
    (out / "shard_00001.npz.tmp").write_bytes(b"half a shard from a killed worker")
    mtime0 = shard_path(out, 0).stat().st_mtime_ns
    m2, _ = babble(_cfg(out))
    assert m2["complete"] and m2["n_samples_new"] == 40  # only the missing shards were generated
    assert shard_path(out, 0).stat().st_mtime_ns == mtime0
    assert not list(out.glob("*.tmp"))
    arrays, manifest = load_arrays(out)  # checks that every sample index occurs exactly once
    np.testing.assert_array_equal(arrays["sample_index"], np.arange(60))
    for k in ref:
        np.testing.assert_array_equal(arrays[k], ref[k], err_msg=k)
    m3, _ = babble(_cfg(out))  # a complete folder: nothing to do
    assert m3["n_samples_new"] == 0 and manifest["status"] == "complete"
    assert not (out / ".babble.lock").exists()
    import os

    (out / ".babble.lock").write_text(str(os.getppid()))  # a live process "is writing" the folder
    with pytest.raises(BabblingError, match="being written by another babbling run"):
        babble(_cfg(out))
    (out / ".babble.lock").write_text("999999999")  # a stale lock of a killed run is taken over
    assert babble(_cfg(out))[0]["complete"]


def test_bad_inputs_give_clear_errors(reference, tmp_path):
    out, _, _ = reference
    with pytest.raises(BabblingError, match="unknown babbling dataset 'nope'"):
        babble(_cfg(tmp_path / "x", name="nope"))
    assert not (tmp_path / "x").exists()
    with pytest.raises(BabblingError, match="another configuration.*differing: seed"):
        babble(_cfg(out, seed=5))  # same folder, other seed
    with pytest.raises(BabblingError, match="differing: setup.generator.torso"):
        babble(_cfg(out, dataset={"torso": "uniform"}))
    with pytest.raises(BabblingError, match="n_samples=60, now n_samples=80"):
        babble(_cfg(out, n=80))
    with pytest.raises(BabblingError, match="n_samples must be a positive integer"):
        babble(_cfg(tmp_path / "y", n=0))
    with pytest.raises(BabblingError, match="unknown config keys"):
        babble(_cfg(tmp_path / "z", dataset={"torso_mode": "zero"}))
    with pytest.raises(ManifestError, match="no manifest.json"):
        load_arrays(tmp_path)


def test_missing_corrupt_or_foreign_shards_are_errors(reference, tmp_path):
    import shutil

    src, _, _ = reference
    bad = tmp_path / "bad"
    shutil.copytree(src, bad)
    shard_path(bad, 1).unlink()
    with pytest.raises(ShardError, match="shard_00001.npz listed in the manifest is missing"):
        load_arrays(bad)
    shard_path(bad, 1).write_bytes(shard_path(bad, 0).read_bytes()[:100])  # truncated
    with pytest.raises(ShardError, match="not a readable shard"):
        load_arrays(bad)
    shutil.copy(shard_path(bad, 0), shard_path(bad, 1))  # a shard holding other samples
    with pytest.raises(ManifestError, match="holds samples"):
        load_arrays(bad)
    shutil.copy(shard_path(src, 1), shard_path(bad, 1))
    shutil.copy(shard_path(src, 1), shard_path(bad, 7))  # stray shard
    with pytest.raises(ManifestError, match="not in the manifest"):
        load_arrays(bad)
    shard_path(bad, 7).unlink()
    man = json.loads((bad / "manifest.json").read_text())
    man["format_version"] = 99
    (bad / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(ManifestError, match="format_version 99"):
        load_arrays(bad)
    # a shard folder without a manifest is not silently adopted
    (bad / "manifest.json").unlink()
    with pytest.raises(BabblingError, match="shard files but no manifest"):
        babble(_cfg(bad))


def test_non_finite_values_are_rejected_on_write(tmp_path):
    from vmtorch.data.shards import Field, write_shard

    fields = {"a": Field((2,), "m", "test")}
    arrays = {"a": np.array([[0.0, np.nan]]), "sample_index": np.array([0])}
    with pytest.raises(ShardError, match="non-finite"):
        write_shard(tmp_path, 0, arrays, fields, {"start": 0, "count": 1})
    assert not list(tmp_path.iterdir())


# ----------------------------------------------------------------------------------------------- generators


def test_peripersonal_palm_matches_torch_kinematics(reference, kin):
    _, _, a = reference
    q = torch.as_tensor(a["q_arm"], dtype=torch.float64)
    palm = kin.palm(torch.zeros(len(q), 3, dtype=torch.float64), q)[:, :3, 3].numpy()
    np.testing.assert_allclose(a["palm"], palm, atol=1e-3)  # pybullet vs pytorch-kinematics: 1 mm
    lo, hi = np.array([-95.5, 0, -32, 15, -60, -70, -15]), np.array([8, 160, 80, 106, 60, 25, 35])
    deg = np.degrees(a["q_arm"])
    assert np.all(deg >= lo - 1e-3) and np.all(deg <= hi + 1e-3)


def test_gaze_exactly_n_valid_samples_and_rejections_counted(tmp_path, kin):
    from vmtorch.sim.camera import project

    metrics, obj = babble(_cfg(tmp_path / "gaze", name="gaze", n=12, shard_size=6))
    a, man = load_arrays(tmp_path / "gaze")
    assert man["n_samples"] == 12 and len(a["xi"]) == 12
    assert man["draws"] == 12 + sum(man["rejected"].values())
    assert sum(man["rejected"].values()) > 0 and "target_not_visible" in man["rejected"]  # 12 draws never all pass
    assert metrics["n_rejected"] == sum(man["rejected"].values())
    np.testing.assert_allclose(a["dq"], a["q_c"] - a["q_t"], atol=1e-6)  # Eq. 4.6
    np.testing.assert_allclose(a["xi"], np.tile([160.0, 120.0], 2) - a["px_target"], atol=1e-4)  # Eq. 4.3
    qt = torch.zeros(12, 3, dtype=torch.float64)
    P = torch.as_tensor(a["target"], dtype=torch.float64)[:, None]  # (12, 1, 3)
    for j, side in enumerate(("left", "right")):
        T_c = kin.camera(qt, torch.as_tensor(a["q_c"], dtype=torch.float64), side)
        uv_c, _ = project(P, T_c[:, None])  # target seen at q_c (torch kinematics vs pybullet)
        np.testing.assert_allclose(uv_c[:, 0].numpy(), a["px_target"][:, 2 * j : 2 * j + 2], atol=0.5)
        T_t = kin.camera(qt, torch.as_tensor(a["q_t"], dtype=torch.float64), side)
        uv_t, z = project(P, T_t[:, None])  # and fixated at q_t
        assert bool((z > 0).all())
        assert np.abs(uv_t[:, 0].numpy() - [160.0, 120.0]).max() < 0.5
    assert np.all(a["check_px"] < 0.5)
    # determinism of the batched fixation: regenerating shard 0 alone (fresh generator) gives the same arrays
    shard_path(tmp_path / "gaze", 0).unlink()
    m2, _ = babble(_cfg(tmp_path / "gaze", name="gaze", n=12, shard_size=6))
    assert m2["n_samples_new"] == 6
    b, _ = load_arrays(tmp_path / "gaze")
    for k in a:
        np.testing.assert_array_equal(b[k], a[k], err_msg=k)


def test_gaze_arm_head_fixates_the_palm(tmp_path, kin):
    from vmtorch.sim.camera import project

    babble(_cfg(tmp_path / "ga", name="gaze_arm", n=6, shard_size=6))
    a, man = load_arrays(tmp_path / "ga")
    n = len(a["q_arm"])
    qt = torch.zeros(n, 3, dtype=torch.float64)
    palm = kin.palm(qt, torch.as_tensor(a["q_arm"], dtype=torch.float64))[:, :3, 3]
    np.testing.assert_allclose(a["palm"], palm.numpy(), atol=1e-3)
    for side in ("left", "right"):
        T = kin.camera(qt, torch.as_tensor(a["q_head"], dtype=torch.float64), side)
        uv, _ = project(palm[:, None], T[:, None])
        assert np.abs(uv[:, 0].numpy() - [160.0, 120.0]).max() < 0.5
    np.testing.assert_allclose(a["q_head"][:, 1], 0.0)


def _composed(out, overrides):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(config_name="babble", overrides=[*overrides, f"out_dir={out}", "progress=false"])
    return OmegaConf.to_container(cfg, resolve=True)


def _sphere_image_centre(centre_cam, radius, intr):
    """Centre of the image of a sphere (an ellipse, the section of its tangent cone; not the projection of its
    centre): along the radial direction of the projected centre, ``(tan(theta + a) + tan(theta - a)) / 2`` with
    ``theta`` the angle of the centre from the optical axis and ``sin a = r / d``."""
    d = np.linalg.norm(centre_cam)
    theta = np.arccos(centre_cam[2] / d)
    a = np.arcsin(radius / d)
    rho = 0.5 * (np.tan(theta + a) + np.tan(theta - a))
    direction = centre_cam[:2] / max(np.linalg.norm(centre_cam[:2]), 1e-12)
    return np.array([intr.fx * rho * direction[0] + intr.cx, intr.fy * rho * direction[1] + intr.cy])


def test_projection_rendered_pixels_agree_with_exact_projection(tmp_path, kin):
    from vmtorch.sim.camera import CameraIntrinsics, project, to_camera_frame

    cfg = _composed(tmp_path / "pr", ["dataset=projection", "n_samples=5", "shard_size=5"])
    babble(cfg)
    a, man = load_arrays(tmp_path / "pr")
    assert man["setup"]["generator"]["pixels_from"] == "render"
    assert np.all(a["visible"] == 1.0)
    q = torch.as_tensor(a["q_proj"], dtype=torch.float64)
    ball = torch.as_tensor(a["ball"], dtype=torch.float64)[:, None]  # (5, 1, 3)
    radius = cfg["dataset"]["scene"]["objects"]["ball"]["size"][0]
    for j, side in enumerate(("left", "right")):
        T = kin.camera(q[:, :3], q[:, 3:], side)  # torch kinematics: independent of the pybullet poses
        uv, _ = project(ball, T[:, None])
        np.testing.assert_allclose(uv[:, 0].numpy(), a["px_exact"][:, 2 * j : 2 * j + 2], atol=0.5)
        seg = a["px"][:, 2 * j : 2 * j + 2]
        # the segmented centroid is the centre of the sphere's elliptical image (< 0.5 px) ...
        cam = to_camera_frame(ball, T[:, None])[:, 0].numpy()
        ref = np.stack([_sphere_image_centre(c, radius, CameraIntrinsics()) for c in cam])
        assert np.abs(seg - ref).max() < 0.5
        # ... which lies within ~1 px of the projection of the centre (perspective offset grows off-axis/near)
        assert np.hypot(*(seg - a["px_exact"][:, 2 * j : 2 * j + 2]).T).max() < 1.5
    cfg = _composed(tmp_path / "pe", ["dataset=projection", "n_samples=5", "shard_size=5", "dataset.pixels_from=exact"])
    babble(cfg)
    b = load_arrays(tmp_path / "pe")[0]
    np.testing.assert_array_equal(b["px"], b["px_exact"])
    if "ball_not_segmented" not in man["rejected"]:  # same streams: then the flag changes only the pixels
        np.testing.assert_array_equal(b["q_proj"], a["q_proj"])


def test_attention_summarises_the_peripersonal_cloud(tmp_path, kin):
    from vmtorch.sim.camera import project

    babble(_cfg(tmp_path / "cloud", name="peripersonal", n=300, shard_size=300, seed=3))
    palms = load_arrays(tmp_path / "cloud")[0]["palm"].astype(np.float64)  # (300, 3)
    babble(_cfg(tmp_path / "att", name="attention", n=5, shard_size=5, dataset={"cloud_size": 300, "cloud_seed": 3}))
    a, man = load_arrays(tmp_path / "att")
    assert "peripersonal seed=3" in man["setup"]["cloud"]
    gen = man["setup"]["generator"]
    cloud = torch.as_tensor(palms[palms[:, 0] <= gen["cloud_x_max_m"]])  # the reachable points in front of the body
    N = len(cloud)
    assert 100 < N < 300
    for j, side in enumerate(("left", "right")):
        lam = a[f"lambda_{side}"].astype(np.float64)  # (5, 5)
        T = kin.camera(torch.as_tensor(a["q_torso"], dtype=torch.float64),
                       torch.as_tensor(a["q_head"], dtype=torch.float64), side)  # fmt: skip
        uv, z = project(cloud[None].expand(5, -1, -1), T[:, None])  # (5, N, 2)
        for b in range(5):
            ok = z[b].numpy() >= gen["min_depth_m"]
            np.testing.assert_allclose(ok.mean(), a["in_front"][b, j], atol=0.01)
            pts = uv[b].numpy()[ok]
            np.testing.assert_allclose(lam[b, :2], pts.mean(0), rtol=1e-3, atol=0.5)
            L = np.array([[lam[b, 2], 0.0], [lam[b, 3], lam[b, 4]]])
            assert lam[b, 2] > 0 and lam[b, 4] > 0
            np.testing.assert_allclose(L @ L.T, np.cov(pts.T), rtol=5e-3, atol=1.0)
    assert np.all(a["in_image"] >= 0.05)


# ----------------------------------------------------------------------------------------------- the script


def _run_script(tmp_path, *overrides):
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, str(root / "scripts/babble.py"), *overrides, f"hydra.run.dir={tmp_path / 'run'}",
         "progress=false"],
        cwd=root, capture_output=True, text=True, timeout=1200,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads((tmp_path / "run" / "metrics.json").read_text())


def test_script_writes_data_metrics_and_figure(tmp_path):
    m = _run_script(tmp_path, "dataset=peripersonal", "n_samples=30", "shard_size=10", f"out_dir={tmp_path / 'd'}")
    assert m["n_samples_written"] == 30 and m["complete"] is True and m["samples_per_s_rate"] > 0
    assert (tmp_path / "run" / "babbling_peripersonal.png").is_file()
    assert read_manifest(tmp_path / "d")["n_samples"] == 30


@pytest.mark.slow
@pytest.mark.parametrize("dataset", ["gaze", "gaze_arm", "projection", "peripersonal", "attention"])
def test_script_200_valid_samples(tmp_path, dataset):
    """Issue 2 "done when": 200 samples of each data set, seed 0, with a manifest of exactly that many."""
    m = _run_script(tmp_path, f"dataset={dataset}", "n_samples=200", "seed=0", f"out_dir={tmp_path / 'd'}")
    a, man = load_arrays(tmp_path / "d")
    assert man["n_samples"] == 200 and len(a["sample_index"]) == 200
    assert man["draws"] == 200 + sum(man["rejected"].values()) == m["n_draws"]
