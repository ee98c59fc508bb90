"""The joint-space controller (Algorithm 2, vmtorch.control.joint_controller): open-loop saccades (no vision in
flight, the head lands on the gaze map's target), the maps queried only at the first pass, the arm driven in joint
space without IK in the loop, clear errors for a wrong model or mode."""

import numpy as np
import pytest
from omegaconf import OmegaConf

from vmtorch.experiments.joint_eval import CONFIGS, _build, _set_up, load_suite


@pytest.fixture(scope="module")
def rig():
    suite = load_suite("reach_joint")
    suite["controller"]["mode"] = "open_loop"
    robot, scene, ctl = _build(suite)
    yield suite, robot, scene, ctl
    robot.close()


def test_open_loop_saccade_runs_without_vision_and_lands_on_the_map_target(rig):
    from vmtorch.experiments.reach_eval import _sample_scenario

    suite, robot, scene, ctl = rig
    _set_up(ctl, robot, scene, _sample_scenario(np.random.default_rng(3), suite["chapter3"], False), suite["chapter3"],
            False)
    calls = []
    perceive = ctl.perceive
    ctl.perceive = lambda: (calls.append(ctl.robot.joints("head")), perceive())[1]
    try:
        st = ctl.begin_trial()
        n_begin = len(calls)
        q0 = robot.joints("head")
        for _ in range(30):
            ctl.cycle(st)
    finally:
        ctl.perceive = perceive
    q_t = np.asarray(st.log["q_t"][0])
    fix = next((k for k, e in st.log["events"][1:]), len(st.log["q_t"]))  # cycle of the first corrective saccade
    # the saccade: vision ran once before it (the first pass) and never while the head was away from its target
    assert n_begin == 1
    assert len(calls) > n_begin  # vision resumed at the fixation (perturbation detection)
    q_ts = np.asarray(st.log["q_t"])
    heads = np.asarray(st.log["q_head"])
    for q in calls[n_begin:]:  # every later look happened at a fixation of the then current gaze target
        i = int(np.argmin(np.linalg.norm(heads - q, axis=1)))  # the cycle of the look; its target before the cycle:
        assert np.linalg.norm(q - q_ts[max(i - 1, 0)]) < ctl.cfg.fixation_tol_rad
    assert np.linalg.norm(q0 - q_t) > 0.05  # a real saccade
    # open loop: the head approaches its target monotonically and lands on it before vision is used again
    d = np.linalg.norm(heads[:fix + 1] - q_t, axis=1)  # heads are logged at the start of each cycle
    assert np.all(np.diff(d) <= 1e-9) and d[-1] < ctl.cfg.fixation_tol_rad
    # the maps are queried at the first pass, the gaze map again for corrective saccades at fixations, both again
    # when vision at a fixation finds the target moved (perturbation); never in flight; no IK (open-loop mode)
    ev = st.log["events"]
    assert ev[0] == (0, "first_pass") and all(e in ("corrective_saccade", "perturbation") for _, e in ev[1:])
    n_pert = sum(e == "perturbation" for _, e in ev)
    assert sum(v > 0 for v in st.timings["arm_map"]) == 1 + n_pert and max(st.timings["arm_ik"]) == 0.0
    assert sum(v > 0 for v in st.timings["gaze_map"]) == len(ev)
    # the arm moves towards the map's arm target in joint space
    x_t = np.asarray(st.log["x_t"][0])
    xa = np.linalg.norm(np.asarray(st.log["x_c"]) - x_t, axis=1)
    assert xa[-1] < 0.8 * xa[0]
    # the hand DS runs towards the checkpoint's hand attractor; the logs are in the chapter-3 convention (hand
    # minus the power grasp) whatever the attractor, the model's own desired state beside them
    from vmtorch.sim.hand import hand_posture

    q_cmd = np.asarray(st.log["q_hand_cmd"])
    np.testing.assert_allclose(np.asarray(st.log["xi_h"]), q_cmd - hand_posture("power_grasp"), atol=1e-12)
    np.testing.assert_allclose(np.asarray(st.log["xi_h_des"]) - np.asarray(st.log["xi_h_des_model"]),
                               np.broadcast_to(ctl.hand_target - hand_posture("power_grasp"), q_cmd.shape), atol=1e-12)
    dh = np.linalg.norm(q_cmd - ctl.hand_target, axis=1)
    assert dh[-1] < dh[0]
    # coupling_deadband_rad (the suites: 0.01): at a fixation the eye-arm coupling reads a gaze state of 0, i.e. the
    # desired arm state is the coupling's value at 0 (by the model itself, independent of the controller's code)
    import torch

    db = ctl.cfg.coupling_deadband_rad
    assert db > 0
    fixated = np.linalg.norm(np.asarray(st.log["xi_e_q"]), axis=1) < 0.5 * db
    assert fixated.sum() >= 3
    a0 = ctl.model.desired_arm(torch.zeros(1, 6, dtype=torch.float64)).detach().numpy()[0]
    np.testing.assert_allclose(np.asarray(st.log["xi_a_des"])[fixated], np.broadcast_to(a0, (fixated.sum(), 7)),
                               atol=1e-12)
    # hand_clip: demos (the suites): every hand command inside the demonstrated hand postures of the checkpoint
    from vmtorch.models.cds_joint_training import load_joint_cds

    assert ctl.cfg.hand_clip == "demos"
    lo, hi = load_joint_cds(suite["ckpt"]).hand_range
    assert np.all(q_cmd >= lo - 1e-12) and np.all(q_cmd <= hi + 1e-12)


