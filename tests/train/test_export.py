"""The PyTorch DeformNet with the official layout, its export, and predict with the export."""

import json
import pickle

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from spdpose.detect.detection import detections_from_files  # noqa: E402
from spdpose.geometry.camera import PRESETS  # noqa: E402
from spdpose.io.outputs import read_ply_points  # noqa: E402
from spdpose.pipeline.deformnet import DeformNetSession  # noqa: E402
from spdpose.pipeline.predictor import load_frame  # noqa: E402
from spdpose.pipeline.preprocess import prepare_instance  # noqa: E402
from spdpose.train.network import DeformNet, DeformNetConfig  # noqa: E402

from ..cli_runner import run_cli  # noqa: E402
from ..conftest import SHARED_DATA  # noqa: E402


def test_official_layout_keys_and_shapes():
    net = DeformNet()
    shapes = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    assert sum(p.numel() for p in net.parameters()) == pytest.approx(18.3e6, rel=0.005)
    assert not any("bn" in k or "running" in k for k in shapes)  # no BatchNorm anywhere
    expected = {
        "psp.feats.conv1.weight": (64, 3, 7, 7),
        "psp.feats.layer2.0.downsample.0.weight": (128, 64, 1, 1),
        "psp.feats.layer4.1.conv2.weight": (512, 512, 3, 3),
        "psp.psp.stages.3.1.weight": (128, 512, 1, 1),
        "psp.up_1.conv.0.weight": (256, 1024, 3, 3),
        "psp.up_1.conv.0.bias": (256,),
        "psp.up_3.conv.1.weight": (1,),
        "psp.final.weight": (32, 64, 1, 1),
        "instance_color.0.weight": (64, 32, 1),
        "instance_geometry.4.weight": (64, 64, 1),
        "instance_global.2.weight": (1024, 128, 1),
        "category_local.0.weight": (64, 3, 1),
        "category_global.2.weight": (1024, 128, 1),
        "assignment.0.weight": (512, 2176, 1),
        "assignment.4.weight": (6 * 1024, 256, 1),
        "deformation.0.weight": (512, 2112, 1),
        "deformation.4.weight": (18, 256, 1),
    }
    for k, v in expected.items():
        assert shapes[k] == v, k
    assert "psp.feats.layer1.0.downsample.0.weight" not in shapes
    f = net.psp.feats
    # only the blocks after the first of layers 3 and 4 are dilated
    assert f.layer3[0].conv1.dilation == (1, 1) and f.layer3[1].conv1.dilation == (2, 2)
    assert f.layer4[0].conv2.dilation == (1, 1) and f.layer4[1].conv1.dilation == (4, 4)
    assert f.layer2[0].conv1.stride == (2, 2) and f.layer3[0].conv1.stride == (1, 1)


def test_output_stride_8_and_output_shapes():
    net = DeformNet().eval()
    with torch.no_grad():
        feats = net.psp.feats(torch.zeros(1, 3, 192, 192))
        emb = net.psp(torch.zeros(1, 3, 192, 192))
    assert feats.shape == (1, 512, 24, 24) and emb.shape == (1, 32, 192, 192)


