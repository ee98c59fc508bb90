"""The CDS controller (vmtorch.control): gaze/arm IK against pybullet, one closed-loop physics grasp-and-lift,
vision drop-outs, and the 'unreachable' / 'not visible' outcomes (the robot does not move)."""

from pathlib import Path

import numpy as np
import pytest
from hydra.utils import instantiate
from omegaconf import OmegaConf

from vmtorch.control import CDSController
from vmtorch.data.demos import HAND_REST, grasp_frame
from vmtorch.models.cds import load_cds
from vmtorch.sim.hand import hand_posture, side_grasp_rotation
from vmtorch.sim.robot import ICub

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
CKPT = Path(__file__).resolve().parents[1] / "checkpoints" / "cds.pt"


@pytest.fixture(scope="module")
def world():
    robot = ICub()
    robot.reset_joints("torso", np.radians([15.0, 0.0, 0.0]))
    scene = instantiate(OmegaConf.load(CONFIGS / "scene" / "reach.yaml"), robot=robot)
    vision = OmegaConf.to_container(OmegaConf.load(CONFIGS / "vision" / "full_image.yaml"))
    ctl = CDSController(robot, scene, load_cds(CKPT), vision)
    yield robot, scene, ctl
    robot.close()


def _start(robot, scene, ctl, xy, gaze_offset=(0.06, -0.05, 0.0)):
    robot.reset_home()
    robot.reset_joints("torso", ctl.q_torso)
    scene.perturbations.clear()
    c = scene.move_object("target", xy)
    g, R = grasp_frame(c, 0.0)
    ik = ctl.arm.solve(g + np.array([0.04, 0.09, 0.035]), R, ctl.q_torso, ctl.arm.q_rest, max_iter=200)
    robot.reset_joints("arm", ik.q_arm)
    robot.reset_joints("hand", HAND_REST)
    gz = ctl.gaze.solve(c + np.asarray(gaze_offset), ctl.q_torso, np.radians([-25.0, 0, 0, -15.0, 0, 12.0]), max_iter=30)
    robot.reset_joints("head", gz.q_head)
    return c


def test_ik_solvers_agree_with_pybullet(world):
    robot, _, ctl = world
    R = side_grasp_rotation()
    target = np.array([-0.29, 0.11, 0.02])
    res = ctl.arm.solve(target, R, ctl.q_torso, ctl.arm.q_rest, max_iter=200)
    assert res.success
    robot.reset_joints("arm", res.q_arm)
    np.testing.assert_allclose(robot.palm_pose()[0], target, atol=1.5e-3)
    point = np.array([-0.3, 0.08, 0.0])
    g = ctl.gaze.solve(point, ctl.q_torso, robot.joints("head"), max_iter=30)
    assert g.success
    robot.reset_joints("head", g.q_head)
    from vmtorch.sim.camera import project_np

    for side in ("left", "right"):
        uv, _, _ = project_np(point[None], robot.camera_pose(side), robot.intrinsics[side])
        np.testing.assert_allclose(uv[0], [160.0, 120.0], atol=0.6)


def test_closed_loop_grasps_and_lifts_the_glass(world):
    robot, scene, ctl = world
    c = _start(robot, scene, ctl, (-0.285, 0.095))
    r = ctl.run_trial()
    assert r.outcome == "success", r.outcome
    assert r.lift_m >= 0.05 and r.time_to_grasp_s < 4.0
    e, a = np.linalg.norm(r.log["xi_e"], axis=1), np.linalg.norm(r.log["xi_a"], axis=1)
    # the gaze leads: the retinal error is down to 10 % of its start before the palm distance is
    assert np.argmax(e <= 0.1 * e[0]) < np.argmax(a <= 0.1 * a[0])
    # the stereo estimate of the target is within 2 cm of the truth (the centroid of the visible blob is biased up)
    assert np.linalg.norm(r.log["target_est"][-1] - c) < 0.02


