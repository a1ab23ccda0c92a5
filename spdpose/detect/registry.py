"""The detector kinds a segmenter file can be, and opening a file of any of them."""

from __future__ import annotations

from pathlib import Path

from spdpose.detect import rgbd
from spdpose.detect.detection import Segmenter
from spdpose.detect.onnx_segmenter import SEGMENTER_KIND, OnnxSegmenter
from spdpose.runtime.onnx_session import open_model


def open_segmenter(path: str | Path, threads: int = 0, *, use_classifier: bool = True
                   ) -> Segmenter:
    """Open a segmenter file of either contract: the image-only instance segmenter
    (:class:`OnnxSegmenter`, e.g. an exported Mask R-CNN) or the light RGB-D one
    (:class:`spdpose.detect.rgbd.RgbdSegmenter`, with the instance classifier its metadata
    names unless ``use_classifier`` is False).
    """
    opened = open_model(path, (SEGMENTER_KIND, rgbd.KIND), "a segmenter",
                        threads=threads)
    if opened.metadata.get("spdpose.kind") == rgbd.KIND:
        return rgbd.RgbdSegmenter(opened, threads=threads,
                                  use_classifier=use_classifier)
    return OnnxSegmenter(opened.path, opened=opened)
