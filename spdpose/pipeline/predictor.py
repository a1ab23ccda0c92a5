"""One RGB-D frame to poses, sizes and shapes: the Python API that the CLI wraps.

>>> from spdpose.pipeline.predictor import Predictor, load_frame
>>> frame = load_frame("0000_color.png", "0000_depth.png", intrinsics=preset("real275"))
>>> result = Predictor("deformnet.onnx").predict(frame, detections, seed=0)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import onnxruntime

from spdpose import __version__
from spdpose.categories import class_id, implausible_size
from spdpose.detect.choice import DEFAULT_DETECTOR
from spdpose.detect.default import open_detector
from spdpose.detect.detection import Detection, Segmenter
from spdpose.errors import InputError
from spdpose.geometry.align import ransac_umeyama_many
from spdpose.geometry.camera import Intrinsics, backproject
from spdpose.io.images import DepthImage, read_depth, read_rgb
from spdpose.io.outputs import frame_stem
from spdpose.io.results import STATUS_FIT_FAILED, STATUS_OK, STATUS_TOO_FEW_POINTS, FrameResult, ObjectResult
from spdpose.models import default_deformnet
from spdpose.pipeline.deformnet import DeformNetSession
from spdpose.pipeline.preprocess import MIN_POINTS, first_occurrences, prepare_instance
from spdpose.pipeline.refine import instance_points, refine_pose
from spdpose.pipeline.refine_options import REFINE_NONE, RefineSettings, refine_settings
from spdpose.runtime.blas_threads import SerialBlas


@dataclass
class Frame:
    """One RGB-D frame ready for prediction.

    Attributes:
        rgb: (H, W, 3) uint8, RGB.
        depth: the depth map (metres) and how it was stored.
        intrinsics: the camera.
        intrinsics_source: where the intrinsics came from (for the result document).
        rgb_path, depth_path: the files, when read from disk.
        warnings: problems found while reading that did not stop it.
    """

    rgb: np.ndarray
    depth: DepthImage
    intrinsics: Intrinsics
    intrinsics_source: str = "given"
    rgb_path: Path | None = None
    depth_path: Path | None = None
    depth_scale: float = 1000.0
    warnings: list[str] = field(default_factory=list)

    @property
    def height(self) -> int:
        """Image height, px."""
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        """Image width, px."""
        return int(self.rgb.shape[1])


def load_frame(rgb_path: str | Path, depth_path: str | Path, intrinsics: Intrinsics, *,
               depth_scale: float = 1000.0, intrinsics_source: str = "given") -> Frame:
    """Read and check a frame: sizes must match and the intrinsics must fit the image."""
    rgb_path, depth_path = Path(rgb_path), Path(depth_path)
    warnings: list[str] = []
    rgb = read_rgb(rgb_path, warnings)
    depth = read_depth(depth_path, depth_scale)
    if depth.metres.shape != rgb.shape[:2]:
        raise InputError(
            depth_path, f"depth is {depth.metres.shape[1]}x{depth.metres.shape[0]} but the colour "
            f"image {rgb_path.name} is {rgb.shape[1]}x{rgb.shape[0]}"
        )
    intrinsics.check_image(rgb.shape[1], rgb.shape[0], intrinsics_source)
    return Frame(rgb, depth, intrinsics, intrinsics_source, rgb_path, depth_path, depth_scale,
                 warnings + depth.warnings)


def _software() -> dict:

    return {"spdpose": __version__, "numpy": np.__version__, "onnxruntime": onnxruntime.__version__,
            "opencv": cv2.__version__}


#: ``Predictor(model=BUNDLED)``, the default: the bundled DeformNet.
BUNDLED = object()


class Predictor:
    """Poses from detections, with a DeformNet model or with given NOCS maps.

    ``Predictor().predict(frame)`` runs the bundled models end to end: without detections, the
    frame's objects come from the default detector (:func:`spdpose.detect.default.open_detector`,
    the geometric one), opened on first need.

    Args:
        model: a DeformNet ONNX path or loaded session; :data:`BUNDLED` (the default): the
            bundled one; None for NOCS-map mode only.
        threads: onnxruntime intra-op threads (0: all cores).
        max_window: cap of the square crop window, px (reference: 440).
        device: where the network runs: ``cpu`` or ``cuda`` (the onnxruntime-gpu package).
        refine: the pose refinement after RANSAC-Umeyama (:mod:`spdpose.pipeline.refine`): a method name
            (``none``: the paper's pipeline; ``icp``; ``icp-scale``) or its settings; None:
            :data:`spdpose.pipeline.refine_options.DEFAULT_REFINE`.
    """

    def __init__(self, model: str | Path | DeformNetSession | None | object = BUNDLED, *,
                 threads: int = 0, max_window: int = 440, device: str = "cpu",
                 refine: str | RefineSettings | None = None):
        if model is BUNDLED:
            model = default_deformnet()
        self.threads = threads
        self.detector: Segmenter | None = None
        if model is None or isinstance(model, DeformNetSession):
            self.session = model
        else:
            self.session = DeformNetSession(model, threads=threads, device=device)
        self.max_window = int(max_window)
        self.refine = refine_settings(refine)
        self._software = _software()
        #: ``with predictor.serial_blas():`` keeps numpy's BLAS on one thread (see
        #: spdpose.runtime.blas_threads); predict() and spdpose.pipeline.jobs.predict_files() use it.
        self.serial_blas = SerialBlas()

    def _document(self, frame: Frame, seed: int, model: dict, inputs: dict) -> FrameResult:
        paths = {"rgb": str(frame.rgb_path) if frame.rgb_path else "",
                 "depth": str(frame.depth_path) if frame.depth_path else "",
                 "depth_scale": float(frame.depth_scale), "depth_encoding": frame.depth.encoding}
        paths.update(inputs)
        stem = frame_stem(frame.rgb_path) if frame.rgb_path else "frame"
        return FrameResult(stem=stem, inputs=paths, width=frame.width, height=frame.height,
                           intrinsics=frame.intrinsics.to_dict(),
                           intrinsics_source=frame.intrinsics_source, model=model, seed=int(seed),
                           timings_ms={}, warnings=list(frame.warnings), software=self._software,
                           refine=self.refine.method if self.refine else REFINE_NONE)

    def predict(self, frame: Frame, detections: list[Detection] | None = None, *, seed: int = 0,
                nocs_map: np.ndarray | None = None, inputs: dict | None = None) -> FrameResult:
        """Poses, sizes and shapes of the detections of one frame.

        Args:
            frame: the frame.
            detections: its detections (category, score, mask, box); None: the default
                detector's (:attr:`detector`, opened on first need), recorded in the result's
                inputs and warnings as ``predict`` records them.
            seed: seed of the point sampling and RANSAC; same inputs and seed, same result.
            nocs_map: (H, W, 3) NOCS coordinates to align instead of running the network (the
                NOCS baseline's last stage).
            inputs: extra input paths to record in the document (masks, meta, ...).

        Returns:
            A :class:`FrameResult` whose objects follow the detections' order.
        """
        with self.serial_blas():
            if detections is not None:
                return self._predict(frame, detections, seed, nocs_map, inputs)
            if self.detector is None:
                self.detector = open_detector(DEFAULT_DETECTOR, threads=self.threads)
            dets = self.detector.detect(frame.rgb, frame.depth.metres,
                                        intrinsics=frame.intrinsics)
            doc = self._predict(frame, dets, seed, nocs_map, inputs)
            record_detector(doc, self.detector, self.detector.default_score_threshold)
            return doc

    def _predict(self, frame: Frame, detections: list[Detection], seed: int,
                 nocs_map: np.ndarray | None, inputs: dict | None) -> FrameResult:
        rng = np.random.default_rng(seed)
        if nocs_map is not None:
            if nocs_map.shape[:2] != (frame.height, frame.width):
                raise InputError(
                    (inputs or {}).get("nocs_map"),
                    f"NOCS map is {nocs_map.shape[1]}x{nocs_map.shape[0]} but the frame is "
                    f"{frame.width}x{frame.height}",
                )
            doc = self._document(frame, seed, {"kind": "nocs-map"}, inputs or {})
            self._predict_nocs_map(frame, detections, nocs_map, rng, doc)
        else:
            if self.session is None:
                raise InputError(None, "no model: pass a DeformNet model or a NOCS map")
            doc = self._document(frame, seed, self.session.info(), inputs or {})
            self._predict_network(frame, detections, rng, doc)
        if not detections:
            doc.warnings.append("no detections in this frame")
        for obj in doc.objects:
            # A warning only: a metre-long "laptop" is a false detection (often the background
            # taken for an object) or depth in other units, and a user should hear so.
            why = implausible_size(obj.category, obj.size) if obj.status == "ok" else None
            if why is not None:
                doc.warnings.append(f"object {obj.instance_id} ({obj.category}): {why}; "
                                    "probably a false detection, or depth in other units "
                                    "(--depth-scale)")
        return doc

    def _predict_network(self, frame: Frame, detections: list[Detection],
                         rng: np.random.Generator, doc: FrameResult) -> None:
        session = self.session
        assert session is not None
        t0 = time.perf_counter()
        cat_ids, prepared, n_valid = [], [], []
        for det in detections:
            cat = session.category_index(det.category)
            if cat is None:
                raise InputError(
                    session.path, f"model has no category {det.category!r} "
                    f"(it knows {', '.join(session.categories)})"
                )
            cat_ids.append(cat)
            inst, count = prepare_instance(
                frame.rgb, frame.depth.metres, det.mask, det.bbox, frame.intrinsics, rng,
                n_pts=session.n_pts, crop_size=session.crop_size, max_window=self.max_window)
            prepared.append(inst)
            n_valid.append(count)
        batch = [i for i, p in enumerate(prepared) if p is not None]
        t1 = time.perf_counter()
        out = None
        if batch:
            out = session.run(
                np.stack([prepared[i].points for i in batch]),
                np.stack([prepared[i].rgb for i in batch]),
                np.stack([prepared[i].choose for i in batch]),
                np.array([cat_ids[i] for i in batch], dtype=np.int64),
            )
        t2 = time.perf_counter()
        pairs = []
        for k, i in enumerate(batch):
            # Several samples can fall on one crop pixel; the reference keeps each pixel once.
            first = first_occurrences(prepared[i].choose)
            pairs.append((out.nocs[k, first], prepared[i].points[first]))
        # All instances in one call: the same draws, in the same order, as one call each.
        fits = dict(zip(batch, ransac_umeyama_many(pairs, rng), strict=True))
        row = {i: k for k, i in enumerate(batch)}
        for i, det in enumerate(detections):
            inst = prepared[i]
            if inst is None:
                prior = session.priors[cat_ids[i]]
                doc.objects.append(_identity_object(
                    det, n_valid[i], STATUS_TOO_FEW_POINTS, 2.0 * np.abs(prior).max(axis=0)))
                continue
            shape = out.shape[row[i]]
            doc.objects.append(_fitted_object(det, inst.n_valid, fits[i],
                                              2.0 * np.abs(shape).max(axis=0), shape))
        t3 = time.perf_counter()
        if self.refine is not None:
            for i, obj in enumerate(doc.objects):
                if obj.status != STATUS_OK:
                    continue
                points = instance_points(detections[i].mask, frame.depth.metres, frame.intrinsics,
                                         erode_px=self.refine.erode_px,
                                         window=prepared[i].window)
                _apply_refinement(obj, refine_pose(
                    points, obj.shape, fits[i].transform, frame.depth.metres, frame.intrinsics,
                    self.refine, rng, flip=obj.category in self.refine.flip_categories))
        t4 = time.perf_counter()
        doc.timings_ms.update(preprocess=1e3 * (t1 - t0), network=1e3 * (t2 - t1),
                              fit=1e3 * (t3 - t2))
        if self.refine is not None:
            doc.timings_ms["refine"] = 1e3 * (t4 - t3)

    def _predict_nocs_map(self, frame: Frame, detections: list[Detection], nocs_map: np.ndarray,
                          rng: np.random.Generator, doc: FrameResult) -> None:
        t0 = time.perf_counter()
        depth = frame.depth.metres
        kept, pairs = [], []
        for det in detections:
            rows, cols = np.nonzero(det.mask & (depth > 0))
            coords = nocs_map[rows, cols]
            nocs_size = 2.0 * np.abs(coords).max(axis=0) if rows.size else np.zeros(3)
            kept.append((det, int(rows.size), nocs_size))
            if rows.size >= MIN_POINTS:
                pairs.append((coords, backproject(depth, frame.intrinsics, rows, cols)))
        fits = iter(ransac_umeyama_many(pairs, rng))
        for det, n_points, nocs_size in kept:
            if n_points < MIN_POINTS:
                doc.objects.append(_identity_object(det, n_points, STATUS_TOO_FEW_POINTS,
                                                    nocs_size))
            else:
                doc.objects.append(_fitted_object(det, n_points, next(fits), nocs_size, None))
        doc.timings_ms.update(fit=1e3 * (time.perf_counter() - t0))


def record_detector(result: FrameResult, detector: Segmenter, score_threshold: float) -> None:
    """Name the detector that gave a result's detections, with the threshold it used, in the
    result's inputs, and add what it has to say about the frame (the geometric detector's
    fallback) to the result's warnings.
    """
    result.inputs["segmenter"] = {**detector.info(), "score_threshold": score_threshold}
    result.warnings.extend(getattr(detector, "warnings", []))


def _apply_refinement(obj: ObjectResult, refinement) -> None:
    obj.refinement = refinement.to_dict()
    if refinement.accepted:
        t = refinement.transform
        obj.rotation, obj.translation, obj.scale = t.rotation, t.translation, t.scale


def _box_xyxy(det: Detection) -> tuple[int, int, int, int]:
    y1, x1, y2, x2 = det.bbox
    return (x1, y1, x2, y2)


def _identity_object(det: Detection, n_points: int, status: str,
                     nocs_size: np.ndarray) -> ObjectResult:
    return ObjectResult(det.instance_id, det.category, class_id(det.category), det.score,
                        _box_xyxy(det), n_points, status, np.eye(3), np.zeros(3), 1.0,
                        np.asarray(nocs_size, np.float64))


def _fitted_object(det: Detection, n_points: int, fit, nocs_size: np.ndarray,
                   shape: np.ndarray | None) -> ObjectResult:
    t = fit.transform
    return ObjectResult(det.instance_id, det.category, class_id(det.category), det.score,
                        _box_xyxy(det), n_points, STATUS_OK if fit.success else STATUS_FIT_FAILED,
                        t.rotation, t.translation, t.scale, np.asarray(nocs_size, np.float64),
                        inlier_ratio=fit.inlier_ratio, shape=shape)