@pytest.mark.slow
def test_vision_dropouts_keep_the_last_estimate(world):
    robot, scene, ctl = world
    _start(robot, scene, ctl, (-0.30, 0.07))
    drop = list(range(3, 12))
    # with the suites' tactile completion of the approach (configs/suite/reach.yaml): without it the grasp at this
    # placement is marginal -- the palm 0.7 mm off at the grasp start decides between a lift and a glass pushed
    # away (seen in session 7 with and without these drop-outs; the drop-outs themselves change the estimate by < 1 mm)
    touch = ctl.cfg.touch_approach_m
    ctl.cfg.touch_approach_m = 0.015
    try:
        r = ctl.run_trial(dropout_cycles=drop)
    finally:
        ctl.cfg.touch_approach_m = touch
    assert not r.log["vision_ok"][drop].any()
    np.testing.assert_array_equal(r.log["target_est"][3], r.log["target_est"][11])
    assert r.outcome == "success", r.outcome


def test_unreachable_and_not_visible_targets_do_not_move_the_robot(world):
    robot, scene, ctl = world
    _start(robot, scene, ctl, (-0.285, 0.095))
    c = scene.move_object("target", (-0.5, 0.32))  # on the far right of the table: beyond the arm
    gz = ctl.gaze.solve(c, ctl.q_torso, robot.joints("head"), max_iter=30)
    robot.reset_joints("head", gz.q_head)
    q0 = robot.joints("arm")
    r = ctl.run_trial()
    assert r.outcome == "unreachable" and not r.success
    np.testing.assert_allclose(robot.joints("arm"), q0, atol=1e-6)
    _start(robot, scene, ctl, (-0.285, 0.095))
    robot.reset_joints("head", np.radians([10.0, 0.0, 40.0, 20.0, 25.0, 5.0]))  # looking up and away
    q0 = robot.joints("arm")
    r = ctl.run_trial()
    assert r.outcome == "not_visible"
    np.testing.assert_allclose(robot.joints("arm"), q0, atol=1e-6)


def test_arm_ik_with_torso_pitch_agrees_with_pybullet(world):
    """ArmIK(torso_dofs=(0,)): the torso pitch joins the solve (inside its range), FK matches pybullet."""
    from vmtorch.control import ArmIK

    robot, _, ctl = world
    ik = ArmIK(kinematics=ctl.kin, torso_dofs=(0,), torso_range=np.radians([[0.0, 40.0]]))
    R = side_grasp_rotation()
    target = np.array([-0.40, 0.12, 0.0])  # far: the fixed-torso arm cannot reach it
    assert not ctl.arm.solve(target, R, ctl.q_torso, ctl.arm.q_rest, max_iter=200).success
    res = ik.solve(target, R, ctl.q_torso, ik.q_rest, max_iter=300)
    assert res.success and 0.0 <= res.q_torso[0] <= np.radians(40.0) + 1e-9
    assert res.q_torso[0] > ctl.q_torso[0] + np.radians(5.0)  # it leaned forward
    np.testing.assert_array_equal(res.q_torso[1:], ctl.q_torso[1:])  # roll and yaw are not torso_dofs
    robot.reset_joints("torso", res.q_torso)
    robot.reset_joints("arm", res.q_arm)
    np.testing.assert_allclose(robot.palm_pose()[0], target, atol=1.5e-3)
    robot.reset_joints("torso", ctl.q_torso)
    with pytest.raises(ValueError, match="torso_range"):
        ArmIK(kinematics=ctl.kin, torso_dofs=(0,), torso_range=np.radians([[-40.0, 10.0]]))


def test_robot_contacts_report_the_touching_links(world):
    robot, scene, ctl = world
    c = _start(robot, scene, ctl, (-0.285, 0.095))
    assert scene.robot_contacts("target") == {}  # the palm starts ~10 cm away
    g, R = grasp_frame(c, 0.0)
    ik = ctl.arm.solve(g + np.array([0.0, -0.015, 0.0]), R, ctl.q_torso, robot.joints("arm"), max_iter=200)
    robot.reset_joints("arm", ik.q_arm)  # palm 1.5 cm into the glass
    hit = scene.robot_contacts("target")
    assert "r_hand" in hit and hit["r_hand"] < 0.0
    assert "r_hand" not in scene.robot_contacts("table")
    with pytest.raises(ValueError, match="unknown object"):
        scene.robot_contacts("teapot")


