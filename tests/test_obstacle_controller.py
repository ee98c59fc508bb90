"""Obstacle scheme on the simulated iCub: rest-posture model, protocol geometry, bad input of the segmented
controller, and a few-trial physics run (slow)."""

from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def test_protocol_positions_hand_computed():
    from vmtorch.data.obstacle_demos import protocol_positions

    pp = protocol_positions([-0.28, 0.02], lateral_scale=0.4)
    # human: hand -> obstacle 25 cm, obstacle -> target 20 cm (x 0.4); offsets 12, 8, ..., -16 cm (x 0.5)
    np.testing.assert_allclose(pp["hand_start"], [-0.28, 0.02 + 0.08 + 0.10])
    np.testing.assert_allclose(pp["obstacles"][:, 1], 0.02 + 0.08)
    np.testing.assert_allclose(pp["obstacles"][:, 0] + 0.28, [0.06, 0.04, 0.02, 0.0, -0.02, -0.04, -0.06, -0.08])
    with pytest.raises(ValueError, match="scales"):
        protocol_positions([-0.28, 0.02], lateral_scale=0.0)


def test_rest_posture_gmr_matches_gmm_condition_and_round_trips(tmp_path):
    from vmtorch.models.gmm import GaussianMixture
    from vmtorch.models.rest_posture import RestPosture, load_rest_posture, save_rest_posture
    from vmtorch.utils.checkpoint import CheckpointError

    g = torch.Generator().manual_seed(0)
    q = torch.rand(400, 5, generator=g, dtype=torch.float64)
    x = torch.cat([q[:, 2:3] * 0.1 - 0.3, q[:, 3:4] * 0.1, q[:, 4:5] * 0.05], 1) + 0.01 * torch.randn(
        400, 3, generator=g, dtype=torch.float64)
    gmm = GaussianMixture(3, 8, dtype=torch.float64).fit(torch.cat([q, x], 1), seed=0)
    model = RestPosture(gmm, np.radians(np.arange(9.0)))
    X = x[:7].numpy()
    ref = gmm.condition([5, 6, 7], torch.as_tensor(X)).detach().numpy()  # the general GMR path of vmtorch.models.gmm
    np.testing.assert_allclose(model.predict(X), ref, atol=1e-10)
    np.testing.assert_allclose(model.predict(X[0]), ref[0], atol=1e-10)
    save_rest_posture(tmp_path / "rp.pt", model)
    back = load_rest_posture(tmp_path / "rp.pt")
    np.testing.assert_allclose(back.predict(X), ref, atol=1e-10)
    np.testing.assert_allclose(back.passing_hand, np.radians(np.arange(9.0)))
    from vmtorch.models.cds import load_cds

    with pytest.raises(CheckpointError, match="expected 'rest_posture'"):
        load_rest_posture(ROOT / "checkpoints" / "cds.pt")
    with pytest.raises(CheckpointError, match="expected 'cds'"):
        load_cds(tmp_path / "rp.pt")
    with pytest.raises(ValueError, match="finite"):
        model.predict([np.nan, 0, 0])
    with pytest.raises(ValueError, match="9 motors"):
        RestPosture(gmm, np.zeros(3))


def test_shipped_rest_posture_is_small_and_loads():
    from vmtorch.models.rest_posture import load_rest_posture

    p = ROOT / "checkpoints" / "rest_posture.pt"
    assert p.stat().st_size < 1_000_000
    q = load_rest_posture(p).predict([-0.30, 0.10, 0.05])
    assert q.shape == (5,) and np.all(np.isfinite(q))


@pytest.fixture(scope="module")
def world():
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from vmtorch.sim.robot import ICub

    robot = ICub()
    robot.reset_joints("torso", np.radians([15.0, 0.0, 0.0]))
    scene = instantiate(OmegaConf.load(ROOT / "configs" / "scene" / "obstacle.yaml"), robot=robot)
    yield robot, scene
    robot.close()


def _controller(robot, scene, **obstacle):  # second_arm off: the world's robot has no left arm
    from omegaconf import OmegaConf

    from vmtorch.control.obstacle_controller import ObstacleController
    from vmtorch.models.cds import load_cds
    from vmtorch.models.rest_posture import load_rest_posture

    s = OmegaConf.to_container(OmegaConf.load(ROOT / "configs" / "suite" / "obstacle.yaml"))
    vision = OmegaConf.to_container(OmegaConf.load(ROOT / "configs" / "vision" / "full_image.yaml"))
    return ObstacleController(robot, scene, load_cds(ROOT / "checkpoints" / "cds.pt"), vision,
                              config=s["controller"], planner=s["planner"],
                              obstacle={**s["obstacle_controller"], "second_arm": None, **obstacle},
                              rest_posture=load_rest_posture(ROOT / "checkpoints" / "rest_posture.pt"))


def _start(ctl, robot, scene, target, obstacle, offset=(0.03, 0.15, 0.03)):
    from vmtorch.data.demos import HAND_REST, grasp_frame

    robot.reset_home()
    robot.reset_joints("torso", ctl.q_torso)
    scene.move_object("target", target)
    scene.move_object("obstacle", obstacle)
    g, R = grasp_frame(scene.object_position("target"), 0.0)
    robot.reset_joints("arm", ctl.arm.solve(g + np.array(offset), R, ctl.q_torso, ctl.arm.q_rest, max_iter=200).q_arm)
    robot.reset_joints("hand", HAND_REST)
    c = scene.object_position("target")
    robot.reset_joints("head", ctl.gaze.solve(c, ctl.q_torso, np.radians([-25.0, 0, 0, -15.0, 0, 12.0]),
                                              max_iter=30).q_head)


def _tagged_obstacle_on_the_path(oc, robot, scene):
    """The glass at (-0.30, 0.04), the obstacle on the palm's path to it: (trial state, first tag, cylinders)."""
    from vmtorch.control.planning import plan_obstacles

    _start(oc.ctl, robot, scene, [-0.30, 0.04], [-0.30, 0.145], offset=(0.0, 0.16, 0.07))
    st = oc.ctl.begin_trial()
    cyls = {"obstacle": oc.cylinder("obstacle", scene.object_position("obstacle"))}
    paths, _ = oc.plan(st)
    return st, plan_obstacles(paths, list(cyls.values()), oc.pcfg)[0], cyls


