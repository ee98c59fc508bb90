# iCub simulator cameras (thesis 3.2.4; ../shared/icub-facts.md): 320x240, no distortion, ~50 deg vertical FoV.
# Both eyes share these intrinsics. Load with vmtorch.sim.camera.CameraIntrinsics.from_config(cfg.camera.left).
left:
  fx: 257.34
  fy: 257.34
  cx: 160.0
  cy: 120.0
  width: 320
  height: 240
  near: 0.01     # clipping planes for rendering [m]
  far: 10.0
right:
  fx: 257.34
  fy: 257.34
  cx: 160.0
  cy: 120.0
  width: 320
  height: 240
  near: 0.01
  far: 10.0
