"""softmax(assign) @ M: numpy's fused product against the nodes spdpose appends to the graph.

    .venv/bin/python benchmarks/bench_nocs_softmax.py [--batch 4] [--runs 30] [--threads 2]

Times, on random (B, 1024, 1024) logits, ``spdpose.pipeline.deformnet.assignment_product`` (numpy, one
BLAS thread, as ``DeformNetSession`` runs it) and an onnxruntime session of the three nodes of
``append_nocs_outputs`` (appended to a graph that passes its inputs through, with the session
options of ``spdpose.runtime.onnx_session.open_model``), in alternating rounds; the pass-through graph
alone (its two Identity copies) is timed too and subtracted, so ``in_graph`` is what the three
nodes cost. (In a real DeformNet the logits are already in the session, and are then not copied
out of it either: ``benchmarks/bench_deformnet.py --nocs-numpy`` times that.) Also the time to open
the bundled DeformNet with and without the edit, and what ``import onnx`` alone costs (why the
edit is made on the bytes), and the largest difference between the two ways' NOCS coordinates
from the bundled DeformNet on random inputs. Prints JSON on stdout.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

import numpy as np
import onnxruntime as ort
from onnx import TensorProto, helper

from spdpose.models import default_deformnet
from spdpose.pipeline.deformnet import (
    APPENDED_OUTPUTS,
    DeformNetSession,
    append_nocs_outputs,
    assignment_product,
)
from spdpose.runtime.blas_threads import SerialBlas


def _passthrough() -> bytes:
    f32 = TensorProto.FLOAT
    graph = helper.make_graph(
        [helper.make_node("Identity", ["logits"], ["assign_mat"]),
         helper.make_node("Identity", ["d"], ["deltas"])], "passthrough",
        [helper.make_tensor_value_info("logits", f32, ["B", "N", "V"]),
         helper.make_tensor_value_info("d", f32, ["B", "V", 3]),
         helper.make_tensor_value_info("prior", f32, ["B", "V", 3])],
        [helper.make_tensor_value_info("assign_mat", f32, ["B", "N", "V"]),
         helper.make_tensor_value_info("deltas", f32, ["B", "V", 3])])
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()


def _median_ms(f, runs: int) -> float:
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        f()
        out.append(time.perf_counter() - t)
    return statistics.median(out) * 1e3


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    b = args.batch
    logits = (rng.standard_normal((b, 1024, 1024)) * 3).astype(np.float32)
    prior = rng.uniform(-0.4, 0.4, (b, 1024, 3)).astype(np.float32)
    deltas = rng.normal(0, 0.02, (b, 1024, 3)).astype(np.float32)
    options = ort.SessionOptions()
    options.intra_op_num_threads = args.threads
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    session = ort.InferenceSession(append_nocs_outputs(_passthrough()), options,
                                   providers=["CPUExecutionProvider"])
    plain = ort.InferenceSession(_passthrough(), options, providers=["CPUExecutionProvider"])
    feed = {"logits": logits, "d": deltas, "prior": prior}
    serial = SerialBlas()
    work = logits.copy()

    def numpy_way():
        np.copyto(work, logits)  # assignment_product overwrites its logits (copy timed apart)
        with serial():
            assignment_product(work, prior + deltas)

    copy_ms = _median_ms(lambda: np.copyto(work, logits), args.runs)
    rounds = {"numpy": [], "in_graph": []}
    for _ in range(3):
        rounds["numpy"].append((_median_ms(numpy_way, args.runs) - copy_ms) / b)
        passing = _median_ms(lambda: plain.run(["deltas"], feed), args.runs)
        rounds["in_graph"].append(
            (_median_ms(lambda: session.run(list(APPENDED_OUTPUTS), feed), args.runs) - passing)
            / b)
    model = default_deformnet()
    load = {name: _median_ms(lambda flag=flag: DeformNetSession(model, nocs_in_graph=flag), 5)
            for name, flag in (("edited", True), ("unedited", False))}
    edited, unedited = DeformNetSession(model), DeformNetSession(model, nocs_in_graph=False)
    crop, n = edited.crop_size, edited.n_pts
    inputs = ((rng.normal(0, 0.05, (b, n, 3)) + [0, 0, 0.8]).astype(np.float32),
              rng.normal(size=(b, 3, crop, crop)).astype(np.float32),
              rng.integers(0, crop * crop, (b, n)), np.arange(b) % len(edited.categories))
    nocs_diff = float(np.abs(edited.run(*inputs).nocs - unedited.run(*inputs).nocs).max())

    def started(code: str) -> float:
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True)
        return time.perf_counter() - t

    onnx_import_s = statistics.median(started("import onnx") - started("pass") for _ in range(3))
    print(json.dumps({
        "batch": b, "threads": args.threads,
        "ms_per_instance_rounds": {k: [round(v, 3) for v in vs] for k, vs in rounds.items()},
        "load_bundled_deformnet_ms": {k: round(v, 1) for k, v in load.items()},
        "bundled_nocs_max_abs_difference": nocs_diff,
        "import_onnx_s": round(onnx_import_s, 2)}, indent=2))


if __name__ == "__main__":
    main()
