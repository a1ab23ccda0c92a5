"""Self-consistency of generated frames: the NOCS map, the depth and the label must agree.

For every labelled instance, the decoded ``_coord.png`` at the instance's mask pixels is aligned
(RANSAC-Umeyama) with the back-projected ``_depth.png`` there; the recovered similarity is
compared with the label's scale, rotation and translation. For the categories symmetric about y
(bottle, bowl, can, and mugs whose handle is hidden) the rotation error is the angle between the
y axes only, as the NOCS evaluation measures it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spdpose.categories import SYMMETRIC
from spdpose.geometry.align import ransac_umeyama
from spdpose.geometry.camera import backproject
from spdpose.io.images import read_depth
from spdpose.io.intrinsics import load_intrinsics
from spdpose.io.nocs_files import instance_ids, read_instance_mask, read_meta, read_nocs_map


@dataclass(frozen=True)
class InstanceCheck:
    """Agreement of one instance's files with its label.

    Attributes:
        frame: frame number; instance_id: id in the mask; category: its category.
        symmetric: rotation error measured on the y axis only.
        n_points: pixels used (mask and valid depth).
        rotation_error_deg: rotation error, degrees (y axis only when symmetric).
        rotation_error_full_deg: full rotation error, degrees.
        translation_error_m: |t_fit - t_label|, m.
        scale_error_rel: |s_fit / s_label - 1|.
    """

    frame: int
    instance_id: int
    category: str
    symmetric: bool
    n_points: int
    rotation_error_deg: float
    rotation_error_full_deg: float
    translation_error_m: float
    scale_error_rel: float


def rotation_errors(r_fit: np.ndarray, r_label: np.ndarray) -> tuple[float, float]:
    """(full angle, angle between the y axes) of two rotations, degrees."""
    cos = np.clip((np.trace(r_fit.T @ r_label) - 1.0) / 2.0, -1.0, 1.0)
    cos_y = np.clip(float(r_fit[:, 1] @ r_label[:, 1]), -1.0, 1.0)
    return float(np.degrees(np.arccos(cos))), float(np.degrees(np.arccos(cos_y)))


def check_frame(folder: Path, index: int, rng: np.random.Generator) -> list[InstanceCheck]:
    """Check every instance of frame ``index`` in ``folder``.

    Raises:
        AssertionError: when the mask, the meta file and the label disagree on the instances.
    """
    folder = Path(folder)
    stem = folder / f"{index:04d}"
    label = json.loads(Path(f"{stem}_label.json").read_text(encoding="utf-8"))
    intr = load_intrinsics(folder / "intrinsics.json")
    depth = read_depth(f"{stem}_depth.png").metres
    nocs = read_nocs_map(f"{stem}_coord.png")
    mask = read_instance_mask(f"{stem}_mask.png")
    meta = read_meta(f"{stem}_meta.txt")
    ids = [inst["instance_id"] for inst in label["instances"]]
    if instance_ids(mask) != sorted(ids) or sorted(e.instance_id for e in meta) != sorted(ids):
        raise AssertionError(f"{stem}: mask, meta and label list different instances")
    by_meta = {e.instance_id: e for e in meta}
    out = []
    for inst in label["instances"]:
        iid = inst["instance_id"]
        entry = by_meta[iid]
        if entry.class_id != inst["class_id"] or entry.model_id != inst["model_id"]:
            raise AssertionError(f"{stem}: meta and label disagree on instance {iid}")
        pix = mask == iid
        if int(pix.sum()) != inst["visible_pixels"]:
            raise AssertionError(f"{stem}: instance {iid} visible_pixels differs from the mask")
        rows, cols = np.nonzero(pix & (depth > 0))
        src = nocs[rows, cols]
        tgt = backproject(depth, intr, rows, cols)
        fit = ransac_umeyama(src, tgt, rng).transform
        r_label = np.asarray(inst["rotation"], np.float64)
        full, y_only = rotation_errors(fit.rotation, r_label)
        symmetric = inst["category"] in SYMMETRIC or (
            inst["category"] == "mug" and inst["handle_visibility"] == 0)
        out.append(InstanceCheck(
            index, iid, inst["category"], symmetric, int(rows.size),
            y_only if symmetric else full, full,
            float(np.linalg.norm(fit.translation - np.asarray(inst["translation"]))),
            float(abs(fit.scale / inst["scale"] - 1.0)),
        ))
    return out
