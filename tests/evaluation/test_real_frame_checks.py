"""The real-frame checks: masks from ground-truth boxes, errors object by object, and tilt and
height against the table."""

from __future__ import annotations

import numpy as np
import pytest

from spdpose.evaluation.gt_masks import masks_from_boxes
from spdpose.evaluation.per_object import object_errors
from spdpose.evaluation.readers import Instances
from spdpose.evaluation.support import (
    Plane,
    box_height,
    height_above,
    support_plane,
    tilt_degrees,
)
from spdpose.geometry.camera import Intrinsics, preset
from tests.scenes import Box, render, rotation_xyz

INTR = preset("real275")


def _srt(scale: float, rotation: np.ndarray, translation) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = scale * rotation
    m[:3, 3] = translation
    return m


def _instances(class_ids, srts, sizes) -> Instances:
    n = len(class_ids)
    return Instances(np.asarray(class_ids, np.int64), np.asarray(srts, np.float64),
                     np.asarray(sizes, np.float64), np.ones(n), np.ones(n, np.int64))


def test_object_errors_against_known_offsets():
    # ground truth: a camera (class 3), a bottle (class 1, symmetric) and a laptop (class 5)
    cube = [0.5, 0.5, 0.5]
    gt = _instances([3, 1, 5],
                    [_srt(0.2, np.eye(3), [0.0, 0.0, 1.0]),
                     _srt(0.2, np.eye(3), [0.3, 0.0, 1.0]),
                     _srt(0.4, np.eye(3), [-0.4, 0.0, 1.2])],
                    [cube, cube, cube])
    # predictions: the camera turned 10 degrees about x and 2 cm off along x, its box 10 % larger;
    # the bottle turned 36 degrees (two of the IoU's 18-degree steps) about its own symmetry
    # axis; no laptop, but a mug
    pred = _instances([3, 1, 6],
                      [_srt(0.22, rotation_xyz(10, 0, 0), [0.02, 0.0, 1.0]),
                       _srt(0.2, rotation_xyz(0, 36, 0), [0.3, 0.0, 1.0]),
                       _srt(0.4, np.eye(3), [-0.4, 0.0, 1.2])],
                      [cube, cube, cube])
    camera, bottle, laptop = object_errors(pred, gt)
    assert camera.matched and camera.pred_index == 0
    assert camera.degrees == pytest.approx(10.0, abs=1e-6)
    assert camera.shift_cm == pytest.approx(2.0, abs=1e-9)
    assert camera.size_error == pytest.approx(0.1, abs=1e-9)
    assert bottle.degrees == pytest.approx(0.0, abs=1e-5)  # the y axes agree
    assert bottle.iou == pytest.approx(1.0, abs=1e-6)      # best over rotations about y
    assert not laptop.matched and laptop.degrees is None   # a mug is no laptop


def test_object_error_iou_of_a_box_shifted_by_half_its_width():
    # two 10 cm cubes, one moved 5 cm along x: intersection 5x10x10, union 15x10x10 -> 1/3
    gt = _instances([4], [_srt(0.1, np.eye(3), [0.0, 0.0, 1.0])], [[1.0, 1.0, 1.0]])
    pred = _instances([4], [_srt(0.1, np.eye(3), [0.05, 0.0, 1.0])], [[1.0, 1.0, 1.0]])
    (err,) = object_errors(pred, gt)
    assert err.iou == pytest.approx(1 / 3, abs=1e-6)
    assert err.shift_cm == pytest.approx(5.0)


def test_masks_from_boxes_recover_a_rendered_box():
    box = Box("can", np.array([0.6, 0.5, 0.62]), 0.2, rotation_xyz(20, 35, 0),
              np.array([0.02, 0.03, 0.8]))
    depth, _, ids = render([box], INTR, 480, 640)
    srt = _srt(box.scale, box.rotation, box.translation)
    # this box shows its bottom face to the camera: keep it with a margin below it
    labels = masks_from_boxes(depth, INTR, srt[None], box.extent[None], margin_m=0.005,
                              above_bottom_m=-0.005)
    truth = ids == 1
    assert np.array_equal(labels == 1, truth)
    # cutting 2 cm above the bottom face removes exactly the pixels that low
    cut = masks_from_boxes(depth, INTR, srt[None], box.extent[None], above_bottom_m=0.02) == 1
    assert cut.sum() < truth.sum() and not (cut & ~truth).any()


def _table_depth(intr: Intrinsics, normal: np.ndarray, offset: float, h: int = 120,
                 w: int = 160) -> np.ndarray:
    """Depth of the plane normal . p + offset = 0 seen by the camera (0 where not in front)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    z = -offset / (rays @ normal)
    return np.where((z > 0) & (z < 5), z, 0.0)


def test_support_plane_tilt_and_heights():
    intr = Intrinsics(150.0, 150.0, 80.0, 60.0)
    # a table seen from above at 40 degrees: its up normal in the camera frame
    normal = rotation_xyz(40, 0, 0) @ np.array([0.0, -1.0, 0.0])
    offset = 0.6  # the camera 60 cm above the table
    depth = _table_depth(intr, normal, offset)
    plane = support_plane(depth, intr)
    assert plane is not None
    assert np.degrees(np.arccos(min(1.0, float(plane.normal @ normal)))) < 0.5
    assert plane.offset == pytest.approx(offset, abs=0.005)
    # an object whose y axis leans 12 degrees away from the normal
    lean = rotation_xyz(40, 0, 0) @ rotation_xyz(0, 0, 12)
    upright = rotation_xyz(40, 0, 0)
    exact = Plane(normal, offset, 0)
    # NOCS y is up: the object's y axis is the normal turned by 12 degrees
    assert tilt_degrees(lean @ np.diag([1.0, -1.0, -1.0]), exact) == pytest.approx(12.0, abs=1e-6)
    # a box 10 cm tall standing upright: its height along the normal is its y size
    assert box_height(upright @ np.diag([1.0, -1.0, -1.0]), np.array([0.2, 0.1, 0.3]),
                      exact) == pytest.approx(0.1)
    # the points of a mask 5 cm above the table: heights measured from the depth
    raised = _table_depth(intr, normal, offset - 0.05)
    mask = np.zeros_like(depth, bool)
    mask[50:70, 60:100] = True
    assert height_above(mask, raised, intr, exact) == pytest.approx(0.05, abs=1e-6)
