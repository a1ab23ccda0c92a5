"""The Mask R-CNN export's verification (``spdpose.train.maskrcnn._compare``) without torchvision:
detections that come out of torchvision and onnxruntime in another order are still the same.
"""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from spdpose.train.maskrcnn import _compare  # noqa: E402


def _masks(boxes, h=40, w=60):
    out = np.zeros((len(boxes), 1, h, w), np.float32)
    for k, (x1, y1, x2, y2) in enumerate(boxes):
        out[k, 0, int(y1):int(y2), int(x1):int(x2)] = 1.0
    return out


def _ref(boxes, labels, scores):
    boxes = np.array(boxes, np.float32)
    return {"boxes": torch.from_numpy(boxes), "labels": torch.tensor(labels),
            "scores": torch.tensor(scores, dtype=torch.float32),
            "masks": torch.from_numpy(_masks(boxes))}


def _got(boxes, labels, scores):
    boxes = np.array(boxes, np.float32)
    return {"boxes": boxes, "labels": np.array(labels, np.int64),
            "scores": np.array(scores, np.float32), "masks": _masks(boxes)}


# Two detections of label 4 whose scores agree to float32 rounding, as a random-weight model
# gives them (seen: 0.99865240 and 0.99865216 in PyTorch, 0.9986524 and 0.9986523 in
# onnxruntime, in the other order), and a third one.
A, B, C = [2, 3, 12, 20], [30, 5, 41, 25], [10, 22, 30, 38]


def test_near_tied_detections_in_another_order_are_the_same():
    ref = _ref([A, B, C], [4, 4, 1], [0.99865240, 0.99865216, 0.5])
    got = _got([B, A, C], [4, 4, 1], [0.9986524, 0.9986523, 0.5])
    diff = _compare(ref, got)
    assert diff["boxes"] == 0.0 and diff["labels"] == 0.0 and diff["mask_iou"] == 1.0
    assert diff["scores"] == pytest.approx(1.4e-7, abs=1e-7)


def test_a_moved_box_and_a_wrong_label_are_still_found():
    ref = _ref([A, B, C], [4, 4, 1], [0.9, 0.8, 0.5])
    moved = [C[0] + 3, C[1], C[2] + 3, C[3]]
    diff = _compare(ref, _got([A, B, moved], [4, 4, 1], [0.9, 0.8, 0.5]))
    assert diff["boxes"] == pytest.approx(3.0) and diff["labels"] == 0.0
    # the 20 x 16 px mask of C shifted by 3 px: 17 x 16 shared, 23 x 16 in the union; A, B whole
    shared = 10 * 17 + 11 * 20 + 17 * 16
    union = 10 * 17 + 11 * 20 + 23 * 16
    assert diff["mask_iou"] == pytest.approx(shared / union)
    diff = _compare(ref, _got([A, B, C], [4, 2, 1], [0.9, 0.8, 0.5]))
    assert diff["labels"] == 2.0
