"""The instance classifier: its input encoding against hand-made answers, the training cut
against the inference encoding, the contract checks, one training run + export against PyTorch,
and the RGB-D segmenter's use of a classifier named in its metadata.
"""

import json
import shutil

import numpy as np
import pytest

from spdpose.detect.classifier import (
    ClassifierSpec,
    encode_instance,
    instance_inputs,
    load_classifier,
    softmax,
)
from spdpose.detect.detection import Detection
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics
from spdpose.io.images import read_depth, read_rgb
from spdpose.io.nocs_files import read_instance_mask
from spdpose.pipeline.preprocess import crop_window, mask_bbox, sample_choose, valid_indices

from ..cli_runner import run_cli
from ..precision_check import assert_bf16_follows_fp32


def test_evenly_spaced_sampling_spreads_and_wraps():
    choose = np.arange(100, 110)
    assert sample_choose(choose, 4, None).tolist() == [100, 102, 105, 107]  # floor(i * 10 / 4)
    assert sample_choose(choose[:3], 5, None).tolist() == [100, 101, 102, 100, 101]
    assert sample_choose(choose, 10, None).tolist() == choose.tolist()


def test_encode_instance_channels_and_extent_by_hand():
    spec = ClassifierSpec(crop_size=8, n_pts=4, depth_unit_m=0.05)
    crop = np.full((3, 8, 8), 0.25, np.float32)
    choose = np.array([0 * 8 + 0, 4 * 8 + 4, 4 * 8 + 5, 7 * 8 + 7])
    # x spread +-0.1 m (two at each end): extent std 0.1 m = 1 dm; y, z: z below.
    points = np.array([[-0.1, 0.0, 1.00], [-0.1, 0.0, 1.00], [0.1, 0.0, 1.02],
                       [0.1, 0.0, 1.60]], np.float32)
    image, shape = encode_instance(crop, choose, points, spec)
    assert image.shape == (5, 8, 8) and np.all(image[:3] == 0.25)
    # silhouette: each point's pixel and its 8 neighbours
    assert image[3, 0, 0] == 1 and image[3, 1, 1] == 1 and image[3, 2, 2] == 0
    assert image[3, 3:6, 3:7].all() and image[3, 6, 6] == 1 and image[3, 0, 7] == 0
    # depth: median 1.01 m; (z - median) / 0.05 m, clipped to +-3; the dilation keeps the
    # largest neighbour (the farther point between the two in the middle)
    assert image[4, 0, 0] == pytest.approx(-0.2, abs=1e-4)
    assert image[4, 4, 4] == pytest.approx(0.2, abs=1e-4)  # its neighbour (4, 5) at 1.02 m
    assert image[4, 7, 7] == pytest.approx(3.0)  # 0.59 m / 0.05 m, clipped
    assert image[4, 2, 2] == 0.0
    # extent: sqrt of the covariance's eigenvalues, decimetres, largest first
    centred = points - points.mean(axis=0)
    expected = np.sqrt(np.sort(np.linalg.eigvalsh(centred.T @ centred / 4))[::-1]) * 10
    np.testing.assert_allclose(shape, expected, rtol=1e-5)
    assert shape[2] == pytest.approx(0.0, abs=1e-6)  # all points at y = 0


def test_softmax_rows_sum_to_one():
    p = softmax(np.array([[0.0, np.log(3.0)], [5.0, 5.0]]))
    np.testing.assert_allclose(p, [[0.25, 0.75], [0.5, 0.5]])


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    pytest.importorskip("torch")
    out = tmp_path_factory.mktemp("scenes")
    res = run_cli("synth", out, "--frames", "2", "--seed", "5", "--model-points", "1024",
                  "--width", "320", "--height", "240", "-q")
    assert res.exit_code == 0, res.stderr
    return out


def _segmenter_copy(folder, name=None):
    """A copy of the bundled segmenter whose metadata names ``name`` (None: no classifier)."""
    from spdpose.models import default_segmenter
    from spdpose.models.info import set_model_metadata

    seg = folder / "seg.onnx"
    shutil.copy(default_segmenter(), seg)
    set_model_metadata(seg, {"spdpose.classifier": name or ""})
    return seg


@pytest.fixture(scope="module")
def trained(scenes, tmp_path_factory):
    """A classifier trained for three steps by the CLI (with its checkpoint and log), attached
    to a copy of the bundled segmenter beside it (``seg.onnx``).
    """
    tmp = tmp_path_factory.mktemp("classifier")
    out = tmp / "cls.onnx"
    seg = _segmenter_copy(tmp)
    res = run_cli("train", "classifier", scenes, "-o", out, "--steps", "3", "--batch", "4",
                  "--cache", tmp / "cache", "--valid", scenes, "--workers", "1",
                  "--attach-to", seg, "--log", tmp / "log")
    assert res.exit_code == 0, res.stderr
    return out


