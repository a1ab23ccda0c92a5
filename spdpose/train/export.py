"""Export a DeformNet checkpoint to a self-describing ONNX file and verify it.

The checkpoint is loaded with ``torch.load(weights_only=True)``: tensors and plain containers
only, never arbitrary pickled objects.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.errors import InputError
from spdpose.io.images import load_npy
from spdpose.pipeline.deformnet import INPUT_NAMES, OUTPUT_NAMES, contract_metadata
from spdpose.train import require_torch
from spdpose.train.network import DeformNet, DeformNetConfig
from spdpose.train.onnx_export import export_verified

#: The DeformNet export's absolute term of the verification criterion (with the relative term
#: ``spdpose.train.onnx_export.VERIFY_RTOL`` times each output's largest magnitude).
VERIFY_ATOL = 1e-4


@dataclass(frozen=True)
class ExportReport:
    """What an export produced.

    Attributes:
        path: the ONNX file.
        max_abs_diff_assign: largest |PyTorch - onnxruntime| of the assignment logits.
        max_abs_diff_deltas: same for the deformations.
        n_params: parameters of the network.
    """

    path: Path
    max_abs_diff_assign: float
    max_abs_diff_deltas: float
    n_params: int


def load_failure(err: Exception) -> str:
    """The reason in torch.load's error, without its advice to retry with ``weights_only=False``
    (which would run whatever code the file holds): the weights-only unpickler's own finding
    ("Unsupported operand 149", "Unsupported global: GLOBAL os.system"), else the first sentence.
    """
    text = str(err).strip()
    if "WeightsUnpickler error:" in text:
        detail = text.split("WeightsUnpickler error:", 1)[1].strip().splitlines()
        found = detail[0].strip() if detail and detail[0].strip() else "unsupported content"
        return f"refused by the weights-only loader: {found}"[:200]
    if text.startswith("Weights only load failed"):  # other torch versions: the finding is a
        paragraphs = [p.strip() for p in text.split("\n\n")[1:] if p.strip()]  # later paragraph
        found = next((p.splitlines()[0] for p in paragraphs
                      if "nsupported" in p or "blocked" in p), "unsupported content")
        return f"refused by the weights-only loader: {found}"[:200]
    if not text:
        return type(err).__name__
    return text.splitlines()[0].split(". ")[0][:200]


def load_state_dict(path: str | Path) -> tuple[dict, dict]:
    """Read a checkpoint: a plain ``state_dict`` (the official files) or a dict holding one under
    ``state_dict``/``model``, beside optional ``config`` (a DeformNetConfig dict), ``crop_size``
    and ``n_pts`` (spdpose's own checkpoints). A ``module.`` prefix is removed.

    Returns:
        (state_dict, the other entries: config / crop_size / n_pts when present).
    """
    torch = require_torch()
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "checkpoint file not found")
    try:
        with warnings.catch_warnings():
            # (torch warns about pickle protocols it may not support; the error says what failed)
            warnings.simplefilter("ignore")
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a bad or unsafe file
        raise InputError(path, f"not a loadable weights-only checkpoint ({load_failure(err)})"
                         ) from None
    if not isinstance(obj, dict):
        raise InputError(path, f"checkpoint holds a {type(obj).__name__}, not a state_dict")
    extras: dict = {}
    for key in ("state_dict", "model"):
        if isinstance(obj.get(key), dict):
            extras = {k: obj[k] for k in ("config", "crop_size", "n_pts") if k in obj}
            obj = obj[key]
            break
    if not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise InputError(path, "checkpoint is not a state_dict of tensors")
    if obj and all(k.startswith("module.") for k in obj):
        obj = {k[len("module."):]: v for k, v in obj.items()}
    return obj, extras


def check_state_dict(state: dict, expected: dict[str, tuple[int, ...]], source: Path) -> None:
    """Raise InputError listing the first mismatching keys or shapes."""
    problems = []
    for k in expected:
        if k not in state:
            problems.append(f"missing {k}")
        elif tuple(state[k].shape) != expected[k]:
            problems.append(f"{k} has shape {tuple(state[k].shape)}, expected {expected[k]}")
    problems += [f"unexpected {k}" for k in state if k not in expected]
    if problems:
        more = f" (+{len(problems) - 4} more)" if len(problems) > 4 else ""
        raise InputError(source, "checkpoint does not fit the DeformNet: "
                         + "; ".join(problems[:4]) + more)


def load_priors(path: str | Path, n_cat: int, nv: int) -> np.ndarray:
    """Shape priors (n_cat, nv, 3) from a .npy file (never unpickled)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "priors file not found")
    priors = load_npy(path)
    if priors.shape != (n_cat, nv, 3):
        raise InputError(path, f"priors have shape {priors.shape}, expected ({n_cat}, {nv}, 3)")
    if not np.isfinite(priors).all():
        raise InputError(path, "priors hold NaN or infinite values")
    return priors.astype(np.float32)


