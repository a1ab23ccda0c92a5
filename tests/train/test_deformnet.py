"""Training the light DeformNet: the Map operator, the losses against independent computations,
the cached instances against the inference pre-processing, and one real training step + export.
"""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from spdpose.pipeline.deformnet import DeformNetSession  # noqa: E402
from spdpose.train.chamfer import chamfer_torch  # noqa: E402
from spdpose.train.deformnet_data import build_instances, describe_key_change, symmetry_map  # noqa: E402
from spdpose.train.deformnet_train import (  # noqa: E402
    TrainSettings,
    chamfer_fast,
    smooth_l1_corr,
    spd_losses,
)
from spdpose.train.export import random_inputs  # noqa: E402

from ..cli_runner import run_cli  # noqa: E402
from ..precision_check import assert_bf16_follows_fp32  # noqa: E402
from ..scenes import copy_with_blank_depth  # noqa: E402


def rotation_about(axis: str, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


@pytest.fixture(scope="module")
def tiny_scenes(tmp_path_factory):
    out = tmp_path_factory.mktemp("scenes")
    res = run_cli("synth", out, "--frames", "2", "--seed", "3", "--model-points", "1024",
                  "--width", "320", "--height", "240", "-q")
    assert res.exit_code == 0, res.stderr
    return out


def test_symmetry_map_removes_the_yaw_and_keeps_the_points():
    rng = np.random.default_rng(0)
    tilt = rotation_about("x", 25.0)
    for yaw in (0.0, 40.0, 135.0, -100.0):
        r = tilt @ rotation_about("y", yaw)
        s = symmetry_map(r)
        # S is a rotation about y ...
        assert np.allclose(s @ s.T, np.eye(3)) and np.isclose(np.linalg.det(s), 1.0)
        assert np.allclose(s[1], [0, 1, 0]) and np.allclose(s[:, 1], [0, 1, 0])
        # ... that takes every yaw of the same tilt to one rotation: R S = tilt.
        assert np.allclose(r @ s, tilt, atol=1e-9)
        # and leaves the camera-frame points unchanged: R n = (R S)(n S) in row form.
        n = rng.uniform(-0.5, 0.5, (10, 3))
        assert np.allclose(n @ r.T, (n @ s) @ (r @ s).T)


def test_smooth_l1_matches_hand_values():
    pred = torch.tensor([[[0.0, 0.05, 0.3]]])
    target = torch.zeros(1, 1, 3)
    # 0, 0.05^2 / 0.2 = 0.0125, 0.3 - 0.05 = 0.25, summed over x, y, z.
    assert float(smooth_l1_corr(pred, target)) == pytest.approx(0.2625)


def test_fast_chamfer_equals_the_full_matrix_version_with_gradients():
    g = torch.Generator().manual_seed(0)
    a = torch.rand(3, 50, 3, generator=g, requires_grad=True)
    b = torch.rand(3, 70, 3, generator=g)
    a2 = a.detach().clone().requires_grad_(True)
    fast = chamfer_fast(a, b)
    full = chamfer_torch(a2, b)
    assert torch.allclose(fast, full, atol=1e-6)
    fast.sum().backward()
    full.sum().backward()
    assert torch.allclose(a.grad, a2.grad, atol=1e-5)


def test_losses_are_zero_parts_for_a_perfect_answer():
    prior = torch.rand(1, 16, 3) - 0.5
    assign = torch.full((1, 16, 16), -1e4)
    assign[0, torch.arange(16), torch.arange(16)] = 0.0  # one-hot: point i -> prior point i
    losses = spd_losses(assign, torch.zeros(1, 16, 3), prior, prior.clone(), prior.clone())
    assert float(losses["chamfer"]) == pytest.approx(0.0, abs=1e-10)
    assert float(losses["corr"]) == pytest.approx(0.0, abs=1e-10)
    assert float(losses["entropy"]) == pytest.approx(0.0, abs=1e-6)
    assert float(losses["deform"]) == 0.0


def test_cached_instances_match_the_labels(tiny_scenes, tmp_path):
    data = build_instances([tiny_scenes], tmp_path / "cache", crop_size=96, max_points=512)
    labels = [json.loads(p.read_text()) for p in sorted(tiny_scenes.glob("*_label.json"))]
    insts = [i for lab in labels for i in lab["instances"]]
    assert 0 < len(data) <= len(insts)
    assert data.crops.shape[1:] == (96, 96, 3) and data.points.shape[1:] == (512, 3)
    # Each instance's points are its NOCS targets posed by its label (up to the depth noise
    # of the sensor model and the 8-bit NOCS map): p = s R n + t, with the Map operator's
    # R S for symmetric ones.
    k = 0
    for inst in insts:
        if k >= len(data):
            break
        r = np.asarray(inst["rotation"])
        cat = ["bottle", "bowl", "camera", "can", "laptop", "mug"].index(inst["category"])
        if data.cat_ids[k] != cat:
            continue  # this instance had too few valid pixels and was skipped
        if data.symmetric[k]:
            r = r @ symmetry_map(r)
        n = data.counts[k]
        posed = inst["scale"] * data.nocs[k, :n] @ r.T + np.asarray(inst["translation"])
        err = np.linalg.norm(posed - data.points[k, :n], axis=1)
        assert np.median(err) < 0.01
        k += 1
    # Loading again hits the cache.
    again = build_instances([tiny_scenes], tmp_path / "cache", crop_size=96, max_points=512)
    assert np.array_equal(again.points, data.points)
    # Other settings cut the cache again, and say why.
    lines: list[str] = []
    fewer = build_instances([tiny_scenes], tmp_path / "cache", crop_size=96, max_points=256,
                            log=lines.append)
    assert fewer.points.shape[1:] == (256, 3)
    assert any("with max_points 512 (now 256)" in line and "cutting it again" in line
               for line in lines), lines


def test_describe_key_change_names_the_frames_and_settings_that_differ():
    old = {"version": 3, "crop_size": 96, "frames": ["/a/0000", "/a/0001", "/b/0000"]}
    new = {"version": 3, "crop_size": 64, "frames": ["/a/0000", "/c/0000"]}
    assert describe_key_change(old, new) == (
        "with crop_size 96 (now 64), from other frames (3 frames, 1 of them among the 2 asked "
        "for now)")
    assert describe_key_change(None, new) == "by an unknown version"
    assert describe_key_change(dict(new, extra=1), new) == "with other settings"


def test_train_deformnet_command_runs_resumes_and_exports(tiny_scenes, tmp_path):
    out = tmp_path / "lite.onnx"
    args = ("train", "deformnet", tiny_scenes, "--priors", "models/priors/priors_synth.npy",
            "-o", out, "--batch", "2", "--train-points", "128", "--cache", tmp_path / "c")
    res = run_cli(*args, "--steps", "1")
    assert res.exit_code == 0, res.stderr
    ckpt = torch.load(tmp_path / "lite.pt", weights_only=True)
    assert ckpt["state"]["step"] == 1 and ckpt["state"]["samples"] == 2
    res = run_cli(*args, "--steps", "2", "--precision", "bf16")  # resumes: one more step
    assert res.exit_code == 0, res.stderr
    assert "stopped at step 2 (bf16 1, fp32 1)" in res.stderr
    assert torch.load(tmp_path / "lite.pt", weights_only=True)["state"]["step"] == 2
    session = DeformNetSession(out)
    assert session.crop_size == 96 and session.n_pts == 1024
    assert np.allclose(session.priors, np.load("models/priors/priors_synth.npy"))
    training = json.loads(session._session.get_modelmeta().custom_metadata_map["spdpose.training"])
    assert training["steps"] == 2 and training["samples_seen"] == 4
    assert training["precision_steps"] == {"fp32": 1, "bf16": 1}


def test_train_settings_defaults_are_the_papers_sampling():
    assert TrainSettings().train_points == 1024 and TrainSettings().shift_m == 0.01


def test_a_frame_without_valid_depth_is_skipped_and_recorded(tiny_scenes, tmp_path):
    # A synthetic camera nearer to everything than the sensor's range gives such a frame
    # (seen in seed 17): the cut goes on without it, through the worker processes too.
    import shutil

    alone = tmp_path / "alone"
    alone.mkdir()
    for f in tiny_scenes.glob("0000_*"):
        shutil.copy(f, alone / f.name)
    expected = build_instances([alone], tmp_path / "c0", crop_size=96, max_points=512)
    scenes = copy_with_blank_depth(tiny_scenes, tmp_path / "scenes", "0001")
    lines = []
    data = build_instances([scenes], tmp_path / "cache", crop_size=96, max_points=512,
                           workers=2, log=lines.append)
    assert len(data) == len(expected) > 0
    np.testing.assert_array_equal(data.points, expected.points)
    np.testing.assert_array_equal(data.cat_ids, expected.cat_ids)
    skipped = [line for line in lines if line.startswith("skipped a frame")]
    assert len(skipped) == 1 and "0001_depth.png" in skipped[0] and "no valid pixels" in skipped[0]
    assert json.loads((tmp_path / "cache" / "cache.json").read_text())["skipped_frames"] == 1


def test_a_missing_points_file_stops_the_cut_with_its_name(tiny_scenes, tmp_path):
    import shutil

    from spdpose.errors import InputError

    scenes = tmp_path / "scenes"
    shutil.copytree(tiny_scenes, scenes)
    (scenes / "0001_points.npy").unlink()
    # The error crosses the process pool intact (InputError pickles with its fields).
    with pytest.raises(InputError, match="0001_points.npy: missing"):
        build_instances([scenes], tmp_path / "cache", crop_size=96, max_points=512, workers=2)
    assert not (tmp_path / "cache" / "cache.json").exists()


def test_resumed_training_equals_an_uninterrupted_run_and_keeps_its_settings(tiny_scenes,
                                                                              tmp_path):
    from dataclasses import replace

    from spdpose.train.deformnet_train import LITE_CONFIG, train_deformnet

    data = build_instances([tiny_scenes], tmp_path / "cache", crop_size=96)
    priors = np.load("models/priors/priors_synth.npy").astype(np.float32)
    # lr_floor 1: a constant rate, so a run of 2 steps continued to 3 follows the same schedule
    # as a run of 3.
    base = TrainSettings(steps=3, batch=2, train_points=64, lr_floor=1.0)
    straight, state, _ = train_deformnet(data, priors, tmp_path / "a.pt", settings=base)
    assert (state.step, state.samples) == (3, 6)
    train_deformnet(data, priors, tmp_path / "b.pt", settings=replace(base, steps=2))
    # The resumed run keeps the checkpoint's settings but the steps (not this call's 32 points).
    logged = []
    resumed, state, used = train_deformnet(data, priors, tmp_path / "b.pt",
                                           settings=replace(base, train_points=32),
                                           log=logged.append)
    assert (state.step, state.samples) == (3, 6) and used == base
    assert logged[0] == "resuming with the checkpoint's settings, not this command's " \
        "(train_points 64 -> 32)"
    a, b = straight.state_dict(), resumed.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    saved = torch.load(tmp_path / "b.pt", weights_only=True)
    assert saved["settings"]["train_points"] == 64 and saved["crop_size"] == 96
    with pytest.raises(ValueError, match="another network configuration"):
        train_deformnet(data, priors, tmp_path / "b.pt", settings=base,
                        cfg=replace(LITE_CONFIG, stem=8))


def test_bf16_training_follows_the_float32_gradients(tiny_scenes, tmp_path):
    from spdpose.train.deformnet_train import (
        LITE_CONFIG,
        forward_losses,
        make_batch,
        train_deformnet,
    )
    from spdpose.train.network import DeformNet

    data = build_instances([tiny_scenes], tmp_path / "cache", crop_size=96)
    priors = np.load("models/priors/priors_synth.npy").astype(np.float32)
    settings = TrainSettings(train_points=256)
    batch = make_batch(data, np.arange(min(4, len(data))), priors, settings,
                       np.random.default_rng(0))
    torch.manual_seed(0)
    net = DeformNet(LITE_CONFIG, select_rows=True).eval()  # eval: no dropout draws
    net.to(memory_format=torch.channels_last)
    assert_bf16_follows_fp32(net, lambda p: (forward_losses(net, batch, p)["total"],))
    # A bf16 run trains, keeps float32 weights in its checkpoint and hands back an ordinary net.
    run, state, _ = train_deformnet(data, priors, tmp_path / "bf16.pt", precision="bf16",
                                    settings=TrainSettings(steps=2, batch=2, train_points=64))
    assert state.step == 2
    saved = torch.load(tmp_path / "bf16.pt", weights_only=True)["model"]
    assert all(v.dtype == torch.float32 for v in saved.values() if v.is_floating_point())
    assert all(p.is_contiguous() for p in run.parameters())
    with pytest.raises(ValueError, match="precision must be one of fp32, bf16"):
        train_deformnet(data, priors, tmp_path / "x.pt", precision="fp16",
                        settings=TrainSettings(steps=1, batch=2, train_points=64))


def test_image_layout_converts_only_when_asked():
    from spdpose.train.precision import image_layout

    x = torch.arange(2 * 3 * 4 * 5, dtype=torch.float32).reshape(2, 3, 4, 5)
    nhwc = image_layout(x)
    assert nhwc.is_contiguous(memory_format=torch.channels_last) and not nhwc.is_contiguous()
    assert torch.equal(nhwc, x)
    # the earlier trainers' layout, which the speed benchmark times as its baseline
    assert image_layout(x, nhwc=False) is x


def test_train_deformnet_refuses_an_unknown_precision_or_negative_threads(tiny_scenes, tmp_path):
    for flag, value, message in (
            ("--precision", "fp16", "must be one of fp32, bf16, got 'fp16'"),
            ("--threads", "-2", "must be 0 (PyTorch's default) or more, got -2")):
        res = run_cli("train", "deformnet", tiny_scenes, "--priors",
                      "models/priors/priors_synth.npy", "-o", tmp_path / "x.onnx", flag, value)
        assert res.exit_code == 2
        assert res.stderr.strip() == f"error: {flag}: {message}"
        assert not (tmp_path / "x.onnx").exists() and not (tmp_path / "x.pt").exists()


def test_a_resumed_run_can_lower_its_learning_rate_floor(tiny_scenes, tmp_path):
    """--lr-floor changes the end of the cosine from the resumed step on, is kept in the
    checkpoint for later resumes, and the optimiser runs at the new schedule's rate."""
    from dataclasses import replace

    from spdpose.train.deformnet_train import learning_rate, train_deformnet

    data = build_instances([tiny_scenes], tmp_path / "cache", crop_size=96)
    priors = np.load("models/priors/priors_synth.npy").astype(np.float32)
    base = TrainSettings(steps=2, batch=2, train_points=64)
    train_deformnet(data, priors, tmp_path / "r.pt", settings=base)
    logged = []
    _, state, used = train_deformnet(data, priors, tmp_path / "r.pt",
                                     settings=replace(base, steps=3), lr_floor=0.01,
                                     log=logged.append)
    assert state.step == 3 and used.lr_floor == 0.01 and used.lr == base.lr
    assert "learning-rate floor 0.05 -> 0.01 of the peak from step 2 on" in logged
    saved = torch.load(tmp_path / "r.pt", weights_only=True)
    assert saved["settings"]["lr_floor"] == 0.01
    # The last step (index 2 of 3) ran at the new floor's cosine: lr (0.01 + 0.99 * 0.25).
    expected = learning_rate(2, used)
    assert expected == pytest.approx(1e-3 * (0.01 + 0.99 * 0.25))
    assert saved["optimizer"]["param_groups"][0]["lr"] == pytest.approx(expected)
    # A later resume without the option keeps the lowered floor.
    _, _, again = train_deformnet(data, priors, tmp_path / "r.pt", settings=replace(base, steps=4))
    assert again.lr_floor == 0.01
    # A floor given again is reported once, as used, not also as a setting the run ignores
    # (the command's settings carry the default 0.05).
    logged.clear()
    _, _, lower = train_deformnet(data, priors, tmp_path / "r.pt", settings=replace(base, steps=5),
                                  lr_floor=0.005, log=logged.append)
    assert lower.lr_floor == 0.005
    assert "learning-rate floor 0.01 -> 0.005 of the peak from step 4 on" in logged
    assert not any("lr_floor" in line for line in logged), logged


def test_train_deformnet_refuses_a_floor_outside_0_to_1(tiny_scenes, tmp_path):
    res = run_cli("train", "deformnet", tiny_scenes, "--priors", "models/priors/priors_synth.npy",
                  "-o", tmp_path / "x.onnx", "--lr-floor", "1.5", "--steps", "1")
    assert res.exit_code == 2
    assert "--lr-floor: must be between 0 and 1, got 1.5" in res.stderr
    assert not (tmp_path / "x.pt").exists()


def test_init_from_starts_from_the_files_weights_and_refuses_a_resumed_run(tiny_scenes, tmp_path):
    first = tmp_path / "first.onnx"
    common = ("--priors", "models/priors/priors_synth.npy", "--batch", "2", "--train-points",
              "128", "--cache", tmp_path / "c", "--lr", "0")
    res = run_cli("train", "deformnet", tiny_scenes, "-o", first, "--steps", "1", *common)
    assert res.exit_code == 0, res.stderr
    # A new run from that file's weights, with a learning rate of 0: the same function again.
    second = tmp_path / "second.onnx"
    res = run_cli("train", "deformnet", tiny_scenes, "-o", second, "--steps", "1", *common,
                  "--init-from", first)
    assert res.exit_code == 0, res.stderr
    assert f"weights from {first}" in res.stderr
    saved = torch.load(tmp_path / "second.pt", weights_only=True)
    assert saved["init_from"]["file"] == "first.onnx" and len(saved["init_from"]["sha256"]) == 64
    a, b = DeformNetSession(first), DeformNetSession(second)
    inputs = random_inputs(2, 1024, 96, 1024, 6, seed=3)[:4]
    out_a, out_b = a.run(*inputs), b.run(*inputs)
    assert np.abs(out_a.nocs - out_b.nocs).max() < 1e-4
    assert np.abs(out_a.shape - out_b.shape).max() < 1e-4
    # Continuing second.pt with --init-from is refused before any data is cut.
    res = run_cli("train", "deformnet", tiny_scenes, "-o", second, "--steps", "2", *common,
                  "--init-from", first)
    assert res.exit_code == 2
    assert "--init-from: starts a new run, but" in res.stderr and "1 steps on" in res.stderr


def test_an_unreadable_init_from_file_is_refused_before_the_cut(tiny_scenes, tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx file")
    res = run_cli("train", "deformnet", tiny_scenes, "--priors", "models/priors/priors_synth.npy",
                  "-o", tmp_path / "out.onnx", "--steps", "1", "--cache", tmp_path / "c",
                  "--init-from", bad)
    assert res.exit_code == 2
    assert res.stderr.strip().splitlines() == [res.stderr.strip()]  # one line
    assert str(bad) in res.stderr and "cannot read the ONNX file" in res.stderr
    assert not (tmp_path / "c").exists() and not (tmp_path / "out.onnx").exists()