def test_wrong_model_and_mode_fail_clearly(rig):
    from vmtorch.control.joint_controller import JointCDSController
    from vmtorch.models.cds import load_cds

    suite, robot, scene, ctl = rig
    vision = OmegaConf.to_container(OmegaConf.load(CONFIGS / "vision" / "full_image.yaml"), resolve=True)
    with pytest.raises(ValueError, match="joint-space CDS"):
        JointCDSController(robot, scene, load_cds("checkpoints/cds.pt"), ctl.gaze_map, ctl.gaze_arm_map, vision)
    with pytest.raises(ValueError, match="mode"):
        JointCDSController(robot, scene, ctl.model, ctl.gaze_map, ctl.gaze_arm_map, vision, config={"mode": "fast"})
    with pytest.raises(ValueError, match="refine_seed"):
        JointCDSController(robot, scene, ctl.model, ctl.gaze_map, ctl.gaze_arm_map, vision,
                           config={"refine_seed": "best"})
    with pytest.raises(ValueError, match="jump_approach"):
        JointCDSController(robot, scene, ctl.model, ctl.gaze_map, ctl.gaze_arm_map, vision,
                           config={"jump_approach": "around"})
    with pytest.raises(ValueError, match="hand_target"):
        JointCDSController(robot, scene, ctl.model, ctl.gaze_map, ctl.gaze_arm_map, vision, hand_target=[0.1] * 8)
    # the suites' controller takes the shipped checkpoint's hand attractor (the pre-grasp aperture)
    from vmtorch.models.cds_joint_training import load_joint_cds

    jc = load_joint_cds(suite["ckpt"])
    assert jc.hand_attractor == "mga"
    np.testing.assert_array_equal(ctl.hand_target, jc.hand_target)
    with pytest.raises(ValueError, match="coupling_deadband_rad"):
        JointCDSController(robot, scene, ctl.model, ctl.gaze_map, ctl.gaze_arm_map, vision,
                           config={"coupling_deadband_rad": -0.1})
    with pytest.raises(ValueError, match="hand_clip"):
        JointCDSController(robot, scene, ctl.model, ctl.gaze_map, ctl.gaze_arm_map, vision, config={"hand_clip": "box"})
    with pytest.raises(ValueError, match="hand range"):
        JointCDSController(robot, scene, ctl.model, ctl.gaze_map, ctl.gaze_arm_map, vision, config={"hand_clip": "demos"})