def test_hand_touches_only_for_hand_links_on_the_target(world):
    robot, scene, ctl = world
    c = _start(robot, scene, ctl, (-0.285, 0.095))
    assert not ctl.hand_touches()  # ~10 cm away
    g, R = grasp_frame(c, 0.0)
    ik = ctl.arm.solve(g + np.array([0.0, -0.015, 0.0]), R, ctl.q_torso, robot.joints("arm"), max_iter=200)
    robot.reset_joints("arm", ik.q_arm)
    assert ctl.hand_touches() and not ctl.hand_touches("table")


def test_gaze_ik_eye_centring_keeps_the_fixation_and_turns_the_neck(world):
    """The null-space secondary task must not cost fixation accuracy; it moves the eyes off their version limit."""
    from vmtorch.control.gaze_ik import GazeIK

    robot, _, ctl = world
    point = np.array([-0.40, 0.18, 0.0])  # far right: the eyes alone would sit at their limit
    q0 = np.radians([-30.0, 0.0, -10.0, 10.0, 30.0, 12.0])  # eyes at +30 deg version, neck turned away
    plain = GazeIK(intrinsics=(robot.intrinsics["left"], robot.intrinsics["right"]), tol_px=0.05)
    centred = GazeIK(intrinsics=(robot.intrinsics["left"], robot.intrinsics["right"]), tol_px=0.05, center_eyes=0.2)
    a = plain.solve(point, ctl.q_torso, q0, max_iter=40)
    b = centred.solve(point, ctl.q_torso, q0, max_iter=40)
    assert a.success and b.error_px < 0.1
    assert abs(b.q_head[4]) < abs(a.q_head[4]) - np.radians(10.0)  # version left its limit
    with pytest.raises(ValueError, match="center_eyes"):
        GazeIK(center_eyes=1.5)


def test_yaw_choice_margin_picks_the_feasible_yaw_farthest_from_the_arm_limits(world):
    from vmtorch.sim import joints as J

    robot, _, ctl = world
    c = np.array([-0.36, 0.12, 0.0])
    lo, hi = J.limits("arm")

    def margin(yaw):
        g, R = grasp_frame(c, yaw)
        q = ctl.arm.solve(g, R, ctl.q_torso, ctl.arm.q_rest, max_iter=200, q_torso_rest=ctl.q_torso).q_arm
        return np.min(np.minimum(q - lo, hi - q) / (hi - lo))

    first = ctl.choose_yaw(c)
    ctl.cfg.yaw_choice = "margin"
    try:
        best = ctl.choose_yaw(c)
        assert first is not None and best is not None
        assert margin(best) >= margin(first) - 1e-9
        ctl.cfg.yaw_choice = "bogus"
        with pytest.raises(ValueError, match="yaw_choice"):
            ctl.choose_yaw(c)
    finally:
        ctl.cfg.yaw_choice = "first"


def test_via_point_segment_then_grasp(world):
    """Two segments with the same learned CDS: palm to a via-point above the glass (gaze on the glass), then the
    default grasp segment; the log tags the cycles of each segment and the via-point is passed within tolerance."""
    from vmtorch.control import Segment

    robot, scene, ctl = world
    c = _start(robot, scene, ctl, (-0.285, 0.095))
    g, R = grasp_frame(c, 0.0)
    via = g + np.array([0.0, 0.05, 0.05])
    segs = [Segment(palm_position=via, grasp=False, tol_m=0.01), Segment()]
    r = ctl.run_trial(segments=segs)
    seg = r.log["segment"]
    assert seg[0] == 0 and seg[-1] == 1 and np.all(np.diff(seg) >= 0)
    k1 = int(np.argmax(seg == 1))
    assert np.linalg.norm(r.log["palm"][k1 - 1] - via) < 0.02
    assert r.outcome == "success", r.outcome


