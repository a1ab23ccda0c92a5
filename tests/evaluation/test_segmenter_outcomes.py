"""The outcome rules of spdpose.evaluation.outcomes (eval_segmenter.py --outcomes), by hand."""

import numpy as np
import pytest

from spdpose.evaluation import outcomes as eval_segmenter


def _box(r0, r1, c0, c1, shape=(20, 20)):
    m = np.zeros(shape, bool)
    m[r0:r1, c0:c1] = True
    return m


TRUTH = _box(5, 15, 5, 15)  # 100 px
ALL = np.ones((20, 20), bool)


@pytest.mark.parametrize("found, threshold, expected", [
    ([("mug", 0.9, _box(5, 15, 5, 14))], 0.4, ("found", None)),       # IoU 0.9
    ([("mug", 0.3, _box(5, 15, 5, 14))], 0.4, ("low score", None)),
    ([("can", 0.9, _box(5, 15, 5, 14))], 0.4, ("wrong category", "can")),
    ([("mug", 0.9, _box(0, 20, 0, 20))], 0.4, ("merged", None)),       # IoU 0.25, covers all
    ([("mug", 0.9, _box(5, 15, 5, 9)), ("mug", 0.9, _box(5, 15, 9, 12))], 0.4,
     ("split", None)),                                                 # best IoU 0.4, cover 0.4
    ([], 0.4, ("split", None)),
])
def test_outcome_from_best_instance(found, threshold, expected):
    assert eval_segmenter.instance_outcome(TRUTH, "mug", ALL, ALL, found, threshold) == expected


def test_background_and_no_core_come_first():
    found = [("mug", 0.9, TRUTH)]
    half_fg = _box(5, 10, 5, 15)  # 50 of its 100 px: not below one half
    assert eval_segmenter.instance_outcome(TRUTH, "mug", _box(5, 10, 5, 14), ALL, found,
                                           0.4) == ("background", None)
    assert eval_segmenter.instance_outcome(TRUTH, "mug", half_fg, ALL, found, 0.4)[0] == "found"
    # 19 of 100 pixels are cores: below a fifth.
    cores = np.zeros((20, 20), bool)
    cores[5, 5:15] = True
    cores[6, 5:14] = True
    assert eval_segmenter.instance_outcome(TRUTH, "mug", ALL, cores, found,
                                           0.4) == ("no core", None)
