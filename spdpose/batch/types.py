"""The plain data a batch passes between its parts: tasks, configuration and per-frame outcomes.

This module imports nothing but the standard library, so that worker processes (spawned) and
Ray actors unpickle their arguments without loading numpy first; they set their thread limits
before the heavy imports.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath

from spdpose.geometry.camera import Intrinsics
from spdpose.io.intrinsics import resolve_intrinsics


@dataclass(frozen=True)
class FrameTask:
    """One frame to process.

    Attributes:
        index: position in the input (0-based, discovery or line order).
        rgb: colour image path, as it is passed to the per-frame work and recorded.
        depth: depth image path (may not exist: the frame then fails with that cause).
        output: the frame's JSON file relative to the output folder (POSIX separators).
        layout: which discovery rule found it.
        problem: a reason known at discovery time why the frame cannot be processed; the frame
            is recorded as failed with it.
    """

    index: int
    rgb: str
    depth: str
    output: str
    layout: str
    problem: str | None = None

    @property
    def output_dir(self) -> str:
        """The folder of the outputs, relative to the output folder ('' for the top)."""
        parent = str(PurePosixPath(self.output).parent)
        return "" if parent == "." else parent

    def to_json(self) -> str:
        """Compact JSON (for Ray rows)."""
        return json.dumps(asdict(self), separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> FrameTask:
        """Inverse of :meth:`to_json`."""
        return cls(**json.loads(text))


@dataclass(frozen=True)
class IntrinsicsSpec:
    """The intrinsics options of a batch; with none given, each frame's folder is searched for
    an ``intrinsics.json`` / ``camera*.json`` (as ``spdpose predict`` does).
    """

    file: str | None = None
    camera: str | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None

    @property
    def given(self) -> bool:
        """Whether any option was given (then one intrinsics serves every frame)."""
        return any(v is not None for v in (self.file, self.camera, self.fx, self.fy, self.cx, self.cy))


@dataclass(frozen=True)
class WorkConfig:
    """What every frame of a batch is run with (the options ``spdpose predict`` takes).

    Attributes:
        model: DeformNet ONNX path, as given; None with ``nocs_maps``.
        nocs_maps: align each frame's ``NNNN_coord.png`` instead of running a network.
        intrinsics: the intrinsics options.
        depth_scale: integer depth units per metre.
        seed: seed of every frame (the same for all, as separate ``predict`` runs would use).
        threads: onnxruntime intra-op threads per worker (0: onnxruntime's default).
        max_window: cap of the square crop window, px.
        ply, ply_frame, overlay, masks: which files besides the JSON to write (``masks``: the
            detections' instance-id PNG, as ``predict --write-masks``).
        timings: record per-stage times (off: byte-identical JSON across runs).
        out_dir: output folder; None when the documents go to stdout and nothing is written.
        segmenter: instance segmenter ONNX path; with it, every frame's detections come from it
            (as ``predict --segmenter``), so frames need no mask files.
        detector: what detects the objects of frames without masks, as ``predict --detector``
            (None: :data:`spdpose.detect.choice.DEFAULT_DETECTOR`).
        score_threshold, max_objects: detection filtering, as in ``predict`` (None: the
            segmenter's own default threshold).
        device: where the DeformNet runs (``cpu``, ``cuda``), as ``predict --device``.
        refine: the pose refinement, as ``predict --refine`` (None: the library's default).
    """

    model: str | None
    nocs_maps: bool
    intrinsics: IntrinsicsSpec = field(default_factory=IntrinsicsSpec)
    depth_scale: float = 1000.0
    seed: int = 0
    threads: int = 0
    max_window: int = 440
    ply: bool = True
    ply_frame: str = "nocs"
    overlay: bool = False
    masks: bool = False
    timings: bool = True
    out_dir: str | None = None
    segmenter: str | None = None
    detector: str | None = None
    score_threshold: float | None = None
    max_objects: int | None = None
    device: str = "cpu"
    refine: str | None = None


@dataclass
class FrameOutcome:
    """What became of one frame; small, so that it travels cheaply between processes.

    Attributes:
        index, rgb, depth, output: the task's.
        line: the frame document as one compact JSON line (no newline); None when it failed.
        error: the failure as one line (``<file>: <problem>``); None when it succeeded.
        error_kind: ``input`` for documented input errors, else the exception's type name.
        categories: number of objects per category.
        timings_ms: the document's per-stage times (None when switched off).
        warnings: the document's warnings.
    """

    index: int
    rgb: str
    depth: str
    output: str
    line: str | None = None
    error: str | None = None
    error_kind: str | None = None
    categories: dict[str, int] = field(default_factory=dict)
    timings_ms: dict[str, float] | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Whether the frame succeeded."""
        return self.error is None

    def to_json(self) -> str:
        """Compact JSON (for Ray rows)."""
        return json.dumps(asdict(self), separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> FrameOutcome:
        """Inverse of :meth:`to_json`."""
        return cls(**json.loads(text))

    def error_record(self) -> dict:
        """The frame's line in ``errors.jsonl``."""
        return {"path": self.rgb, "depth": self.depth, "output": self.output,
                "message": self.error, "kind": self.error_kind}

    @classmethod
    def failure(cls, task: FrameTask, message: str, kind: str = "input") -> FrameOutcome:
        """A failed frame."""
        return cls(task.index, task.rgb, task.depth, task.output, error=message, error_kind=kind)



def fixed_intrinsics(spec: IntrinsicsSpec) -> tuple[Intrinsics, str] | None:
    """The intrinsics every frame shares when an option gives them, else None (per folder).

    Raises:
        InputError: the options are contradictory or the file is unreadable.
    """
    if not spec.given:
        return None
    return resolve_intrinsics(Path("."), Path(spec.file) if spec.file else None, spec.camera,
                              spec.fx, spec.fy, spec.cx, spec.cy)
