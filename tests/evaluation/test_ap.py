import numpy as np
import pytest

from spdpose.evaluation import Thresholds, evaluate
from spdpose.evaluation.ap import average_precision
from spdpose.evaluation.readers import Frame, make_instances

from .naive import naive_map
from .synthetic import axis_rotation, random_frames, srt


def test_average_precision_by_hand():
    # Ranked TP, FP, TP with 3 ground truth objects: precision 1, 1/2, 2/3 at recall 1/3, 1/3,
    # 2/3; the envelope gives 1 and 2/3 on the two recall steps: AP = 1/3 + 2/9 = 5/9.
    matched = np.array([[True, False, True]])
    ap, acc = average_precision(matched, np.array([0.9, 0.8, 0.7]), 3)
    assert ap[0] == pytest.approx(5 / 9, abs=1e-7)
    assert acc[0] == pytest.approx(2 / 3)
    # The order comes from the scores, not from the array order.
    ap2, _ = average_precision(matched[:, ::-1], np.array([0.7, 0.8, 0.9]), 3)
    assert ap2[0] == pytest.approx(ap[0])
    # A later true positive with a higher precision lifts the earlier steps: TP FP FP TP TP
    # (n_gt 3): precisions 1, 1/2, 1/3, 1/2, 3/5 -> envelope 1, 3/5, 3/5.
    ap3, _ = average_precision(np.array([[1, 0, 0, 1, 1]], bool), -np.arange(5.0), 3)
    assert ap3[0] == pytest.approx(1 / 3 + 2 / 3 * 3 / 5, abs=1e-7)


def _instances(rows, gt=False):
    ids = [r[0] for r in rows]
    mats = [r[1] for r in rows]
    sizes = [r[2] for r in rows]
    if gt:
        return make_instances("gt", ids, np.array(mats).reshape(-1, 4, 4),
                              np.array(sizes).reshape(-1, 3), None, [1] * len(rows))
    return make_instances("pred", ids, np.array(mats).reshape(-1, 4, 4),
                          np.array(sizes).reshape(-1, 3), [r[3] for r in rows])


def test_hand_made_set():
    """Cameras (class 3) in two frames: 3 ground truth, 3 predictions ranked TP, FP, TP."""
    cube = [1.0, 1.0, 1.0]
    g1 = srt(0.2, np.eye(3), [0, 0, 1])
    g2 = srt(0.2, np.eye(3), [0.5, 0, 1])
    g3 = srt(0.2, np.eye(3), [0, 0, 1])
    shifted = srt(0.2, np.eye(3), [0.03, 0, 1])     # IoU 0.17/0.23 = 0.74; 3 cm off
    far = srt(0.2, np.eye(3), [-0.5, 0, 1])          # overlaps nothing
    turned = srt(0.2, axis_rotation([0, 1, 0], np.radians(7)), [0.5, 0, 1])  # 7 deg off
    frames = [
        Frame("a", _instances([(3, g1, cube), (3, g2, cube)], gt=True),
              _instances([(3, shifted, cube, 0.9), (3, far, cube, 0.8), (3, turned, cube, 0.7)])),
        Frame("b", _instances([(3, g3, cube)], gt=True), _instances([])),
    ]
    res = evaluate(frames, "fixed")
    head = res.headline()
    assert head["camera"]["3D50"] == pytest.approx(100 * 5 / 9, abs=1e-4)
    # Only cameras have ground truth: the mean is the camera's.
    assert head["mAP"]["3D50"] == head["camera"]["3D50"]
    assert head["bottle"]["3D50"] is None
    # Pose: the 2 predictions and 2 ground truth matched at IoU 0.1 take part. 5 deg 5 cm: only
    # the shifted one (0 deg, 3 cm), ranked first -> AP 1/2. 10 deg 2 cm: only the turned one
    # (7 deg, 0 cm), ranked second -> precision 1/2 at recall 1/2 -> AP 1/4. 10 deg 5 cm: both.
    assert head["camera"]["5deg5cm"] == pytest.approx(50.0, abs=1e-4)
    assert head["camera"]["10deg2cm"] == pytest.approx(25.0, abs=1e-4)
    assert head["camera"]["10deg5cm"] == pytest.approx(100.0, abs=1e-4)
    assert head["camera"]["5deg2cm"] == 0.0
    acc = res.headline("acc")
    assert acc["camera"]["3D50"] == pytest.approx(100 * 2 / 3)


@pytest.mark.parametrize("mode", ["legacy", "fixed", "exact"])
def test_vectorised_equals_direct_loops(mode):
    frames = random_frames(11, 5 if mode == "exact" else 12, n_gt=7, n_false=3)
    th = Thresholds(iou=np.array([0.0, 0.1, 0.25, 0.5, 0.75]),
                    degrees=np.array([0.0, 5.0, 10.0, 20.0, 360.0]),
                    shift_cm=np.array([0.0, 1.0, 2.0, 5.0, 100.0]))
    res = evaluate(frames, mode, th)
    iou_ap, pose_ap = naive_map(frames, mode, th.iou, th.degrees, th.shift_cm)
    np.testing.assert_allclose(res.iou_ap, iou_ap, atol=1e-9)
    np.testing.assert_allclose(res.pose_ap, pose_ap, atol=1e-9)


def test_symmetric_mug_uses_handle_visibility():
    # A mug turned 90 deg about y: with the handle hidden it is symmetric (0 deg error).
    g = srt(0.2, np.eye(3), [0, 0, 1])
    p = srt(0.2, axis_rotation([0, 1, 0], np.pi / 2), [0, 0, 1])
    size = [1.0, 0.6, 0.4]
    for hv, expected in ((0, 100.0), (1, 0.0)):
        gt = make_instances("gt", [6], g[None], np.array([size]), None, [hv])
        pred = make_instances("p", [6], p[None], np.array([size]), [1.0])
        head = evaluate([Frame("a", gt, pred)], "exact").headline()
        assert head["mug"]["10deg5cm"] == pytest.approx(expected)
