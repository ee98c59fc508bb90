# The simulated iCub (vmtorch.sim.robot.ICub): torso, neck + eyes, right arm, right hand in one pybullet client.
# Build with hydra.utils.instantiate(cfg.robot) (client=None connects a new p.DIRECT client); the trial suites build
# theirs from it by name (suite.robot: icub, vmtorch.experiments.evaluate.suite_robot).
# Angles in radians; joint limits are the real-robot limits of vmtorch.sim.joints (not configurable here).
_target_: vmtorch.sim.robot.ICub
urdf: null            # null: vmtorch.sim.urdf.build_icub_urdf(urdf_cfg), cached under ~/.cache/vmtorch/urdf
urdf_cfg:
  model: iCubGazeboV2_5
  cache_dir: null
timestep_s: 0.004166666666666667   # 1/240 s, pybullet's default
gravity_m_s2: 9.81
max_velocity_rad_s:   # speed limits of position control (per physical joint of the group)
  torso: 0.35         # ~20 deg/s
  head: 1.5           # ~86 deg/s (neck and eyes; saccades are simulated kinematically with reset_joints)
  arm: 0.8            # ~46 deg/s
  hand: 2.0           # finger joints
max_force:            # motor force limits [N m]
  torso: 200.0
  head: 20.0
  arm: 40.0
  hand: 0.5           # finger joints: ~12 N at 4 cm; the grasp test fails below ~0.2 or with friction 0.05
position_gain: 0.3
hand_friction: 1.5            # lateral friction of palm and finger links (rubber-like finger pads)
hand_spinning_friction: 0.002
hand_rolling_friction: 0.0
intrinsics: null      # null: iCub simulator cameras for both eyes; or {left: {...}, right: {...}} (configs/camera)
initial: null         # optional {group: [q...]} start posture (radians)
