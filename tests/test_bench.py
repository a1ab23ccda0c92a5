"""``spdpose bench``: the figures it must report (not how fast anything is)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import spdpose.bench as bench
from spdpose.bench import STAGES, RssSampler, spread
from spdpose.synth.generate import synth_frames

from .cli_runner import run_cli

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "synth"
REQUIRED = ("network_ms_per_instance", "compute_bound_ms_per_instance",
            "ransac_ms_per_instance", "frame_ms", "peak_rss_mb")


def test_spread_and_rss_sampler():
    s = spread([3.0, 1.0, 2.0, 10.0])
    assert s["median"] == 2.5 and s["min"] == 1.0 and s["max"] == 10.0 and s["n"] == 4
    assert s["p10"] <= s["median"] <= s["p90"]
    assert spread([])["median"] is None
    with RssSampler() as rss:
        _ = np.ones(10_000_000)  # ~76 MiB touched
    assert rss.peak_mb > 50


def test_maxrss_units_per_platform():
    # getrusage's ru_maxrss: bytes on macOS, KiB on Linux; both 300 MiB here
    assert bench._maxrss_mb(300 * 2**20, "darwin") == 300.0
    assert bench._maxrss_mb(300 * 1024, "linux") == 300.0


def test_bench_json_on_given_frames(tiny_model, tmp_path):
    out = tmp_path / "bench.json"
    res = run_cli("bench", "--model", tiny_model, "--model", tiny_model, "--frames-dir",
                  EXAMPLES, "--segmenter", "none", "--json", out)
    assert res.exit_code == 0, res.stderr
    doc = json.loads(out.read_text())
    assert doc["schema"] == "spdpose.bench/1" and doc["frames"] == 3
    assert doc["matmul"]["gflops"] > 0 and doc["machine"]["cores"] >= 1
    assert len(doc["models"]) == 2
    for m in doc["models"]:
        for key in REQUIRED:
            assert m[key] is not None and m[key] > 0, key
        assert set(m["stages_ms"]) == set(STAGES)
        assert m["instances"] > 0 and m["frames_per_second"] > 0
        assert m["compute_bound_ms_per_instance"] == pytest.approx(
            m["gflop_per_instance"] / doc["matmul"]["gflops"] * 1e3, rel=0.01, abs=1e-3)
        # the stages are parts of the frame time
        parts = sum(m["stages_ms"][s]["median"] for s in STAGES if s != "frame")
        assert parts <= 1.5 * m["stages_ms"]["frame"]["median"] + 1.0
    # the same model on the same frames with the same seed gives the same answers
    cmp = doc["models"][1]["answers_vs_first"]
    assert cmp["objects"] > 0 and cmp["status_changed"] == 0
    assert cmp["rotation_deg"]["max"] == 0.0 and cmp["translation_mm"]["max"] == 0.0
    assert cmp["size_mm"]["max"] == 0.0
    assert "tiny.onnx" in res.stderr and "RANSAC-Umeyama" in res.stderr


def test_bench_makes_synthetic_frames(tiny_model, tmp_path):
    doc = bench.run_bench([tiny_model], bench.BenchOptions(frames=1, warmup=0, matmul_size=256))
    assert doc["frames"] == 1 and doc["frame_source"].startswith("spdpose.synth")
    assert doc["models"][0]["stages_ms"]["decode"]["median"] > 0


def test_bench_without_a_model_is_a_usage_error(monkeypatch):
    monkeypatch.setattr(bench, "default_model_paths", lambda: (None, None))
    res = run_cli("bench", "--frames", "1")
    assert res.exit_code == 2
    assert res.stderr.strip().splitlines() == [
        "error: no DeformNet model: pass --model FILE.onnx (this installation has no bundled "
        "default model)"]


def test_bench_bad_options(tiny_model, tmp_path):
    res = run_cli("bench", "--model", tmp_path / "missing.onnx", "--frames", "1")
    assert res.exit_code == 2 and "model file not found" in res.stderr
    res = run_cli("bench", "--model", tiny_model, "--frames", "0")
    assert res.exit_code == 2 and "--frames" in res.stderr
    res = run_cli("bench", "--model", tiny_model, "--device", "tpu")
    assert res.exit_code == 2 and "--device" in res.stderr


def test_device_cuda_without_onnxruntime_gpu(tiny_model):
    import onnxruntime

    if "CUDAExecutionProvider" in onnxruntime.get_available_providers():
        pytest.skip("onnxruntime-gpu is installed here")
    res = run_cli("predict", EXAMPLES / "0007_color.png", EXAMPLES / "0007_depth.png",
                  "--model", tiny_model, "--device", "cuda")
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert lines[-1].startswith("error: --device: cuda needs onnxruntime's CUDA provider")
    assert "onnxruntime-gpu" in lines[-1]


@pytest.mark.filterwarnings("ignore:Specified provider")
def test_device_cuda_that_falls_back_to_the_cpu_is_an_error(tiny_model, monkeypatch):
    """onnxruntime-gpu without a usable GPU runs on the CPU; --device cuda must not do that
    silently. (A CPU build given the CUDA provider behaves the same way: it warns and falls
    back.)"""
    import onnxruntime

    from spdpose.errors import InputError
    from spdpose.runtime.onnx_session import open_model

    if "CUDAExecutionProvider" in onnxruntime.get_available_providers():
        pytest.skip("onnxruntime-gpu is installed here")
    real = onnxruntime.get_available_providers()
    monkeypatch.setattr(onnxruntime, "get_available_providers",
                        lambda: ["CUDAExecutionProvider", *real])
    with pytest.raises(InputError, match="could not start its CUDA provider"):
        open_model(tiny_model, "deformnet", "a DeformNet model", device="cuda")
    assert open_model(tiny_model, "deformnet", "a DeformNet model").session.get_providers() == [
        "CPUExecutionProvider"]


def test_bench_places_the_requested_number_of_objects(tmp_path):
    synth_frames(tmp_path, 2, 3, objects=4)
    counts = [len(f.read_text().split("\n")) - 1 for f in sorted(tmp_path.glob("*_meta.txt"))]
    assert len(counts) == 2 and all(3 <= c <= 4 for c in counts) and 4 in counts


def test_matmul_rate_at_a_given_thread_count():
    assert bench.matmul_gflops(256, 2, threads=1) > 0


def test_sessions_do_not_spin_idle_threads(tiny_model):
    """Two sessions in one process (segmenter + DeformNet) must not spin against each other."""
    from spdpose.runtime.onnx_session import open_model

    opened = open_model(tiny_model, "deformnet", "a DeformNet model", threads=2)
    options = opened.session.get_session_options()
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert options.intra_op_num_threads == 2
