"""The instance classifier's training on the geometric detector's proposals: what a proposal
is taken for (hand-made masks), the negatives' loss against a hand computation, and the cut of
real proposals of synthetic scenes against the inference encoding.
"""

import json

import numpy as np
import pytest

from spdpose.detect.classifier import ClassifierSpec, instance_inputs
from spdpose.detect.geometric import GeometricSettings, propose
from spdpose.geometry.camera import Intrinsics
from spdpose.io.images import read_depth, read_rgb
from spdpose.io.nocs_files import read_instance_mask
from spdpose.pipeline.preprocess import mask_bbox
from spdpose.train.classifier_data import NO_CATEGORY, label_proposals

from ..cli_runner import run_cli


def _box(y0, x0, y1, x1, shape=(40, 40)):
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def test_label_proposals_by_hand():
    a, b = _box(0, 0, 10, 10), _box(20, 20, 30, 30)  # 100 px each
    proposals = [
        a,                        # a itself: IoU 1
        _box(0, 30, 10, 40),      # off both -> no category
        _box(0, 9, 10, 19),       # 10 of its 100 px on a (IoU 10/190): 0.1 <= 0.2 -> none
        _box(0, 7, 10, 17),       # 30 of 100 px on a: over 0.2, IoU 30/170 -> None
        _box(2, 2, 6, 6),         # all on a, which proposal 0 matches: a spare piece -> none
        _box(20, 20, 30, 24),     # 40 px inside b: IoU 0.4, b matched by no proposal -> None
        np.zeros((40, 40), bool),  # empty -> None
    ]
    assert label_proposals(proposals, [a, b]) == [0, NO_CATEGORY, NO_CATEGORY, None,
                                                 NO_CATEGORY, None, None]
    # b's 60 px proposal (IoU 0.6) matches it: the 40 px one is now a spare piece
    assert label_proposals([_box(20, 20, 30, 26), _box(20, 20, 30, 24)], [a, b]) == [
        1, NO_CATEGORY]
    assert label_proposals(proposals[:1], []) == [NO_CATEGORY]
    assert label_proposals([], [a]) == []


def test_negatives_loss_is_cross_entropy_to_equal_probabilities():
    torch = pytest.importorskip("torch")
    from spdpose.train.classifier import ClassifierSettings, classifier_loss

    logits = np.array([[2.0, 0.0, 0.0, 0.0, 0.0, -1.0],
                       [0.5, 0.5, 3.0, 0.0, 0.0, 0.0],
                       [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]])
    truth = np.array([0, NO_CATEGORY, NO_CATEGORY])

    class Fixed(torch.nn.Module):
        def forward(self, image, shape):
            return torch.tensor(logits, dtype=torch.float32)

    batch = (torch.zeros(3, 5, 4, 4), torch.zeros(3, 3), torch.tensor(truth))
    settings = ClassifierSettings(label_smoothing=0.05, negative_weight=0.5)
    got = float(classifier_loss(Fixed(), batch, settings, nhwc=False))
    log_p = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    target = np.full(6, 0.05 / 6)
    target[0] += 0.95
    positive = -(target * log_p[0]).sum()
    negatives = -log_p[1:].mean(axis=1).sum()
    assert got == pytest.approx((positive + 0.5 * negatives) / 3, rel=1e-5)
    # equal logits cost log 6 per negative, the least a negative can cost
    batch = (torch.zeros(1, 5, 4, 4), torch.zeros(1, 3), torch.tensor([NO_CATEGORY]))
    logits = np.zeros((1, 6))
    assert float(classifier_loss(Fixed(), batch, settings, nhwc=False)) == pytest.approx(
        0.5 * np.log(6), rel=1e-6)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    pytest.importorskip("torch")
    out = tmp_path_factory.mktemp("scenes")
    res = run_cli("synth", out, "--frames", "3", "--seed", "7", "--model-points", "1024", "-q")
    assert res.exit_code == 0, res.stderr
    return out


def test_proposals_are_cut_like_inference_and_train(scenes, tmp_path):
    from spdpose.train.classifier import make_classifier_batch
    from spdpose.train.classifier_data import build_proposal_instances

    # Room for every valid pixel, so that the training cut keeps them all as inference does.
    data = build_proposal_instances([scenes], tmp_path / "cache", crop_size=96, seed=0,
                                    max_points=20000)
    assert len(data) >= 3 and data.negatives >= 1  # the scenes' distractors stand on the table
    # The first frame's proposals come first, in the detector's order.
    label = json.loads((scenes / "0000_label.json").read_text())
    cam = label["intrinsics"]
    intr = Intrinsics(cam["fx"], cam["fy"], cam["cx"], cam["cy"])
    rgb, depth = read_rgb(scenes / "0000_color.png"), read_depth(scenes / "0000_depth.png").metres
    ids = read_instance_mask(scenes / "0000_mask.png")
    masks = [m for m, _ in propose(depth, intr, GeometricSettings())[0]]
    truth = [(ids == i["instance_id"], i["category"]) for i in label["instances"]]
    kept = [(m, w) for m, w in zip(masks, label_proposals(masks, [m for m, _ in truth]),
                                   strict=True) if w is not None]
    spec = ClassifierSpec(n_pts=20000)  # every valid pixel in both paths, none drawn at random
    compared = 0
    for k, (mask, w) in enumerate(kept):
        want = NO_CATEGORY if w == NO_CATEGORY else [
            "bottle", "bowl", "camera", "can", "laptop", "mug"].index(truth[w][1])
        assert int(data.cat_ids[k]) == want
        if int(data.counts[k]) >= 20000:  # a near object: the cache kept a random subset
            continue
        image, shape, _ = make_classifier_batch(data, np.array([k]), spec,
                                                np.random.default_rng(0), augment=False)
        want_image, want_shape = instance_inputs(rgb, depth, mask, mask_bbox(mask), intr, spec)
        np.testing.assert_allclose(image[0].numpy(), want_image, atol=1e-5)
        np.testing.assert_allclose(shape[0].numpy(), want_shape, rtol=1e-4, atol=1e-6)
        compared += 1
    assert compared >= 1
    # The command trains on them and says how many there were.
    res = run_cli("train", "classifier", scenes, "-o", tmp_path / "cls.onnx", "--steps", "2",
                  "--batch", "4", "--cache", tmp_path / "labelled", "--workers", "1",
                  "--proposals", "--valid", scenes, "--log", tmp_path / "log")
    assert res.exit_code == 0, res.stderr
    log = (tmp_path / "log").read_text()
    assert f"{len(data)} proposals of the geometric detector, {data.negatives} of them" in log
    assert "negatives under 0.3:" in log
    res = run_cli("train", "classifier", scenes, "-o", tmp_path / "bad.onnx",
                  "--negative-weight", "-1")
    assert res.exit_code == 2 and res.stderr.strip() == (
        "error: --negative-weight: must be at least 0")
