"""Pose refinement against the observed depth, after RANSAC-Umeyama (optional: not in the paper).

The paper's pose comes from the network's correspondences alone; their noise shows directly in
the rotation. Here each instance's observed points are aligned with its own posed reconstruction
``M`` by point-to-point ICP (Open3D ``registration_icp``), from coarse to fine correspondence
distances, and the refined pose is kept only when it explains the observed points better.

Why this shape of refinement:
- The observed points are the source and the reconstruction the target, so a partial view only
  has to match the visible side of the model (the model's back finds no partner and pulls
  nothing).
- The mask is eroded before the points are taken: flying pixels at depth edges and mask bleed
  onto the table or the background sit on the mask's border.
- Correspondence distances are fractions of the object's own size, with floors for sensor noise,
  so a laptop can swing back by many degrees while a can is matched within millimetres; the
  largest distance bounds what an outlier (a neighbouring object, the background) can pull.
- Rotation about the y axis of bottles, bowls and cans is unconstrained by the points and ICP
  leaves it where it lands; the evaluation ignores it for those categories, and so does the
  acceptance test below (it never looks at the rotation).

The fit measure is the truncated RMS distance of the observed points to the posed reconstruction,
``sqrt(mean(min(d_i, tau)^2))`` with ``tau`` the finest correspondence distance: points farther
than ``tau`` (outliers) all count the same, so a pose cannot win by moving outliers around. A
refined pose is accepted when (1) this measure falls by at least ``min_gain`` of its value, (2)
at least ``min_inliers`` of the points lie within ``tau``, (3) the centre moved by at most
``max_shift`` of the box diagonal, (4) the scale changed by at most ``max_scale_change``
(``icp-scale`` only) and (5) the share of model points floating in space the depth saw to be
empty (:func:`free_space_violation`) rose by at most ``max_free_increase``: a reconstruction of
the wrong shape can fit part of the points better by sliding off the rest. Otherwise the RANSAC
pose stays, and the document says which test failed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import open3d as o3d

from spdpose.geometry.align import Similarity, umeyama_batch
from spdpose.geometry.camera import Intrinsics, backproject, project
from spdpose.geometry.rotations import rotation_angle_deg
from spdpose.pipeline.preprocess import Window
from spdpose.pipeline.refine_options import REFINE_ICP_SCALE, RefineSettings

#: Fewer refinement points than this and the RANSAC pose is kept untouched.
MIN_REFINE_POINTS = 32


@dataclass
class Refinement:
    """What the refinement of one instance did.

    Attributes:
        method: the method that ran.
        accepted: whether the refined pose replaced the RANSAC pose.
        reason: ``improved`` when accepted, else which test failed (or why nothing ran).
        transform: the pose to report: the refined one when accepted, else the RANSAC one.
        n_points: refinement points used (after erosion and down-sampling).
        tau_m: the fit measure's truncation distance, m.
        fit_before_m, fit_after_m: the fit measure of the RANSAC and the refined pose, m.
        inliers_before, inliers_after: fraction of points within ``tau`` of the reconstruction.
        stages: per stage, its correspondence distance (m), iteration cap and Open3D's fitness
            (share of points with a model point within the distance) at its end.
        rotation_change_deg, translation_change_m, scale_change: refined against RANSAC.
        free_before, free_after: share of the posed model's points in space the depth saw
            empty (:func:`free_space_violation`), RANSAC and refined pose.
        flipped: whether the refinement started from the RANSAC pose turned upside down
            (:func:`upside_down`), which explained the points better.
    """

    method: str
    accepted: bool
    reason: str
    transform: Similarity
    n_points: int = 0
    tau_m: float | None = None
    fit_before_m: float | None = None
    fit_after_m: float | None = None
    inliers_before: float | None = None
    inliers_after: float | None = None
    stages: list[dict] = field(default_factory=list)
    rotation_change_deg: float | None = None
    translation_change_m: float | None = None
    scale_change: float | None = None
    free_before: float | None = None
    free_after: float | None = None
    flipped: bool = False

    def to_dict(self) -> dict:
        """The ``refinement`` entry of the object's JSON form."""
        def num(v: float | None) -> float | None:
            return None if v is None else float(v)

        return {
            "method": self.method, "accepted": bool(self.accepted), "reason": self.reason,
            "n_points": int(self.n_points), "tau_m": num(self.tau_m),
            "fit_before_m": num(self.fit_before_m), "fit_after_m": num(self.fit_after_m),
            "inliers_before": num(self.inliers_before), "inliers_after": num(self.inliers_after),
            "stages": [dict(s) for s in self.stages],
            "rotation_change_deg": num(self.rotation_change_deg),
            "translation_change_m": num(self.translation_change_m),
            "scale_change": num(self.scale_change),
            "free_space_before": num(self.free_before), "free_space_after": num(self.free_after),
            "flipped": bool(self.flipped),
        }


