# Babbling scene (thesis 4.3.2, 5.2.1-5.2.2): the table and a ball the babbling code moves around (static:
# mass 0, so it floats wherever it is put). Colour for HSV segmentation: blue, OpenCV hue H ~ 116.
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
  ball:                       # iCub-sized ball (human ~8 cm halved)
    role: ball
    shape: sphere
    size: [0.02]              # radius
    position: [-0.28, 0.08, 0.08]
    rgba: [0.1, 0.2, 0.95, 1.0]    # blue
    mass_kg: 0.0              # static: held in space by the babbling code
    friction: 1.0
perturbations: []
