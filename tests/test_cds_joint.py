"""The joint-space CDS training (vmtorch.models.cds_joint_training): the hand segmentation at the maximum grip
aperture (task.hand_attractor=mga), the hand attractor carried by the checkpoint, old checkpoints without it."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from vmtorch.data.demos import ensure_default_demos, load_demos
from vmtorch.models.cds_joint_training import joint_space_demos, load_joint_cds, mga_index
from vmtorch.sim.hand import hand_posture

ROOT = Path(__file__).resolve().parents[1]
CKPT = ROOT / "checkpoints" / "cds_joint.pt"


@pytest.fixture(scope="module")
def raw():
    return load_demos(ensure_default_demos(str(ROOT / "data" / "demos")))


def test_mga_segmentation_holds_the_hand_at_its_maximum_aperture(raw):
    from vmtorch.experiments.lesion import GripAperture

    seg = joint_space_demos(raw, hand_attractor="mga")
    old = joint_space_demos(raw)  # default: the power grasp, the demos' own xi_h
    q_grasp = hand_posture("power_grasp")
    ap = GripAperture()
    try:
        for d, s, o in zip(raw, seg, old):
            q = d.extra["q_hand"]
            i = s.extra["mga_index"]
            # independent reference: the sample of the largest thumb-index tip distance (pybullet forward kinematics)
            assert i == int(np.argmax(ap(q)))
            assert 0 < i < len(q) - 5  # the hand opens first and closes afterwards
            np.testing.assert_allclose(s.extra["h_t"], q[i], atol=1e-12)
            # the states: the recorded hand up to the MGA, held at the attractor afterwards (closing left out)
            np.testing.assert_allclose(s.extra["h_t"] + s.xi_h[: i + 1], q[: i + 1], atol=1e-12)
            assert np.all(s.xi_h[i:] == 0.0) and np.all(s.xi_h_dot[i:] == 0.0)
            assert np.linalg.norm(s.xi_h[0]) > 0.3  # relaxed start -> preshape: a real opening
            # the grasp attractor leaves the hand as it was, the arm and head states are the same in both
            np.testing.assert_array_equal(o.xi_h, d.xi_h)
            np.testing.assert_allclose(o.extra["h_t"], q_grasp, atol=1e-9)
            np.testing.assert_array_equal(s.xi_a, o.xi_a)
    finally:
        ap.close()
    with pytest.raises(ValueError, match="hand_attractor"):
        joint_space_demos(raw, hand_attractor="open")
    with pytest.raises(ValueError, match="9"):
        mga_index(np.zeros((5, 3)))


def test_shipped_checkpoint_carries_the_pregrasp_attractor(raw, tmp_path):
    from vmtorch.experiments.lesion import GripAperture
    from vmtorch.models.cds import save_cds
    from vmtorch.models.seds import stability_certificate

    model, h_t, kind, (lo, hi) = load_joint_cds(CKPT)
    assert kind == "mga"
    seg = joint_space_demos(raw, hand_attractor="mga")
    n_train = len(raw) - 3
    np.testing.assert_allclose(h_t, np.mean([d.extra["h_t"] for d in seg[:n_train]], 0), atol=1e-9)
    ap = GripAperture()
    try:
        a = ap(np.stack([h_t, hand_posture("power_grasp"), raw[0].extra["q_hand"][0]]))
    finally:
        ap.close()
    assert a[0] > a[2] > a[1] + 0.05  # preshape wider than the relaxed start, both far wider than the power grasp
    assert stability_certificate(model.hand)["stable"]
    # the demonstrated hand range: every training demo's relaxed start and preshape inside it, the power grasp not
    for d in seg[:n_train]:
        q = d.extra["h_t"] + d.xi_h
        assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)
    assert np.all(lo <= h_t) and np.all(h_t <= hi) and not np.all(hand_posture("power_grasp") <= hi)
    # a checkpoint without the key (before the segmentation) is read as the power-grasp attractor
    p = save_cds(tmp_path / "old.pt", model)
    _, h_old, kind_old, rng_old = load_joint_cds(p)
    assert kind_old == "grasp" and rng_old is None
    np.testing.assert_array_equal(h_old, hand_posture("power_grasp"))


def test_train_task_segments_the_hand_and_stores_its_attractor(tmp_path):
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "task=cds_joint", "threads=1", "task.plot=false",
           f"ckpt_dir={tmp_path}", f"out_dir={tmp_path / 'run'}", "task.seds.max_steps=5"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    model, h_t, kind, _ = load_joint_cds(tmp_path / "cds_joint.pt")
    assert kind == "mga" and model.hand.mu.shape[0] == 2
    # the hand DS converges to the attractor on its own (lesioned): from a relaxed start the hand OPENS
    from vmtorch.experiments.lesion import GripAperture

    x0 = [torch.zeros(1, 6, dtype=torch.float64), torch.zeros(1, 7, dtype=torch.float64),
          torch.as_tensor((load_demos(str(ROOT / "data" / "demos"))[0].extra["q_hand"][0] - h_t)[None])]
    r = model.with_lesion("arm_hand").frozen().rollout(*x0, 0.01, 200)
    ap = GripAperture()
    try:
        a = ap(h_t + r.xi_h[0].numpy())
        a_t = ap(h_t[None])[0]
    finally:
        ap.close()
    assert a[-1] > a[0] + 0.005 and abs(a[-1] - a_t) < 1e-3