def test_pregrasp_target_sits_back_along_the_approach_axis_on_the_grasp_branch(rig):
    """jump_approach=pregrasp: the arm target after a jump is a posture whose palm (forward kinematics, independent of
    the IK) is pregrasp_m back along the approach axis (+y of the target frame Rz(yaw)) and pregrasp_up_m above the
    grasp position (raised by grasp_up_m), in the grasp orientation; the grasp posture behind it puts the palm on the
    grasp pose; the two postures are near in joint space (one IK branch), and without pregrasp the target is the grasp
    posture."""
    import torch
    from types import SimpleNamespace

    from vmtorch.data.demos import _rz, grasp_frame

    suite, robot, scene, ctl = rig
    cfg = ctl.cfg
    saved = (cfg.pregrasp_m, cfg.pregrasp_up_m, cfg.refine_seed, cfg.grasp_up_m)
    cfg.pregrasp_m, cfg.pregrasp_up_m, cfg.refine_seed = 0.07, 0.02, "map"
    try:
        for est, yaw, up in ((np.array([-0.36, 0.10, 0.0]), 0.0, 0.0),
                             (np.array([-0.30, 0.16, 0.03]), np.radians(-20.0), 0.015)):
            cfg.grasp_up_m = up
            st = SimpleNamespace(est=est, yaw=yaw, q_torso_cmd=np.radians([15.0, 0.0, 0.0]), k=0, log={"events": []})
            x_c = robot.joints("arm")
            ctl._set_arm_targets(ctl.arm_target(ctl.gaze_target(est, robot.joints("head"))), st, x_c, pregrasp=True)
            assert ctl._stage == "pregrasp"

            def palm(q_arm, q_torso):
                with torch.no_grad():
                    T = ctl.kin.palm(torch.as_tensor(np.asarray(q_torso, float)[None]),
                                     torch.as_tensor(np.asarray(q_arm, float)[None]))[0].numpy()
                return T[:3, 3], T[:3, :3]

            g, R = grasp_frame(est, yaw)
            p_pre, R_pre = palm(ctl._x_t, ctl._torso_t)
            p_g, R_g = palm(ctl._x_grasp, ctl._torso_grasp)
            np.testing.assert_allclose(p_g, g + [0.0, 0.0, up], atol=0.005)
            np.testing.assert_allclose((p_pre - g) @ _rz(yaw), [0.0, 0.07, 0.02 + up], atol=0.005)
            assert np.degrees(np.arccos(np.clip((np.trace(R_pre.T @ R) - 1) / 2, -1, 1))) < 5.0
            assert np.degrees(np.arccos(np.clip((np.trace(R_g.T @ R) - 1) / 2, -1, 1))) < 5.0
            assert np.linalg.norm(ctl._x_t - ctl._x_grasp) < 0.6  # one branch: a short joint-space step
            ctl._set_arm_targets(ctl._x_grasp, st, x_c, pregrasp=False)
            assert ctl._stage == "grasp" and np.array_equal(ctl._x_t, ctl._x_grasp)
    finally:
        cfg.pregrasp_m, cfg.pregrasp_up_m, cfg.refine_seed, cfg.grasp_up_m = saved


def _compose(name):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return OmegaConf.to_container(compose(config_name="evaluate", overrides=[f"suite={name}"]).suite, resolve=True)


@pytest.mark.parametrize("joint,chapter3", [("reach_joint", "reach"), ("perturb_target_joint", "perturb_target")])
def test_joint_suites_carry_the_chapter3_suites_scenarios(joint, chapter3):
    """The joint suites' scenario keys and Cartesian controller are the chapter-3 suite's (one place, no copy), both
    as Hydra composes them and as load_suite reads them (scripts inside a Hydra app); the joint controller's grasp
    and reachability settings follow the chapter-3 controller's."""
    from vmtorch.experiments.reach_eval import _sample_scenario

    js, cs = _compose(joint), _compose(chapter3)
    assert js == load_suite(joint)
    assert {k: v for k, v in js["chapter3"].items()} == cs
    for key in ("lift_m", "touch_trigger_m", "touch_approach_m", "torso_dofs", "yaw_choice", "timeout_s"):
        assert js["controller"][key] == cs["controller"][key]
    for seed in range(5):
        a = _sample_scenario(np.random.default_rng(seed), js["chapter3"], chapter3 == "perturb_target")
        b = _sample_scenario(np.random.default_rng(seed), cs, chapter3 == "perturb_target")
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_joint_and_chapter3_trials_start_from_the_same_scene(rig):
    """Same seed -> same glass (and support column), same palm start, same gaze point in both controllers' set-up;
    only the start head posture differs (the gaze map's eye/neck split vs the gaze IK)."""
    from vmtorch.control import CDSController
    from vmtorch.experiments.reach_eval import _sample_scenario, _world, set_up_trial
    from vmtorch.models.cds import load_cds

    suite, robot, scene, ctl = rig
    ch3 = _compose("reach")
    r2, s2, vision = _world(ch3)
    try:
        cart = CDSController(r2, s2, load_cds("checkpoints/cds.pt"), vision, config=ch3["controller"])
        raised = 0
        for seed in range(6):
            sc = _sample_scenario(np.random.default_rng(seed), suite["chapter3"], False)
            c1, _ = _set_up(ctl, robot, scene, sc, suite["chapter3"], False)
            c2, _ = set_up_trial(cart, r2, s2, _sample_scenario(np.random.default_rng(seed), ch3, False), ch3, False)
            np.testing.assert_allclose(c1, c2, atol=1e-9)
            assert ("support" in scene.objects) == ("support" in s2.objects)
            raised += "support" in scene.objects
            if "support" in scene.objects:
                np.testing.assert_allclose(scene.object_position("support"), s2.object_position("support"), atol=1e-9)
            np.testing.assert_allclose(robot.palm_pose()[0], r2.palm_pose()[0], atol=2e-3)
            np.testing.assert_allclose(robot.joints("torso"), r2.joints("torso"), atol=1e-6)
        assert raised > 0  # the draw includes glasses on the support column
    finally:
        r2.close()


