"""Widening a trained RGB-D segmenter: the same outputs (in training mode too), learning in the
new weights, Adam's moments carried over, the refusals, and the widened checkpoint trained on
by `train segmenter`.
"""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from spdpose.categories import CATEGORIES  # noqa: E402
from spdpose.detect.registry import open_segmenter  # noqa: E402
from spdpose.models.info import inspect_model  # noqa: E402
from spdpose.train.grow_segmenter import (  # noqa: E402
    grow_segmenter_checkpoint,
    grow_segnet_state,
    grown_segnet_config,
    input_segments,
)
from spdpose.train.segmenter import SEG_CONFIG, RgbdSegNet, SegNetConfig  # noqa: E402

from ..cli_runner import run_cli  # noqa: E402

WIDER = SegNetConfig(widths=(32, 48, 96, 128), decoder=24)


def frames(seed: int, batch: int = 2):
    return torch.randn(batch, 5, 48, 64, generator=torch.Generator().manual_seed(seed))


def trained_like(seed: int = 4) -> RgbdSegNet:
    """A segmenter with weights and BatchNorm statistics far from a fresh one's (a fresh
    network's unit BatchNorm would hide a wrong copy of the old statistics)."""
    torch.manual_seed(seed)
    net = RgbdSegNet(len(CATEGORIES))
    with torch.no_grad():
        for p in net.parameters():
            p.add_(torch.randn_like(p) * 0.05)
        for name, b in net.named_buffers():
            if name.endswith("running_mean"):
                b.normal_(0.0, 0.3)
            elif name.endswith("running_var"):
                b.uniform_(0.5, 2.0)
    return net


def widened(old: RgbdSegNet, cfg: SegNetConfig = WIDER, seed: int = 1) -> RgbdSegNet:
    new = RgbdSegNet(len(CATEGORIES), cfg)
    new.load_state_dict(grow_segnet_state(old.state_dict(), SEG_CONFIG, cfg, seed=seed))
    return new


@pytest.mark.parametrize("train_mode", [False, True])
def test_the_widened_segmenter_computes_the_same_outputs(train_mode):
    old = trained_like()
    new = widened(old)
    n_old = sum(p.numel() for p in old.parameters())
    assert sum(p.numel() for p in new.parameters()) > 1.5 * n_old
    # Training mode normalises by the batch's own statistics: still the same outputs, since
    # every channel is normalised on its own.
    old.train(train_mode)
    new.train(train_mode)
    with torch.no_grad():
        for seed in (0, 1):
            for a, b in zip(old(frames(seed)), new(frames(seed)), strict=True):
                assert torch.allclose(b, a, atol=1e-5 * float(a.abs().max()))
        # Not the same function by accident: a fresh network of the new widths differs.
        torch.manual_seed(0)
        other = RgbdSegNet(len(CATEGORIES), WIDER).train(train_mode)(frames(0))[0]
        assert not torch.allclose(other, old(frames(0))[0], atol=1e-2)


def test_the_decoders_skip_inputs_land_after_the_widened_upsampled_ones():
    """dec2 reads [dec3's output | e2]: with both widened, the old e2 weights must move to
    the new e2 offset, not stay at the old one."""
    old = trained_like()
    state = grow_segnet_state(old.state_dict(), SEG_CONFIG, WIDER, seed=1)
    w_old, w_new = old.state_dict()["dec2.0.weight"], state["dec2.0.weight"]
    (w3_o, w2_o), (w3_n, _) = input_segments(SEG_CONFIG)["dec2.0.weight"], (96, 48)
    rows = w_old.shape[0]
    assert torch.equal(w_new[:rows, :w3_o], w_old[:, :w3_o])
    assert torch.equal(w_new[:rows, w3_n:w3_n + w2_o], w_old[:, w3_o:])
    assert float(w_new[:rows, w3_o:w3_n].abs().max()) == 0.0
    assert float(w_new[:rows, w3_n + w2_o:].abs().max()) == 0.0