def test_obstacle_at_the_grasp_position_ends_as_target_blocked_without_moving(world):
    robot, scene = world
    oc = _controller(robot, scene)
    # the obstacle 5 cm to the right of the glass: its enlarged cylinder (r 4 cm) holds the grasp position (2.1 cm)
    _start(oc.ctl, robot, scene, [-0.285, 0.09], [-0.285, 0.14])
    q0 = robot.joints("arm")
    r = oc.run_trial()
    oc.close()
    assert r.outcome == "target_blocked"
    assert not r.result.success
    np.testing.assert_allclose(robot.joints("arm"), q0, atol=1e-3)  # the robot has not moved


def test_controller_bad_input(world):
    robot, scene = world
    with pytest.raises(ValueError, match="target"):
        _controller(robot, scene, obstacles=["target"])
    with pytest.raises(ValueError, match="unknown object"):
        _controller(robot, scene, obstacles=["vase"])


def test_clearance_checker_copy_matches_the_scene_closest_points(world):
    """The checker's kinematic copy (own client, obstacles as static cylinders from the planner's Cylinder)
    gives the same signed robot-obstacle distance as pybullet's closest points in the real scene, for a clear
    and for a penetrating placement."""
    from vmtorch.control.obstacle_controller import ClearanceChecker
    from vmtorch.control.planning import Cylinder

    robot, scene = world
    oc = _controller(robot, scene)
    try:
        _start(oc.ctl, robot, scene, [-0.30, 0.05], [-0.30, 0.16])
        palm = robot.palm_pose()[0]
        ch = ClearanceChecker(robot, oc.ctl.arm, oc._rest)
        for xy in ([-0.30, 0.16], [palm[0] - 0.05, palm[1] + 0.08]):
            scene.move_object("obstacle", xy)
            o = scene.object_position("obstacle")
            ref = scene.robot_contacts("obstacle", 0.2)
            ch.set_obstacles({"obstacle": oc.cylinder("obstacle", o)})
            for g in ("arm", "torso", "hand"):
                ch.copy.reset_joints(g, robot.joints(g))
            d, link = ch.distance()
            assert ref, "the placements are within 0.2 m of the robot"
            assert d == pytest.approx(min(ref.values()), abs=1e-3)
            assert link == min(ref, key=ref.get)
        # a cylinder through the palm centre (the scene refuses such a placement): penetration
        ch.set_obstacles({"obstacle": Cylinder.from_center(palm, 0.015, 0.12)})
        d, link = ch.distance()
        assert d < 0
        assert link.startswith("r_")
        ch.close()
    finally:
        oc.close()


def test_clearance_choice_beats_the_thesis_via_point_and_is_the_best_candidate(world):
    """With the clearance check the chosen via-point's predicted whole-robot clearance is the largest among the
    reachable candidates and not below that of the thesis' via-point (d_safety on the tagged side, at the palm
    height) on the same predicted segments; the pre-grasp point is pregrasp_height_m above the grasp."""
    from vmtorch.control.planning import via_point
    from vmtorch.data.demos import grasp_frame

    robot, scene = world
    oc = _controller(robot, scene)
    try:
        st, tag, cyls = _tagged_obstacle_on_the_path(oc, robot, scene)
        assert tag.kind == "certain"
        best = oc.choose_via(st, tag, cyls)
        assert best is not None
        ok = [c[-1]["clearance_m"] for c in oc.candidates
              if c[-1]["max_position_error_m"] <= 2 * oc.ocfg.via_reach_tol_m]
        assert best["clearance_m"] == pytest.approx(max(ok))
        v0 = via_point(cyls["obstacle"], tag.side, oc.pcfg.d_safety_m, float(tag.closest_point[2]))
        pts, rots, hands = oc.predicted_segments(st, robot.palm_pose()[0], v0, oc.passing_hand)
        r0 = oc.checker.path(pts, rots, hands, robot.joints("arm"), st.q_torso_cmd, oc.ctl.q_torso)
        assert best["clearance_m"] >= r0["clearance_m"]
        g, _ = grasp_frame(st.est, st.yaw)
        np.testing.assert_allclose(oc.pregrasp_point(st), g + [0, 0, oc.ocfg.pregrasp_height_m])
    finally:
        oc.close()


def test_perturbation_falls_back_to_a_jump_target_outside_the_robot(world):
    """perturb_obstacle's jump (Scene.add_perturbation alternatives): a first target inside the hand at firing time
    falls back to the next valid alternative (alternative_used counts from 1); without a valid one the scene's
    error stands (the suite writes an error row)."""
    robot, scene = world
    robot.reset_home()
    robot.reset_joints("torso", np.radians([15.0, 0.0, 0.0]))
    from vmtorch.data.demos import grasp_frame
    from vmtorch.control.arm_ik import ArmIK

    g, R = grasp_frame(np.array([-0.30, 0.05, 0.0]), 0.0)
    robot.reset_joints("arm", ArmIK().solve(g + [0.0, 0.12, 0.0], R, np.radians([15.0, 0, 0]), ArmIK().q_rest,
                                            max_iter=200).q_arm)
    scene.move_object("target", [-0.30, 0.05])
    scene.move_object("obstacle", [-0.45, -0.10])
    palm = robot.palm_pose()[0]
    inside, free = palm[:2], np.array([-0.45, -0.12])
    try:
        scene.perturbations.clear()
        # fires at once; its target is in the hand
        pert = scene.add_perturbation("obstacle", 1.0, inside, alternatives=[inside + [0.001, 0.0], free])
        assert scene.check_perturbations() == ["obstacle"]
        assert pert.fired and pert.alternative_used == 2
        np.testing.assert_allclose(scene.object_position("obstacle")[:2], free, atol=1e-9)
        np.testing.assert_allclose(pert.new_position[:2], free, atol=1e-9)
        # without a free alternative the scene's error stands
        scene.perturbations.clear()
        scene.add_perturbation("obstacle", 1.0, inside, alternatives=[inside + [0.001, 0.0]])
        with pytest.raises(ValueError, match="inside the robot"):
            scene.check_perturbations()
    finally:
        scene.perturbations.clear()


def test_clearance_options_bad_input(world):
    robot, scene = world
    with pytest.raises(ValueError, match="pregrasp_height_m"):
        _controller(robot, scene, pregrasp_height_m=0.0)
    with pytest.raises(ValueError, match="via_base"):
        _controller(robot, scene, via_base="middle")
    with pytest.raises(ValueError, match="check_stride"):
        _controller(robot, scene, check_stride=0)
    with pytest.raises(ValueError, match="occluded_dv"):
        _controller(robot, scene, occluded_dv=-0.1)


