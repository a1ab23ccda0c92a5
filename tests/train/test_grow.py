"""Growing a trained DeformNet's backbone: the same outputs, learning in the new weights, Adam's
moments carried over, the refusals, and the grown checkpoint trained on by `train deformnet`.
"""

import json
from dataclasses import replace

import pytest

torch = pytest.importorskip("torch")

from spdpose.pipeline.deformnet import DeformNetSession  # noqa: E402
from spdpose.train.deformnet_train import LITE_CONFIG  # noqa: E402
from spdpose.train.grow import grow_checkpoint, grow_state, grown_config  # noqa: E402
from spdpose.train.network import DeformNet, DeformNetConfig  # noqa: E402

from ..cli_runner import run_cli  # noqa: E402

GROWN = dict(stem=32, widths=(32, 64, 128, 128), blocks=(2, 2, 2, 2))


def inputs(seed: int, batch: int = 3, n: int = 256, crop: int = 64):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(batch, n, 3, generator=g) * 0.1,
            torch.randn(batch, 3, crop, crop, generator=g),
            torch.randint(0, crop * crop, (batch, n), generator=g),
            torch.tensor([0, 2, 5][:batch]),
            torch.randn(batch, LITE_CONFIG.nv_prior, 3, generator=g) * 0.3)


def trained_like(seed: int = 4) -> DeformNet:
    """A light network with weights of a realistic size everywhere (a fresh network's zero-ish
    deformation head would hide a wrong copy of the old weights)."""
    torch.manual_seed(seed)
    net = DeformNet(LITE_CONFIG, select_rows=True)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    return net.eval()


def test_the_grown_network_computes_the_same_outputs():
    old = trained_like()
    new_cfg = grown_config(LITE_CONFIG, **GROWN)
    new = DeformNet(new_cfg, select_rows=True)
    new.load_state_dict(grow_state(old.state_dict(), LITE_CONFIG, new_cfg, seed=1))
    new.eval()
    assert sum(p.numel() for p in new.parameters()) > 1.5 * sum(p.numel() for p in old.parameters())
    with torch.no_grad():
        for seed in (0, 1):
            (a_old, d_old), (a_new, d_new) = old(*inputs(seed)), new(*inputs(seed))
            assert torch.allclose(a_new, a_old, atol=1e-5 * float(a_old.abs().max()))
            assert torch.allclose(d_new, d_old, atol=1e-5 * float(d_old.abs().max()) + 1e-9)
    # Not the same function by accident: a fresh network of the grown size differs.
    torch.manual_seed(0)
    with torch.no_grad():
        other = DeformNet(new_cfg, select_rows=True).eval()(*inputs(0))[0]
    assert not torch.allclose(other, old(*inputs(0))[0], atol=1e-2)


def test_the_new_weights_get_gradients():
    old = trained_like()
    new_cfg = grown_config(LITE_CONFIG, **GROWN)
    new = DeformNet(new_cfg, select_rows=True)
    new.load_state_dict(grow_state(old.state_dict(), LITE_CONFIG, new_cfg))
    assign, deltas = new(*inputs(2))
    (assign.square().mean() + deltas.square().mean()).backward()
    params = dict(new.named_parameters())
    # An added block's second convolution (zero) and an old channel's weights on a new input
    # channel (zero) both learn from the first step.
    assert float(params["psp.feats.layer3.1.conv2.weight"].grad.abs().max()) > 0
    old_rows, new_inputs = LITE_CONFIG.widths[1], slice(LITE_CONFIG.widths[0], None)
    assert float(params["psp.feats.layer2.0.conv1.weight"].grad[:old_rows, new_inputs]
                 .abs().max()) > 0


def test_grow_checkpoint_keeps_the_run_and_adams_moments(tmp_path):
    net = trained_like()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    net.train()
    assign, deltas = net(*inputs(3))
    (assign.square().mean() + deltas.square().mean()).backward()
    opt.step()
    src = tmp_path / "old.pt"
    state = {"step": 7, "samples": 112, "seconds": 30.0, "precision_steps": {"fp32": 7}}
    torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(), "state": state,
                "config": LITE_CONFIG.to_dict(), "crop_size": 96,
                "settings": {"steps": 10}}, src)
    old_cfg, new_cfg = grow_checkpoint(src, tmp_path / "new.pt", widths=(16, 32, 128, 128),
                                       seed=3)
    assert old_cfg == LITE_CONFIG and new_cfg.widths == (16, 32, 128, 128)
    saved = torch.load(tmp_path / "new.pt", weights_only=True)
    assert saved["state"] == state and saved["settings"] == {"steps": 10}
    assert saved["config"] == new_cfg.to_dict()
    assert saved["grown_from"] == {"config": LITE_CONFIG.to_dict(), "step": 7, "seed": 3}
    names = [n for n, _ in DeformNet(new_cfg, select_rows=True).named_parameters()]
    old_names = [n for n, _ in net.named_parameters()]
    moments = saved["optimizer"]["state"]
    # an unchanged parameter: its moments as they were
    i, j = names.index("assignment.0.weight"), old_names.index("assignment.0.weight")
    assert torch.equal(moments[i]["exp_avg_sq"], opt.state_dict()["state"][j]["exp_avg_sq"])
    # a grown one: the old moments in the old block, zero elsewhere
    i, j = names.index("psp.feats.layer4.0.conv1.weight"), old_names.index(
        "psp.feats.layer4.0.conv1.weight")
    grown, before = moments[i]["exp_avg"], opt.state_dict()["state"][j]["exp_avg"]
    assert torch.equal(grown[:64, :64], before) and float(grown[64:].abs().max()) == 0.0
    assert float(grown[:, 64:].abs().max()) == 0.0
    # the optimiser loads into the grown network
    new = DeformNet(new_cfg, select_rows=True)
    new.load_state_dict(saved["model"])
    torch.optim.Adam(new.parameters(), lr=1e-3).load_state_dict(saved["optimizer"])