def test_the_new_weights_get_gradients():
    new = widened(trained_like()).train()
    cls, bnd = new(frames(2))
    (cls.square().mean() + bnd.square().mean()).backward()
    params = dict(new.named_parameters())
    w1_old, w2_old = SEG_CONFIG.widths[:2]
    # an old channel's (zero) weights on a new input channel learn from the first step
    assert float(params["enc2.0.weight"].grad[:w2_old, w1_old:].abs().max()) > 0
    assert float(params["classes.weight"].grad[:, SEG_CONFIG.decoder:].abs().max()) > 0


def test_grow_segmenter_checkpoint_keeps_the_run_and_adams_moments(tmp_path):
    net = trained_like().train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    cls, bnd = net(frames(3))
    (cls.square().mean() + bnd.square().mean()).backward()
    opt.step()
    src = tmp_path / "old.pt"
    state = {"step": 7, "samples": 56, "seconds": 30.0, "precision_steps": {"fp32": 7}}
    spec = {"input_scale": 0.5, "stride": 16, "depth_unit_m": 0.25}
    torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(), "state": state,
                "settings": {"steps": 10}, "spec": spec}, src)  # no config: the bundled widths
    old_cfg, new_cfg = grow_segmenter_checkpoint(src, tmp_path / "new.pt", widths=(24, 48, 64, 96),
                                                 seed=3)
    assert old_cfg == SEG_CONFIG and new_cfg == SegNetConfig((24, 48, 64, 96), 16)
    saved = torch.load(tmp_path / "new.pt", weights_only=True)
    assert saved["state"] == state and saved["settings"] == {"steps": 10}
    assert saved["spec"] == spec and saved["config"] == new_cfg.to_dict()
    assert saved["grown_from"] == {"config": SEG_CONFIG.to_dict(), "step": 7, "seed": 3}
    names = [n for n, _ in net.named_parameters()]
    moments, before = saved["optimizer"]["state"], opt.state_dict()["state"]
    i = names.index("enc1.0.weight")  # unchanged: the moments as they were
    assert torch.equal(moments[i]["exp_avg_sq"], before[i]["exp_avg_sq"])
    i = names.index("enc3.0.0.weight")  # reads the widened enc2: old block kept, the rest zero
    grown = moments[i]["exp_avg"]
    assert torch.equal(grown[:, :32], before[i]["exp_avg"])
    assert float(grown[:, 32:].abs().max()) == 0.0
    i = names.index("enc2.1.weight")  # a BatchNorm scale of the widened stage
    assert torch.equal(moments[i]["exp_avg"][:32], before[i]["exp_avg"])
    assert float(moments[i]["exp_avg"][32:].abs().max()) == 0.0
    wide = RgbdSegNet(len(CATEGORIES), new_cfg)
    wide.load_state_dict(saved["model"])
    torch.optim.Adam(wide.parameters(), lr=1e-3).load_state_dict(saved["optimizer"])


def test_grown_segnet_config_refuses_shrinking_and_no_change():
    with pytest.raises(ValueError, match="cannot shrink"):
        grown_segnet_config(SEG_CONFIG, widths=(16, 32, 64, 96))
    with pytest.raises(ValueError, match="cannot shrink"):
        grown_segnet_config(SEG_CONFIG, decoder=8)
    with pytest.raises(ValueError, match="nothing to grow"):
        grown_segnet_config(SEG_CONFIG, widths=SEG_CONFIG.widths)
    assert grown_segnet_config(SEG_CONFIG, decoder=32) == SegNetConfig(SEG_CONFIG.widths, 32)