def random_inputs(batch: int, n_pts: int, crop: int, nv: int, n_cat: int, seed: int = 0):
    """Plausible random network inputs (numpy), for verification and benchmarks."""
    rng = np.random.default_rng(seed)
    points = (rng.normal(0, 0.05, (batch, n_pts, 3)) + [0.0, 0.0, 0.8]).astype(np.float32)
    img = rng.normal(0, 1, (batch, 3, crop, crop)).astype(np.float32)
    choose = rng.integers(0, crop * crop, (batch, n_pts)).astype(np.int64)
    cat_id = (np.arange(batch) % n_cat).astype(np.int64)
    prior = rng.uniform(-0.4, 0.4, (batch, nv, 3)).astype(np.float32)
    return points, img, choose, cat_id, prior


def deformnet_trace(n_cat: int, nv: int, *, crop_size: int, n_pts: int, opset: int = 17
                    ) -> dict:
    """The trace arguments of a DeformNet export (:func:`export_network` and
    :func:`spdpose.train.init_from.load_onnx_weights` use the same).
    """
    return {"example": random_inputs(2, n_pts, crop_size, nv, n_cat),
            "input_names": list(INPUT_NAMES), "output_names": list(OUTPUT_NAMES),
            "dynamic_axes": {k: {0: "B"} for k in (*INPUT_NAMES, *OUTPUT_NAMES)},
            "opset": opset}


def export_network(net, priors: np.ndarray, out: str | Path, *, categories: list[str],
                   crop_size: int = 192, n_pts: int = 1024, name: str = "deformnet",
                   description: str = "", opset: int = 17,
                   extra_metadata: dict[str, str] | None = None) -> ExportReport:
    """Export a DeformNet module, add the contract metadata, verify against PyTorch, and move
    the file into place only when it passes (per output, max |difference| <= VERIFY_ATOL +
    VERIFY_RTOL x the output's largest |value|).
    """
    require_torch()

    out = Path(out)
    net = net.eval()
    nv = priors.shape[1]
    meta = contract_metadata(categories, priors, crop_size=crop_size, n_pts=n_pts, name=name,
                             description=description)
    selected = bool(getattr(net, "select_rows", False))
    meta["spdpose.select_rows"] = "1" if selected else "0"
    meta["spdpose.split_heads"] = "1" if selected and getattr(net, "split_heads", False) else "0"
    meta.update(extra_metadata or {})

    def literal(*tensors):
        # The reference is always the literal network (all rows, then the selection), so a
        # graph-level saving is checked against it too.
        net.select_rows = False
        try:
            return net(*tensors)
        finally:
            net.select_rows = selected

    # Verified on fresh inputs with a batch size other than the export's (dynamic batch).
    trace = deformnet_trace(len(categories), nv, crop_size=crop_size, n_pts=n_pts, opset=opset)
    diff_a, diff_d = export_verified(
        net, out, trace.pop("example"),
        random_inputs(3, n_pts, crop_size, nv, len(categories), seed=1), **trace,
        metadata=meta, atol=VERIFY_ATOL, reference=literal)
    n_params = sum(int(p.numel()) for p in net.parameters())
    return ExportReport(out, diff_a, diff_d, n_params)


def export_checkpoint(checkpoint: str | Path, priors_path: str | Path, out: str | Path, *,
                      categories: list[str] | None = None, name: str | None = None,
                      select_rows: bool = True, split_heads: bool = True) -> ExportReport:
    """``spdpose export deformnet``: checkpoint + priors -> verified ONNX file.

    With ``select_rows`` the graph computes only the selected category's rows of the last
    assignment and deformation layers (the same outputs, about 7 % fewer FLOPs at the official
    size); with ``split_heads`` as well, the global features enter the heads' first layers as a
    per-instance bias (another 11 %). The verification compares the graph with the literal
    network either way.
    """
    checkpoint = Path(checkpoint)
    state, extras = load_state_dict(checkpoint)
    try:
        cfg = DeformNetConfig.from_dict(extras["config"]) if "config" in extras else DeformNetConfig()
    except (TypeError, AttributeError) as err:
        raise InputError(checkpoint, f"checkpoint config is not a DeformNet config ({err})") from None
    categories = list(categories or CATEGORIES[: cfg.n_cat])
    if len(categories) != cfg.n_cat:
        raise InputError("--categories", f"{len(categories)} categories given, the network has "
                         f"{cfg.n_cat}")
    net = DeformNet(cfg, select_rows=select_rows, split_heads=split_heads)
    check_state_dict(state, {k: tuple(v.shape) for k, v in net.state_dict().items()}, checkpoint)
    net.load_state_dict(state, strict=True)
    priors = load_priors(priors_path, cfg.n_cat, cfg.nv_prior)
    return export_network(
        net, priors, out, categories=categories, crop_size=int(extras.get("crop_size", 192)),
        n_pts=int(extras.get("n_pts", 1024)),
        name=name or checkpoint.stem,
        description=f"exported from {checkpoint.name} with priors {Path(priors_path).name}",
        extra_metadata={"spdpose.network_config": json.dumps(cfg.to_dict())})
