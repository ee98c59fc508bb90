"""Controllers: the CDS eye-arm-hand controller (Algorithm 1) and its gaze / arm inverse kinematics."""

from vmtorch.control.arm_ik import ArmIK, ArmIKResult
from vmtorch.control.cds_controller import CDSController, ControllerConfig, Segment, TrialResult, TrialState
from vmtorch.control.gaze_ik import GazeIK, GazeIKResult

__all__ = ["ArmIK", "ArmIKResult", "GazeIK", "GazeIKResult", "CDSController", "ControllerConfig", "Segment", "TrialResult", "TrialState"]