def test_grow_then_train_segmenter_trains_the_widened_network(tmp_path):
    scenes = tmp_path / "scenes"
    res = run_cli("synth", scenes, "--frames", "2", "--seed", "5", "--width", "320",
                  "--height", "240", "-q")
    assert res.exit_code == 0, res.stderr
    args = ("train", "segmenter", scenes, "--batch", "2", "--cache", tmp_path / "c")
    assert run_cli(*args, "-o", tmp_path / "seg.onnx", "--steps", "1").exit_code == 0
    res = run_cli("train", "grow", tmp_path / "seg.pt", "-o", tmp_path / "wide.pt",
                  "--widths", "32,48,96,128", "--decoder", "24")
    assert res.exit_code == 0, res.stderr
    assert "segmenter widths 24,32,64,96 -> 32,48,96,128, decoder 16 -> 24" in res.stderr
    wide = tmp_path / "wide.onnx"
    res = run_cli(*args, "-o", wide, "--checkpoint", tmp_path / "wide.pt", "--steps", "2")
    assert res.exit_code == 0, res.stderr
    assert "stopped at step 2" in res.stderr
    info = inspect_model(wide)
    assert info.training["network"] == WIDER.to_dict()
    assert info.training["grown_from"]["config"] == SEG_CONFIG.to_dict()
    assert "2 steps" in info.training_summary() and "widened at step 1" in info.training_summary()
    saved = torch.load(tmp_path / "wide.pt", weights_only=True)
    assert saved["grown_from"]["step"] == 1 and saved["config"] == WIDER.to_dict()
    # the widened file answers like any segmenter file
    seg = open_segmenter(wide)
    from spdpose.io.images import read_depth, read_rgb

    dets = seg.detect(read_rgb(scenes / "0000_color.png"),
                      read_depth(scenes / "0000_depth.png").metres, score_threshold=0.0)
    assert all(d.mask.shape == (240, 320) for d in dets)
    # ... and computes what the checkpoint's widened network computes (in PyTorch)
    net = RgbdSegNet(len(CATEGORIES), WIDER).eval()
    net.load_state_dict(saved["model"])
    inp = np.random.default_rng(0).normal(0, 1, (1, 5, 96, 128)).astype(np.float32)
    with torch.no_grad():
        want = [t.numpy() for t in net(torch.from_numpy(inp))]
    got = seg._session.run(None, {seg._session.get_inputs()[0].name: inp})
    for a, b in zip(got, want, strict=True):
        assert np.abs(a - b).max() < 1e-4


@pytest.mark.parametrize("flags, problem", [
    (("--blocks", "2,2,2,2"), "--blocks: does not apply to a segmenter checkpoint"),
    (("--stem", "32"), "--stem: does not apply to a segmenter checkpoint"),
    (("--widths", "16,32,64,96"), "cannot shrink"),
    (("--decoder", "0"), "--decoder: must be positive"),
    ((), "nothing to grow"),
])
def test_grow_command_refusals_for_a_segmenter_are_one_line_errors(tmp_path, flags, problem):
    src = tmp_path / "seg.pt"
    net = RgbdSegNet(len(CATEGORIES))
    torch.save({"model": net.state_dict(),
                "optimizer": torch.optim.Adam(net.parameters()).state_dict(),
                "state": {"step": 0, "samples": 0, "seconds": 0.0},
                "spec": {"input_scale": 0.5, "stride": 16, "depth_unit_m": 0.25}}, src)
    res = run_cli("train", "grow", src, "-o", tmp_path / "new.pt", *flags)
    assert res.exit_code == 2 and problem in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "new.pt").exists()


