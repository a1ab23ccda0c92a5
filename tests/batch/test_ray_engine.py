"""``--engine ray`` on a local Ray instance (``ray.init(num_cpus=2)``); skipped without Ray."""

import builtins
import json

import pytest

from ..cli_runner import run_cli


def test_missing_ray_gives_the_install_hint(monkeypatch, tmp_path):
    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    res = run_cli("batch", tmp_path, "-o", tmp_path / "o", "--nocs-maps", "--engine", "ray")
    assert res.exit_code == 2
    assert "pip install 'spdpose[ray]'" in res.stderr


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray", reason="the 'ray' extra is not installed")
    pytest.importorskip("ray.data", reason="Ray Data is not installed")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="error")
    yield ray
    ray.shutdown()


def test_ray_engine_writes_the_same_bytes(local_ray, frames, tiny_model, tmp_path):
    folder = frames(tmp_path / "in", 6)
    (folder / "0003_depth.png").unlink()
    args = ["-m", tiny_model, "--no-timings"]
    assert run_cli("batch", folder, "-o", tmp_path / "local", *args).exit_code == 1
    res = run_cli("batch", folder, "-o", tmp_path / "ray", *args, "--engine", "ray", "-j", "2")
    assert res.exit_code == 1, res.stderr
    names = sorted(p.name for p in (tmp_path / "local").iterdir() if p.suffix in (".json", ".ply"))
    assert len([n for n in names if n.endswith(".json")]) == 5
    for name in names:
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()
    docs = [json.loads(x) for x in (tmp_path / "ray/results.jsonl").read_text().splitlines()]
    assert sorted(d["frame"] for d in docs) == ["0000", "0001", "0002", "0004", "0005"]
    (err,) = [json.loads(x) for x in (tmp_path / "ray/errors.jsonl").read_text().splitlines()]
    assert "0003_depth.png: depth image file not found" in err["message"]
    # resume on Ray: nothing left to do but the failed frame
    res = run_cli("batch", folder, "-o", tmp_path / "ray", *args, "--engine", "ray", "-j", "2",
                  "--resume")
    assert res.exit_code == 1
    assert len((tmp_path / "ray/results.jsonl").read_text().splitlines()) == 5