def test_category_rows_are_selected_like_the_reference():
    """Rows cat*nv..(cat+1)*nv of the last assignment layer and cat*3..cat*3+2 of the last
    deformation layer belong to category cat (the reference's view + index_select)."""
    nv = 8
    cfg = DeformNetConfig(nv_prior=nv, widths=(8, 8, 8, 8), blocks=(1, 1, 1, 1), stem=8,
                          psp_reduction=4, up=(8, 8, 8), psp_out=4, color=4, geometry=(4,),
                          inst_global=(8,), cat_local=(4,), cat_global=(8,), head=(8, 8))
    net = DeformNet(cfg).eval()
    with torch.no_grad():
        for layer in (net.assignment[-1], net.deformation[-1]):
            layer.weight.zero_()
        # assignment channel c*nv + v -> 100 c + v; deformation channel c*3 + j -> 10 c + j
        net.assignment[-1].bias.copy_(torch.tensor(
            [100.0 * c + v for c in range(6) for v in range(nv)]))
        net.deformation[-1].bias.copy_(torch.tensor([10.0 * c + j for c in range(6)
                                                     for j in range(3)]))
        g = torch.Generator().manual_seed(0)
        assign, deltas = net(torch.randn(2, 5, 3, generator=g),
                             torch.randn(2, 3, 32, 32, generator=g),
                             torch.randint(0, 32 * 32, (2, 5), generator=g), torch.tensor([4, 1]),
                             torch.randn(2, nv, 3, generator=g))
    assert assign.shape == (2, 5, nv) and deltas.shape == (2, nv, 3)
    torch.testing.assert_close(assign[0], (400.0 + torch.arange(nv)).expand(5, nv))
    torch.testing.assert_close(assign[1], (100.0 + torch.arange(nv)).expand(5, nv))
    torch.testing.assert_close(deltas[0], (40.0 + torch.arange(3.0)).expand(nv, 3))
    torch.testing.assert_close(deltas[1], (10.0 + torch.arange(3.0)).expand(nv, 3))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("export")
    torch.manual_seed(0)
    net = DeformNet().eval()
    ckpt = folder / "model_50.pth"
    torch.save(net.state_dict(), ckpt)
    priors = SHARED_DATA / "priors" / "mean_points_emb.npy"
    if not priors.is_file():
        priors = folder / "priors.npy"
        np.save(priors, np.random.default_rng(0).uniform(-0.4, 0.4, (6, 1024, 3)))
    out = folder / "deformnet.onnx"
    res = run_cli("export", "deformnet", ckpt, "--priors", priors, "-o", out)
    assert res.exit_code == 0, res.stderr
    return {"net": net, "onnx": out, "priors": np.load(priors), "log": res.stderr,
            "ckpt": ckpt, "folder": folder, "priors_path": priors}


def test_export_verifies_within_tolerance(exported):
    log = " ".join(exported["log"].split())
    assert "max |PyTorch - onnxruntime|" in log
    diffs = [float(tok.rstrip(",")) for tok in log.split() if "e-" in tok and tok[0].isdigit()]
    assert len(diffs) >= 2 and max(diffs[:2]) <= 1e-4
    s = DeformNetSession(exported["onnx"])
    assert (s.crop_size, s.n_pts, s.nv_prior) == (192, 1024, 1024)
    np.testing.assert_array_equal(s.priors, exported["priors"].astype(np.float32))
    meta = s._session.get_modelmeta().custom_metadata_map
    assert json.loads(meta["spdpose.network_config"])["widths"] == [64, 128, 256, 512]


def test_predict_reconstruction_equals_pytorch(exported, box_scene, tmp_path):
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--model", exported["onnx"],
                  "-o", tmp_path, "--seed", "4")
    assert res.exit_code == 0, res.stderr
    doc = json.loads((tmp_path / "0000.json").read_text())
    # the same pre-processed inputs, fed to the PyTorch network
    frame = load_frame(box_scene["rgb"], box_scene["depth"], PRESETS["real275"])
    dets = detections_from_files(box_scene["mask"], (480, 640), meta_path=box_scene["meta"])
    rng = np.random.default_rng(4)
    preps = [prepare_instance(frame.rgb, frame.depth.metres, d.mask, d.bbox, frame.intrinsics,
                              rng)[0] for d in dets]
    cats = torch.tensor([["bottle", "bowl", "camera", "can", "laptop", "mug"].index(d.category)
                         for d in dets])
    prior = torch.from_numpy(exported["priors"].astype(np.float32))[cats]
    with torch.no_grad():
        _, deltas = exported["net"](torch.from_numpy(np.stack([p.points for p in preps])),
                                    torch.from_numpy(np.stack([p.rgb for p in preps])),
                                    torch.from_numpy(np.stack([p.choose for p in preps])), cats,
                                    prior)
    shape = (prior + deltas).numpy()
    for k, obj in enumerate(doc["objects"]):
        ply = read_ply_points(tmp_path / obj["reconstruction"])
        np.testing.assert_allclose(ply, shape[k], atol=1e-4)


