"""Opening an spdpose ONNX model file: one onnxruntime session, its metadata, and the checks
every model kind shares (the file exists, loads, and is of the expected kind).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from spdpose.errors import InputError


@dataclass
class OpenedModel:
    """A loaded model file.

    Attributes:
        path: the file.
        session: the onnxruntime ``InferenceSession`` (CPU).
        metadata: its ``metadata_props``.
        sha256: hex digest of the file, for result documents.
    """

    path: Path
    session: object
    metadata: dict[str, str]
    sha256: str


def open_model(path: str | Path, kind: str, what: str, *, threads: int = 0) -> OpenedModel:
    """Load ``path`` with onnxruntime and check that its ``spdpose.kind`` is ``kind``.

    Args:
        path: the ``.onnx`` file.
        kind: the expected ``spdpose.kind`` (``deformnet``, ``segmenter``).
        what: the kind in words for messages ("a DeformNet model", "a segmenter").
        threads: intra-op threads (0: onnxruntime's default, all cores).

    Raises:
        InputError: the file is missing, not loadable, or of another kind.
    """
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "model file not found")
    data = path.read_bytes()
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    try:
        session = ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises several unrelated types for a bad file
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise InputError(path, f"not a loadable ONNX model ({first[:200]})") from None
    meta = dict(session.get_modelmeta().custom_metadata_map)
    found = meta.get("spdpose.kind")
    if found != kind:
        it = f"an spdpose {found!r} model" if found else "an ONNX model without spdpose metadata"
        raise InputError(path, f"not {what}: it is {it}")
    return OpenedModel(path, session, meta, hashlib.sha256(data).hexdigest())
