"""Networks: 3D conv blocks, the 3D-2D collapse, 2D backbones and the two estimators."""

from posevox.nets.blocks import AlexNet2d, Collapse3d2d, Conv2dBlock, Conv3dBlock
from posevox.nets.estimators import (
    FastRotationNet,
    FastTranslationNet,
    Heatmap,
    PaperRotationNet,
    PaperTranslationNet,
    RotationNet,
    TranslationNet,
    build_rotation_net,
    build_translation_net,
    yaw_confidence,
    yaw_modes,
)
from posevox.nets.stage import (
    EngineStage1Net,
    EngineStage2Net,
    Stage1Net,
    Stage2Net,
    StageNet,
)

__all__ = [
    "AlexNet2d",
    "Collapse3d2d",
    "Conv2dBlock",
    "Conv3dBlock",
    "EngineStage1Net",
    "EngineStage2Net",
    "FastRotationNet",
    "FastTranslationNet",
    "Heatmap",
    "PaperRotationNet",
    "PaperTranslationNet",
    "RotationNet",
    "Stage1Net",
    "Stage2Net",
    "StageNet",
    "TranslationNet",
    "build_rotation_net",
    "build_translation_net",
    "yaw_confidence",
    "yaw_modes",
]