def test_renamed_key_is_refused(exported, tmp_path):
    state = torch.load(exported["ckpt"], weights_only=True)
    state["assignment.9.weight"] = state.pop("assignment.4.weight")
    bad = tmp_path / "renamed.pth"
    torch.save(state, bad)
    res = run_cli("export", "deformnet", bad, "--priors", exported["folder"] / "missing.npy",
                  "-o", tmp_path / "x.onnx")
    assert res.exit_code == 2
    assert "missing assignment.4.weight" in res.stderr
    assert "unexpected assignment.9.weight" in res.stderr
    assert not (tmp_path / "x.onnx").exists()


class _Evil:
    def __reduce__(self):
        import os
        return (os.system, ("echo pwned > /dev/null",))


def test_pickle_that_runs_code_is_refused(tmp_path):
    bad = tmp_path / "evil.pth"
    bad.write_bytes(pickle.dumps({"x": _Evil()}))
    res = run_cli("export", "deformnet", bad, "--priors", bad, "-o", tmp_path / "x.onnx")
    assert res.exit_code == 2
    assert "not a loadable weights-only checkpoint (refused by the weights-only loader: " \
        "Unsupported" in " ".join(res.stderr.split())
    # torch's own message advises retrying with weights_only=False: never passed on
    assert "False" not in res.stderr and "trusted source" not in res.stderr


def test_models_reports_the_official_compute(exported, tmp_path):
    from spdpose.models.info import inspect_model

    # the default export computes only the selected category's rows of the last two layers:
    # 5 x 1024 assignment rows and 5 x 3 deformation rows of 256 inputs fewer, over 1024 points
    saved = 2 * (5 * 1024 * 256 * 1024 + 5 * 3 * 256 * 1024) / 1e9
    # and the split heads: the 1024 + 1024 global input channels of both first head layers
    # (512 outputs) are applied once per instance instead of at each of 1024 points
    split = 2 * 512 * 2048 * (1024 - 1) * 2 / 1e9
    info = inspect_model(exported["onnx"])
    res = run_cli("export", "deformnet", exported["ckpt"], "--priors", exported["priors_path"],
                  "-o", tmp_path / "all.onnx", "--all-rows")
    assert res.exit_code == 0, res.stderr
    full = inspect_model(tmp_path / "all.onnx")
    assert full.gflop == pytest.approx(38.9, abs=0.05)  # docs/reference.md, "DeformNet layers"
    assert info.gflop == pytest.approx(full.gflop - saved - split, abs=1e-6)
    assert full.metadata["spdpose.select_rows"] == "0" and info.metadata["spdpose.select_rows"] == "1"
    assert full.metadata["spdpose.split_heads"] == "0" and info.metadata["spdpose.split_heads"] == "1"
    res = run_cli("export", "deformnet", exported["ckpt"], "--priors", exported["priors_path"],
                  "-o", tmp_path / "rows.onnx", "--no-split-heads")
    assert res.exit_code == 0, res.stderr
    rows = inspect_model(tmp_path / "rows.onnx")
    assert rows.gflop == pytest.approx(full.gflop - saved, abs=1e-6)
    assert rows.metadata["spdpose.split_heads"] == "0"
    # the exporter shares equal initialisers (the three PReLU slopes start equal)
    n = sum(p.numel() for p in exported["net"].parameters())
    assert n - 2 <= info.n_params <= n


@pytest.mark.parametrize("split_heads", [False, True])
def test_selected_rows_equal_the_full_layers(split_heads):
    torch.manual_seed(1)
    full = DeformNet().eval()
    sel = DeformNet(select_rows=True, split_heads=split_heads).eval()
    sel.load_state_dict(full.state_dict())
    g = torch.Generator().manual_seed(2)
    x = (torch.randn(3, 1024, 3, generator=g) * 0.05, torch.randn(3, 3, 192, 192, generator=g),
         torch.randint(0, 192 * 192, (3, 1024), generator=g), torch.tensor([0, 3, 5]),
         torch.rand(3, 1024, 3, generator=g) - 0.5)
    with torch.no_grad():
        a_full, d_full = full(*x)
        a_sel, d_sel = sel(*x)
    assert (a_full - a_sel).abs().max() < 1e-5 and (d_full - d_sel).abs().max() < 1e-5