@pytest.mark.slow
def test_few_trial_physics_run(world):
    """obs3 of the protocol (thesis 2.2.2, scaled; 2 cm behind the hand-target line) is on the predicted path:
    tagged, fixated and approached through a via-point; contacts are reported. An obstacle 14 cm in
    front of the line (beyond the open fingertips, 9.5 cm ahead of the palm, plus the 4 cm enlarged radius) is
    ignored and never fixated. (obs7-8, 6-8 cm in front, which humans ignore, are within reach of the iCub's
    fingers and are tagged.)"""
    from vmtorch.data.obstacle_demos import protocol_positions

    robot, scene = world
    t = np.array([-0.345, 0.08])  # the glass of suite human_protocol
    pp = protocol_positions(t)
    res = {}
    # obs "8": the approach yaw stays at 0 (clearance_yaw off): rotated by the clearance choice (up to -40 deg) the
    # open fingertips sweep farther forward, and the tagging geometry of this test is for the yaw-0 hand
    for j, o, opts in ((3, pp["obstacles"][2], {}), (8, t + np.array([-0.14, 0.08]), {"clearance_yaw": False})):
        oc = _controller(robot, scene, timeout_s=8.0, **opts)
        _start(oc.ctl, robot, scene, t, o, offset=(0.03, 0.18, 0.08))
        res[j] = oc.run_trial()
        oc.close()
    r3, r8 = res[3], res[8]
    assert r3.first_tag["obstacle"][0] == "certain"
    assert any(p.get("via") is not None for p in r3.plans)
    assert r3.fixated["obstacle"]
    # contact bookkeeping: a penetration seen by the closest-point check is reported as contact, never as success
    if r3.min_robot_obstacle_m < 0:
        assert r3.contact and not r3.result.success
    # (not asserted: a contact-free pass; see the contact rates in docs/obstacle.md.)
    assert r8.first_tag["obstacle"] is None
    assert not r8.fixated["obstacle"]
    assert all(p.get("via") is None for p in r8.plans)
    assert np.median(r3.planning_ms) < 20.0  # a loose bound (loaded machine); the benchmark measures it


@pytest.mark.parametrize("name", ["obstacle", "perturb_obstacle", "human_protocol"])
def test_suite_config_equals_the_composed_suite(name):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from vmtorch.experiments.obstacle_eval import suite_config

    with initialize_config_dir(version_base="1.3", config_dir=str(ROOT / "configs")):
        c = OmegaConf.to_container(compose("evaluate", overrides=[f"suite={name}"]).suite, resolve=True)
    assert c == suite_config(name)


def test_scenarios_put_the_obstacle_on_or_near_the_straight_path_and_jumps_clear_of_the_glass():
    from vmtorch.experiments.obstacle_eval import sample_scenario, suite_config

    s = suite_config("perturb_obstacle")
    rng = np.random.default_rng(0)
    for _ in range(200):
        sc = sample_scenario(rng, s, "perturb")
        t, o = sc["target"], sc["obstacle"]
        start = t + np.array([0.0, 0.021]) + sc["start_offset"][:2]
        d = start - t
        f = (o - t) @ d / (d @ d)  # fraction along the straight path, and the distance across it
        u = d / np.linalg.norm(d)
        across = abs(u[0] * (o - t)[1] - u[1] * (o - t)[0])
        assert 0.4 - 1e-9 <= f <= 0.6 + 1e-9 and across <= 0.03 + 1e-9
        assert np.linalg.norm(sc["new_obstacle"] - t) >= s["perturbation"]["min_target_distance_m"]
        assert 0.04 - 1e-9 <= np.linalg.norm(sc["new_obstacle"] - o) <= 0.08 + 1e-9
    p = sample_scenario(rng, suite_config("human_protocol"), "protocol", index=10)
    assert p["position"] == 3 and p["line_offset_m"] == pytest.approx(0.02)


def test_speed_profile_local_minimum():
    from vmtorch.experiments.obstacle_eval import has_local_minimum, speed_profile

    t = np.linspace(0, 1, 100)
    bell = np.sin(np.pi * t) ** 2
    two = bell * (1 - 0.8 * np.exp(-((t - 0.5) / 0.08) ** 2))  # slows down in the middle (passing an obstacle)
    assert not has_local_minimum(speed_profile(bell))
    assert has_local_minimum(speed_profile(two))
    assert np.isnan(speed_profile(np.ones(3))).all()


def test_obstacle_axis_estimate_removes_the_centroid_bias(world):
    """The triangulated blob centroids of the tall obstacle are different points of it in the two images: a
    horizontal bias of several mm along the viewing direction (the reason for estimate: axis). The vertical axis
    fitted to the two blobs' symmetry axes is within 1.5 mm of the true axis at several placements."""
    robot, scene = world
    errs = {"centroid": [], "axis": []}
    for est in errs:
        oc = _controller(robot, scene, estimate=est)
        try:
            for t, o in (([-0.30, 0.05], [-0.30, 0.14]), ([-0.36, 0.10], [-0.33, 0.18]), ([-0.28, 0.0], [-0.25, 0.10])):
                _start(oc.ctl, robot, scene, t, o)
                oc.ctl.occlusion.reset()  # each placement is a new scene: no occlusion reference
                oc._obs_gates = {}
                oc.ctl.perceive()  # renders both cameras (kept for the obstacle perception)
                e = oc.perceive_obstacles()["obstacle"]
                errs[est].append(np.hypot(*(e[:2] - scene.object_position("obstacle")[:2])))
        finally:
            oc.close()
    assert max(errs["axis"]) < 0.0015
    assert np.mean(errs["centroid"]) > 2 * np.mean(errs["axis"])


