"""The NOCS coordinates computed inside the DeformNet session (softmax(assign_mat) @ M appended
to the file's graph) equal the contract's outputs turned into NOCS independently."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper

from spdpose.pipeline.deformnet import APPENDED_OUTPUTS, DeformNetSession, append_nocs_outputs
from spdpose.runtime.onnx_session import open_model

from ..onnx_models import build_tiny_deformnet


def _softmax_product(logits: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """softmax over the last axis, then the product, step by step in float64."""
    z = logits.astype(np.float64)
    p = np.exp(z - z.max(axis=2, keepdims=True))
    return (p / p.sum(axis=2, keepdims=True)) @ shape.astype(np.float64)


def _inputs(session: DeformNetSession, batch: int, seed: int):
    rng = np.random.default_rng(seed)
    return ((rng.normal(0, 0.05, (batch, session.n_pts, 3)) + [0, 0, 0.8]).astype(np.float32),
            rng.normal(size=(batch, 3, session.crop_size, session.crop_size)).astype(np.float32),
            rng.integers(0, session.crop_size ** 2, (batch, session.n_pts)),
            rng.integers(0, len(session.categories), batch))


def test_in_graph_nocs_equal_the_contract_outputs_turned_into_nocs(tmp_path):
    path = build_tiny_deformnet(tmp_path / "m.onnx")
    fused = DeformNetSession(path)
    plain = DeformNetSession(path, nocs_in_graph=False)
    assert fused.nocs_in_graph and not plain.nocs_in_graph
    assert fused.sha256 == plain.sha256  # the file's digest, not the edited graph's
    points, img, choose, cat_id = _inputs(fused, 3, seed=2)
    # The file's own outputs, from an onnxruntime session of the file as it is.
    raw = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    prior = fused.priors[cat_id]
    assign, deltas = raw.run(["assign_mat", "deltas"], {
        "points": points, "img": img, "choose": choose, "cat_id": cat_id, "prior": prior})
    shape = prior + deltas
    expected = _softmax_product(assign, shape)
    got = fused.run(points, img, choose, cat_id)
    assert got.nocs.shape == (3, fused.n_pts, 3) and got.nocs.dtype == np.float32
    np.testing.assert_allclose(got.shape, shape, atol=1e-7)
    np.testing.assert_allclose(got.nocs, expected, atol=1e-5)
    numpy_way = plain.run(points, img, choose, cat_id)
    np.testing.assert_allclose(got.nocs, numpy_way.nocs, atol=1e-5)


def _identity_deformnet(opset: int) -> bytes:
    """A graph with the contract's tensor names that passes given logits and deltas through."""
    f32 = TensorProto.FLOAT
    graph = helper.make_graph(
        [helper.make_node("Identity", ["logits"], ["assign_mat"]),
         helper.make_node("Identity", ["d"], ["deltas"])],
        "passthrough",
        [helper.make_tensor_value_info("logits", f32, ["B", "N", "V"]),
         helper.make_tensor_value_info("d", f32, ["B", "V", 3]),
         helper.make_tensor_value_info("prior", f32, ["B", "V", 3])],
        [helper.make_tensor_value_info("assign_mat", f32, ["B", "N", "V"]),
         helper.make_tensor_value_info("deltas", f32, ["B", "V", 3])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = 8
    return model.SerializeToString()


@pytest.mark.parametrize("opset", [11, 17])  # Softmax's axis changed meaning in opset 13
def test_appended_softmax_is_stable_for_logits_beyond_exp_range(opset):
    """Logits of spread 500 overflow a plain exp in float32; the appended softmax (like the
    numpy path) still gives the float64 answer."""
    session = ort.InferenceSession(append_nocs_outputs(_identity_deformnet(opset)),
                                   providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(7)
    for spread in (1.0, 40.0, 500.0):
        logits = rng.normal(0, spread, (2, 50, 70)).astype(np.float32)
        prior = rng.uniform(-0.4, 0.4, (2, 70, 3)).astype(np.float32)
        d = rng.normal(0, 0.02, (2, 70, 3)).astype(np.float32)
        nocs, shape = session.run(list(APPENDED_OUTPUTS), {"logits": logits, "d": d,
                                                           "prior": prior})
        np.testing.assert_allclose(shape, prior + d, atol=1e-7)
        np.testing.assert_allclose(nocs, _softmax_product(logits, prior + d), atol=2e-6)


def test_the_edit_only_appends_three_nodes_and_two_outputs(tmp_path):
    """The byte-level edit parses as the file's model plus the new nodes and outputs, and
    passes the ONNX checker with shape inference."""
    path = build_tiny_deformnet(tmp_path / "m.onnx")
    before = onnx.load(str(path))
    after = onnx.load_from_string(append_nocs_outputs(path.read_bytes()))
    onnx.checker.check_model(after, full_check=True)
    assert list(after.graph.node[:-3]) == list(before.graph.node)
    assert [n.op_type for n in after.graph.node[-3:]] == ["Add", "Softmax", "MatMul"]
    assert [o.name for o in after.graph.output] == ["assign_mat", "deltas", *APPENDED_OUTPUTS]
    assert list(after.graph.initializer) == list(before.graph.initializer)
    assert list(after.metadata_props) == list(before.metadata_props)
    assert after.opset_import == before.opset_import


def test_a_failed_edit_runs_the_file_as_it_is(tmp_path):
    path = build_tiny_deformnet(tmp_path / "m.onnx")

    def raises(data: bytes) -> bytes:
        raise ValueError("cannot edit")

    for edit in (raises, lambda data: b"not an onnx model", lambda data: data + b"\xff\xff"):
        opened = open_model(path, "deformnet", "a DeformNet model", edit=edit)
        assert not opened.edited
        assert {o.name for o in opened.session.get_outputs()} == {"assign_mat", "deltas"}
    opened = open_model(path, "deformnet", "a DeformNet model", edit=append_nocs_outputs)
    assert opened.edited
    assert set(APPENDED_OUTPUTS) <= {o.name for o in opened.session.get_outputs()}


def test_a_graph_that_already_has_the_names_falls_back_to_numpy(tmp_path):
    """A file edited once (saved with the appended outputs) cannot take them again: it runs
    with the softmax in numpy and gives the same answers."""
    path = build_tiny_deformnet(tmp_path / "m.onnx")
    twice = tmp_path / "twice.onnx"
    twice.write_bytes(append_nocs_outputs(path.read_bytes()))
    again = DeformNetSession(twice)
    assert not again.nocs_in_graph
    reference = DeformNetSession(path)
    inputs = _inputs(reference, 2, seed=3)
    np.testing.assert_allclose(again.run(*inputs).nocs, reference.run(*inputs).nocs, atol=1e-5)
