"""GazeIK at the head's joint limits (the active set) and GazeIK.at_limit."""
import numpy as np

from vmtorch.control.gaze_ik import GazeIK

# perturb_obstacle trial 37, the left arm's gaze in the mirrored world (session 11): the torso turned 18 deg, the
# obstacle low on the side, the head read back from pybullet at (within 2e-6 rad of) its neck pitch, neck yaw, eye
# tilt and version limits
POINT = np.array([-0.2349935123, -0.0949904675, 0.0318691008])
Q_TORSO = np.array([0.25584714421, -1.9531237176e-07, -0.3208414289])
Q_HEAD0 = np.array([-0.5235987908, -0.0012030691, 0.785400411, -0.5235977164, 0.5235982297, 0.185530393])
UV_RIGHT, UV_LEFT = np.array([198.1121269783, 136.8032648147]), np.array([198.3628214007, 134.2558870126])  # the
# command of that cycle: the eye DS's next state, the pixels the point should move to


def test_a_head_at_its_limits_moves_inwards_to_reachable_pixels():
    """That cycle's command is reachable: along the neck yaw (the others at their limits) the point moves to
    within 0.5 px of it (the independent reference: a scan of the neck yaw by forward projection). Three
    iterations get within 1 px. The old active set froze every joint at a limit at once (and missed those read
    back 1e-6 inside one): the head stayed put, 11.5 px off, for 7 s of the trial."""
    ik = GazeIK(max_iter=3, tol_px=0.05)
    goal = np.stack([UV_RIGHT, UV_LEFT])
    scan = []
    for yaw in np.radians(np.linspace(35.0, 45.0, 101)):
        for verg in np.radians(np.linspace(9.0, 13.0, 21)):
            q = Q_HEAD0.copy()
            q[2], q[5] = yaw, verg
            scan.append(np.linalg.norm(ik.pixels(POINT, Q_TORSO, q)[0] - goal, axis=1).max())
    assert min(scan) < 0.5  # reachable
    start = np.linalg.norm(ik.pixels(POINT, Q_TORSO, Q_HEAD0)[0] - goal, axis=1).max()
    assert start > 10.0
    r = ik.solve(POINT, Q_TORSO, Q_HEAD0, uv_right=UV_RIGHT, uv_left=UV_LEFT)
    assert r.error_px < 1.0
    assert np.degrees(r.q_head[2]) < 44.0  # the neck yaw left its limit
    assert np.all(r.q_head >= ik.lo) and np.all(r.q_head <= ik.hi)


def test_at_limit_counts_joints_read_back_just_inside_a_limit():
    ik = GazeIK()
    assert ik.at_limit(Q_HEAD0)
    mid = 0.5 * (ik.lo + ik.hi)
    assert not ik.at_limit(mid)
    q = mid.copy()
    q[5] = ik.lo[5] + 1e-6  # vergence 1e-6 rad above its 0 limit
    assert ik.at_limit(q)
    q = mid.copy()
    q[1] = ik.lo[1]  # neck roll: not a joint the solver moves
    assert not ik.at_limit(q)