def test_vertical_axis_fit_on_synthetic_silhouettes():
    """Independent of the renderer: masks of a vertical cylinder's surface points projected by two pinhole
    cameras looking down at it give back its axis; a blob without a major axis gives None."""
    from vmtorch.control.obstacle_controller import blob_axis, vertical_axis_xy
    from vmtorch.sim.camera import CameraIntrinsics

    K = CameraIntrinsics(fx=300.0, fy=300.0, cx=160.0, cy=120.0)
    axis = np.array([-0.31, 0.12])
    a, z = np.meshgrid(np.linspace(0, 2 * np.pi, 200), np.linspace(-0.05, 0.07, 120))
    P = np.stack([axis[0] + 0.015 * np.cos(a), axis[1] + 0.015 * np.sin(a), z], -1).reshape(-1, 3)
    masks, poses = [], []
    for cy in (0.034, -0.034):
        c = np.array([0.05, cy, 0.35])
        f = np.r_[axis, 0.01] - c
        f /= np.linalg.norm(f)
        x = np.cross(f, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(f, x)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = np.stack([x, y, f], 1), c
        pc = (P - c) @ T[:3, :3]
        uv = np.round(np.stack([K.fx * pc[:, 0] / pc[:, 2] + K.cx, K.fy * pc[:, 1] / pc[:, 2] + K.cy], 1)).astype(int)
        m = np.zeros((240, 320), bool)
        m[uv[:, 1], uv[:, 0]] = True
        masks.append(m)
        poses.append(T)
    xy = vertical_axis_xy(masks, poses, [K, K], np.linspace(-0.04, 0.06, 5))
    np.testing.assert_allclose(xy, axis, atol=1e-3)
    disc = np.zeros((50, 50), bool)
    yy, xx = np.mgrid[:50, :50]
    disc[(yy - 25) ** 2 + (xx - 25) ** 2 < 100] = True
    assert blob_axis(disc) is None
    assert vertical_axis_xy([disc, masks[1]], poses, [K, K], [0.0]) is None


def test_yaw_choice_skips_blocked_yaws_and_takes_the_clearest(world):
    """choose_yaw_for_clearance: every candidate is scored (None: the controller rejects it, "blocked": the
    enlarged obstacle holds a hand point at that grasp, else the predicted clearance of the grasp posture and the
    descent); the chosen yaw is not blocked and within yaw_gain_m of the best score."""
    robot, scene = world
    oc = _controller(robot, scene, clearance_yaw_candidates_deg=[0, -15, 15, -30, 30, -45], yaw_score="descent",
                     descent="straight")
    try:
        _start(oc.ctl, robot, scene, [-0.30, 0.06], [-0.30, 0.13], offset=(0.02, 0.15, 0.06))
        st = oc.ctl.begin_trial()
        cyls = {"obstacle": oc.cylinder("obstacle", scene.object_position("obstacle"))}
        yaw = oc.choose_yaw_for_clearance(st, cyls)
        sc = oc.yaw_scores
        assert set(sc) == {0.0, -15.0, 15.0, -30.0, 30.0, -45.0}
        for y, v in sc.items():
            assert (v == "blocked") == (v is not None and oc.target_blocked(st.est, np.radians(y), cyls) is not None)
        num = {y: v for y, v in sc.items() if isinstance(v, float)}
        assert num, "some yaw is feasible and free"
        assert sc[round(float(np.degrees(yaw)))] != "blocked"
        assert num[round(float(np.degrees(yaw)))] >= max(num.values()) - oc.ocfg.yaw_gain_m * len(num)
        # the straight descent is the vertical line from the pre-grasp point to the grasp
        from vmtorch.data.demos import grasp_frame

        P = oc.descent_path(st.est, yaw)
        g = grasp_frame(st.est, yaw)[0]
        np.testing.assert_allclose(P[-1], g)
        np.testing.assert_allclose(P[:, :2], np.broadcast_to(g[:2], P[:, :2].shape), atol=1e-12)
    finally:
        oc.close()


def test_straight_descent_keeps_the_palm_on_the_vertical_line(world):
    """descent: straight: the arm DS drives the descent, its palm commands projected onto the vertical line
    through the grasp: after 25 cycles from 10 cm above (1.5 cm off the line) the palm has come down and stays
    within 4 mm of the line; the plain CDS descent (the thesis' scheme) drifts farther to the approach side."""
    from vmtorch.control.obstacle_controller import ViaSegment
    from vmtorch.data.demos import grasp_frame
    from vmtorch.sim.hand import hand_posture

    robot, scene = world
    off = {}
    for straight in (True, False):
        oc = _controller(robot, scene)
        try:
            target = np.array([-0.30, 0.05])
            _start(oc.ctl, robot, scene, target, [-0.45, -0.15])
            g0, R = grasp_frame(scene.object_position("target"), 0.0)
            r = oc.ctl.arm.solve(g0 + [0.0, 0.015, 0.10], R, oc.ctl.q_torso, oc.ctl.arm.q_rest, max_iter=200)
            assert r.success
            robot.reset_joints("arm", r.q_arm)
            robot.reset_joints("torso", r.q_torso)
            st = oc.ctl.begin_trial()
            g = grasp_frame(st.est, st.yaw)[0]
            oc.ctl.freeze_target = True
            seg = ViaSegment(gaze_point=lambda c, s: s.est, grasp=True, free_rotation=False, fixed_rotation=True,
                             hold_hand=hand_posture("open"), straight=straight)
            z0, dev = robot.palm_pose()[0][2], []
            for k in range(25):
                oc.ctl.cycle(st, seg)
                p = robot.palm_pose()[0]
                if k >= 10:
                    dev.append(np.hypot(*(p[:2] - g[:2])))
            off[straight] = max(dev)
            if straight:
                assert robot.palm_pose()[0][2] < z0 - 0.04
        finally:
            oc.ctl.freeze_target = False
            oc.close()
    assert off[True] < 0.004
    assert off[True] < off[False]


def test_horizontal_trigger_fires_for_a_hand_passing_over_the_obstacle(world):
    """perturb_obstacle's trigger (horizontal_fraction -> Scene.add_perturbation(trigger="horizontal")): the
    horizontal palm - axis distance. A palm well above the obstacle's centre is farther than 5 cm from it in 3D
    (the scene's default rule with a 5 cm trigger does not fire) but 0 cm horizontally: it fires."""
    from vmtorch.control.arm_ik import ArmIK
    from vmtorch.data.demos import grasp_frame

    robot, scene = world
    robot.reset_home()
    robot.reset_joints("torso", np.radians([15.0, 0.0, 0.0]))
    scene.move_object("target", [-0.40, -0.05])
    g, R = grasp_frame(np.array([-0.30, 0.10, 0.0]), 0.0)
    ik = ArmIK()
    q = ik.solve(g + [0.0, 0.0, 0.16], R, np.radians([15.0, 0, 0]), ik.q_rest, max_iter=200).q_arm
    robot.reset_joints("arm", q)
    palm = robot.palm_pose()[0]
    try:
        with pytest.raises(ValueError, match="trigger"):
            scene.add_perturbation("obstacle", 0.05, [-0.45, -0.15], trigger="vertical")
        scene.perturbations.clear()
        scene.move_object("obstacle", palm[:2] + [0.0, 0.06])  # 6 cm beside the palm: neither fires
        for trigger in ("distance", "horizontal"):
            scene.perturbations.clear()
            pert = scene.add_perturbation("obstacle", 0.05, [-0.45, -0.15], trigger=trigger)
            assert scene.check_perturbations() == [] and not pert.fired
        scene.perturbations.clear()
        scene.move_object("obstacle", palm[:2])  # right below the palm
        o = scene.object_position("obstacle")
        assert np.linalg.norm(palm - o) > 0.05
        pert = scene.add_perturbation("obstacle", 0.05, [-0.45, -0.15])
        assert scene.check_perturbations() == []  # the 3D rule does not fire
        scene.perturbations.clear()
        pert = scene.add_perturbation("obstacle", 0.05, [-0.45, -0.15], trigger="horizontal")
        assert scene.check_perturbations() == ["obstacle"] and pert.fired
        np.testing.assert_allclose(scene.object_position("obstacle")[:2], [-0.45, -0.15], atol=1e-9)
    finally:
        scene.perturbations.clear()


def test_prediction_posture_near_takes_the_nearest_point_of_the_segment():
    from vmtorch.control.obstacle_controller import Prediction

    pts = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]])
    pred = Prediction(pts, np.arange(4)[:, None] * np.ones((4, 7)), np.arange(4)[:, None] * np.ones((4, 3)),
                      np.array(["via", "via", "pre", "pre"]))
    q, qt = pred.posture_near([0.19, 0.0, 0.0], "via")  # nearest *via* point is index 1, not the pre point 2
    np.testing.assert_array_equal(q, np.ones(7))
    np.testing.assert_array_equal(qt, np.ones(3))
    assert pred.posture_near([0.0, 0, 0], "pre")[0][0] == 2
    assert pred.posture_near([0.0, 0, 0], "descent") is None


