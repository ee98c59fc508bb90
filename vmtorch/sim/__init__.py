"""The simulated iCub world (pybullet): joint groups, URDF, robot, cameras, kinematics, scene.

``ICub`` and ``Scene`` are imported lazily so that ``import vmtorch.sim.joints`` stays light.
"""

from vmtorch.sim.joints import GROUPS, check_in_limits, eye_pans, hand_coupling, limits
from vmtorch.sim.urdf import build_icub_urdf

__all__ = ["GROUPS", "limits", "check_in_limits", "eye_pans", "hand_coupling", "build_icub_urdf", "ICub", "Scene"]


def __getattr__(name):  # PEP 562 lazy attributes
    if name == "ICub":
        from vmtorch.sim.robot import ICub

        return ICub
    if name == "Scene":
        from vmtorch.sim.scene import Scene

        return Scene
    raise AttributeError(f"module 'vmtorch.sim' has no attribute {name!r}")
