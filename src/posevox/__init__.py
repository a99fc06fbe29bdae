"""posevox: model-free object pose estimation from coloured RGB-D point clouds.

The pipeline follows Cai, Yu and Pham, "3D Convolution on RGB-D Point Clouds for Accurate
Model-free Object Pose Estimation": a cloud is moved into the workbench (base) frame with the
calibrated ``T_c2b``, voxelised over the workspace, a first network regresses the object's x, y;
a finer crop around that point is voxelised and a second network gives its yaw.
"""

from posevox.errors import PoseVoxError

__version__ = "0.1.0"
__all__ = ["PoseVoxError", "__version__"]