def test_grow_command_refuses_a_classifier_checkpoint_and_a_corrupt_file(tmp_path):
    src = tmp_path / "cls.pt"
    torch.save({"model": {}, "optimizer": {}, "state": {"step": 0},
                "spec": {"crop_size": 64, "n_pts": 256}}, src)
    res = run_cli("train", "grow", src, "-o", tmp_path / "new.pt", "--widths", "32,64,64,96")
    assert res.exit_code == 2
    assert "not a DeformNet or segmenter training checkpoint" in res.stderr
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a zip file at all")
    res = run_cli("train", "grow", bad, "-o", tmp_path / "new.pt", "--widths", "32,64,64,96")
    assert res.exit_code == 2 and "not a readable training checkpoint" in res.stderr
    # a pickle that would run a command: refused by the weights-only loader, and torch's advice
    # to retry with weights_only=False is not passed on
    evil = tmp_path / "evil.pt"
    evil.write_bytes(b'cos\nsystem\n(S"echo pwned"\ntR.')
    res = run_cli("train", "grow", evil, "-o", tmp_path / "new.pt", "--widths", "32,64,64,96")
    assert res.exit_code == 2
    assert ("evil.pt: not a readable training checkpoint (refused by the weights-only loader: "
            "Trying to load unsupported GLOBAL os.system") in " ".join(res.stderr.split())
    assert "False" not in res.stderr and "trusted source" not in res.stderr


def test_segnet_config_roundtrip():
    assert SegNetConfig.from_dict(json.loads(json.dumps(WIDER.to_dict()))) == WIDER


def test_each_trainer_refuses_the_others_checkpoint(tmp_path):
    """A segmenter checkpoint (widened or not) now has a `config` too: neither trainer may take
    the other's file for its own."""
    from spdpose.train.deformnet_train import LITE_CONFIG
    from spdpose.train.network import DeformNet

    scenes = tmp_path / "scenes"
    res = run_cli("synth", scenes, "--frames", "1", "--seed", "6", "--width", "320",
                  "--height", "240", "--model-points", "1024", "-q")
    assert res.exit_code == 0, res.stderr
    seg, dfn = RgbdSegNet(len(CATEGORIES)), DeformNet(LITE_CONFIG, select_rows=True)
    state = {"step": 1, "samples": 2, "seconds": 1.0}
    torch.save({"model": seg.state_dict(), "state": state, "config": SEG_CONFIG.to_dict(),
                "optimizer": torch.optim.Adam(seg.parameters()).state_dict(),
                "spec": {"input_scale": 0.5, "stride": 16, "depth_unit_m": 0.25}},
               tmp_path / "seg.pt")
    torch.save({"model": dfn.state_dict(), "state": state, "config": LITE_CONFIG.to_dict(),
                "optimizer": torch.optim.Adam(dfn.parameters()).state_dict(), "crop_size": 96},
               tmp_path / "dfn.pt")
    res = run_cli("train", "deformnet", scenes, "--priors", "models/priors/priors_synth.npy",
                  "-o", tmp_path / "d.onnx", "--checkpoint", tmp_path / "seg.pt")
    assert res.exit_code == 2 and "seg.pt: not a DeformNet training checkpoint" in res.stderr
    res = run_cli("train", "segmenter", scenes, "-o", tmp_path / "s.onnx", "--batch", "1",
                  "--checkpoint", tmp_path / "dfn.pt")
    assert res.exit_code == 2 and "dfn.pt: not a segmenter training checkpoint" in res.stderr
    res = run_cli("train", "classifier", scenes, "-o", tmp_path / "c.onnx", "--batch", "1",
                  "--checkpoint", tmp_path / "seg.pt", "--cache", tmp_path / "cc")
    assert res.exit_code == 2 and "seg.pt: not a classifier training checkpoint" in res.stderr
    (tmp_path / "cut.pt").write_bytes((tmp_path / "dfn.pt").read_bytes()[:5000])  # truncated
    res = run_cli("train", "deformnet", scenes, "--priors", "models/priors/priors_synth.npy",
                  "-o", tmp_path / "d.onnx", "--checkpoint", tmp_path / "cut.pt")
    assert res.exit_code == 2 and "cut.pt: not a readable training checkpoint" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    for name in ("d.onnx", "s.onnx", "c.onnx"):
        assert not (tmp_path / name).exists()
