"""Synthetic NOCS-style RGB-D scenes of the six categories, with exact ground truth.

Modules, one job each: :mod:`~spdpose.synth.mesh` (mesh primitives), :mod:`~spdpose.synth.shapes`
(the category families), :mod:`~spdpose.synth.materials` (textures), :mod:`~spdpose.synth.scene`
(scene sampling), :mod:`~spdpose.synth.render` (ray casting and shading),
:mod:`~spdpose.synth.sensor` (depth and colour noise), :mod:`~spdpose.synth.writer` (files),
:mod:`~spdpose.synth.generate` (frames end to end), :mod:`~spdpose.synth.collection` (the shape
collection) and :mod:`~spdpose.synth.variety` (shape-variety statistics).
"""

from spdpose.synth.generate import (
    FrameSummary,
    GeneratorConfig,
    RunSummary,
    frame_rng,
    generate_frame,
    generate_scenes,
    render_frame,
)
from spdpose.synth.scene import SceneConfig
from spdpose.synth.sensor import SensorModel
from spdpose.synth.shapes import Shape, make_shape
from spdpose.synth.writer import GENERATOR_VERSION, LABEL_FORMAT

__all__ = [
    "GENERATOR_VERSION",
    "LABEL_FORMAT",
    "FrameSummary",
    "GeneratorConfig",
    "RunSummary",
    "SceneConfig",
    "SensorModel",
    "Shape",
    "frame_rng",
    "generate_frame",
    "generate_scenes",
    "make_shape",
    "render_frame",
]
