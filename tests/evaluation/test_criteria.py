import numpy as np
import pytest

from spdpose.evaluation.criteria import rotation_translation_errors

from .synthetic import axis_rotation, srt

BASE = srt(0.25, axis_rotation([1, 2, 3], 0.7), [0.1, -0.05, 0.9])


def _err(pred, sym, gt=BASE):
    d, s = rotation_translation_errors(pred[None], gt[None], np.array([sym]))
    return float(d[0]), float(s[0])


def _turned(rot, shift=(0.0, 0.0, 0.0)):
    m = BASE.copy()
    m[:3, :3] = m[:3, :3] @ rot
    m[:3, 3] += shift
    return m


def test_rotation_about_own_y_is_free_for_symmetric():
    pred = _turned(axis_rotation([0, 1, 0], np.radians(73)))
    assert _err(pred, True)[0] == pytest.approx(0.0, abs=1e-5)
    assert _err(pred, False)[0] == pytest.approx(73.0)


def test_tilt_of_the_axis_counts_for_symmetric():
    pred = _turned(axis_rotation([1, 0, 0], np.radians(30)) @ axis_rotation([0, 1, 0], 1.0))
    assert _err(pred, True)[0] == pytest.approx(30.0)


def test_upside_down_symmetric_is_180():
    pred = _turned(axis_rotation([0, 0, 1], np.pi))
    assert _err(pred, True)[0] == pytest.approx(180.0)


def test_scale_does_not_change_rotation_and_shift_is_in_cm():
    pred = _turned(np.eye(3), shift=(0.03, 0.0, 0.04))
    pred[:3, :3] *= 1.7
    deg, cm = _err(pred, False)
    assert deg == pytest.approx(0.0, abs=1e-5)
    assert cm == pytest.approx(5.0)
