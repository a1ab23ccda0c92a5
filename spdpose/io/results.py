"""Result dataclasses and their JSON documents (schema: ``spdpose/schema/frame.schema.json``)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from spdpose.geometry.rotations import matrix_to_quaternion

SCHEMA_ID = "spdpose.frame/1"

#: ``status`` values of an object.
STATUS_OK = "ok"
STATUS_TOO_FEW_POINTS = "too_few_points"
STATUS_FIT_FAILED = "fit_failed"


@dataclass
class ObjectResult:
    """Pose, size and shape of one detected object.

    Attributes:
        instance_id: the detection's instance id.
        category: category name.
        class_id: NOCS class id (1..6).
        score: detection confidence.
        bbox: (x1, y1, x2, y2) px, x2/y2 exclusive.
        n_points: valid pixels (mask and depth) inside the crop window.
        status: ``ok``, ``too_few_points`` (fewer than 32 valid pixels: identity pose, prior
            size, as the reference) or ``fit_failed`` (RANSAC below 10 % inliers: identity pose).
        rotation: (3, 3) NOCS -> camera rotation.
        translation: (3,) m, camera frame.
        scale: m per NOCS unit (metric length of the NOCS box diagonal).
        nocs_size: (3,) NOCS units, 2 * max |M| per axis of the reconstruction.
        inlier_ratio: RANSAC inlier fraction, None when no fit ran.
        shape: (nv, 3) float32 reconstruction in NOCS units, None when there is none.
        reconstruction: path of the written PLY, None when none was written.
        refinement: what the pose refinement did (:meth:`spdpose.pipeline.refine.Refinement.to_dict`);
            None when it did not run (``--refine none``, no reconstruction, or no fit).
    """

    instance_id: int
    category: str
    class_id: int
    score: float
    bbox: tuple[int, int, int, int]
    n_points: int
    status: str
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    nocs_size: np.ndarray
    inlier_ratio: float | None = None
    shape: np.ndarray | None = None
    reconstruction: str | None = None
    refinement: dict | None = None

    @property
    def size(self) -> np.ndarray:
        """(3,) metric size, m: scale * nocs_size."""
        return self.scale * np.asarray(self.nocs_size, np.float64)

    @property
    def sRT(self) -> np.ndarray:  # noqa: N802 - the field's name in the literature
        """(4, 4) NOCS -> camera similarity: scale * rotation, translation (m)."""
        m = np.eye(4)
        m[:3, :3] = self.scale * np.asarray(self.rotation)
        m[:3, 3] = self.translation
        return m

    def to_dict(self) -> dict:
        """The object's JSON form."""
        return {
            "instance_id": int(self.instance_id),
            "category": self.category,
            "class_id": int(self.class_id),
            "score": float(self.score),
            "bbox": [int(v) for v in self.bbox],
            "n_points": int(self.n_points),
            "status": self.status,
            "rotation": np.asarray(self.rotation, np.float64).tolist(),
            "translation": np.asarray(self.translation, np.float64).tolist(),
            "scale": float(self.scale),
            "size": self.size.tolist(),
            "nocs_size": np.asarray(self.nocs_size, np.float64).tolist(),
            "sRT": self.sRT.tolist(),
            "quaternion": matrix_to_quaternion(self.rotation).tolist(),
            "inlier_ratio": None if self.inlier_ratio is None else float(self.inlier_ratio),
            "reconstruction": self.reconstruction,
            "refinement": self.refinement,
        }


@dataclass
class FrameResult:
    """All objects of one frame and what produced them.

    Attributes:
        stem: the frame's name (colour file stem without ``_color``/``_rgb``).
        inputs: paths of the input files (and the depth scale).
        width, height: image size, px.
        intrinsics: fx, fy, cx, cy (and width/height) of the camera, px.
        intrinsics_source: where the intrinsics came from.
        model: identity of the network (or ``nocs-map``) that gave the correspondences.
        seed: the seed of sampling and RANSAC.
        timings_ms: milliseconds per stage; None when timings are switched off.
        warnings: problems that did not stop the run.
        objects: one entry per detection, in detection order.
        software: versions of the software that produced the document.
        refine: the pose refinement that ran (``none``: the paper's pipeline).
    """

    stem: str
    inputs: dict
    width: int
    height: int
    intrinsics: dict
    intrinsics_source: str
    model: dict
    seed: int
    timings_ms: dict | None
    warnings: list[str] = field(default_factory=list)
    objects: list[ObjectResult] = field(default_factory=list)
    software: dict = field(default_factory=dict)
    refine: str = "none"

    def to_dict(self) -> dict:
        """The frame's JSON document."""
        return {
            "schema": SCHEMA_ID,
            "frame": self.stem,
            "inputs": self.inputs,
            "image": {"width": self.width, "height": self.height},
            "intrinsics": dict(self.intrinsics, source=self.intrinsics_source),
            "model": self.model,
            "software": self.software,
            "seed": self.seed,
            "refine": self.refine,
            "timings_ms": self.timings_ms,
            "warnings": list(self.warnings),
            "objects": [o.to_dict() for o in self.objects],
        }

    def to_json(self) -> str:
        """The document as indented JSON text with a trailing newline."""
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"


def frame_schema() -> dict:
    """The JSON Schema of frame documents, as shipped in the package."""
    text = resources.files("spdpose").joinpath("schema/frame.schema.json").read_text("utf-8")
    return json.loads(text)
