"""Forward planning and obstacle tagging (vmtorch.control.planning): geometry against hand-computed references,
the numpy mental simulation against FrozenCDS.step, and bad input."""

from pathlib import Path

import numpy as np
import pytest
import torch

from vmtorch.control.planning import (Cylinder, EyeArmPlanner, PlannerConfig, avoidance_side, plan_obstacles,
                                      segment_point_distance, tag_obstacle, via_point)

CKPT = Path(__file__).resolve().parents[1] / "checkpoints" / "cds.pt"
MARGIN, CORONAL = 0.025, -0.05


def straight(y0=0.25, y1=0.0, x=-0.25, z=0.02, n=26):
    """A palm path along -y (right to left, parallel to the coronal plane) at fixed x, z."""
    y = np.linspace(y0, y1, n)
    return np.stack([np.full(n, x), y, np.full(n, z)], 1)


def cyl(x, y, r=0.015, zb=-0.05, zt=0.07, name="obstacle"):
    return Cylinder(x, y, zb, zt, r, name)


def test_segment_point_distance_matches_hand_computed():
    P = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    d, s = segment_point_distance(P, np.array([0.5, 0.3]))
    assert d == pytest.approx([0.3, 0.5])
    assert s == pytest.approx([0.5, 0.3])
    d, s = segment_point_distance(P, np.array([-1.0, 0.0]))  # beyond the first end: clamped to s = 0
    assert d[0] == pytest.approx(1.0) and s[0] == 0.0


@pytest.mark.parametrize("dx, kind, side", [
    (0.0, "certain", "anterior"),     # the path runs through the axis
    (0.03, "certain", "anterior"),    # 3 cm towards the body, inside r + margin = 4 cm: the path passes in front
    (-0.039, "certain", "posterior"),  # 3.9 cm in front of the path: the path passes behind it (body side)
    (0.05, "likely", "anterior"),     # 5 cm behind the path (between the path and the body): forearm collision
    (-0.05, None, None),              # 5 cm in front: ignored
])
def test_tagging_certain_likely_ignored(dx, kind, side):
    path = straight()
    t = tag_obstacle(path, cyl(-0.25 + dx, 0.12), MARGIN, CORONAL)
    assert t.kind == kind
    assert t.side == side
    assert t.min_distance_m == pytest.approx(abs(dx), abs=1e-9)


def test_certain_side_follows_where_the_path_passes():
    # hand-computed: the path at x = -0.25 passes the axis at x = -0.23 on its anterior (-x) side
    t = tag_obstacle(straight(), cyl(-0.23, 0.1), MARGIN, CORONAL)
    assert (t.kind, t.side) == ("certain", "anterior")
    assert avoidance_side("certain", np.array([-0.20, 0.1, 0.0]), cyl(-0.23, 0.1)) == "posterior"
    assert avoidance_side(None, np.zeros(3), cyl(0, 0)) is None


def test_likely_needs_the_obstacle_in_front_of_the_coronal_plane_and_between_path_and_body():
    path = straight()
    assert tag_obstacle(path, cyl(-0.04, 0.12), MARGIN, CORONAL).kind is None  # behind the coronal plane
    assert tag_obstacle(path, cyl(-0.15, 0.35), MARGIN, CORONAL).kind is None  # beside the slice (y out of the path)
    assert tag_obstacle(path, cyl(-0.15, 0.12), MARGIN, CORONAL, likely=False).kind is None  # likely switched off
    assert tag_obstacle(path, cyl(-0.15, 0.12), MARGIN, CORONAL).kind == "likely"


def test_height_of_the_enlarged_cylinder_counts():
    path = straight(z=0.10)  # 10 cm above the root: above an obstacle topping at 0.07 + 0.025 margin
    assert tag_obstacle(path, cyl(-0.25, 0.12), MARGIN, CORONAL).kind is None
    assert tag_obstacle(straight(z=0.09), cyl(-0.25, 0.12), MARGIN, CORONAL).kind == "certain"


def test_a_segment_crossing_the_cylinder_between_samples_is_caught():
    path = np.array([[-0.25, 0.30, 0.02], [-0.25, -0.05, 0.02]])  # two samples far on either side
    assert tag_obstacle(path, cyl(-0.25, 0.12), MARGIN, CORONAL).kind == "certain"


def test_via_point_is_d_safety_from_the_axis_on_the_chosen_side():
    c = cyl(-0.26, 0.1)
    np.testing.assert_allclose(via_point(c, "anterior", 0.071, 0.03), [-0.331, 0.1, 0.03])
    np.testing.assert_allclose(via_point(c, "posterior", 0.071, 0.03), [-0.189, 0.1, 0.03])
    with pytest.raises(ValueError, match="side"):
        via_point(c, "left", 0.071, 0.0)
    with pytest.raises(ValueError, match="d_safety"):
        via_point(c, "anterior", 0.0, 0.0)


