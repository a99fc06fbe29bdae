"""posevox.lab: the simulated lab (bench, Kinect v2, MoCap, test objects) that stands in for the
paper's hardware, so that everything runs without it.

See :mod:`posevox.lab.lab` for the overview; the parts are ``objects`` (test objects, user
meshes), ``camera`` (placement, light), ``render`` (Open3D ray casting), ``sensor`` (Kinect v2
effects), ``mocap`` (markers and fitted labels), ``scene`` (bench, floor, placement) and
``generate`` (writing a posevox-dataset/1 folder).
"""

from posevox.frames import fit_rigid
from posevox.lab.camera import CameraConfig, LightConfig, camera_pose
from posevox.lab.generate import GenerateConfig, generate_dataset
from posevox.lab.lab import DistractorLayout, Frame, Lab, LabConfig, LabSample, render_meshes
from posevox.lab.objects import load_mesh, make_object, object_names
from posevox.lab.sensor import NoiseConfig

__all__ = [
    "CameraConfig",
    "DistractorLayout",
    "Frame",
    "GenerateConfig",
    "Lab",
    "LabConfig",
    "LabSample",
    "LightConfig",
    "NoiseConfig",
    "camera_pose",
    "fit_rigid",
    "generate_dataset",
    "load_mesh",
    "make_object",
    "object_names",
    "render_meshes",
]