def instance_points(mask: np.ndarray, depth_m: np.ndarray, intrinsics: Intrinsics, *,
                    erode_px: int, window: Window | None = None) -> np.ndarray:
    """Camera-frame points of an instance's valid pixels, the mask eroded first.

    The erosion drops the mask's border, where flying pixels and bleed onto the surroundings
    are; when it would leave fewer than :data:`MIN_REFINE_POINTS` valid pixels (thin or small
    instances), the mask is used as it is.

    Args:
        mask: (H, W) bool instance mask.
        depth_m: (H, W) float, metres (0 = no depth).
        erode_px: erosion radius, px (0: none).
        window: only the pixels inside this crop window (the network's); None: the whole image.

    Returns:
        (N, 3) float32, metres.
    """
    full_depth, r0, c0 = depth_m, 0, 0
    if window is not None:
        r0, c0 = window.rmin, window.cmin
        mask = mask[window.rmin:window.rmax, window.cmin:window.cmax]
        depth_m = depth_m[window.rmin:window.rmax, window.cmin:window.cmax]
    valid = mask & (depth_m > 0)
    if erode_px > 0:
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode_px + 1,) * 2)
        eroded = cv2.erode(mask.astype(np.uint8), kernel).astype(bool) & (depth_m > 0)
        if np.count_nonzero(eroded) >= MIN_REFINE_POINTS:
            valid = eroded
    rows, cols = np.nonzero(valid)
    return backproject(full_depth, intrinsics, rows + r0, cols + c0)


def _fit(points: np.ndarray, model: np.ndarray, step: np.ndarray,
         evaluation: o3d.pipelines.registration.RegistrationResult, tau: float
         ) -> tuple[float, float]:
    """The fit measure of ``step`` applied to ``points``, from Open3D's correspondences.

    Args:
        points: (N, 3) observed points, m; model: (V, 3) posed model, m.
        step: (4, 4) transform of the points.
        evaluation: Open3D's evaluation of ``step`` at distance ``tau`` (its nearest
            neighbours within tau).

    Returns:
        (``sqrt(mean(min(d, tau)^2))``, m; share of points with ``d < tau``). The sums are
        numpy's, in a fixed order: Open3D's run in parallel, and their last bits would depend
        on the thread count.
    """
    pairs = np.asarray(evaluation.correspondence_set, np.int64).reshape(-1, 2)
    moved = points[pairs[:, 0]] @ step[:3, :3].T + step[:3, 3]
    squares = float(np.sum((moved - model[pairs[:, 1]]) ** 2))
    n = points.shape[0]
    return float(np.sqrt((squares + (n - pairs.shape[0]) * tau ** 2) / n)), pairs.shape[0] / n


def _refit(points: np.ndarray, model: np.ndarray, with_scale: bool) -> np.ndarray:
    """(4, 4) least-squares transform of corresponding (K, 3) points onto model points: Umeyama,
    or its rotation with the rigid translation when the scale is fixed.
    """
    scale, rotation, translation = (v[0] for v in umeyama_batch(points[None], model[None]))
    step = np.eye(4)
    if with_scale:
        step[:3, :3], step[:3, 3] = scale * rotation, translation
    else:
        step[:3, :3] = rotation
        step[:3, 3] = model.mean(axis=0) - rotation @ points.mean(axis=0)
    return step