def _frame(folder, stem="0000"):
    label = json.loads((folder / f"{stem}_label.json").read_text())
    cam = label["intrinsics"]
    intr = Intrinsics(cam["fx"], cam["fy"], cam["cx"], cam["cy"])
    return (read_rgb(folder / f"{stem}_color.png"), read_depth(folder / f"{stem}_depth.png").metres,
            read_instance_mask(folder / f"{stem}_mask.png"), label, intr)


def test_training_cut_encodes_like_inference(scenes, trained):
    """An instance with fewer valid pixels than the cache keeps has all of them in both paths:
    the training batch (no augmentation) and the inference encoding must then be equal.
    """
    from spdpose.train.classifier import make_classifier_batch
    from spdpose.train.deformnet_data import build_instances

    data = build_instances([scenes], trained.parent / "cache", crop_size=96, seed=0)
    rgb, depth, ids, label, intr = _frame(scenes)
    spec = ClassifierSpec()
    compared, k = 0, -1
    for inst in label["instances"]:  # the cache starts with this frame's usable instances
        mask = ids == inst["instance_id"]
        bbox = mask_bbox(mask)
        if bbox is None or valid_indices(mask, depth, crop_window(bbox, *depth.shape)).size < 32:
            continue
        k += 1
        if int(data.counts[k]) >= 2048:  # the cache kept a random subset
            continue
        image, shape, cat = make_classifier_batch(data, np.array([k]), spec,
                                                  np.random.default_rng(0), augment=False)
        want_image, want_shape = instance_inputs(rgb, depth, mask, mask_bbox(mask), intr, spec)
        assert int(cat[0]) == ["bottle", "bowl", "camera", "can", "laptop", "mug"].index(
            inst["category"])
        np.testing.assert_allclose(image[0].numpy(), want_image, atol=1e-5)
        np.testing.assert_allclose(shape[0].numpy(), want_shape, rtol=1e-4, atol=1e-6)
        compared += 1
    assert compared >= 1


def test_bf16_classifier_loss_follows_float32_and_a_bf16_run_exports(scenes, trained,
                                                                      tmp_path):
    torch = pytest.importorskip("torch")
    from spdpose.train.classifier import (
        ClassifierSettings,
        InstanceClassifierNet,
        classifier_loss,
        make_classifier_batch,
    )
    from spdpose.train.deformnet_data import build_instances

    data = build_instances([scenes], trained.parent / "cache", crop_size=96, seed=0)
    spec, settings = ClassifierSpec(), ClassifierSettings()
    batch = make_classifier_batch(data, np.arange(min(8, len(data))), spec,
                                  np.random.default_rng(0), augment=False)
    torch.manual_seed(0)
    # eval: fixed batch-norm statistics and no dropout, so that only the arithmetic differs
    net = InstanceClassifierNet(6).eval().to(memory_format=torch.channels_last)
    assert_bf16_follows_fp32(net, lambda p: (classifier_loss(net, batch, settings, p),))
    # The command trains in bf16 and exports a file that loads as a classifier.
    out = tmp_path / "cls16.onnx"
    res = run_cli("train", "classifier", scenes, "-o", out, "--steps", "2", "--batch", "4",
                  "--cache", trained.parent / "cache", "--workers", "1", "--precision", "bf16")
    assert res.exit_code == 0, res.stderr
    assert load_classifier(out).spec == spec
    saved = torch.load(out.with_suffix(".pt"), weights_only=True)["model"]
    assert all(v.dtype == torch.float32 for v in saved.values() if v.is_floating_point())
    for flag, value, message in (
            ("--precision", "fp16", "must be one of fp32, bf16, got 'fp16'"),
            ("--threads", "-1", "must be 0 (PyTorch's default) or more, got -1")):
        res = run_cli("train", "classifier", scenes, "-o", tmp_path / "bad.onnx",
                      "--cache", trained.parent / "cache", flag, value)
        assert res.exit_code == 2
        assert res.stderr.strip() == f"error: {flag}: {message}"
        assert not (tmp_path / "bad.onnx").exists() and not (tmp_path / "bad.pt").exists()


def test_a_resumed_classifier_run_trains_with_this_commands_settings_and_says_so(scenes, trained,
                                                                                 tmp_path):
    import shutil

    import torch

    ckpt = tmp_path / "cls.pt"
    shutil.copy(trained.with_suffix(".pt"), ckpt)  # the fixture's own file stays as it is
    res = run_cli("train", "classifier", scenes, "-o", tmp_path / "cls.onnx", "--checkpoint", ckpt,
                  "--steps", "4", "--batch", "2", "--cache", trained.parent / "cache",
                  "--workers", "1", "--log", tmp_path / "log")
    assert res.exit_code == 0, res.stderr
    assert ("resuming with this command's settings, not the checkpoint's (batch 4 -> 2)"
            in (tmp_path / "log").read_text())
    saved = torch.load(ckpt, weights_only=True)
    assert saved["state"]["step"] == 4 and saved["settings"]["batch"] == 2