def test_via_segment_with_follow_prediction_stays_near_the_predicted_posture(world):
    """follow_prediction: while the palm goes to the via-point and waits there, the arm IK's rest posture is the
    checker's predicted one, so the executed posture at the via-point stays near the prediction; with the GMR rest
    (the previous behaviour) the null space drifts away from it (docs/obstacle.md: wrist 40 deg in trial 31)."""
    from vmtorch.control.obstacle_controller import ViaSegment

    robot, scene = world
    err = {}
    for follow in (True, False):
        oc = _controller(robot, scene, follow_prediction=follow)
        try:
            st, tag, cyls = _tagged_obstacle_on_the_path(oc, robot, scene)
            best = oc.choose_via(st, tag, cyls)
            pred, via = best["pred"], best["via"]
            for k in range(90):  # to the via-point and 1-2 s waiting there
                palm = robot.palm_pose()[0]
                q_rest, qt_rest = pred.posture_near(palm, "via") if follow else (oc._rest(palm), None)
                oc.ctl.cycle(st, ViaSegment(gaze_point=via, palm_position=via, hand_posture=best["hand"],
                                            q_rest=q_rest, torso_rest=qt_rest, grasp=False, hold_hand=best["hand"]))
            palm = robot.palm_pose()[0]
            assert np.linalg.norm(palm - via) < 0.03
            q_pred, qt_pred = pred.posture_near(palm, "via")
            err[follow] = np.degrees(np.abs(np.r_[robot.joints("arm") - q_pred, robot.joints("torso") - qt_pred]).max())
        finally:
            oc.close()
    assert err[True] < 10.0
    assert err[True] < err[False]


def test_arm_overlap_test_of_the_obstacle_blob(world):
    """arm_overlaps: a blob around the projection of the palm (the arm in front of the obstacle) is occluded; the
    same blob in the far image corner, or with the obstacle in front of the arm, is not."""
    robot, scene = world
    oc = _controller(robot, scene)
    try:
        _start(oc.ctl, robot, scene, [-0.30, 0.05], [-0.45, -0.15])
        palm = robot.palm_pose()[0]
        robot.reset_joints("head", oc.ctl.gaze.solve(palm, oc.ctl.q_torso, robot.joints("head"), max_iter=30).q_head)
        T, K = robot.camera_pose("right"), robot.intrinsics["right"]
        pc = T[:3, :3].T @ (palm - T[:3, 3])
        u, v = K.fx * pc[0] / pc[2] + K.cx, K.fy * pc[1] / pc[2] + K.cy
        assert 20 < u < K.width - 20 and 20 < v < K.height - 20
        mask = np.zeros((K.height, K.width), bool)
        mask[int(v) - 5:int(v) + 6, int(u) - 5:int(u) + 6] = True
        behind = palm + 0.2 * (palm - T[:3, 3]) / np.linalg.norm(palm - T[:3, 3])  # obstacle behind the palm
        assert oc.arm_overlaps(mask, T, K, behind)
        in_front = T[:3, 3] + 0.5 * (palm - T[:3, 3])  # halfway between camera and palm: the arm is behind it
        assert not oc.arm_overlaps(mask, T, K, in_front)
        far = np.zeros_like(mask)
        far[:6, :6] = True
        pts = oc.arm_points()
        pcs = (pts - T[:3, 3]) @ T[:3, :3]
        uu, vv = K.fx * pcs[:, 0] / pcs[:, 2] + K.cx, K.fy * pcs[:, 1] / pcs[:, 2] + K.cy
        if np.all((uu > 6 + oc.ocfg.occlusion_margin_px) | (vv > 6 + oc.ocfg.occlusion_margin_px)):
            assert not oc.arm_overlaps(far, T, K, behind)
        assert not oc.arm_overlaps(np.zeros_like(mask), T, K, behind)
    finally:
        oc.close()


def test_replan_fallback_takes_the_clearest_of_the_wider_search(world):
    """replan_below_m: when the best via candidate is predicted below the threshold (here: always), the wider
    search (higher via-points, straight up first, the accepted yaws, descent scored) runs and its clearest plan is
    taken: at least as clear as that search's candidates at the chosen yaw; with min_clearance_m above every
    prediction the choice is refused (None -> outcome blocked), never a plan with a foreseen contact."""

    robot, scene = world
    oc = _controller(robot, scene, replan_below_m=1.0, replan_yaw=False)
    try:
        st, tag, cyls = _tagged_obstacle_on_the_path(oc, robot, scene)
        best = oc.choose_via(st, tag, cyls)
        assert best is not None and best["replanned"]
        wide = [c for c in oc.candidates[oc.n_plain_candidates:] if c[-1]["max_position_error_m"] <= 2 * oc.ocfg.via_reach_tol_m]
        assert {c[0] for c in wide} >= {"up"}
        assert best["clearance_m"] == pytest.approx(max(c[-1]["clearance_m"] for c in wide))
        oc.ocfg.min_clearance_m = best["clearance_m"] + 0.01
        assert oc.choose_via(st, tag, cyls) is None
    finally:
        oc.close()