def test_orientation_coupling_blends_start_and_grasp_orientation(world):
    """orient_near_m: the palm rotation command is the start orientation at the start arm state and the grasp
    orientation from orient_near_m on (a slerp in between)."""
    from scipy.spatial.transform import Rotation

    from vmtorch.control import Segment
    from vmtorch.control.cds_controller import TrialState

    robot, scene, ctl = world
    ctl2 = ctl
    R_g = side_grasp_rotation()
    R_0 = Rotation.from_euler("x", 60, degrees=True).as_matrix() @ R_g
    st = TrialState(k=1, est=np.zeros(3), uv_r=None, yaw=0.0, q_hand_cmd=np.zeros(9), q_arm_cmd=np.zeros(7),
                    q_torso_cmd=np.zeros(3), c0=np.zeros(2), obj_z0=0.0, dropouts=set(), record_images=False, log={},
                    timings={}, palm_rotation0=R_0, xi_a0_norm=0.2)
    seg = ctl2.resolve_segment(Segment(palm_rotation=R_g), st)
    old = ctl2.cfg.orient_near_m
    ctl2.cfg.orient_near_m = 0.05
    try:
        np.testing.assert_allclose(ctl2.palm_rotation(st, seg, 0.2), R_0, atol=1e-9)
        np.testing.assert_allclose(ctl2.palm_rotation(st, seg, 0.04), R_g, atol=1e-12)
        mid = ctl2.palm_rotation(st, seg, 0.125)  # halfway: 30 deg from both
        ang = lambda A, B: np.degrees(np.linalg.norm(Rotation.from_matrix(A @ B.T).as_rotvec()))  # noqa: E731
        assert abs(ang(mid, R_g) - 30.0) < 1e-6 and abs(ang(mid, R_0) - 30.0) < 1e-6
    finally:
        ctl2.cfg.orient_near_m = old
    # defaults and bad attractors: callables are evaluated per cycle, wrong shapes fail with the field's name
    np.testing.assert_allclose(ctl2.resolve_segment(None, st).hand_posture, ctl2.q_grasp)
    got = ctl2.resolve_segment(Segment(q_rest=lambda c, s: np.full(7, 0.1 * s.k)), st).q_rest
    np.testing.assert_allclose(got, np.full(7, 0.1))
    with pytest.raises(ValueError, match="palm_position"):
        ctl2.resolve_segment(Segment(palm_position=[0.0, 1.0]), st)
    with pytest.raises(ValueError, match="q_rest"):
        ctl2.resolve_segment(Segment(q_rest=np.full(7, np.nan)), st)


def test_perturbation_jumps_stay_in_the_box_and_away_from_the_hand():
    from vmtorch.experiments.reach_eval import _sample_scenario

    suite = OmegaConf.to_container(OmegaConf.load(CONFIGS / "suite" / "perturb_target.yaml"))
    c, size = np.array(suite["workspace"]["center"]), np.array(suite["workspace"]["size"])
    lo_j, hi_j = suite["perturbation"]["jump_m"]
    cos = []
    for seed in range(200):
        sc = _sample_scenario(np.random.default_rng(seed), suite, perturb=True)
        jump = sc["new_target"] - sc["target"]
        assert jump[2] == 0.0 and lo_j - 1e-9 <= np.linalg.norm(jump) <= hi_j + 1e-9
        assert np.all(np.abs(sc["new_target"][:2] - c[:2]) <= size[:2] / 2 + 1e-9)
        v = sc["start_offset"][:2] / np.linalg.norm(sc["start_offset"][:2])
        cos.append(jump[:2] @ v / np.linalg.norm(jump))
        assert cos[-1] <= suite["perturbation"]["max_cos_to_hand"] + 1e-9
        lo_t, hi_t = suite["perturbation"]["trigger_distance_m"]
        assert lo_t <= sc["trigger_m"] <= hi_t
    cos = np.array(cos)
    assert (cos < -0.7).mean() > 0.1 and ((cos > -0.3) & (cos < 0.3)).mean() > 0.1  # away and sideways both occur


