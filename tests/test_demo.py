"""The main job and the stereo evaluation on the simulated iCub (robot-level integration tests)."""

from pathlib import Path

import numpy as np
import pybullet as p
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from vmtorch.experiments.stereo_eval import point_eyes, run_stereo_eval
from vmtorch.sim.joints import limits
from vmtorch.vision.segmentation import LogPolarSegmenter, color_specs_from_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def vision_cfg(name="logpolar"):
    return OmegaConf.to_container(OmegaConf.load(CONFIGS / "vision" / f"{name}.yaml"), resolve=True)


@pytest.fixture(scope="module")
def robot():
    from vmtorch.sim.robot import ICub

    r = ICub()
    yield r
    r.close()


def eye_poses(robot):
    def f(q):
        robot.reset_joints("head", q)
        return robot.camera_pose("left"), robot.camera_pose("right")

    return f


EVAL_CFG = dict(
    n_placements=4,
    object_radius_m=0.025,
    object_rgba=[0.1, 0.2, 0.95, 1.0],  # the blue babbling ball (configs/scene/babbling.yaml)
    workspace_box_m=dict(x=[-0.55, -0.1], y=[-0.3, 0.4], z=[-0.15, 0.35]),
    distance_range_m=[0.2, 0.5],
    max_eccentricity_deg=20.0,
    margin_px=2.0,
    neck_pitch_deg=[-30.0, 5.0],
    neck_yaw_deg=[-25.0, 25.0],
)


def test_stereo_eval_on_robot_is_accurate_and_restores_the_world(robot):
    specs = color_specs_from_config(vision_cfg()["colors"])
    q_head0 = robot.joints("head")
    n_bodies = p.getNumBodies(physicsClientId=robot.client)
    m, results = run_stereo_eval(robot, EVAL_CFG, LogPolarSegmenter(), specs["ball"], seed=3, progress=False)
    res = results["main"]
    assert m["n_placements"] == 4 and m["detection_rate"] == 1.0
    assert m["triangulation_error_m_median"] < 0.005  # measured ~1 mm; the target is 1 cm
    assert np.all(res.error_m[res.found] < 0.01)
    for pl in res.placements:
        assert 0.2 <= pl.distance_m <= 0.5
    # Same seed -> same placements; both segmenters scored on the same renders.
    from vmtorch.vision.segmentation import FullImageSegmenter

    both = {"lp": LogPolarSegmenter(), "full": FullImageSegmenter()}
    m2, res2 = run_stereo_eval(robot, dict(EVAL_CFG, n_placements=2), both, specs["ball"], seed=3, progress=False)
    np.testing.assert_allclose(res2["lp"].placements[0].point_root, res.placements[0].point_root)
    np.testing.assert_allclose(res2["lp"].error_m[0], res.error_m[0])
    assert m2["full_triangulation_error_m_median"] < 0.005 and "full_detection_rate" in m2
    # The evaluation sphere is removed and the head is put back.
    assert p.getNumBodies(physicsClientId=robot.client) == n_bodies
    np.testing.assert_allclose(robot.joints("head"), q_head0, atol=1e-6)


@pytest.mark.parametrize(
    "override, error",
    [
        ({"n_placements": 0}, ValueError),
        ({"object_radius_m": 0.0}, ValueError),
        ({"distance_range_m": [0.5, 0.2]}, ValueError),
        ({"distance_range_m": [2.0, 3.0], "max_draws": 64}, RuntimeError),  # nothing in the box is that far
    ],
    ids=["no_placements", "zero_radius", "reversed_range", "unreachable"],
)
def test_stereo_eval_bad_config_raises(robot, override, error):
    specs = color_specs_from_config(vision_cfg()["colors"])
    n_bodies = p.getNumBodies(physicsClientId=robot.client)
    with pytest.raises(error):
        run_stereo_eval(robot, dict(EVAL_CFG, **override), LogPolarSegmenter(), specs["ball"], seed=0, progress=False)
    assert p.getNumBodies(physicsClientId=robot.client) == n_bodies  # the eval sphere is cleaned up


def test_point_eyes_fixates_with_both_eyes(robot):
    """Independent reference: the fixation point of the optical axes (ICubKinematics) is the aimed point."""
    from vmtorch.sim.kinematics import ICubKinematics

    kin = ICubKinematics(dtype=torch.float64)
    intr = (robot.intrinsics["left"], robot.intrinsics["right"])
    rng = np.random.default_rng(0)
    n_ok = 0
    for _ in range(8):
        aim = np.array([rng.uniform(-0.45, -0.25), rng.uniform(-0.1, 0.1), rng.uniform(0.12, 0.3)])
        neck = np.radians([rng.uniform(-20, 0), 0.0, rng.uniform(-10, 10)])
        q, ok, err = point_eyes(eye_poses(robot), aim, neck, intr)
        if not ok:
            continue
        n_ok += 1
        assert err < 0.05
        np.testing.assert_allclose(q[:3], neck)
        fix = kin.fixation_point(torch.zeros(1, 3, dtype=torch.float64), torch.as_tensor(q)[None])[0].numpy()
        assert np.linalg.norm(fix - aim) < 2e-3, (fix, aim)
    assert n_ok >= 6
    # Out of reach of the eye joints (far to the side with the neck straight): explicit failure.
    q, ok, _ = point_eyes(eye_poses(robot), np.array([-0.1, 0.6, 0.35]), np.zeros(3), intr)
    assert not ok
    robot.reset_joints("head", np.zeros(6))


