"""The shared checkpoint and step loop of the three trainers: resume where a run stopped (random
draws included), save on an interrupt, stop by time, refuse another network's file.
"""

import pytest

torch = pytest.importorskip("torch")

from spdpose.train.checkpoint import Checkpoint, precision_split, run_steps  # noqa: E402


def _run(path, steps, *, fail_at=None, max_seconds=None, precision="fp32"):
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Dropout(0.5), torch.nn.Linear(8, 1))
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    ckpt = Checkpoint(path, net, opt, {"settings": {"steps": steps}})
    seen = []

    def step():
        if ckpt.state["step"] == fail_at:
            raise KeyboardInterrupt
        loss = net(torch.ones(1, 8)).sum()  # dropout: torch's random draws matter
        opt.zero_grad()
        loss.backward()
        opt.step()
        seen.append(ckpt.state["step"])
        ckpt.advance(4, precision)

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


def test_the_check_refuses_a_file_before_anything_is_restored(tmp_path):
    path = tmp_path / "run.pt"
    _run(path, 2)
    net = torch.nn.Sequential(torch.nn.Dropout(0.5), torch.nn.Linear(8, 1))
    before = [p.detach().clone() for p in net.parameters()]
    opt = torch.optim.SGD(net.parameters(), lr=0.1)

    def refuse(saved):
        assert saved["settings"] == {"steps": 2}
        raise ValueError("another network")

    with pytest.raises(ValueError, match="another network"):
        Checkpoint(path, net, opt, {}, check=refuse)
    assert all(torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))
    resumed = Checkpoint(path, net, opt, {})
    assert resumed.saved == {"settings": {"steps": 2}} and resumed.state["step"] == 2


def test_steps_are_counted_by_precision_across_resumes(tmp_path):
    path = tmp_path / "run.pt"
    _run(path, 3)
    _, ckpt, _ = _run(path, 5, precision="bf16")
    assert ckpt.state["step"] == 5 and ckpt.state["precision_steps"] == {"fp32": 3, "bf16": 2}
    assert torch.load(path, weights_only=True)["state"]["precision_steps"] == {"fp32": 3,
                                                                              "bf16": 2}
    assert precision_split(5, ckpt.state["precision_steps"]) == "bf16 2, fp32 3"


def test_a_file_from_before_the_precision_count_resumes_with_its_steps_unrecorded(tmp_path):
    path = tmp_path / "run.pt"
    _run(path, 3)
    saved = torch.load(path, weights_only=True)
    del saved["state"]["precision_steps"]
    torch.save(saved, path)
    _, ckpt, seen = _run(path, 4, precision="bf16")
    assert seen == [3] and ckpt.state["precision_steps"] == {"bf16": 1}
    assert precision_split(4, ckpt.state["precision_steps"]) == "bf16 1, 3 unrecorded"
    assert precision_split(0, {}) == "no steps"


def test_settings_changes_names_each_setting_this_call_changes():
    from spdpose.train.checkpoint import settings_changes

    saved = {"steps": 10, "lr": 0.001, "crop": [144, 192], "batch": 8}
    assert settings_changes(saved, {"steps": 20, "lr": 0.001, "crop": (144, 192), "batch": 8}) == ""
    assert settings_changes(saved, {"steps": 20, "lr": 0.0005, "crop": (96, 96), "batch": 8,
                                    "new": 1}) == "lr 0.001 -> 0.0005, crop [144, 192] -> [96, 96]"


def _cpu_flags() -> set[str] | None:
    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return None
    lines = [line for line in text.splitlines() if line.startswith("flags")]
    return set(lines[0].split(":", 1)[1].split()) if lines else None


def test_bf16_is_called_emulated_exactly_where_the_cpu_lacks_amx_and_avx512_bf16(tmp_path):
    from spdpose.train.precision import bf16_native, precision_label

    flags = _cpu_flags()
    if flags is None:
        pytest.skip("no /proc/cpuinfo flags to check against")
    native = bool(flags & {"amx_bf16", "amx_tile", "avx512_bf16"})
    assert bf16_native() is native
    assert precision_label("fp32") == "fp32"
    assert ("emulated" in precision_label("bf16")) is (not native)
    # and the trainers' log line says so
    from ..cli_runner import run_cli

    shapes = tmp_path / "shapes"
    assert run_cli("synth", "shapes", shapes, "--per-category", "2", "--seed", "0").exit_code == 0
    res = run_cli("train", "priors", shapes, "-o", tmp_path / "p.npy", "--epochs", "1",
                  "--precision", "bf16", "--log", tmp_path / "log")
    assert res.exit_code == 0, res.stderr
    first = (tmp_path / "log").read_text().splitlines()[0]
    assert first.endswith("precision bf16") is native
    assert ("neither AMX nor AVX-512 BF16" in first) is (not native)