def test_hand_reopen_uses_the_logged_jump_cycle_not_the_scene_step_counter():
    """Regression: the jump cycle was read from the scene's step counter, which runs over all trials of a worker."""
    from types import SimpleNamespace

    from vmtorch.experiments.reach_eval import _reopen
    from vmtorch.sim.scene import Perturbation

    n = 20
    h = np.zeros((n, 9))
    h[:, 0] = np.r_[np.linspace(3.0, 1.0, 8), np.linspace(1.0, 2.5, 6), np.linspace(2.5, 0.0, 6)]
    moved = np.zeros(n, bool)
    moved[7] = True
    log = {"xi_h_des": h, "target_moved": moved, "xi_a": np.ones((n, 3)) * 0.05, "palm": np.zeros((n, 3)),
           "target_true": np.tile([0.1, 0.0, 0.0], (n, 1))}
    pert = Perturbation("target", 0.1, np.zeros(3), fired=True, fired_at_step=12345)  # a later trial of a worker
    out = _reopen(SimpleNamespace(log=log), pert, 1 / 240, 10)
    assert out["jump_cycle"] == 7
    np.testing.assert_allclose(out["hand_reopen_rad"], 1.5)
    np.testing.assert_allclose(out["trigger_palm_distance_m"], 0.1)


def test_occlusion_gate_rejects_a_shrunken_blob_for_at_most_max_cycles():
    from vmtorch.control.cds_controller import OcclusionGate

    g = OcclusionGate(frac=0.8, max_cycles=2)
    assert g.accept([100, 100])  # first detection: the reference
    assert not g.accept([100, 70])  # one image's blob shrank below 80 %: occluded
    assert not g.accept([60, 100])
    assert g.accept([60, 60])  # after 2 rejections in a row it is taken and becomes the reference
    assert g.accept([50, 50]) and not g.accept([30, 50])
    assert g.accept([30, 50], gate=False) and g.ref.tolist() == [30, 50]
    g.reset()
    assert g.ref is None and g.accept([1, 1])


def test_thumb_first_closes_the_thumb_before_the_fingers_and_still_lifts(world):
    """thumb_first_s: after the thumb opposes, the hand's targets are the thumb's flexion alone (fingers open) for
    that long, then the power grasp; the glass is still lifted. Without it the power grasp follows the opposition
    at once. A negative time is a clear error."""
    robot, scene, ctl = world
    sent = {}
    set_targets = robot.set_targets
    for t in (0.3, 0.0):
        hand = []
        robot.set_targets = lambda g, q, _h=hand: (_h.append(np.asarray(q, float).copy()) if g == "hand" else None,
                                                     set_targets(g, q))[1]
        ctl.cfg.thumb_first_s = t
        try:
            _start(robot, scene, ctl, (-0.285, 0.095))
            r = ctl.run_trial()
        finally:
            ctl.cfg.thumb_first_s = 0.0
            del robot.set_targets
        assert r.outcome == "success", (t, r.outcome)
        sent[t] = hand
    thumb = hand_posture("pre_grasp")
    thumb[2:4] = hand_posture("power_grasp")[2:4]
    power = hand_posture("power_grasp")
    i = next(k for k, q in enumerate(sent[0.3]) if np.allclose(q, power))
    assert np.allclose(sent[0.3][i - 1], thumb)
    assert not any(np.allclose(q, thumb) for q in sent[0.0])
    with pytest.raises(ValueError, match="thumb_first_s"):
        CDSController(robot, scene, ctl.model, OmegaConf.to_container(OmegaConf.load(CONFIGS / "vision" /
                                                                                        "full_image.yaml")),
                      config={"thumb_first_s": -0.1})
