"""Render docs/img/robot.png: the simulated iCub holding the target glass, seen from the front-right, and the
views of its two eye cameras. Run: ``python docs/img/make_robot_png.py`` (a few seconds on one core)."""

from pathlib import Path

import cv2
import numpy as np
from hydra.utils import instantiate
from omegaconf import OmegaConf

from vmtorch.sim.hand import hand_posture, palm_ik, side_grasp_rotation
from vmtorch.sim.robot import ICub
from vmtorch.sim.scene import external_view

ROOT = Path(__file__).resolve().parents[2]


def main(out: Path = ROOT / "docs" / "img" / "robot.png") -> Path:
    with ICub() as robot:
        cfg = OmegaConf.load(ROOT / "configs" / "scene" / "obstacle.yaml")
        cfg.objects.target.position = [-0.27, 0.12]
        cfg.objects.obstacle.position = [-0.30, 0.02]
        scene = instantiate(cfg, robot=robot)
        scene.add_object("ball", "sphere", [0.02], [-0.36, -0.12, 0.10], [0.1, 0.2, 0.95], mass_kg=0.0)
        R = side_grasp_rotation()
        grasp = scene.object_position("target") - R @ np.array([0.005, 0.0, 0.025])
        q = palm_ik(robot, grasp + [0, 0.04, 0], R, q0=np.radians([-30, 30, 0, 60, 0, 0, 0]), max_iter=600).q_arm
        robot.reset_joints("arm", q)
        robot.reset_joints("hand", hand_posture("open"))
        for a in np.linspace(0, 1, 7)[1:]:
            q = palm_ik(robot, grasp + [0, 0.04 * (1 - a), 0], R, q0=q).q_arm
            robot.move_to("arm", q, tol=2e-3, max_steps=200)
        robot.move_to("hand", hand_posture("pre_grasp"), max_steps=240)
        robot.set_targets("hand", hand_posture("power_grasp"))
        scene.step(240)
        for a in np.linspace(0, 1, 6)[1:]:
            q = palm_ik(robot, grasp + [0, 0, 0.06 * a], R, q0=q).q_arm
            robot.move_to("arm", q, tol=2e-3, max_steps=200)
        # look at the hand (neck pitch, roll, yaw, eyes tilt, version, vergence; found by a grid search that centres
        # the palm in both images)
        robot.reset_joints("head", np.radians([-22, 0, -25, -30, 0, 10]))
        big = external_view(robot.client, 960, 600, target=(-0.18, 0.05, 0.10), distance=0.9, yaw_deg=-65,
                            pitch_deg=-20, fov_deg=40)  # fmt: skip
        eyes = [robot.render(s) for s in ("left", "right")]
    strip = np.concatenate([eyes[0], np.full((240, 960 - 640, 3), 255, np.uint8), eyes[1]], axis=1)
    img = np.concatenate([big, np.full((8, 960, 3), 255, np.uint8), strip], axis=0)
    for x, text in ((6, "left eye (320x240)"), (960 - 320 + 6, "right eye (320x240)")):
        cv2.putText(img, text, (x, 608 + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), img[:, :, ::-1])
    return out


if __name__ == "__main__":
    print(main())