def test_success_by_distance_bins():
    from vmtorch.experiments.obstacle_eval import success_by_distance

    rows = [{"target": [0.0, 0.0, 0.0], "obstacle_start": [0.0, d], "success": ok}
            for d, ok in [(0.05, True), (0.069, False), (0.07, True), (0.09, True), (0.09, False), (0.2, True)]]
    rows.append({"outcome": "error", "success": False})  # no scene: not counted
    assert success_by_distance(rows, (0.07, 0.085, 0.10)) == [(1, 2), (1, 1), (1, 2), (1, 1)]


def test_a_plan_predicted_inside_the_obstacle_is_not_executed(world):
    """min_clearance_m: when every accepted yaw's grasp / descent is predicted closer to the obstacle than that
    (here 1 m: always), the trial ends as target_blocked before the robot moves (a foreseen contact is never
    executed); without the threshold the same scene is not refused."""
    robot, scene = world
    for lim, refused in ((1.0, True), (None, False)):
        oc = _controller(robot, scene, min_clearance_m=lim)
        try:
            st, tag, cyls = _tagged_obstacle_on_the_path(oc, robot, scene)
            oc.choose_yaw_for_clearance(st, cyls)
            assert oc.yaw_predicted_contact is refused
            assert any(isinstance(v, float) for v in oc.yaw_scores.values())
            if refused:
                q0 = robot.joints("arm")
                r = oc.run_trial()
                assert r.outcome == "target_blocked" and not r.result.success and not r.contact
                np.testing.assert_allclose(robot.joints("arm"), q0, atol=1e-3)  # the robot has not moved
        finally:
            oc.close()


def test_reyaw_for_blocked_takes_an_accepted_yaw_that_is_not_blocked(world):
    """reyaw_blocked: an obstacle where the open fingers would be at the grasp with yaw 0 (they reach 9.5 cm
    beyond the palm) blocks yaw 0; the yaw is chosen again among the accepted yaws and is one that is not blocked;
    with the obstacle on the glass itself every yaw is blocked: None (target_blocked)."""
    robot, scene = world
    oc = _controller(robot, scene)
    try:
        _start(oc.ctl, robot, scene, [-0.30, 0.04], [-0.45, -0.15])  # the obstacle out of the way for the start
        st = oc.ctl.begin_trial()
        st.yaw = 0.0
        cyls = {"obstacle": oc.cylinder("obstacle", np.array([-0.40, 0.085, 0.0]))}
        assert oc.target_blocked(st.est, 0.0, cyls) == "obstacle"
        yaw = oc.reyaw_for_blocked(st, cyls)
        assert yaw is not None and oc.target_blocked(st.est, yaw, cyls) is None
        assert isinstance(oc.yaw_scores[round(float(np.degrees(yaw)))], float)  # accepted by the controller
        on_glass = {"obstacle": oc.cylinder("obstacle", st.est + np.array([0.0, 0.03, 0.0]))}
        assert oc.reyaw_for_blocked(st, on_glass) is None
    finally:
        oc.close()


def test_orient_turn_is_gradual_and_keeps_the_palm_in_place(world):
    """orient_at_via: the commanded palm rotation turns from the palm's orientation to the grasp orientation at
    orient_rate_deg_s (no step larger than rate x dt, the goal reached at n_turn); executed with the palm held at
    the via-point the palm stays within 1 cm of it, while the instant switch (the previous behaviour) lets the
    lagging wrist swing the palm farther away (docs/obstacle.md, session 6: 3-4 cm in obstacle trial 23)."""
    from scipy.spatial.transform import Rotation

    from vmtorch.control.obstacle_controller import ViaSegment
    from vmtorch.data.demos import grasp_frame

    robot, scene = world
    drift = {}
    for gradual in (True, False):
        oc = _controller(robot, scene)
        try:
            _start(oc.ctl, robot, scene, [-0.30, 0.04], [-0.45, -0.15], offset=(0.0, 0.12, 0.15))
            st = oc.ctl.begin_trial()
            # a free-orientation posture at the via-point: position-only IK with the passing rest posture
            palm0 = robot.palm_pose()[0]
            q = oc.ctl.arm.solve(palm0, None, st.q_torso_cmd, robot.joints("arm"), max_iter=200,
                                 q_rest=oc._rest(palm0)).q_arm
            robot.reset_joints("arm", q)
            st.q_arm_cmd = q.copy()
            turn = oc._orient_turn()
            Rg = grasp_frame(st.est, st.yaw)[1]
            n = turn["n_turn"](Rg)
            if gradual:
                Rs = [turn["turn"](Rg, k) for k in range(n)]
                steps = [np.degrees((Rotation.from_matrix(a).inv() * Rotation.from_matrix(b)).magnitude())
                         for a, b in zip(Rs[:-1], Rs[1:])]
                assert max(steps) <= oc.ocfg.orient_rate_deg_s * oc.ctl.cfg.dt + 1e-6
                np.testing.assert_allclose(Rs[-1], Rg, atol=1e-9)
                assert n >= 3  # the free posture is far from the grasp orientation: a real turn
            far = 0.0
            for k in range(n + 25):
                R = turn["turn"](Rg, k) if gradual else Rg
                # the gaze held where it is (no eye-arm coupling), as in run_trial's orient segment
                oc.ctl.cycle(st, ViaSegment(gaze_point=oc._fixation_point, palm_position=turn["palm"],
                                            palm_rotation=R, q_rest=oc._rest(turn["palm"]), grasp=False, tol_m=0.0,
                                            free_rotation=False, fixed_rotation=True))
                far = max(far, float(np.linalg.norm(robot.palm_pose()[0] - turn["palm"])))
            drift[gradual] = far
        finally:
            oc.close()
    assert drift[True] < 0.01
    assert drift[True] < drift[False]


def _see(oc, robot):
    """Render both eyes into the controller's image cache (as the target perception of a cycle does)."""
    oc.ctl.images = {s: (robot.render(s), robot.camera_pose(s)) for s in ("left", "right")}
    return oc.perceive_obstacles()


