"""Export a user's torchvision Mask R-CNN checkpoint as an spdpose segmenter ONNX file.

Needs torchvision (with the torch it was built for); nothing is downloaded: the weights are the
user's file, and the networks are built with ``weights=None, weights_backbone=None``.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort

from spdpose.categories import CATEGORIES
from spdpose.errors import InputError, SpdposeError
from spdpose.io.outputs import umask_mode
from spdpose.train.export import load_state_dict

#: torchvision's COCO label ids of the classes that map to our categories.
COCO_TO_CATEGORY = {44: "bottle", 51: "bowl", 47: "mug", 73: "laptop"}  # 47 is COCO's "cup"

OUTPUT_NAMES = ("boxes", "labels", "scores", "masks")


@dataclass(frozen=True)
class MaskRCNNExport:
    """What an export produced.

    Attributes:
        path: the ONNX file.
        variant: ``maskrcnn_resnet50_fpn`` or ``maskrcnn_resnet50_fpn_v2``.
        num_classes: classes of the checkpoint (background included).
        label_map: model label id -> spdpose category.
        n_detections: detections on the verification image (after the model's own threshold).
        differences: PyTorch vs onnxruntime on that image: largest |difference| of ``boxes``
            (px), ``scores`` and ``labels``, and the IoU of the binary masks pooled over all
            detections (``mask_iou``; pasting flips a few border pixels when boxes move by
            1e-3 px).
    """

    path: Path
    variant: str
    num_classes: int
    label_map: dict[int, str]
    n_detections: int
    differences: dict[str, float]


def _require_torchvision():
    try:
        import torchvision
    except ImportError:
        raise SpdposeError(
            "exporting a Mask R-CNN needs torchvision and the torch it was built for, e.g. "
            "pip install 'spdpose[maskrcnn]' in its own environment (see models/README.md)"
        ) from None
    return torchvision


def build_maskrcnn(state: dict, *, min_size: int, max_size: int, box_score_thresh: float):
    """The torchvision Mask R-CNN (v1 or v2) whose parameters ``state`` holds, loaded strictly.

    Returns:
        (model in eval mode, variant name, number of classes).
    """
    tv = _require_torchvision()
    det = tv.models.detection
    key = "roi_heads.box_predictor.cls_score.weight"
    if key not in state:
        raise ValueError(f"no {key}: not a torchvision Mask R-CNN checkpoint")
    num_classes = int(state[key].shape[0])
    v1 = "roi_heads.box_head.fc6.weight" in state
    build = det.maskrcnn_resnet50_fpn if v1 else det.maskrcnn_resnet50_fpn_v2
    model = build(weights=None, weights_backbone=None, num_classes=num_classes,
                  min_size=min_size, max_size=max_size, box_score_thresh=box_score_thresh)
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        problems = [f"missing {k}" for k in missing[:3]] + [f"unexpected {k}" for k in unexpected[:3]]
        raise ValueError("checkpoint does not fit " + build.__name__ + ": " + "; ".join(problems))
    return model.eval(), build.__name__, num_classes


#: Largest |score difference| a verified export allows; detections within it of each other may
#: come out of the two runtimes in either order.
SCORE_TOLERANCE = 1e-3


def _as_numpy(value: object) -> np.ndarray:
    return value.numpy() if hasattr(value, "numpy") else np.asarray(value)


def _match(ref: dict[str, np.ndarray], got: dict[str, np.ndarray]) -> np.ndarray:
    """For each of torchvision's detections, the onnxruntime detection that is the same one.

    Both lists are sorted by score, but two detections whose scores agree to float32 rounding
    (random or barely trained weights give many) may be swapped: each detection is paired
    with the unpaired one of its label whose score is within :data:`SCORE_TOLERANCE` and whose
    box is closest, else with the one at its own position.
    """
    n = len(ref["scores"])
    match = np.arange(n)
    used = np.zeros(n, bool)
    for i in range(n):
        near = np.flatnonzero(~used & (got["labels"] == ref["labels"][i])
                              & (np.abs(got["scores"] - ref["scores"][i]) <= SCORE_TOLERANCE))
        if near.size:
            j = int(near[np.argmin(np.abs(got["boxes"][near] - ref["boxes"][i]).max(axis=1))])
        else:  # no counterpart: compared with whatever is at its position (and fails there)
            j = i if not used[i] else int(np.flatnonzero(~used)[0])
        match[i] = j
        used[j] = True
    return match


def _compare(ref: dict, got: dict) -> dict[str, float]:
    """Differences between torchvision's and onnxruntime's outputs of the same image, each
    detection against its counterpart (:func:`_match`); the same number of each is assumed.
    """
    out = {"boxes": 0.0, "scores": 0.0, "labels": 0.0, "mask_iou": 1.0}
    if not len(got["scores"]):
        return out
    ref = {k: _as_numpy(v) for k, v in ref.items()}
    got = {k: _as_numpy(v) for k, v in got.items()}
    got = {k: v[_match(ref, got)] for k, v in got.items()}
    for name in ("boxes", "scores", "labels"):
        out[name] = float(np.abs(got[name].astype(np.float64)
                                 - ref[name].astype(np.float64)).max())
    a = got["masks"][:, 0] >= 0.5
    b = ref["masks"][:, 0] >= 0.5
    # pooled over all detections: a few flipped border pixels of a 3-pixel mask say nothing
    union = int((a | b).sum())
    out["mask_iou"] = float((a & b).sum() / union) if union else 1.0
    return out


def export_maskrcnn(weights: str | Path, out: str | Path, *, coco: bool = False,
                    num_classes: int | None = None, min_size: int = 800, max_size: int = 1333,
                    box_score_thresh: float = 0.05, opset: int = 17,
                    verify_size: tuple[int, int] = (480, 640), seed: int = 0) -> MaskRCNNExport:
    """``spdpose export maskrcnn``: checkpoint -> verified segmenter ONNX file.

    Args:
        weights: a torchvision Mask R-CNN ``state_dict`` file (or a dict with it under ``model``).
        out: the ONNX file to write.
        coco: the checkpoint is COCO-trained (91 labels): map bottle, bowl, cup (-> mug) and
            laptop, drop the rest. Otherwise labels 1..6 are our six categories.
        num_classes: expected number of classes (background included), checked when given.
        min_size, max_size: torchvision's internal resize of the input, px.
    """
    import onnx
    import torch

    weights, out = Path(weights), Path(out)
    state, _ = load_state_dict(weights)
    try:
        model, variant, n_classes = build_maskrcnn(state, min_size=min_size, max_size=max_size,
                                                   box_score_thresh=box_score_thresh)
    except ValueError as err:
        raise InputError(weights, str(err)) from None
    if num_classes is not None and num_classes != n_classes:
        raise InputError(weights, f"checkpoint has {n_classes} classes, --num-classes says "
                         f"{num_classes}")
    if coco:
        if n_classes != 91:
            raise InputError(weights, f"--coco needs a 91-class COCO checkpoint, this has {n_classes}")
        label_map = dict(COCO_TO_CATEGORY)
    else:
        if n_classes != len(CATEGORIES) + 1:
            raise InputError(weights, f"checkpoint has {n_classes} classes; expected "
                             f"{len(CATEGORIES) + 1} (background + {', '.join(CATEGORIES)}) "
                             "or --coco for a COCO model")
        label_map = {k + 1: c for k, c in enumerate(CATEGORIES)}

    h, w = verify_size
    rng = np.random.default_rng(seed)
    image = torch.from_numpy(rng.random((3, h, w), dtype=np.float32))
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tracer warnings about data-dependent shapes
            torch.onnx.export(
                model, ([image],), str(tmp), input_names=["image"],
                output_names=list(OUTPUT_NAMES), opset_version=opset, dynamo=False,
                dynamic_axes={"image": {1: "H", 2: "W"}, "boxes": {0: "N"}, "labels": {0: "N"},
                              "scores": {0: "N"}, "masks": {0: "N", 2: "H", 3: "W"}})
        proto = onnx.load(str(tmp))
        meta = {"spdpose.kind": "segmenter", "spdpose.contract": "1",
                "spdpose.format": "maskrcnn", "spdpose.name": weights.stem,
                "spdpose.description": f"{variant} exported from {weights.name}",
                "spdpose.label_map": json.dumps({str(k): v for k, v in label_map.items()}),
                "spdpose.mask_threshold": "0.5", "spdpose.min_size": str(min_size),
                "spdpose.max_size": str(max_size)}
        del proto.metadata_props[:]
        for k, v in meta.items():
            proto.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
        onnx.save(proto, str(tmp))
        with torch.no_grad():
            ref = model([image])[0]
        session = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
        got = dict(zip(OUTPUT_NAMES, session.run(list(OUTPUT_NAMES), {"image": image.numpy()}),
                       strict=True))
        n_ref, n_got = int(ref["scores"].shape[0]), int(got["scores"].shape[0])
        if n_ref != n_got:
            raise InputError(out, f"verification failed: PyTorch finds {n_ref} detections, "
                             f"onnxruntime {n_got}")
        diff = _compare(ref, got)
        if (diff["labels"] > 0 or diff["boxes"] > 0.5 or diff["scores"] > SCORE_TOLERANCE
                or diff["mask_iou"] < 0.98):
            raise InputError(out, f"verification failed: onnxruntime differs from PyTorch ({diff})")
        os.chmod(tmp, umask_mode())
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return MaskRCNNExport(out, variant, n_classes, label_map, n_ref, diff)

