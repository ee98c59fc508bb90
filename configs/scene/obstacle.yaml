# Obstacle-avoidance scene (thesis chapter 4, coupled CDS with an obstacle): target wine glass and obstacle
# champagne glass on the table. Colours for HSV segmentation (OpenCV hue): target red H ~ 0, obstacle green H ~ 62.
# Build with hydra.utils.instantiate(cfg.scene, robot=robot).
_target_: vmtorch.sim.scene.Scene
table:
  center_xy: [-0.35, 0.0]
  size: [0.44, 0.8]
  top_z: -0.05
  thickness: 0.03
  rgba: [0.55, 0.5, 0.45, 1.0]
  friction: 0.8
objects:
  target:                     # wine glass (iCub-sized)
    role: target
    shape: cylinder
    size: [0.02, 0.10]
    position: [-0.30, 0.05]
    rgba: [0.9, 0.05, 0.05, 1.0]   # red
    mass_kg: 0.05
    friction: 1.0
  obstacle:                   # champagne flute, iCub-sized (human ~6 cm x 24 cm halved)
    role: obstacle
    shape: cylinder
    size: [0.015, 0.12]
    position: [-0.22, 0.12]   # between the hand's start (right, near) and the target
    rgba: [0.1, 0.8, 0.1, 1.0]     # green
    mass_kg: 0.04
    friction: 1.0
perturbations: []
