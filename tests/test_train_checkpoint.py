"""The shared checkpoint and step loop of the segmenter's and the classifier's trainers:
resume where a run stopped, save on an interrupt, stop by time.
"""

import pytest

torch = pytest.importorskip("torch")

from spdpose.train.checkpoint import Checkpoint, run_steps  # noqa: E402


def _run(path, steps, *, fail_at=None, max_seconds=None):
    torch.manual_seed(0)
    net = torch.nn.Linear(2, 1)
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    ckpt = Checkpoint(path, net, opt, {"settings": {"steps": steps}})
    seen = []

    def step():
        if ckpt.state["step"] == fail_at:
            raise KeyboardInterrupt
        loss = net(torch.ones(1, 2)).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        seen.append(ckpt.state["step"])
        ckpt.state["step"] += 1
        ckpt.state["samples"] += 4

    run_steps(ckpt, steps, step, max_seconds=max_seconds)
    return net, ckpt, seen


def test_resume_continues_from_the_saved_step_with_the_same_weights(tmp_path):
    path = tmp_path / "run.pt"
    straight, _, _ = _run(tmp_path / "straight.pt", 5)
    with pytest.raises(KeyboardInterrupt):
        _run(path, 5, fail_at=3)
    saved = torch.load(path, weights_only=True)
    assert saved["state"]["step"] == 3 and saved["state"]["samples"] == 12
    assert saved["settings"] == {"steps": 5} and saved["state"]["seconds"] > 0
    resumed, ckpt, seen = _run(path, 5)
    assert seen == [3, 4] and ckpt.state["samples"] == 20
    # three steps, saved, then two more: the same weights as five in one go
    for a, b in zip(straight.parameters(), resumed.parameters(), strict=True):
        assert torch.allclose(a, b)
    assert torch.load(path, weights_only=True)["state"]["step"] == 5


def test_time_limit_stops_before_a_step_and_still_saves(tmp_path):
    path = tmp_path / "run.pt"
    _, ckpt, seen = _run(path, 5, max_seconds=-1.0)
    assert seen == [] and path.is_file() and ckpt.state["step"] == 0
    assert not (tmp_path / "run.pt.part").exists()
