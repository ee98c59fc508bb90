# Reaching scene (thesis chapter 4): the table in front of the iCub and the target wine glass.
# Build with hydra.utils.instantiate(cfg.scene, robot=robot) -> vmtorch.sim.scene.Scene.
# Root frame: x backward (the workspace has x < 0), y to the robot's right, z up; metres.
# Colours are saturated and far apart in hue for HSV segmentation (OpenCV hue H in [0, 180)):
#   target red H ~ 0, obstacle green H ~ 62, ball blue H ~ 116; the robot (S <= 0.15) and table (S ~ 0.18) are not.
_target_: vmtorch.sim.scene.Scene
table:
  center_xy: [-0.35, 0.0]     # front edge at x = -0.13, clear of the robot
  size: [0.44, 0.8]           # depth (x), width (y)
  top_z: -0.05                # table top 5 cm below the root frame origin (iCub waist)
  thickness: 0.03
  rgba: [0.55, 0.5, 0.45, 1.0]
  friction: 0.8
objects:
  target:                     # wine glass, iCub-sized (human ~8 cm x 20 cm halved): upright cylinder
    role: target
    shape: cylinder
    size: [0.02, 0.10]        # radius, height
    position: [-0.27, 0.12]   # (x, y): stands on the table
    rgba: [0.9, 0.05, 0.05, 1.0]   # red
    mass_kg: 0.05
    friction: 1.0
perturbations: []
