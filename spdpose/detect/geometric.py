"""The geometric detector: objects standing on the frame's support plane, found without any
training, and their category from the instance classifier checked against metric size.

Steps (:class:`GeometricSettings` holds every threshold):

1. Planes by RANSAC on a sample of the back-projected depth (:mod:`spdpose.detect.planes`):
   the support is the largest plane facing up, the walls are the other large ones.
2. Candidates: points 1-42 cm over the support, off the walls, over the table
   (:func:`spdpose.detect.segments.candidate_pixels`).
3. Euclidean clusters of the candidates (Open3D ``cluster_dbscan``). A cluster wider than any
   object (objects joined by the table's back ledge or a wall's foot) is clustered again
   without the points near the walls.
4. Pieces that cannot be objects are dropped before joining (too tall: walls, furniture; too
   wide; standing flat boards), the pieces of one object joined (a mug's inside and outside, a
   laptop's keyboard and screen), and what is left filtered (few points, flat on the table,
   not standing on it).
5. Each instance's mask (its pixels, grown over the depth-edge pixels beside them and the
   depth holes inside its outline) goes to the instance classifier; an instance whose class
   probability is below the score threshold, or whose size no object of that category has, is
   rejected (a box, a book), not forced into a category.

When no support plane is found the detector cannot say anything: :meth:`detect` raises
:class:`NoSupportPlane`, so that the caller can warn and use another detector.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from spdpose.categories import CATEGORIES, PLAUSIBLE_DIAGONAL_M
from spdpose.detect.classifier import InstanceClassifier, load_classifier
from spdpose.detect.detection import Detection
from spdpose.detect.planes import find_planes, support_and_walls
from spdpose.detect.segments import (
    SceneGeometry,
    Segment,
    candidate_pixels,
    clusters,
    merge_segments,
    pixel_points,
    segments_of,
)
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics
from spdpose.pipeline.preprocess import mask_bbox

KIND = "geometric"
#: The bundled instance classifier's file name (in spdpose/models).
CLASSIFIER_FILE = "classifier_lite.onnx"


class NoSupportPlane(InputError):
    """The frame shows no plane to stand on (no table, a top-down wall...): the geometric
    detector finds nothing, the caller should use another detector.
    """

    def __init__(self, detail: str = "no support plane (table) found in the depth"):
        super().__init__(None, detail)


@dataclass(frozen=True)
class GeometricSettings:
    """Thresholds of the geometric detector (lengths in metres).

    Attributes:
        sample_stride: RANSAC sees every n-th pixel in both directions.
        plane_distance_m: RANSAC inlier distance; also what counts as the table.
        min_up: a support plane's normal has at least this component along the camera's up.
        wall_extent_m: a non-up plane at least this large is a wall.
        min_height_m, max_height_m: candidate points' heights over the support.
        wall_band_m: candidates keep this far off a wall.
        footprint_margin_m: how far outside the table's visible points an object may reach.
        max_depth_m: depth beyond this is ignored.
        cluster_eps_m: DBSCAN's radius.
        max_width_m: a piece wider than this on the table is no object of the six.
        wide_wall_band_m: a too wide piece is clustered again without its points this near a
            wall.
        min_pixels: pieces smaller than this (px) are noise.
        min_points, min_top_m, max_top_m, max_base_m: an object has this many pixels with
            depth, its top is between min_top_m and max_top_m, its bottom reaches down to
            max_base_m over the table.
        flat_ratio, board_max_m: a piece whose thinnest extent is below flat_ratio times its
            largest, and whose largest is below board_max_m, is a standing board (a laptop's
            screen is larger).
        grow_px: masks grow this many pixels over candidate pixels cut off by depth edges.
        seed: RANSAC's seed.
    """

    sample_stride: int = 8
    plane_distance_m: float = 0.012
    min_up: float = 0.3
    wall_extent_m: float = 0.8
    min_height_m: float = 0.01
    max_height_m: float = 0.5
    wall_band_m: float = 0.02
    footprint_margin_m: float = 0.10
    max_depth_m: float = 4.0
    cluster_eps_m: float = 0.012
    max_width_m: float = 0.55
    wide_wall_band_m: float = 0.04
    min_pixels: int = 10
    min_points: int = 150
    min_top_m: float = 0.03
    max_top_m: float = 0.42
    max_base_m: float = 0.04
    flat_ratio: float = 0.12
    board_max_m: float = 0.25
    grow_px: int = 3
    seed: int = 0


def scene_geometry(depth_m: np.ndarray, intrinsics: Intrinsics, s: GeometricSettings
                   ) -> SceneGeometry | None:
    """The frame's support plane, walls and candidate pixels; None without a support plane.

    Args:
        depth_m: (H, W) float, metres (0 = missing).
    """
    points = pixel_points(depth_m, intrinsics)
    valid = (depth_m > 0) & (depth_m < s.max_depth_m)
    st = s.sample_stride
    sample = points[::st, ::st][valid[::st, ::st]]
    planes = find_planes(sample, distance_m=s.plane_distance_m, iterations=200, seed=s.seed)
    support, walls = support_and_walls(planes, min_up=s.min_up, wall_extent_m=s.wall_extent_m)
    if support is None:
        return None
    heights, candidate = candidate_pixels(
        points, valid, support, walls, min_height_m=s.min_height_m,
        max_height_m=s.max_height_m, table_m=s.plane_distance_m, wall_band_m=s.wall_band_m,
        footprint_margin_m=s.footprint_margin_m)
    return SceneGeometry(support, walls, points, valid, heights, candidate)


def not_a_piece(seg: Segment, s: GeometricSettings) -> str | None:
    """Why a segment cannot be an object or a piece of one (None if it can): dropped before
    joining, so that it does not join objects.
    """
    if seg.top > s.max_top_m:
        return "too tall (a wall or furniture)"
    if seg.diam > s.max_width_m:
        return "too wide"
    if len(seg.points) >= s.min_points and seg.top >= s.min_top_m:
        e = seg.extents
        if e[2] < s.flat_ratio * e[0] and e[0] < s.board_max_m:
            return "a standing flat board"
    return None


def not_an_object(seg: Segment, s: GeometricSettings) -> str | None:
    """Why a joined segment is not an object standing on the table (None if it is)."""
    if len(seg.points) < s.min_points:
        return "too few points"
    if seg.top < s.min_top_m:
        return "flat on the table"
    if seg.base > s.max_base_m:
        return "does not stand on the table"
    return not_a_piece(seg, s)


def instance_mask(seg: Segment, candidate: np.ndarray, valid: np.ndarray, grow_px: int
                  ) -> np.ndarray:
    """A segment's pixels grown ``grow_px`` steps over the candidate pixels beside it (those a
    depth edge cut off) and over the depth holes inside its outline (a black keyboard, a glossy
    rim).

    Args:
        candidate, valid: (H, W) bool.

    Returns:
        (H, W) bool.
    """
    m = seg.mask.astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(grow_px):
        m = np.where(candidate, cv2.dilate(m, kernel), m)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if contours:
        hull = np.zeros_like(m)
        cv2.fillPoly(hull, [cv2.convexHull(np.concatenate(contours))], 1)
        m = np.where(~valid & (hull > 0), 1, m)
    return m.astype(bool)


def segments_on_support(geo: SceneGeometry, s: GeometricSettings
                        ) -> tuple[list[Segment], list[tuple[Segment, str]]]:
    """The object segments of a frame and the rejected ones with the reason."""
    labels = clusters(geo.points, geo.candidate, eps_m=s.cluster_eps_m)
    segs = segments_of(labels, geo.points, geo.heights, geo.support, s.min_pixels)
    flat_points = geo.points.reshape(-1, 3)
    for seg in [g for g in segs if g.diam > s.max_width_m and g.top <= s.max_top_m]:
        # Objects joined through what stands along a wall (the table's back ledge, boards
        # leaning on it): without the points near the walls they come apart.
        keep = seg.mask.copy()
        for wall in geo.walls:
            keep &= (np.abs(wall.height(flat_points)) >= s.wide_wall_band_m).reshape(keep.shape)
        segs.extend(segments_of(clusters(geo.points, keep, eps_m=s.cluster_eps_m), geo.points,
                                geo.heights, geo.support, s.min_pixels))
    rejected: list[tuple[Segment, str]] = []
    pieces = []
    for seg in segs:
        why = not_a_piece(seg, s)
        if why:
            rejected.append((seg, why))
        else:
            pieces.append(seg)
    kept = []
    for seg in merge_segments(pieces):
        why = not_an_object(seg, s)
        if why:
            rejected.append((seg, why))
        else:
            kept.append(seg)
    return kept, rejected


def box_diagonal_m(seg: Segment) -> float:
    """The diagonal of the segment's visible extent, m (a lower bound of the object's box's:
    the far side is hidden).
    """
    return float(np.linalg.norm(seg.extents))


class GeometricDetector:
    """Objects standing on the support plane, categorised by the instance classifier.

    Implements the :class:`spdpose.detect.onnx_segmenter.Segmenter` protocol.

    Args:
        classifier: the instance classifier or its file; None: the bundled one.
        settings: the thresholds.
        score_threshold: default minimum class probability of a detection.
    """

    needs_depth = True

    def __init__(self, classifier: InstanceClassifier | str | Path | None = None, *,
                 settings: GeometricSettings | None = None, score_threshold: float = 0.5,
                 threads: int = 0):
        if classifier is None:
            classifier = Path(__file__).resolve().parents[1] / "models" / CLASSIFIER_FILE
        if not isinstance(classifier, InstanceClassifier):
            classifier = load_classifier(classifier, threads=threads)
        self.classifier = classifier
        self.settings = settings or GeometricSettings()
        self.default_score_threshold = float(score_threshold)
        #: What the last :meth:`detect` saw (plane, rejected segments), for diagnostics.
        self.last: dict = {}

    def info(self) -> dict:
        """Detector identity for result documents."""
        return {"kind": KIND, "name": "geometric", "settings": asdict(self.settings),
                "classifier": self.classifier.info()}

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray | None = None, *,
               score_threshold: float | None = None, max_objects: int | None = None,
               intrinsics: Intrinsics | None = None) -> list[Detection]:
        """Detections of one frame, best score first.

        Args:
            rgb: (H, W, 3) uint8 RGB; depth_m: (H, W) float metres (0 = missing); required.
            intrinsics: the camera; required.
            score_threshold: minimum class probability; None: :attr:`default_score_threshold`.

        Raises:
            NoSupportPlane: the depth shows no support plane.
        """
        if depth_m is None or intrinsics is None:
            raise InputError(None, "the geometric detector needs the depth and the intrinsics")
        if score_threshold is None:
            score_threshold = self.default_score_threshold
        s = self.settings
        geo = scene_geometry(np.asarray(depth_m, np.float32), intrinsics, s)
        if geo is None:
            self.last = {"support": None}
            raise NoSupportPlane()
        kept, rejected = segments_on_support(geo, s)
        self.last = {"support": geo.support, "walls": geo.walls, "rejected": rejected}
        dets = []
        for k, seg in enumerate(kept, start=1):
            mask = instance_mask(seg, geo.candidate, geo.valid, s.grow_px)
            bbox = mask_bbox(mask)
            if bbox is not None:
                dets.append(Detection(k, CATEGORIES[0], 1.0, mask, bbox))
        if not dets:
            return []
        classified = self.classifier.classify(rgb, depth_m, intrinsics, dets, [1.0] * len(dets))
        by_id = {seg_k: seg for seg_k, seg in enumerate(kept, start=1)}
        out = []
        for det in classified:
            seg = by_id[det.instance_id]
            if det.score < score_threshold:
                rejected.append((seg, f"no category ({det.category} {det.score:.2f})"))
                continue
            # The visible extent is a lower bound of the box (its far side is hidden): only
            # too large is decisive.
            if box_diagonal_m(seg) > PLAUSIBLE_DIAGONAL_M[det.category][1]:
                rejected.append((seg, f"too large for a {det.category}"))
                continue
            out.append(det)
        out.sort(key=lambda d: -d.score)
        return [replace(d, instance_id=k) for k, d in enumerate(out[:max_objects], start=1)]
