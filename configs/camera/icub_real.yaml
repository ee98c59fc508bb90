# A calibrated real iCub (../shared/icub-facts.md): per-eye intrinsics that differ from the simulator.
# Useful as a "real robot" with camera discrepancies when testing adaptation of learned maps.
left:
  fx: 219.1
  fy: 219.0
  cx: 174.7
  cy: 102.9
  width: 320
  height: 240
  near: 0.01
  far: 10.0
right:
  fx: 225.9
  fy: 227.0
  cx: 157.9
  cy: 113.5
  width: 320
  height: 240
  near: 0.01
  far: 10.0
