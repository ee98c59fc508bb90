"""vmtorch: visuomotor coordination of a humanoid robot (eye-arm-hand) in PyTorch.

Subpackages (one layer of the system each):
    sim          the pybullet iCub world: robot, cameras, scene, differentiable kinematics
    data         babbling, demonstrations, datasets
    models       torch modules: gmm, seds, cds couplings, imle, projection, attention
    control      controllers, forward planning, obstacles, IK
    vision       segmentation, stereo, detectors, attention-driven processing
    experiments  saccade adaptation, lesions, protocols
"""

__version__ = "0.1.0"