def test_several_obstacles_come_in_path_order():
    path = straight()  # runs from y = 0.25 to y = 0
    cfg = PlannerConfig(margin_m=MARGIN, coronal_x_m=CORONAL)
    tags = plan_obstacles(path, [cyl(-0.25, 0.05, name="second"), cyl(-0.30, 0.15, name="ignored"),
                                 cyl(-0.25, 0.20, name="first")], cfg)
    assert [t.name for t in tags] == ["first", "second", "ignored"]
    assert [t.kind for t in tags] == ["certain", "certain", None]


def test_cylinder_bad_input():
    with pytest.raises(ValueError, match="radius"):
        Cylinder(0, 0, 0, 1, -0.1)
    with pytest.raises(ValueError, match="z_top"):
        Cylinder(0, 0, 1, 0, 0.1)
    with pytest.raises(ValueError, match="non-finite"):
        Cylinder(np.nan, 0, 0, 1, 0.1)
    with pytest.raises(ValueError, match="margin"):
        cyl(0, 0).enlarged(-0.01)
    with pytest.raises(ValueError, match="path"):
        tag_obstacle(np.zeros((3, 2)), cyl(0, 0), MARGIN, CORONAL)


@pytest.fixture(scope="module")
def model():
    from vmtorch.models.cds import load_cds

    return load_cds(CKPT)


def test_mental_simulation_matches_frozen_cds_step(model):
    """The numpy eye-arm rollout equals FrozenCDS.step's xi_a (the hand DS does not feed back into eye or arm)."""
    fz = model.frozen()
    planner = EyeArmPlanner(fz, PlannerConfig(dt=0.04, max_steps=40, converge_m=0.0))
    e0, a0 = np.array([40.0, -25.0]), np.array([0.04, 0.15, 0.03])
    A, E = planner.rollout(e0, a0)
    e, a = torch.tensor(e0[None]), torch.tensor(a0[None])
    h = torch.zeros(1, 9, dtype=model.dtype)
    for k in range(1, len(A)):
        out = fz.step(e, a, h, 0.04)
        e, a, h = out["xi_e"], out["xi_a"], out["xi_h"]
        np.testing.assert_allclose(A[k], a[0].numpy(), atol=1e-12)
        np.testing.assert_allclose(E[k], e[0].numpy(), atol=1e-9)
    assert len(A) == 41 > 2 * planner.chunk_steps  # across chunk boundaries of the batched coupling


def test_batched_gmr_plan_equals_single_queries(model):
    from vmtorch.control.planning import _Plan

    plan = _Plan(model.frozen().plans["arm"])
    X = np.random.default_rng(0).normal(0, 0.1, (7, plan.din))
    np.testing.assert_allclose(plan.batch(X), np.stack([plan(x) for x in X]), atol=1e-14)


def test_mental_simulation_converges_and_stops(model):
    planner = EyeArmPlanner(model, PlannerConfig(converge_m=0.003))
    A, E = planner.rollout([30.0, 10.0], [0.04, 0.12, 0.03])
    assert len(A) < planner.cfg.max_steps
    assert len(E) == len(A)  # the eye states integrated ahead (in chunks) are cut at the arm's convergence
    assert np.linalg.norm(A[-1]) < 0.003
    with pytest.raises(ValueError, match="finite"):
        planner.rollout([np.nan, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(TypeError, match="CDS"):
        EyeArmPlanner(object())


def test_fingertips_ahead_of_the_palm_tag_an_obstacle_the_palm_misses():
    """The palm path passes 8 cm behind the obstacle (ignored for a point hand); the fingertips, 9.5 cm ahead of
    the palm (-x with a hand pointing forward), go through it: certain, and avoided on the palm's side (posterior)."""
    from vmtorch.control.planning import hand_paths, tag_hand

    cfg = PlannerConfig(margin_m=MARGIN, coronal_x_m=CORONAL)
    palm = straight(x=-0.25)
    c = cyl(-0.33, 0.12)
    assert tag_obstacle(palm, c, MARGIN, CORONAL).kind is None
    R = np.diag([-1.0, -1.0, 1.0])  # palm-frame x (towards the fingers) = root -x
    paths = hand_paths(palm, R, cfg.hand_points_m)
    np.testing.assert_allclose(paths[1][:, 0], -0.25 - 0.095)
    t = tag_hand(paths, c, cfg)
    assert (t.kind, t.side) == ("certain", "posterior")
    assert plan_obstacles(paths, [c], cfg)[0].kind == "certain"