def test_robot_body_is_not_segmented_as_a_scene_object(robot):
    """The iCub's own (red, white, grey) body in view must not be detected as any configured object colour."""
    q_arm = np.radians([-50.0, 20.0, 10.0, 70.0, 0.0, 0.0, 0.0])
    robot.reset_joints("arm", q_arm)
    palm = robot.palm_pose()[0]
    intr = (robot.intrinsics["left"], robot.intrinsics["right"])
    q, ok, _ = point_eyes(eye_poses(robot), palm, np.radians([-25.0, 0.0, -10.0]), intr)
    assert ok
    robot.reset_joints("head", q)
    specs = color_specs_from_config(vision_cfg()["colors"])
    seg = LogPolarSegmenter()
    try:
        for side in ("left", "right"):
            img = robot.render(side)
            for name, spec in specs.items():
                blob = seg.segment(img, spec)
                assert not blob.found, f"robot body segmented as {name} in the {side} eye (area {blob.area_px:.0f} px)"
    finally:
        robot.reset_joints("head", np.zeros(6))
        robot.reset_joints("arm", np.clip(0.0, *limits("arm")))


def test_scene_colours_fall_in_their_own_colour_class_only():
    """configs/vision colour classes match the rgba of the objects in configs/scene (and no other class)."""
    import cv2

    specs = color_specs_from_config(vision_cfg()["colors"])
    seen = 0
    for path in sorted((CONFIGS / "scene").glob("*.yaml")):
        for name, obj in (OmegaConf.to_container(OmegaConf.load(path))["objects"] or {}).items():
            rgb = np.uint8(np.round(255 * np.asarray(obj["rgba"][:3])))[None, None]
            hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)[0, 0]
            # Shading darkens a surface: check the lit colour and a half-dark version of it.
            for scale in (1.0, 0.5):
                px = hsv.astype(int) * [1, 1, scale]
                inside = {
                    n for n, s in specs.items() if any(np.all(px >= lo) and np.all(px <= hi) for lo, hi in s.hsv_ranges)
                }
                assert inside == {name}, f"{path.name}:{name} hsv {px} falls in {inside}"
            seen += 1
    assert seen >= 3


def test_demo_writes_the_report(tmp_path):
    """The main job on a tiny config: files, metric keys and accuracy."""
    import json

    from vmtorch.experiments.demo import run_demo

    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        cfg = compose(
            config_name="demo",
            overrides=["stereo_eval.n_placements=3", "stereo_eval.compare_full_image=false", "motion.n_frames=2",
                       "progress=false", "reach.n_trials=1", "seed=1", "extras.imle.n_targets=3",
                       "extras.chapter4.enabled=false", "extras.attention.enabled=false",
                       "extras.obstacle.enabled=false"],  # fmt: skip
        )
    metrics, objects = run_demo(cfg, tmp_path)
    for name in ("eyes.png", "motion.png", "stereo_eval.png", "metrics.json", "report.md", "reach_states.png",
                 "reach_trial.gif"):  # fmt: skip
        assert (tmp_path / name).is_file() and (tmp_path / name).stat().st_size > 0, name
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("triangulation_error_m_median", "triangulation_error_m_p90", "stereo_vision_ms_median",
                "render_ms_median", "detection_rate", "scene_target_error_m", "motion_settled_s"):  # fmt: skip
        assert key in on_disk, key
    assert on_disk["n_placements"] == 3 and on_disk["detection_rate"] == 1.0
    assert on_disk["reach_n_trials"] == 1 and 0.0 <= on_disk["reach_success_rate"] <= 1.0
    assert on_disk["triangulation_error_m_median"] < 0.01
    # The target glass: found in both eyes; its silhouette centroid is ~1 cm above its centre (top face visible).
    assert on_disk["scene_target_detected_both"] and on_disk["scene_target_error_m"] < 0.03
    assert objects["motion"]["settled_step"] is not None  # head and arm reached their targets
    # the extras are wired: the IMLE section ran (3 saccades), its metrics and figure are in the report folder
    assert on_disk["imle_demo_n_targets"] == 3 and on_disk["imle_demo_fixation_error_px_median"] >= 0.0
    assert (tmp_path / "imle" / "imle_saccades.png").is_file()
    assert "## imle (" in (tmp_path / "report.md").read_text()
    assert "| target | Y/Y |" in (tmp_path / "report.md").read_text()


@pytest.mark.slow
def test_stereo_accuracy_target_over_many_placements(robot):
    """Issue 2, section 3: median 3D error below 1 cm at 0.2-0.5 m from the eyes (measured ~1 mm)."""
    from vmtorch.vision.segmentation import FullImageSegmenter

    specs = color_specs_from_config(vision_cfg()["colors"])
    both = {"lp": LogPolarSegmenter(), "full": FullImageSegmenter()}
    m, _ = run_stereo_eval(robot, dict(EVAL_CFG, n_placements=60), both, specs["ball"], seed=11, progress=False)
    assert m["detection_rate"] > 0.95 and m["full_detection_rate"] > 0.95
    assert m["triangulation_error_m_median"] < 0.01 and m["triangulation_error_m_p90"] < 0.01
    assert m["full_triangulation_error_m_median"] < m["triangulation_error_m_median"] * 1.5  # full image: finer