def test_model_area_gate_takes_a_blob_shrunk_by_the_camera_and_rejects_a_hidden_one(world):
    """gate_model_area (perturb_obstacle trial 12, session 8): the cameras moving back (torso pitch 15 -> 0 deg)
    shrink the obstacle's blob by more than 20 %: the area gate alone rejects that unoccluded detection, the gate on
    blob area / model area takes it (the model's projection shrinks with it; ratio 1.0-1.15 unoccluded); a blob
    with its lower half hidden, the cameras unchanged, is still rejected."""
    robot, scene = world
    areas = {}
    for flag in (False, True):
        oc = _controller(robot, scene, gate_model_area=flag)
        try:
            _start(oc.ctl, robot, scene, [-0.30, 0.05], [-0.30, -0.06])  # the obstacle left of the glass, arm away
            obst = scene.object_position("obstacle")
            gaze = lambda: robot.reset_joints("head", oc.ctl.gaze.solve(  # noqa: E731
                obst, robot.joints("torso"), robot.joints("head"), max_iter=30).q_head)
            gaze()
            first = _see(oc, robot)
            assert "obstacle" in first
            spec = oc.specs["obstacle"]
            a0 = [oc.ctl.segmenter.segment(oc.ctl.images[s][0], spec).area_px for s in ("left", "right")]
            for s in ("left", "right"):
                m = oc.model_area_px("obstacle", first["obstacle"], oc.ctl.images[s][1], robot.intrinsics[s])
                assert 1.0 <= a0[("left", "right").index(s)] / m <= 1.15
            robot.reset_joints("torso", np.zeros(3))
            gaze()
            seen = _see(oc, robot)
            a1 = [oc.ctl.segmenter.segment(oc.ctl.images[s][0], spec).area_px for s in ("left", "right")]
            assert min(a1[0] / a0[0], a1[1] / a0[1]) < 0.8  # shrunk below the gate's occlusion_frac
            areas[flag] = seen
            if flag:
                np.testing.assert_allclose(seen["obstacle"][:2], obst[:2], atol=0.01)
                # hide the lower half of the blob in both images (the cameras unchanged): still occluded
                for s in ("left", "right"):
                    img = oc.ctl.images[s][0].copy()
                    mask = oc.ctl.segmenter.segment(img, spec).mask
                    vs = np.nonzero(mask)[0]
                    cut = mask & (np.arange(mask.shape[0])[:, None] > 0.5 * (vs.min() + vs.max()))
                    img[cut] = (128, 116, 104)
                    oc.ctl.images[s] = (img, oc.ctl.images[s][1])
                assert oc.perceive_obstacles() == {}
        finally:
            robot.reset_joints("torso", np.radians([15.0, 0.0, 0.0]))
            oc.close()
    assert areas[False] == {} and "obstacle" in areas[True]


def test_retreat_withdraws_the_palm_from_an_obstacle_that_jumped_against_the_hand(world):
    """retreat_m (perturb_obstacle trial 12, session 8): in the first cycle the obstacle jumps to 4.5 cm left of
    the palm centre, between the hand and the glass (the thumb ~1 cm from it); with the reflex the palm withdraws
    (retreats logged from the first cycle that sees the jump, the robot's distance from the obstacle grows by
    > 1.5 cm over the withdrawal, no via-point is chosen during it); without it there is no withdrawal
    and the reach goes on towards the glass, i.e. towards the obstacle."""
    robot, scene = world
    gain = {}
    for lim in (0.025, None):
        oc = _controller(robot, scene, retreat_m=lim, timeout_s=0.4, clearance_yaw=False)
        try:
            _start(oc.ctl, robot, scene, [-0.30, 0.04], [-0.30, -0.07])  # the obstacle seen, left of the glass
            palm = robot.palm_pose()[0]
            scene.perturbations.clear()
            scene.add_perturbation("obstacle", 10.0, [palm[0], palm[1] - 0.045])  # fires at the first step
            r = oc.run_trial(perturbed=("obstacle",))
            d = r.log["robot_obstacle_m"]  # (cycles,) closest robot-obstacle surface distance after each cycle
            if lim is None:
                assert r.retreats == []
            else:
                assert [c for c, _, _ in r.retreats] == [2, 3, 4]  # the jump is seen in cycle 2 (last cycle's images)
                assert r.retreats[0][1] < lim
            gain[lim] = d[4] - d[1]  # over the three cycles of the withdrawal
            if lim is not None:
                assert all(p["cycle"] > r.retreats[-1][0] for p in r.plans if p.get("via") is not None)
        finally:
            scene.perturbations.clear()
            oc.close()
    assert gain[0.025] > 0.015 and gain[0.025] > gain[None] + 0.01


def test_torso_fallback_clears_a_grasp_that_the_upright_torso_cannot(world):
    """blocked_torso_rests_deg (perturb_obstacle trial 15, session 8): the obstacle 10 cm behind the glass (towards
    the robot) and 4 cm to its right, where the side grasp's forearm lies: from the upright torso every accepted
    yaw's grasp / descent is predicted in contact; with the torso rolled and turned ([15, -15, -20] deg) yaw -60
    clears it, and the trial's torso command and rest are set there; without the option there is no fallback."""
    robot, scene = world
    glass, obst = [-0.352, 0.0825], [-0.2496, 0.1247]
    oc = _controller(robot, scene, blocked_torso_rests_deg=[[15.0, -15.0, -20.0]], blocked_yaw_candidates_deg=[-45, -60])
    try:
        _start(oc.ctl, robot, scene, glass, [-0.45, -0.15], offset=(0.03, 0.15, 0.09))
        st = oc.ctl.begin_trial()
        c = scene.object_position("obstacle").copy()
        c[:2] = obst
        cyls = {"obstacle": oc.cylinder("obstacle", c)}  # the model where the obstacle jumped to
        oc.choose_yaw_for_clearance(st, cyls)
        assert oc.yaw_predicted_contact  # upright torso: every accepted yaw in contact
        qtc = st.q_torso_cmd.copy()
        fb = oc.torso_fallback(st, cyls)
        assert fb is not None and fb["clearance_m"] >= 0.0 and np.degrees(fb["yaw"]) == pytest.approx(-60.0)
        assert oc.target_blocked(st.est, fb["yaw"], cyls) is None and not oc.yaw_predicted_contact
        np.testing.assert_allclose(np.degrees(st.q_torso_cmd[1:]), [-15.0, -20.0])
        assert st.q_torso_cmd[0] == pytest.approx(qtc[0])
        np.testing.assert_allclose(np.degrees(oc.ctl.q_torso), [15.0, -15.0, -20.0])
        oc.ctl.q_torso = oc._q_torso0.copy()
        robot.set_targets("torso", qtc)
        off = _controller(robot, scene, blocked_torso_rests_deg=None)
        try:
            assert off.torso_fallback(st, cyls) is None
        finally:
            off.close()
    finally:
        oc.close()


