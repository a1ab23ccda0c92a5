"""numpy's BLAS runs on one thread inside spdpose's inference calls, and as before outside them."""

import numpy as np
import pytest

import spdpose.pipeline.deformnet as deformnet_module
import spdpose.pipeline.predictor as pipeline_module
from spdpose.detect.detection import detections_from_files
from spdpose.geometry.camera import PRESETS
from spdpose.pipeline.deformnet import DeformNetSession
from spdpose.pipeline.jobs import FrameFiles, predict_files
from spdpose.pipeline.predictor import Predictor, load_frame
from spdpose.runtime.blas_threads import SerialBlas


@pytest.fixture
def serial():
    s = SerialBlas()
    if not s.threads():
        pytest.skip("numpy has no BLAS that threadpoolctl can control")
    if max(s.threads()) < 2:
        pytest.skip("the BLAS already runs on one thread (one core)")
    return s


def test_block_limits_and_restores(serial):
    before = serial.threads()
    with serial():
        assert serial.threads() == [1] * len(before)
        with serial():  # nested blocks keep one thread and restore one thread
            assert serial.threads() == [1] * len(before)
        assert serial.threads() == [1] * len(before)
    assert serial.threads() == before


def test_block_restores_after_an_exception(serial):
    before = serial.threads()
    with pytest.raises(ValueError), serial():
        raise ValueError("inside")
    assert serial.threads() == before


def _spy(monkeypatch, module, name, serial, seen):
    """Wrap the real ``module.name`` so that each call records the BLAS threads it ran with."""
    real = getattr(module, name)

    def wrapped(*args, **kwargs):
        seen.append(serial.threads())
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapped)


def test_network_product_runs_on_one_blas_thread(serial, tiny_model, monkeypatch):
    seen = []
    _spy(monkeypatch, deformnet_module, "assignment_product", serial, seen)
    s = DeformNetSession(tiny_model, nocs_in_graph=False)  # the product numpy computes
    rng = np.random.default_rng(0)
    out = s.run((rng.normal(0, 0.05, (2, 128, 3)) + [0, 0, 0.8]).astype(np.float32),
                rng.normal(size=(2, 3, 32, 32)).astype(np.float32),
                rng.integers(0, 32 * 32, (2, 128)), np.array([0, 5]))
    assert out.nocs.shape == (2, 128, 3)
    assert seen and all(t == [1] * len(t) for t in seen)
    assert max(serial.threads()) >= 2  # restored after the run


def test_predict_fits_on_one_blas_thread(serial, tiny_model, box_scene, monkeypatch):
    seen = []
    _spy(monkeypatch, pipeline_module, "ransac_umeyama_many", serial, seen)
    frame = load_frame(box_scene["rgb"], box_scene["depth"], PRESETS["real275"])
    dets = detections_from_files(box_scene["mask"], (480, 640), meta_path=box_scene["meta"])
    predictor = Predictor(tiny_model)
    result = predictor.predict(frame, dets, seed=3)
    assert len(dets) == len(result.objects) > 1
    assert len(seen) == 1  # all of a frame's fits in one call
    assert all(t == [1] * len(t) for t in seen)
    assert max(serial.threads()) >= 2

    seen.clear()
    files = FrameFiles(rgb=box_scene["rgb"], depth=box_scene["depth"], masks=box_scene["mask"],
                       meta=box_scene["meta"])
    result, rendered = predict_files(predictor, files, PRESETS["real275"], seed=3)
    assert len(seen) == 1 and all(t == [1] * len(t) for t in seen)
    assert rendered and max(serial.threads()) >= 2
