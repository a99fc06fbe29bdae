"""posevox.lab: the simulated lab (bench, Kinect v2, MoCap, test objects) that stands in for the
paper's hardware, so that everything runs without it.

See :mod:`posevox.lab.lab` for the overview: :class:`Lab` (``lab``) is a scene, a sensor and a
writer. The scene: ``objects`` (test objects, user meshes), ``mocap`` (markers and fitted
labels), ``scene`` (bench, floor, placement), ``cell`` (each sample's bench, camera, light and
depth model); the sensor: ``camera`` (placement, light), ``render`` (Open3D ray casting),
``sensor`` (Kinect v2 effects), ``triangulation`` (structured light, active stereo); what it
gives: ``sample`` (:class:`LabSample`), ``snapshot`` (frames of any meshes); the writers:
``generate`` (a posevox-dataset/1 folder), ``recording`` and ``session``. What defines a lab:
``config`` (:class:`LabConfig`).
"""

from posevox.frames import fit_rigid
from posevox.lab.camera import CameraConfig, LightConfig, camera_pose
from posevox.lab.config import LabConfig
from posevox.lab.generate import GenerateConfig, generate_dataset
from posevox.lab.lab import Lab
from posevox.lab.objects import load_mesh, make_object, object_names
from posevox.lab.sample import DistractorLayout, LabSample
from posevox.lab.sensor import NoiseConfig
from posevox.lab.snapshot import Frame, render_meshes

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