def test_occluded_dv_flags_a_detection_hidden_a_little_more_every_cycle(world):
    """occluded_dv (perturb_obstacle trial 26, session 9): the lower part of the obstacle's blob hidden a little
    more every cycle (8 % of its height per cycle in the right image, the cameras unchanged) passes the occlusion
    gate, which compares with the last accepted detection, and the stereo estimate rises; the blob's centroid moves
    off the centroid of the model projected at the estimate. With the option the detections more than 10 % of the
    model's height off count as occluded (their jumps wait for occluded_jump_cycles), without it none does; the
    unoccluded detection lies within 3 % in both images and is not flagged."""
    robot, scene = world
    flags = {}
    for frac in (0.1, None):
        oc = _controller(robot, scene, gate_model_area=True, occluded_dv=frac)
        try:
            _start(oc.ctl, robot, scene, [-0.30, 0.05], [-0.30, -0.06])  # the obstacle left of the glass, arm away
            obst = scene.object_position("obstacle")
            robot.reset_joints("head", oc.ctl.gaze.solve(obst, robot.joints("torso"), robot.joints("head"),
                                                          max_iter=30).q_head)
            spec = oc.specs["obstacle"]

            def dv(est, images):
                out = []
                for s in ("left", "right"):
                    m = oc.model_projection("obstacle", est, images[s][1], robot.intrinsics[s])
                    out.append(abs(oc.ctl.segmenter.segment(images[s][0], spec).uv[1] - m["v"]) / m["height"])
                return max(out)

            first = _see(oc, robot)
            assert "obstacle" in first and not oc.occluded["obstacle"]
            clean = dict(oc.ctl.images)
            assert dv(first["obstacle"], clean) < 0.03
            mask = oc.ctl.segmenter.segment(clean["right"][0], spec).mask
            vs = np.nonzero(mask)[0]
            zs, occ, dvs = [], [], []
            for k in range(1, 8):  # the lower k * 8 % of the right blob hidden
                img = clean["right"][0].copy()
                cut = mask & (np.arange(mask.shape[0])[:, None] > vs.max() - 0.08 * k * (vs.max() - vs.min()))
                img[cut] = (128, 116, 104)
                oc.ctl.images = {"left": clean["left"], "right": (img, clean["right"][1])}
                seen = oc.perceive_obstacles()
                assert "obstacle" in seen  # the gate takes every step
                zs.append(seen["obstacle"][2])
                occ.append(oc.occluded["obstacle"])
                dvs.append(dv(seen["obstacle"], oc.ctl.images))
            assert zs[-1] - first["obstacle"][2] > 0.03  # the estimate rose
            flags[frac] = occ
        finally:
            oc.close()
    assert not any(flags[None]) and flags[0.1][-1] and not flags[0.1][0]


def test_second_arm_needs_a_left_arm_and_a_reachable_ready_posture(world):
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from vmtorch.sim.robot import ICub

    robot, scene = world
    sa = {"ready_palm_m": [-0.26, -0.22, 0.08], "controller": {"q_torso_deg": [15.0, 0.0, -20.0]}}
    with pytest.raises(ValueError, match="needs a robot with a left arm"):
        _controller(robot, scene, second_arm=sa)
    both = ICub(urdf_cfg={"left_arm": True})
    try:
        both.reset_joints("torso", np.radians([15.0, 0.0, 0.0]))
        sc2 = instantiate(OmegaConf.load(ROOT / "configs" / "scene" / "obstacle.yaml"), robot=both)
        oc = _controller(both, sc2, second_arm=sa)
        oc.place_second_arm()
        lp = both.palm_pose(side="left")[0]
        assert np.linalg.norm(lp - np.array(sa["ready_palm_m"])) < 0.003  # where asked, the torso unmoved
        np.testing.assert_allclose(both.joints("torso"), np.radians([15.0, 0.0, 0.0]), atol=1e-9)
        assert oc.second.robot.palm_pose()[0][1] > 0  # the mirrored world sees it on the right
        oc.close()
        with pytest.raises(ValueError, match="out of the left arm's reach"):
            _controller(both, sc2, second_arm={**sa, "ready_palm_m": [-0.20, -0.16, 0.06]}).place_second_arm()
        with pytest.raises(ValueError, match="unknown keys"):
            _controller(both, sc2, second_arm={**sa, "arm": "left"}).second_controller()
    finally:
        both.close()


@pytest.mark.slow
def test_second_arm_grasps_where_the_right_arm_is_blocked():
    """perturb_obstacle trial 8 (seed 0): the obstacle stands where the right forearm would be at every accepted
    yaw (target_blocked before moving); the left arm, driven by the same controller in the mirrored world, grasps
    the glass without touching the obstacle."""
    from vmtorch.experiments import obstacle_eval as oe

    suite = oe.suite_config("perturb_obstacle")
    suite["plot"] = False
    ck = {"cds": str(ROOT / "checkpoints" / "cds.pt"), "rest_posture": str(ROOT / "checkpoints" / "rest_posture.pt")}
    (row,) = oe._worker((suite, ck, [8], 0, "perturb", False))
    assert row["second_arm"]["first_outcome"] == "target_blocked"
    assert row["second_arm"]["switched"] and row["arm"] == "left"
    assert row["success"] and not row["contact"]


@pytest.mark.slow
def test_gaze_limit_release_and_one_phantom_withdrawal_grasp_two_right_arm_trials():
    """perturb_obstacle trials 17 and 25 (seed 0), right arm. 17: the torso leaned back over the obstacle holds
    the glass beyond the head's limits; without gaze_limit_release the arm waited 7 s for an eye that could not
    converge (timeout). 25: the hand occluding the obstacle made its centroid jump back and forth; every phantom
    started a withdrawal (four) and the glass was dropped; retreat_occluded_max: 1 allows one."""
    from vmtorch.experiments import obstacle_eval as oe

    suite = oe.suite_config("perturb_obstacle")
    suite["plot"] = False
    ck = {"cds": str(ROOT / "checkpoints" / "cds.pt"), "rest_posture": str(ROOT / "checkpoints" / "rest_posture.pt")}
    (r17,) = oe._worker((suite, ck, [17], 0, "perturb", True))
    assert r17["success"] and not r17["contact"] and r17["arm"] == "right"
    assert max(r17["log"]["gaze_limit_px"]) > 5.0  # the release was what let the arm go on
    (r25,) = oe._worker((suite, ck, [25], 0, "perturb", False))
    assert r25["success"] and not r25["contact"] and r25["arm"] == "right"
    assert len(r25["retreats"]) <= suite["obstacle_controller"]["retreat_cycles"]  # one withdrawal (a row a cycle)