def test_gaze_lead_rate_is_left_out_when_no_trial_measures_it_as_in_reach_eval():
    """One definition for both suites: the lead rate over the trials where the lead is defined; none -> the key is
    left out (reach_eval: NaN, dropped), not 0.0; gaze_lead_measured_n says over how many trials."""
    from vmtorch.experiments.joint_eval import _metrics

    base = {"outcome": "success", "success": True, "time_to_grasp_s": 1.0, "final_palm_error_m": 0.004}
    m = _metrics([dict(base, gaze_lead_ms=float("nan")), dict(base)], perturb=False, joint=True)
    assert "gaze_leads_rate" not in m and "gaze_lead_ms_median" not in m and m["gaze_lead_measured_n"] == 0
    m = _metrics([dict(base, gaze_lead_ms=400.0), dict(base, gaze_lead_ms=-40.0), dict(base, gaze_lead_ms=float("nan"))],
                 perturb=False, joint=True)
    assert m["gaze_leads_rate"] == 0.5 and m["gaze_lead_measured_n"] == 2 and m["gaze_lead_ms_median"] == 180.0


@pytest.mark.slow
def test_feedback_mode_grasps_a_near_raised_glass_leaning_the_torso(rig):
    """reach_joint trial 4 (seed 0): a glass on its column at the near edge (x -0.279, z 0.073) that the fixed 15 deg
    torso cannot grasp-and-lift (it was 'unreachable'); feedback mode leans the torso with the refinement IK, no
    IK runs in the cycles between target changes, and the glass is lifted."""
    from vmtorch.experiments.reach_eval import _sample_scenario

    suite, robot, scene, ctl = rig
    ctl.cfg.mode = "feedback"
    try:
        sc = _sample_scenario(np.random.default_rng(4), suite["chapter3"], False)
        assert sc["target"][0] > -0.29 and sc["target"][2] > 0.06
        _set_up(ctl, robot, scene, sc, suite["chapter3"], False)
        torso0 = robot.joints("torso")[0]
        r = ctl.run_trial()
    finally:
        ctl.cfg.mode = "open_loop"
    assert r.outcome == "success", r.outcome
    torso = np.asarray(r.log["q_torso"])[:, 0]
    assert abs(torso[-1] - torso0) > np.radians(3)  # the torso moved (leaning back from the near glass)
    ik = np.asarray(r.timings_ms["arm_ik"]) > 0
    assert 1 <= ik.sum() <= 0.3 * len(ik)  # refinements at target changes only, not every cycle


