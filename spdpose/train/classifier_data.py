"""Training instances of the instance classifier cut from the geometric detector's own proposals.

The classifier first learnt from labelled instances only, cut with their true masks. The
geometric detector hands it something else: its own masks, and pieces of scenery that stand on
the table but are none of the six categories (the synthetic scenes' cones, boxes and tubes, a
wall's foot). A classifier that never saw such a piece gives it one category with confidence
(a cone is a bottle at 0.95), so the detector keeps it. Cutting the detector's proposals of
labelled scenes gives both: each proposal that is a labelled object (mask IoU >= 0.5) is a
positive of that object's category, cut with the detector's mask; each that lies off every
labelled object is a negative, trained towards equal probabilities of all categories (outlier
exposure), so that its score stays below the detection threshold; so is a spare piece of an
object that another proposal matches. Proposals of an object found only in pieces, or spanning
several objects, are left out: they are neither.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.detect.geometric import GeometricSettings, propose
from spdpose.errors import InputError
from spdpose.train.deformnet_data import (
    InstanceSet,
    cached_cut,
    cut_instance,
    read_labelled_frame,
)

#: ``cat_ids`` of a proposal that is no labelled object.
NO_CATEGORY = -1
#: Version of the proposals cache layout; a cache of another version is cut again.
CACHE_VERSION = 2
#: Fields of the cache, each saved as ``<name>.npy``.
FIELDS = ("crops", "points", "choose", "counts", "cat_ids")


@dataclass
class ClassifierSet:
    """Training instances of the classifier (N of them); the fields of
    :class:`spdpose.train.deformnet_data.InstanceSet` that it reads.

    Attributes:
        crops: (N, S, S, 3) uint8; points: (N, K, 3) float32 m; choose: (N, K) int32;
        counts: (N,) int32.
        cat_ids: (N,) int64 category index, :data:`NO_CATEGORY` for a negative.
    """

    crops: np.ndarray
    points: np.ndarray
    choose: np.ndarray
    counts: np.ndarray
    cat_ids: np.ndarray

    def __len__(self) -> int:
        return int(self.cat_ids.shape[0])

    @property
    def negatives(self) -> int:
        """How many instances are no labelled object."""
        return int((self.cat_ids == NO_CATEGORY).sum())


def joined(*sets: InstanceSet | ClassifierSet) -> ClassifierSet:
    """The instances of several sets in one (their point counts K must agree)."""
    return ClassifierSet(**{f: np.concatenate([getattr(s, f) for s in sets]) for f in FIELDS})


def label_proposals(proposals: list[np.ndarray], truth: list[np.ndarray], *,
                    match_iou: float = 0.5, apart: float = 0.2, piece: float = 0.8
                    ) -> list[int | None]:
    """What each proposal is: the index of the labelled object it matches (mask IoU at least
    ``match_iou``, the best one); :data:`NO_CATEGORY` when at most ``apart`` of its pixels lie
    on labelled objects (scenery), or when it is a spare piece of an object another proposal
    matches (at least ``piece`` of its pixels on that object: a mug's handle cut off, a
    camera's lens; the pose metrics would pair such a piece with the object before the whole
    object's detection when it scores higher); None otherwise (an object found only in pieces,
    a proposal spanning several).

    Args:
        proposals, truth: (H, W) bool masks.
    """
    if not proposals:
        return []
    on_any = np.zeros(proposals[0].shape, bool)
    for m in truth:
        on_any |= m
    ious = np.array([[int((p & m).sum()) / max(1, int((p | m).sum())) for m in truth]
                     for p in proposals]).reshape(len(proposals), len(truth))
    best = ious.argmax(axis=1) if len(truth) else np.full(len(proposals), -1)
    matched = {int(best[i]) for i in range(len(proposals))
               if len(truth) and ious[i, best[i]] >= match_iou}
    out: list[int | None] = []
    for i, p in enumerate(proposals):
        area = int(p.sum())
        if area == 0:
            out.append(None)
        elif len(truth) and ious[i, best[i]] >= match_iou:
            out.append(int(best[i]))
        elif int((p & on_any).sum()) <= apart * area:
            out.append(NO_CATEGORY)
        elif any(int((p & truth[g]).sum()) >= piece * area for g in matched):
            out.append(NO_CATEGORY)
        else:
            out.append(None)
    return out


def _frame_proposals(args) -> tuple[list[dict], str | None]:
    """Cut the detector's proposals of one labelled frame (runs in a worker process)."""
    folder, stem, crop_size, max_points, seed, settings = args
    folder = Path(folder)
    label = json.loads((folder / f"{stem}_label.json").read_text(encoding="utf-8"))
    try:
        rgb, depth, mask, intrinsics = read_labelled_frame(folder, stem, label)
    except InputError as err:
        return None, str(err)
    proposals, _ = propose(depth, intrinsics, settings)
    masks = [m for m, _ in proposals]
    objects = [(mask == int(i["instance_id"]), str(i["category"])) for i in label["instances"]]
    rng = np.random.default_rng([seed, int(label["frame"])])
    out = []
    for m, what in zip(masks, label_proposals(masks, [t for t, _ in objects]), strict=True):
        if what is None:
            continue
        cut = cut_instance(rgb, depth, intrinsics, m, crop_size=crop_size,
                           max_points=max_points, rng=rng)
        if cut is None:
            continue
        cat = NO_CATEGORY if what == NO_CATEGORY else CATEGORIES.index(objects[what][1])
        out.append({**{f: cut[f] for f in FIELDS if f in cut}, "cat_ids": np.int64(cat)})
    return out, None


def build_proposal_instances(folders: list[Path], cache: Path, *, crop_size: int,
                             max_points: int = 2048, seed: int = 0, workers: int = 1,
                             settings: GeometricSettings | None = None, log=None
                             ) -> ClassifierSet:
    """Cut the geometric detector's proposals of scene folders into ``cache`` (or load it when
    it matches): the positives and negatives of the module docstring.

    Args:
        folders: ``spdpose synth`` outputs.
        cache: folder for the ``.npy`` fields and ``cache.json``.
        crop_size, max_points: as :func:`spdpose.train.deformnet_data.build_instances`.
        settings: the detector's (default: the shipped ones).
    """
    settings = settings or GeometricSettings()
    key = {"version": CACHE_VERSION, "crop_size": crop_size, "max_points": max_points,
           "seed": seed, "detector": json.loads(json.dumps(asdict(settings)))}
    return ClassifierSet(**cached_cut(
        folders, cache, key, FIELDS, _frame_proposals, (crop_size, max_points, seed, settings),
        workers=workers, log=log, verb="proposals of",
        nothing="the geometric detector proposed nothing usable",
        index=lambda arrays: {"negatives": int((arrays["cat_ids"] == NO_CATEGORY).sum())}))
