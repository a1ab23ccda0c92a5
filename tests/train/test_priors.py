"""Shape priors: the Chamfer distance, one tiny training run through the CLI, resume (in
bfloat16), and bfloat16 gradients against float32."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from spdpose.train.chamfer import chamfer_numpy, chamfer_torch  # noqa: E402

from ..cli_runner import run_cli  # noqa: E402
from ..precision_check import assert_bf16_follows_fp32  # noqa: E402


def test_chamfer_hand_computed():
    a = np.array([[0.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    # a -> b: nearest squared distance 1; b -> a: mean of 1 and 4
    assert chamfer_numpy(a, b) == pytest.approx(3.5)
    t = chamfer_torch(torch.tensor(a[None], dtype=torch.float64),
                      torch.tensor(b[None], dtype=torch.float64))
    assert float(t[0]) == pytest.approx(3.5)
    assert chamfer_numpy(b, b) == 0.0


@pytest.fixture(scope="module")
def tiny_collection(tmp_path_factory):
    out = tmp_path_factory.mktemp("shapes")
    res = run_cli("synth", "shapes", out, "--per-category", "3", "--seed", "4")
    assert res.exit_code == 0, res.stderr
    return out


def test_train_priors_tiny_run_and_resume(tiny_collection, tmp_path):
    out = tmp_path / "priors.npy"
    ckpt = tmp_path / "ae.pth"
    res = run_cli("train", "priors", tiny_collection, "-o", out, "--epochs", "1", "--batch", "9",
                  "--checkpoint", ckpt, "--log", tmp_path / "log.txt")
    assert res.exit_code == 0, res.stderr
    priors = np.load(out)
    assert priors.shape == (6, 1024, 3) and priors.dtype == np.float32
    assert np.isfinite(priors).all()
    report = json.loads(out.with_suffix(".json").read_text())
    assert set(report["chamfer_prior"]) == {"bottle", "bowl", "camera", "can", "laptop", "mug"}
    assert report["n_shapes"]["mug"] == 3 and report["epochs"] == 1
    assert torch.load(ckpt, weights_only=True)["epoch"] == 1
    # resumed, in bfloat16 this time: the precision is an option of the call, not of the run
    res = run_cli("train", "priors", tiny_collection, "-o", out, "--epochs", "2", "--batch", "9",
                  "--checkpoint", ckpt, "--precision", "bf16")
    assert res.exit_code == 0, res.stderr
    assert "epoch 2/2" in res.stderr and "epoch 1/2" not in res.stderr
    saved = torch.load(ckpt, weights_only=True)
    assert saved["epoch"] == 2
    assert all(v.dtype == torch.float32 for v in saved["model"].values())
    priors = np.load(out)
    assert priors.dtype == np.float32 and np.isfinite(priors).all()


def test_not_a_collection(tmp_path):
    res = run_cli("train", "priors", tmp_path, "-o", tmp_path / "p.npy")
    assert res.exit_code == 2 and "not a shape collection" in res.stderr


def test_bf16_priors_loss_follows_float32(tiny_collection, tmp_path):
    from spdpose.train.priors import PointAutoencoder, load_collection, priors_loss

    data = load_collection(tiny_collection)
    x = torch.from_numpy(np.concatenate([data[c][:2, :1024] for c in sorted(data)]))
    torch.manual_seed(0)
    model = PointAutoencoder(1024)
    assert_bf16_follows_fp32(model, lambda p: (priors_loss(model, x, p),))
    res = run_cli("train", "priors", tiny_collection, "-o", tmp_path / "bad.npy",
                  "--precision", "fp16")
    assert res.exit_code == 2
    assert res.stderr.strip() == "error: --precision: must be one of fp32, bf16, got 'fp16'"
    res = run_cli("train", "priors", tiny_collection, "-o", tmp_path / "bad.npy",
                  "--threads", "-1")
    assert res.exit_code == 2
    assert res.stderr.strip() == "error: --threads: must be 0 (PyTorch's default) or more, got -1"
    assert not (tmp_path / "bad.npy").exists()
