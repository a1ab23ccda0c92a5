"""One frame from files to result documents: the unit of work of ``predict`` and batch runs."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

from spdpose.detect.detection import Segmenter, detections_from_files
from spdpose.detect.files import load_detections
from spdpose.detect.onnx_segmenter import DEFAULT_SCORE_THRESHOLD
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics
from spdpose.io.nocs_files import companion_file, read_nocs_map
from spdpose.io.outputs import OutputOptions, render_outputs
from spdpose.io.results import FrameResult
from spdpose.pipeline.predictor import Predictor, load_frame, record_detector


@dataclass(frozen=True)
class FrameFiles:
    """The input files of one frame.

    Attributes:
        rgb, depth: colour and depth images.
        masks: instance-id PNG; meta / labels: its labels (one of the two).
        detections: a detections file (Mask R-CNN result pickle or JSON) instead of masks.
        nocs_map: NOCS coordinate PNG to align instead of running a network.
    """

    rgb: Path
    depth: Path
    masks: Path | None = None
    meta: Path | None = None
    labels: Path | None = None
    nocs_map: Path | None = None
    detections: Path | None = None

    def with_companions(self) -> FrameFiles:
        """Fill in NOCS-style companions (``NNNN_mask.png``, ``NNNN_meta.txt``) that lie beside
        an ``NNNN_color.png`` when masks or labels were not given (and no detections file).
        """
        if self.detections is not None:
            if self.masks is not None:
                raise InputError(self.detections, "give either --detections or --masks, not both")
            return self
        masks, meta = self.masks, self.meta
        if masks is None:
            masks = companion_file(self.rgb, "_mask.png")
            if masks is None:
                raise InputError(self.rgb, "no detections: pass --masks FILE with --meta or --labels")
        if meta is None and self.labels is None:
            meta = companion_file(self.rgb, "_meta.txt")
            if meta is None:
                raise InputError(masks, "instance labels missing: pass --meta or --labels")
        return replace(self, masks=masks, meta=meta)

    def has_own_detections(self) -> bool:
        """Whether the frame brings its detections: masks or a detections file given, or an
        ``NNNN_mask.png`` companion beside the colour image.
        """
        return (self.masks is not None or self.detections is not None
                or companion_file(self.rgb, "_mask.png") is not None)

    def uses_segmenter(self, have_segmenter: bool) -> bool:
        """Whether detections come from a segmenter: one is given and neither masks nor a
        detections file are.
        """
        return have_segmenter and self.masks is None and self.detections is None

    def record(self) -> dict:
        """The optional input paths for the result document."""
        return {k: (str(v) if v is not None else None) for k, v in
                (("masks", self.masks), ("meta", self.meta), ("labels", self.labels),
                 ("detections", self.detections), ("nocs_map", self.nocs_map))}


def predict_files(predictor: Predictor, files: FrameFiles, intrinsics: Intrinsics, *,
                  intrinsics_source: str = "given", depth_scale: float = 1000.0, seed: int = 0,
                  options: OutputOptions | None = None, timings: bool = True,
                  segmenter: Segmenter | None = None, score_threshold: float | None = None,
                  max_objects: int | None = None) -> tuple[FrameResult, dict[str, bytes]]:
    """Read a frame, detect or read its instances, predict, and render its output files in
    memory.

    Detections come from ``files.detections``, else from ``segmenter`` when ``files.masks`` is
    not given, else from the mask files (NOCS-style companions included). ``score_threshold``
    None means the segmenter's own default (its file's ``spdpose.score_threshold``, else 0.5),
    and 0.5 for a detections file; the segmenter's entry in the result records the one used.

    Nothing is written: the caller stores the returned ``{file name: bytes}`` (the JSON last),
    e.g. with :func:`spdpose.io.outputs.write_files_atomically`.

    Returns:
        The frame's result and its rendered files.
    """
    # The whole frame, segmenter included, with one BLAS thread (spdpose.runtime.blas_threads).
    with predictor.serial_blas():
        return _predict_files(predictor, files, intrinsics, intrinsics_source, depth_scale, seed,
                              options, timings, segmenter, score_threshold, max_objects)


def _predict_files(predictor: Predictor, files: FrameFiles, intrinsics: Intrinsics,
                   intrinsics_source: str, depth_scale: float, seed: int,
                   options: OutputOptions | None, timings: bool, segmenter: Segmenter | None,
                   score_threshold: float | None, max_objects: int | None
                   ) -> tuple[FrameResult, dict[str, bytes]]:
    t0 = time.perf_counter()
    use_segmenter = files.uses_segmenter(segmenter is not None)
    if not use_segmenter:
        files = files.with_companions()
    frame = load_frame(files.rgb, files.depth, intrinsics, depth_scale=depth_scale,
                       intrinsics_source=intrinsics_source)
    size = (frame.height, frame.width)
    coords = read_nocs_map(files.nocs_map) if files.nocs_map is not None else None
    t1 = time.perf_counter()
    if score_threshold is None:
        score_threshold = (segmenter.default_score_threshold if use_segmenter
                           else DEFAULT_SCORE_THRESHOLD)
    if use_segmenter:
        detections = segmenter.detect(frame.rgb, frame.depth.metres, score_threshold=score_threshold,
                                      max_objects=max_objects, intrinsics=frame.intrinsics)
    elif files.detections is not None:
        detections = load_detections(files.detections, size, score_threshold=score_threshold,
                                     max_objects=max_objects)
    else:
        detections = detections_from_files(files.masks, size, meta_path=files.meta,
                                           labels_path=files.labels)
    t2 = time.perf_counter()
    result = predictor.predict(frame, detections, seed=seed, nocs_map=coords,
                               inputs=files.record())
    if use_segmenter:
        record_detector(result, segmenter, score_threshold)
    t3 = time.perf_counter()
    stages = {"read": 1e3 * (t1 - t0), "detect": 1e3 * (t2 - t1), **result.timings_ms,
              "total": 1e3 * (t3 - t0)}
    result.timings_ms = stages if timings else None
    # The objects follow the detections' order (Predictor.predict).
    rendered = render_outputs(result, options or OutputOptions(), frame.rgb, frame.intrinsics,
                              [d.mask for d in detections])
    return result, rendered


def frame_files(folder: Path) -> list:
    """The NOCS-style frames of a folder (colour, depth, mask and meta files), sorted."""
    out = []
    for rgb in sorted(Path(folder).glob("*_color.png")):
        stem = rgb.name[: -len("_color.png")]
        depth = rgb.with_name(f"{stem}_depth.png")
        mask, meta = rgb.with_name(f"{stem}_mask.png"), rgb.with_name(f"{stem}_meta.txt")
        if depth.is_file():
            out.append(FrameFiles(rgb, depth, mask if mask.is_file() else None,
                                  meta if meta.is_file() else None))
    if not out:
        raise InputError(folder, "no NNNN_color.png + NNNN_depth.png frames in this folder")
    return out