def test_trained_file_matches_its_checkpoint_and_contract(scenes, trained):
    import torch

    from spdpose.train.classifier import InstanceClassifierNet

    clf = load_classifier(trained)
    assert clf.categories[0] == "bottle" and clf.spec == ClassifierSpec()
    meta = json.loads(json.dumps(clf.info()))
    assert meta["kind"] == "instance-classifier"
    log = (trained.parent / "log").read_text()
    assert "validation" in log and "accuracy" in log and "wrote" in log
    # the ONNX file against the checkpoint's network, on a real instance
    rgb, depth, ids, label, intr = _frame(scenes)
    mask = ids == label["instances"][0]["instance_id"]
    image, shape = instance_inputs(rgb, depth, mask, mask_bbox(mask), intr, clf.spec)
    net = InstanceClassifierNet()
    net.load_state_dict(torch.load(trained.with_suffix(".pt"), weights_only=True)["model"])
    with torch.no_grad():
        ref = torch.softmax(net.eval()(torch.from_numpy(image[None]),
                                       torch.from_numpy(shape[None])), dim=1).numpy()
    np.testing.assert_allclose(clf.probabilities(image[None], shape[None]), ref, atol=1e-4)
    # a detection with too few valid pixels keeps the segmenter's answer
    tiny = np.zeros_like(mask)
    tiny[0, 0] = True
    det = Detection(1, "mug", 0.7, tiny, (0, 0, 1, 1))
    assert clf.classify(rgb, depth, intr, [det], [0.9]) == [det]


def test_classifier_refuses_other_models_and_bad_options(trained, tiny_model, tmp_path):
    with pytest.raises(InputError, match="not an instance classifier"):
        load_classifier(tiny_model)
    res = run_cli("train", "classifier", tmp_path / "nowhere", "-o", tmp_path / "x.onnx")
    assert res.exit_code == 2 and "nowhere" in res.stderr
    assert not (tmp_path / "x.onnx").exists()


def test_segmenter_uses_the_classifier_its_metadata_names(scenes, trained):
    from spdpose.detect.registry import open_segmenter
    from spdpose.detect.rgbd import instances_from_logits

    seg = open_segmenter(trained.parent / "seg.onnx")
    plain = open_segmenter(seg.path, use_classifier=False)
    assert seg.classifier is not None and plain.classifier is None
    assert seg.info()["classifier"]["kind"] == "instance-classifier"
    rgb, depth, _, _, intr = _frame(scenes)
    with pytest.raises(InputError, match="needs the camera intrinsics"):
        seg.detect(rgb, depth)
    got = seg.detect(rgb, depth, score_threshold=0.0, intrinsics=intr)
    base = plain.detect(rgb, depth, score_threshold=0.0)
    assert len(got) == len(base) >= 1
    # Independently: each instance's foreground share times the classifier's probability.
    maps = plain.maps(rgb, depth)
    fg = [f for *_, f in instances_from_logits(maps.class_logits, maps.boundary_logits,
                                                maps.small_depth_m)]
    expected = []
    for det, f in zip(base, fg, strict=True):
        image, shape = instance_inputs(rgb, depth, det.mask, det.bbox, intr, seg.classifier.spec)
        p = seg.classifier.probabilities(image[None], shape[None])[0]
        expected.append((seg.categories[int(p.argmax())], f * float(p.max()), det.mask))
    expected.sort(key=lambda e: -e[1])
    assert [d.instance_id for d in got] == list(range(1, len(got) + 1))
    for d, (cat, score, mask) in zip(got, expected, strict=True):
        assert d.category == cat and d.score == pytest.approx(score, rel=1e-5)
        assert np.array_equal(d.mask, mask)
    # the threshold applies to the new score; max_objects keeps the best
    cut = sorted(e[1] for e in expected)[len(expected) // 2]
    assert len(seg.detect(rgb, depth, score_threshold=cut, intrinsics=intr)) == sum(
        e[1] >= cut for e in expected)
    assert len(seg.detect(rgb, depth, score_threshold=0.0, max_objects=1, intrinsics=intr)) == 1


def test_segmenter_refuses_a_missing_or_escaping_classifier(tmp_path):
    from spdpose.detect.registry import open_segmenter

    with pytest.raises(InputError, match="instance classifier cls.onnx is missing"):
        open_segmenter(_segmenter_copy(tmp_path, "cls.onnx"))
    with pytest.raises(InputError, match="must be a file name beside it"):
        open_segmenter(_segmenter_copy(tmp_path, "../cls.onnx"))
    assert open_segmenter(_segmenter_copy(tmp_path)).classifier is None  # empty entry: none


def test_attach_refuses_another_folder_before_training(scenes, tmp_path):
    (tmp_path / "a").mkdir()
    seg = _segmenter_copy(tmp_path / "a")
    out = tmp_path / "cls.onnx"
    res = run_cli("train", "classifier", scenes, "-o", out, "--steps", "1", "--attach-to", seg)
    assert res.exit_code == 2 and "must be in the folder of" in res.stderr
    assert not out.exists() and not out.with_suffix(".pt").exists()