def test_grown_config_refuses_what_it_cannot_preserve():
    with pytest.raises(ValueError, match="cannot shrink"):
        grown_config(LITE_CONFIG, widths=(8, 32, 64, 64))
    with pytest.raises(ValueError, match="nothing to grow"):
        grown_config(LITE_CONFIG, blocks=LITE_CONFIG.blocks)
    # layer 4 keeps 64 channels while layer 3 grows: its first block would need a projection
    with pytest.raises(ValueError, match="projection shortcut"):
        grown_config(LITE_CONFIG, widths=(16, 32, 128, 64))
    assert grown_config(LITE_CONFIG, blocks=(1, 2, 1, 3)).blocks == (1, 2, 1, 3)


def test_grow_command_then_train_deformnet_trains_the_grown_network(tmp_path):
    scenes = tmp_path / "scenes"
    res = run_cli("synth", scenes, "--frames", "1", "--seed", "3", "--model-points", "1024",
                  "--width", "320", "--height", "240", "-q")
    assert res.exit_code == 0, res.stderr
    out = tmp_path / "lite.onnx"
    args = ("train", "deformnet", scenes, "--priors", "models/priors/priors_synth.npy",
            "--batch", "2", "--train-points", "128", "--cache", tmp_path / "c")
    assert run_cli(*args, "-o", out, "--steps", "1").exit_code == 0
    res = run_cli("train", "grow", tmp_path / "lite.pt", "-o", tmp_path / "big.pt",
                  "--blocks", "1,1,2,2")
    assert res.exit_code == 0, res.stderr
    assert "blocks 1,1,1,1 -> 1,1,2,2" in res.stderr
    big = tmp_path / "big.onnx"
    res = run_cli(*args, "-o", big, "--checkpoint", tmp_path / "big.pt", "--steps", "2")
    assert res.exit_code == 0, res.stderr
    assert "stopped at step 2" in res.stderr
    meta = DeformNetSession(big)._session.get_modelmeta().custom_metadata_map
    assert json.loads(meta["spdpose.network_config"])["blocks"] == [1, 1, 2, 2]
    training = json.loads(meta["spdpose.training"])
    assert training["steps"] == 2 and training["grown_from"]["step"] == 1
    assert training["grown_from"]["config"]["blocks"] == [1, 1, 1, 1]
    # the grown file answers like any DeformNet file
    assert DeformNetSession(big).crop_size == 96


@pytest.mark.parametrize("flags, problem", [
    (("--widths", "32,64"), "four positive integers"),
    (("--blocks", "1,1,x,1"), "four positive integers"),
    (("--widths", "8,32,64,64"), "cannot shrink"),
    ((), "nothing to grow"),
])
def test_grow_command_refusals_are_one_line_errors(tmp_path, flags, problem):
    src = tmp_path / "old.pt"
    net = DeformNet(LITE_CONFIG, select_rows=True)
    opt = torch.optim.Adam(net.parameters())
    torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(),
                "state": {"step": 0, "samples": 0, "seconds": 0.0},
                "config": LITE_CONFIG.to_dict()}, src)
    res = run_cli("train", "grow", src, "-o", tmp_path / "new.pt", *flags)
    assert res.exit_code == 2 and problem in res.stderr
    assert not (tmp_path / "new.pt").exists()


def test_grow_command_refuses_a_file_that_is_not_a_training_checkpoint(tmp_path):
    src = tmp_path / "seg.pt"
    torch.save({"model": {}, "state": {"step": 0}}, src)
    res = run_cli("train", "grow", src, "-o", tmp_path / "new.pt", "--blocks", "2,2,2,2")
    assert res.exit_code == 2 and "not a DeformNet or segmenter training checkpoint" in res.stderr
    res = run_cli("train", "grow", tmp_path / "missing.pt", "-o", tmp_path / "n.pt")
    assert res.exit_code == 2 and "checkpoint not found" in res.stderr


def test_config_roundtrip_of_a_grown_network():
    cfg = grown_config(LITE_CONFIG, **GROWN)
    assert DeformNetConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert replace(cfg, **{k: getattr(LITE_CONFIG, k) for k in GROWN}) == LITE_CONFIG