def test_pregrasp_falls_back_to_shorter_or_inexact_pregrasp_postures_before_the_direct_approach(rig):
    """perturb_target_joint trials 17, 31, 43, 46 (seed 0) timed out / dropped because the pre-grasp IK 8 cm back
    did not converge for a far jumped glass (residuals 2-5 mm, 0.04-0.1 rad) and the controller silently took the
    direct approach. Here the arm IK is made to fail beyond 7 cm: with pregrasp_fallback_m the first shorter
    distance is taken (forward kinematics of the result), with pregrasp_accept_* the inexact 8 cm posture, and with
    neither the direct approach, logged as pregrasp_failed."""
    import dataclasses
    import torch
    from types import SimpleNamespace

    from vmtorch.data.demos import _rz, grasp_frame

    suite, robot, scene, ctl = rig
    cfg = ctl.cfg
    est, yaw = np.array([-0.34, 0.10, 0.0]), np.radians(10.0)
    g0, _ = grasp_frame(est, yaw)
    real = ctl.arm.solve

    def solve(position, rotation, q_torso, q0, **kw):
        r = real(position, rotation, q_torso, q0, **kw)
        if (np.asarray(position) - g0) @ _rz(yaw) @ [0.0, 1.0, 0.0] > 0.07:  # "out of reach" beyond 7 cm back
            return dataclasses.replace(r, success=False, position_error_m=0.002, rotation_error_rad=0.04)
        return r

    saved = (cfg.pregrasp_m, cfg.pregrasp_up_m, cfg.refine_seed, cfg.grasp_up_m, cfg.pregrasp_fallback_m,
             cfg.pregrasp_accept_m, cfg.pregrasp_accept_rad)
    ctl.arm.solve = solve
    try:
        cfg.pregrasp_m, cfg.pregrasp_up_m, cfg.refine_seed, cfg.grasp_up_m = 0.08, 0.0, "map", 0.0
        x_map = ctl.arm_target(ctl.gaze_target(est, robot.joints("head")))
        for fallback, acc_m, acc_rad, stage, back, event in (((0.06, 0.04), 0.0, 0.0, "pregrasp", 0.06, "pregrasp_6cm"),
                                                             ((0.06,), 0.005, 0.1, "pregrasp", 0.08, "pregrasp_8cm"),
                                                             ((), 0.001, 0.1, "grasp", None, "pregrasp_failed")):
            cfg.pregrasp_fallback_m, cfg.pregrasp_accept_m, cfg.pregrasp_accept_rad = fallback, acc_m, acc_rad
            st = SimpleNamespace(est=est, yaw=yaw, q_torso_cmd=np.radians([15.0, 0.0, 0.0]), k=7, log={"events": []})
            ctl._set_arm_targets(x_map, st, robot.joints("arm"), pregrasp=True)
            assert ctl._stage == stage and st.log["events"] == [(7, event)]
            if back is None:
                assert np.array_equal(ctl._x_t, ctl._x_grasp)
                continue
            with torch.no_grad():
                T = ctl.kin.palm(torch.as_tensor(np.asarray(ctl._torso_t, float)[None]),
                                 torch.as_tensor(np.asarray(ctl._x_t, float)[None]))[0].numpy()
            np.testing.assert_allclose((T[:3, 3] - g0) @ _rz(yaw), [0.0, back, 0.0], atol=0.006)
    finally:
        ctl.arm.solve = real
        (cfg.pregrasp_m, cfg.pregrasp_up_m, cfg.refine_seed, cfg.grasp_up_m, cfg.pregrasp_fallback_m,
         cfg.pregrasp_accept_m, cfg.pregrasp_accept_rad) = saved


@pytest.mark.slow
def test_perturb_target_joint_trial_46_succeeds_with_the_pregrasp_fallback():
    """The replayed failing trial (perturb_target_joint, seed 0, trial 46 = seed 46 alone): a timeout with the
    previous pre-grasp rule (no fallback, converged IK only), a grasp with the suite's settings."""
    from vmtorch.experiments.joint_eval import run_joint_trials

    s = load_suite("perturb_target_joint")
    assert list(s["controller"]["pregrasp_fallback_m"]) and s["controller"]["pregrasp_accept_m"] > 0
    new = run_joint_trials(s, 1, 46, True, 1, progress=False)[0]
    s["controller"].update(pregrasp_fallback_m=[], pregrasp_accept_m=0.0, pregrasp_accept_rad=0.0)
    old = run_joint_trials(s, 1, 46, True, 1, progress=False)[0]
    assert new["perturbation_fired"] and old["perturbation_fired"]
    assert new["outcome"] == "success" and old["outcome"] != "success", (new["outcome"], old["outcome"])
