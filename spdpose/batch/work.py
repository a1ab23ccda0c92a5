"""The per-frame work of a batch, the same in every engine: a :class:`FrameWorker` holds one
:class:`~spdpose.pipeline.predictor.Predictor` and turns a :class:`FrameTask` into a
:class:`FrameOutcome`, writing the frame's files when the batch has an output folder.

A frame is run exactly as ``spdpose predict`` runs it (:func:`spdpose.pipeline.jobs.predict_files` with
the same options, paths and seed), so its JSON is byte-identical to ``predict``'s with
``--no-timings``.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from spdpose.batch.journal import document_line
from spdpose.batch.types import FrameOutcome, FrameTask, WorkConfig, fixed_intrinsics
from spdpose.detect.choice import detector_choice
from spdpose.detect.default import open_detector
from spdpose.detect.detection import Segmenter
from spdpose.detect.registry import open_segmenter
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics
from spdpose.io.intrinsics import resolve_intrinsics
from spdpose.io.nocs_files import companion_file
from spdpose.io.outputs import OutputOptions, write_files_atomically
from spdpose.models import default_segmenter
from spdpose.pipeline.jobs import FrameFiles, predict_files
from spdpose.pipeline.predictor import Predictor

_NO_DETECTIONS = ("no detections: without --segmenter, batch reads NNNN_mask.png and "
                  "NNNN_meta.txt beside an NNNN_color.png")
_NO_NOCS_MAP = "no NOCS map: --nocs-maps needs NNNN_coord.png beside NNNN_color.png"




class FrameWorker:
    """Runs frames of one batch; one per process (or Ray actor).

    Args:
        config: the batch's options.
        threads: onnxruntime intra-op threads (overrides ``config.threads``); None keeps it.

    Raises:
        InputError: the model cannot be loaded or the intrinsics options are bad.
    """

    def __init__(self, config: WorkConfig, threads: int | None = None):
        self.config = config
        self.threads = config.threads if threads is None else threads
        model = None if config.nocs_maps else config.model
        self.predictor = Predictor(model, threads=self.threads, max_window=config.max_window,
                                   device=config.device, refine=config.refine)
        self.segmenter = (open_segmenter(config.segmenter, threads=self.threads)
                          if config.segmenter is not None else None)
        self.options = OutputOptions(ply=config.ply and config.out_dir is not None,
                                     ply_frame=config.ply_frame,
                                     overlay=config.overlay and config.out_dir is not None,
                                     masks=config.masks and config.out_dir is not None)
        self._fixed = fixed_intrinsics(config.intrinsics)
        self._beside: dict[str, tuple[Intrinsics, str]] = {}
        self._default_segmenter: Segmenter | None = None

    def _intrinsics(self, rgb: Path) -> tuple[Intrinsics, str]:
        """The frame's intrinsics: the options' or, by predict's rule, the file beside the colour
        image (cached per folder; failures are not cached, so each frame's error names it).
        """
        if self._fixed is not None:
            return self._fixed
        key = str(rgb.resolve().parent)  # the folder find_intrinsics_beside looks in
        if key not in self._beside:
            self._beside[key] = resolve_intrinsics(rgb, None, None, None, None, None, None)
        return self._beside[key]

    def _files(self, task: FrameTask) -> tuple[FrameFiles, Segmenter | None]:
        """The frame's files and the segmenter that detects its objects (None: its masks)."""
        rgb, depth = Path(task.rgb), Path(task.depth)
        nocs_map = None
        if self.config.nocs_maps:
            nocs_map = companion_file(rgb, "_coord.png")
            if nocs_map is None:
                raise InputError(rgb, _NO_NOCS_MAP)
        files = FrameFiles(rgb, depth, nocs_map=nocs_map)
        if self.segmenter is not None:
            return files, self.segmenter
        choice = detector_choice(self.config.detector, None, files.has_own_detections())
        if choice is None:
            return files, None
        # No masks (or --detector): the detector, loaded on first need.
        if self._default_segmenter is None:
            if choice == "segmenter" and default_segmenter() is None:
                raise InputError(rgb, _NO_DETECTIONS)
            self._default_segmenter = open_detector(choice, threads=self.threads)
        return files, self._default_segmenter

    def process(self, task: FrameTask) -> FrameOutcome:
        """Run one frame; never raises for a bad frame (the outcome records the error)."""
        try:
            if task.problem is not None:
                raise InputError(task.rgb, task.problem)
            files, segmenter = self._files(task)
            intrinsics, source = self._intrinsics(files.rgb)
            result, rendered = predict_files(
                self.predictor, files, intrinsics, intrinsics_source=source,
                depth_scale=self.config.depth_scale, seed=self.config.seed, options=self.options,
                timings=self.config.timings, segmenter=segmenter,
                score_threshold=self.config.score_threshold, max_objects=self.config.max_objects)
            json_name = f"{result.stem}.json"
            if Path(task.output).name != json_name:  # discovery and outputs disagree on the stem
                raise InputError(task.rgb, f"output name {task.output} does not match {json_name}")
            if self.config.out_dir is not None:
                write_files_atomically(Path(self.config.out_dir) / task.output_dir, rendered)
            line = document_line(result.to_dict())
        except InputError as err:
            return FrameOutcome.failure(task, str(err))
        except Exception as err:  # noqa: BLE001 - a bad frame must not stop the batch
            detail = str(err).strip().splitlines()[0][:300] if str(err).strip() else ""
            message = f"{task.rgb}: {type(err).__name__}" + (f": {detail}" if detail else "")
            return FrameOutcome.failure(task, message, type(err).__name__)
        return FrameOutcome(task.index, task.rgb, task.depth, task.output, line=line,
                            categories=dict(Counter(o.category for o in result.objects)),
                            timings_ms=result.timings_ms, warnings=list(result.warnings))