def free_space_violation(model: np.ndarray, depth_m: np.ndarray, intrinsics: Intrinsics,
                         margin_m: float) -> float:
    """Fraction of posed model points that float in space the camera saw to be empty.

    A model point that projects onto a pixel whose measured depth is more than ``margin_m``
    beyond it should have been seen there; points behind the measured surface are merely
    occluded and points on pixels without depth say nothing.

    Args:
        model: (V, 3) posed model points, camera frame, m.
        depth_m: (H, W) float, metres (0 = no depth).
        margin_m: depth tolerance, m.

    Returns:
        The fraction in [0, 1] of the points that project into the image with depth there.
    """
    h, w = depth_m.shape
    front = model[model[:, 2] > 1e-6]
    u, v = np.round(project(front, intrinsics)).astype(np.int64).T
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    seen = depth_m[v[inside], u[inside]]
    known = seen > 0
    if not np.any(known):
        return 0.0
    return float(np.mean(seen[known] > front[inside, 2][known] + margin_m))


@dataclass
class _Run:
    """One ICP run from a start pose: the refined pose (None when it failed, with the reason),
    its fit measure and inlier share, and the stages' log.
    """

    refined: Similarity | None
    reason: str
    fit_m: float
    inliers: float
    stages: list[dict]


def upside_down(transform: Similarity) -> Similarity:
    """The pose turned over: the model rotated by 180 degrees about its own x axis (through the
    NOCS origin, the box's centre), so that its top is where its bottom was.
    """
    return Similarity(transform.scale, transform.rotation @ np.diag([1.0, -1.0, -1.0]),
                      transform.translation)


def _icp(cloud: o3d.geometry.PointCloud, coarse: o3d.geometry.PointCloud, points: np.ndarray,
         start: Similarity, posed: np.ndarray, target: o3d.geometry.PointCloud,
         distances: list[float], settings: RefineSettings, with_scale: bool) -> _Run:
    """ICP of the observed points onto the reconstruction posed by ``start`` (``posed``, (V, 3)
    m, and its cloud ``target``), coarse to fine (``distances``, m), and the pose of the model
    that it implies.
    """
    reg = o3d.pipelines.registration
    tau = distances[-1]
    estimation = reg.TransformationEstimationPointToPoint(with_scaling=with_scale)
    step = np.eye(4)
    stages = []
    for k, distance in enumerate(distances):
        last = k == len(distances) - 1
        iterations = settings.max_iterations if last else settings.coarse_iterations
        criteria = reg.ICPConvergenceCriteria(max_iteration=iterations)
        icp = reg.registration_icp(cloud if last else coarse, target, distance, step, estimation,
                                   criteria)
        step = np.asarray(icp.transformation)
        stages.append({"distance_m": float(distance), "max_iterations": int(iterations),
                       "fitness": float(icp.fitness)})
    # One last step on the last correspondences, in numpy: it makes the answer independent of
    # the order of Open3D's parallel sums (and so of the thread count) to the last bit.
    pairs = np.asarray(icp.correspondence_set, np.int64).reshape(-1, 2)
    if pairs.shape[0] < MIN_REFINE_POINTS:
        return _Run(None, "too few inliers", np.inf, 0.0, stages)
    step = _refit(points[pairs[:, 0]], posed[pairs[:, 1]], with_scale)
    fit, inliers = _fit(points, posed, step, reg.evaluate_registration(cloud, target, tau, step),
                        tau)
    # ICP moved the observed points by ``step`` = [c Rd | td] onto the model; the model moves by
    # the inverse: s' = s / c, R' = Rd^T R, t' = Rd^T (t - td) / c.
    # Rigid ICP leaves the scale exactly as it was (no cube root of a determinant of 1 +- eps).
    c = float(np.cbrt(np.linalg.det(step[:3, :3]))) if with_scale else 1.0
    if not np.isfinite(c) or c <= 0:
        return _Run(None, "degenerate transform", fit, inliers, stages)
    rd = step[:3, :3] / c
    refined = Similarity(start.scale / c, rd.T @ start.rotation,
                         rd.T @ (start.translation - step[:3, 3]) / c)
    return _Run(refined, "", fit, inliers, stages)


