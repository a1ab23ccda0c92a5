"""Opening an spdpose ONNX model file: one onnxruntime session, its metadata, and the checks
every model kind shares (the file exists, loads, and is of the expected kind).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import onnxruntime as ort

from spdpose.errors import InputError


@dataclass
class OpenedModel:
    """A loaded model file.

    Attributes:
        path: the file.
        session: the onnxruntime ``InferenceSession`` (CPU; CUDA first with ``device="cuda"``).
        metadata: its ``metadata_props``.
        sha256: hex digest of the file, for result documents.
        edited: whether the session runs ``open_model``'s ``edit`` of the file's graph (False:
            the file as it is).
    """

    path: Path
    session: object
    metadata: dict[str, str]
    sha256: str
    edited: bool = False

    def require_metadata(self, keys: Iterable[str], what: str) -> dict[str, str]:
        """The metadata, once a file that lacks any of ``keys`` is refused.

        Raises:
            InputError: "<what> metadata lacks <keys>", naming the file.
        """
        missing = [k for k in keys if k not in self.metadata]
        if missing:
            raise InputError(self.path, f"{what} metadata lacks {', '.join(missing)}")
        return self.metadata


#: ``--device`` values and the onnxruntime execution providers each asks for, best first.
DEVICES = {"cpu": ["CPUExecutionProvider"],
           "cuda": ["CUDAExecutionProvider", "CPUExecutionProvider"]}

#: protobuf's limit on one message: the largest self-contained ONNX file.
MAX_MODEL_BYTES = 2**31 - 1


def providers_for(device: str) -> list[str]:
    """The onnxruntime providers of a ``--device`` value (``cpu``, ``cuda``).

    Raises:
        InputError: an unknown device, or ``cuda`` without onnxruntime's CUDA provider (the
            ``onnxruntime-gpu`` package).
    """
    if device not in DEVICES:
        raise InputError("--device", f"must be one of {', '.join(DEVICES)}, got {device!r}")
    if device == "cuda" and "CUDAExecutionProvider" not in ort.get_available_providers():
        raise InputError("--device", "cuda needs onnxruntime's CUDA provider: install the "
                         "onnxruntime-gpu package in place of onnxruntime (this one has "
                         f"{', '.join(ort.get_available_providers())})")
    return list(DEVICES[device])


def _load_failure(err: Exception, ort_version: str) -> str:
    """The reason onnxruntime gives for refusing a file, in one line, without C++ source locations."""
    text = " ".join(str(err).split())
    newer = re.search(r"Opset (\d+) is under development.*?till opset (\d+)", text)
    if newer:
        return (f"it needs ONNX opset {newer.group(1)}, newer than onnxruntime {ort_version} "
                f"supports (up to {newer.group(2)}); export it with an older opset or upgrade "
                "onnxruntime")
    text = re.sub(r"^\[ONNXRuntimeError\] : \d+ : \w+ : ", "", text)
    text = re.sub(r"^Load model from .*? failed:", "", text)
    text = re.sub(r"/onnxruntime_src/\S+:\d+ .*?\) ", "", text)  # source file and signature
    return text.strip()[:200] or type(err).__name__


def open_model(path: str | Path, kind: str | tuple[str, ...], what: str, *, threads: int = 0,
               device: str = "cpu", edit: Callable[[bytes], bytes] | None = None) -> OpenedModel:
    """Load ``path`` with onnxruntime and check that its ``spdpose.kind`` is ``kind`` (or one
    of several).

    Args:
        path: the ``.onnx`` file.
        kind: the expected ``spdpose.kind`` (``deformnet``, ``segmenter``).
        what: the kind in words for messages ("a DeformNet model", "a segmenter").
        threads: intra-op threads (0: onnxruntime's default, all cores).
        device: ``cpu`` (default) or ``cuda`` (onnxruntime's CUDA provider, CPU for the rest).
        edit: a change to the serialised graph that onnxruntime runs instead of the file's
            (e.g. extra output nodes); the metadata and ``sha256`` stay the file's. Where the
            edit raises, or its graph does not load, the file is run as it is
            (``OpenedModel.edited`` says which).

    Raises:
        InputError: the file is missing, not loadable, or of another kind; ``cuda`` without
            the onnxruntime-gpu package.
    """
    providers = providers_for(device)
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "model file not found")
    if int(threads) < 0:
        raise InputError("--threads", f"must be 0 (all cores) or more, got {threads}")
    size = path.stat().st_size
    if size > MAX_MODEL_BYTES:  # refused before reading: onnxruntime could not load it anyway
        raise InputError(path, f"model file of {size} bytes is larger than the 2 GiB an ONNX "
                         "file without external data can hold")
    data = path.read_bytes()
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    # Idle intra-op threads sleep instead of spinning: with the segmenter's and the DeformNet's
    # sessions in one process on few cores, each session's spinning workers took the cores the
    # other one (and numpy's fitting) needed; a whole frame ran at 6.3 frames/s with spinning and
    # 9.4 without, the network alone at the same speed either way (BENCHMARKS.md).
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.log_severity_level = 3
    sha256 = hashlib.sha256(data).hexdigest()
    session = None
    if edit is not None:
        # An edit is an optimisation: a file it cannot handle still runs unedited, and a file
        # onnxruntime refuses is reported below as the file's own failure.
        try:
            session = ort.InferenceSession(edit(data), options, providers=providers)
        except Exception:  # any failure of the edit falls back to the file
            session = None
    edited = session is not None
    if session is None:
        try:
            session = ort.InferenceSession(data, options, providers=providers)
        except Exception as err:  # onnxruntime raises several unrelated types for a bad file
            raise InputError(path, "not a loadable ONNX model "
                             f"({_load_failure(err, ort.__version__)})") from None
    del data
    if device == "cuda" and "CUDAExecutionProvider" not in session.get_providers():
        # onnxruntime-gpu falls back to the CPU when CUDA cannot start (no GPU, no driver, or
        # CUDA/cuDNN libraries it cannot load); a user who asked for the GPU is told.
        raise InputError("--device", "onnxruntime could not start its CUDA provider (no GPU, "
                         "or its CUDA/cuDNN libraries are missing; onnxruntime's log says "
                         "which); use --device cpu")
    meta = dict(session.get_modelmeta().custom_metadata_map)
    found = meta.get("spdpose.kind")
    if found not in ((kind,) if isinstance(kind, str) else kind):
        it = f"an spdpose {found!r} model" if found else "an ONNX model without spdpose metadata"
        raise InputError(path, f"not {what}: it is {it}")
    return OpenedModel(path, session, meta, sha256, edited)