def refine_pose(points: np.ndarray, shape: np.ndarray, transform: Similarity,
                depth_m: np.ndarray, intrinsics: Intrinsics, settings: RefineSettings,
                rng: np.random.Generator, *, flip: bool = False) -> Refinement:
    """Refine a RANSAC-Umeyama pose so that the observed points fit the reconstruction.

    Args:
        points: (N, 3) observed points of the instance, camera frame, m (see
            :func:`instance_points`).
        shape: (V, 3) the reconstruction ``M``, NOCS units.
        transform: the RANSAC-Umeyama pose, NOCS -> camera.
        depth_m: (H, W) the frame's depth, m (for the free-space test).
        intrinsics: the frame's camera.
        settings: the refinement's parameters.
        rng: the down-sampling's subset draw.
        flip: also refine from the pose turned upside down (:func:`upside_down`) and keep that
            when it fits the points better by ``settings.flip_gain`` (a bowl lying upside down).

    Returns:
        A :class:`Refinement`; its ``transform`` is the pose to report.
    """
    shape = np.asarray(shape, np.float64)
    posed = transform.apply(shape)
    diagonal = float(transform.scale * np.linalg.norm(shape.max(axis=0) - shape.min(axis=0)))
    result = Refinement(settings.method, False, "too few points", transform)
    if points.shape[0] < MIN_REFINE_POINTS or not np.isfinite(diagonal) or diagonal <= 0:
        result.n_points = int(points.shape[0])
        return result
    # Voxels even out the density (oblique sides get fewer pixels per area than faces towards
    # the camera, and they fix the rotation); a seeded subset before and after bounds the cost.
    if points.shape[0] > settings.pre_voxel_factor * settings.max_points:
        points = points[rng.choice(points.shape[0], settings.pre_voxel_factor * settings.max_points,
                                   replace=False)]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    points = np.asarray(cloud.voxel_down_sample(settings.voxel_fraction * diagonal).points)
    if points.shape[0] > settings.max_points:
        points = points[np.sort(rng.choice(points.shape[0], settings.max_points, replace=False))]
    result.n_points = int(points.shape[0])
    if result.n_points < MIN_REFINE_POINTS:
        return result
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    # The coarse stages only need to find the basin: every other point is enough.
    coarse = (cloud.uniform_down_sample(settings.coarse_every)
              if result.n_points >= settings.coarse_every * MIN_REFINE_POINTS else cloud)
    distances = [max(f * diagonal, floor)
                 for f, floor in zip(settings.stages, settings.floors_m, strict=True)]
    tau = result.tau_m = distances[-1]

    reg = o3d.pipelines.registration
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(posed))
    result.fit_before_m, result.inliers_before = _fit(
        points, posed, np.eye(4), reg.evaluate_registration(cloud, target, tau, np.eye(4)), tau)
    with_scale = settings.method == REFINE_ICP_SCALE
    run = _icp(cloud, coarse, points, transform, posed, target, distances, settings,
               with_scale)
    if flip:
        # A bowl seen upside down (a dome) comes out of the network the right way up: the same
        # refinement from the pose turned over, kept where it explains the points clearly better.
        turned = upside_down(transform)
        turned_posed = turned.apply(shape)
        over = _icp(cloud, coarse, points, turned, turned_posed,
                    o3d.geometry.PointCloud(o3d.utility.Vector3dVector(turned_posed)),
                    distances, settings, with_scale)
        if over.refined is not None and (run.refined is None or
                                         over.fit_m < (1.0 - settings.flip_gain) * run.fit_m):
            run = over
            result.flipped = True
    result.stages = run.stages
    if np.isfinite(run.fit_m):
        result.fit_after_m, result.inliers_after = run.fit_m, run.inliers
    if run.refined is None:
        result.reason = run.reason
        return result
    refined = run.refined
    result.rotation_change_deg = rotation_angle_deg(transform.rotation, refined.rotation)
    result.translation_change_m = float(np.linalg.norm(refined.translation
                                                       - transform.translation))
    result.scale_change = float(refined.scale / transform.scale - 1.0)
    result.free_before = free_space_violation(posed, depth_m, intrinsics, settings.free_margin_m)
    result.free_after = free_space_violation(refined.apply(shape), depth_m, intrinsics,
                                             settings.free_margin_m)

    if result.fit_after_m > (1.0 - settings.min_gain) * result.fit_before_m:
        result.reason = "no better fit"
    elif result.inliers_after < settings.min_inliers:
        result.reason = "too few inliers"
    elif result.translation_change_m > settings.max_shift * diagonal:
        result.reason = "moved too far"
    elif abs(result.scale_change) > settings.max_scale_change:
        result.reason = "scale changed too much"
    elif result.free_after > result.free_before + settings.max_free_increase:
        result.reason = "model in free space"
    else:
        result.accepted, result.reason, result.transform = True, "improved", refined
    return result
