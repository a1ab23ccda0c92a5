"""Per-pair criteria (3D IoU, rotation error, translation error), computed once for all thresholds.

The reference scores each category separately, so the pairs are those of a prediction and a
ground-truth object of the same category in the same frame. A *group* is one (frame, category);
its predictions are kept in the reference's order (by score, highest first) and its ground truth
in file order. All pairs of all groups are evaluated in a few vectorised calls.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spdpose.categories import CATEGORIES, SYMMETRIC
from spdpose.evaluation.boxes import iou_3d
from spdpose.evaluation.readers import Frame

#: Class ids symmetric about y whatever the handle (bottle, bowl, can).
SYMMETRIC_IDS = np.array(sorted(CATEGORIES.index(c) + 1 for c in SYMMETRIC))
#: Class id of the mug, symmetric when its handle is hidden.
MUG_ID = CATEGORIES.index("mug") + 1


@dataclass(frozen=True)
class Groups:
    """The (frame, category) groups and the instances in each.

    Attributes:
        frame: (B,) index of the group's frame in the frame list.
        class_id: (B,) NOCS class id.
        n_pred: (B,) predictions in the group.
        n_gt: (B,) ground-truth objects in the group.
        pred_offset: (B,) start of the group's predictions in ``pred_scores``.
        gt_offset: (B,) start of the group's ground truth in the ground-truth arrays.
        pair_offset: (B,) start of the group's n_pred x n_gt pairs (row-major) in the pair arrays.
        pred_scores: (Np,) scores of all predictions, group by group, highest first in a group.
        pred_index: (Np,) for each group-ordered prediction slot, its index in the
            frame-concatenated prediction arrays (see :func:`concatenate`).
        gt_index: (Ng,) the same for the ground-truth slots.
    """

    frame: np.ndarray
    class_id: np.ndarray
    n_pred: np.ndarray
    n_gt: np.ndarray
    pred_offset: np.ndarray
    gt_offset: np.ndarray
    pair_offset: np.ndarray
    pred_scores: np.ndarray
    pred_index: np.ndarray
    gt_index: np.ndarray

    def __len__(self) -> int:
        return int(self.frame.shape[0])


@dataclass(frozen=True)
class PairCriteria:
    """The criteria of every (prediction, ground truth) pair of every group.

    Attributes:
        groups: the groups the pairs belong to.
        iou_mode: the 3D IoU mode used.
        iou: (M,) float32 3D IoU (the reference stores its overlaps as float32).
        degrees: (M,) rotation error, degrees (angle between the y axes for symmetric pairs).
        shift_cm: (M,) distance between the translations, cm.
    """

    groups: Groups
    iou_mode: str
    iou: np.ndarray
    degrees: np.ndarray
    shift_cm: np.ndarray

    def matrix(self, name: str, g: int) -> np.ndarray:
        """The (n_pred, n_gt) matrix of criterion ``name`` for group ``g``."""
        gr = self.groups
        start, p, n = int(gr.pair_offset[g]), int(gr.n_pred[g]), int(gr.n_gt[g])
        return getattr(self, name)[start:start + p * n].reshape(p, n)


def build_groups(frames: list[Frame]) -> Groups:
    """Split the frames into (frame, category) groups in the reference's order."""
    frame_l, cls_l, np_l, ng_l = [], [], [], []
    pred_idx, gt_idx, scores = [], [], []
    p_base = g_base = 0
    for f, frame in enumerate(frames):
        pc, gc = frame.pred.class_ids, frame.gt.class_ids
        for cid in range(1, len(CATEGORIES) + 1):
            p_sel = np.flatnonzero(pc == cid)
            g_sel = np.flatnonzero(gc == cid)
            if p_sel.size == 0 and g_sel.size == 0:
                continue
            # Highest score first; ties: the later prediction first.
            order = np.argsort(frame.pred.scores[p_sel], kind="stable")[::-1]
            p_sel = p_sel[order]
            frame_l.append(f)
            cls_l.append(cid)
            np_l.append(p_sel.size)
            ng_l.append(g_sel.size)
            pred_idx.append(p_base + p_sel)
            gt_idx.append(g_base + g_sel)
            scores.append(frame.pred.scores[p_sel])
        p_base += len(frame.pred)
        g_base += len(frame.gt)
    n_pred = np.asarray(np_l, np.int64)
    n_gt = np.asarray(ng_l, np.int64)
    offsets = [np.concatenate([[0], np.cumsum(a)[:-1]]).astype(np.int64) if a.size
               else np.zeros(0, np.int64) for a in (n_pred, n_gt, n_pred * n_gt)]
    def cat(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts) if parts else np.zeros(0, np.int64)

    return Groups(np.asarray(frame_l, np.int64), np.asarray(cls_l, np.int64), n_pred, n_gt,
                  offsets[0], offsets[1], offsets[2],
                  np.concatenate(scores) if scores else np.zeros(0), cat(pred_idx), cat(gt_idx))


def concatenate(frames: list[Frame], side: str) -> dict[str, np.ndarray]:
    """The instance arrays of one side (``pred`` or ``gt``) of all frames, frame after frame."""
    parts = [getattr(f, side) for f in frames]
    names = ("class_ids", "srt", "sizes", "scores", "handle_visibility")
    empty = {"class_ids": (0,), "srt": (0, 4, 4), "sizes": (0, 3), "scores": (0,),
             "handle_visibility": (0,)}
    return {n: (np.concatenate([getattr(p, n) for p in parts]) if parts else np.zeros(empty[n]))
            for n in names}


def similarity_scale(srt: np.ndarray) -> np.ndarray:
    """(M,) scale of (M, 4, 4) similarity transforms: the cube root of the 3x3 determinant."""
    return np.cbrt(np.linalg.det(srt[:, :3, :3]))


def rotation_translation_errors(pred_srt: np.ndarray, gt_srt: np.ndarray, symmetric: np.ndarray
                                ) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (degrees) and translation (cm) errors of pairs of similarity transforms.

    The scale is removed as the cube root of the determinant. For a symmetric pair the error is
    the angle between the two y axes; otherwise the angle of R_pred R_gt^T.

    Args:
        pred_srt, gt_srt: (M, 4, 4).
        symmetric: (M,) bool.

    Returns:
        degrees (M,), shift_cm (M,).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = pred_srt[:, :3, :3] / similarity_scale(pred_srt)[:, None, None]
        r2 = gt_srt[:, :3, :3] / similarity_scale(gt_srt)[:, None, None]
        cos_full = (np.einsum("mij,mij->m", r1, r2) - 1.0) / 2.0
        y1, y2 = r1[:, :, 1], r2[:, :, 1]
        cos_y = np.einsum("mi,mi->m", y1, y2) / (np.linalg.norm(y1, axis=1)
                                                 * np.linalg.norm(y2, axis=1))
        cos = np.where(symmetric, cos_y, cos_full)
        degrees = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    shift = 100.0 * np.linalg.norm(pred_srt[:, :3, 3] - gt_srt[:, :3, 3], axis=1)
    return degrees, shift


def compute_criteria(frames: list[Frame], iou_mode: str) -> PairCriteria:
    """IoU, rotation and translation errors of all same-category pairs, in group order.

    Args:
        frames: the frames to score.
        iou_mode: ``legacy``, ``fixed`` or ``exact`` (see :mod:`spdpose.evaluation.boxes`).
    """
    groups = build_groups(frames)
    pred = concatenate(frames, "pred")
    gt = concatenate(frames, "gt")
    # Pair k of group g is (pred slot pred_offset + k // n_gt, gt slot gt_offset + k % n_gt).
    counts = groups.n_pred * groups.n_gt
    total = int(counts.sum())
    owner = np.repeat(np.arange(len(groups)), counts)
    local = np.arange(total) - np.repeat(groups.pair_offset, counts)
    n_gt = np.repeat(groups.n_gt, counts)
    p_slot = np.repeat(groups.pred_offset, counts) + local // np.maximum(n_gt, 1)
    g_slot = np.repeat(groups.gt_offset, counts) + local % np.maximum(n_gt, 1)
    pi = groups.pred_index[p_slot]
    gi = groups.gt_index[g_slot]
    cls = groups.class_id[owner]
    symmetric = np.isin(cls, SYMMETRIC_IDS) | ((cls == MUG_ID) & (gt["handle_visibility"][gi] == 0))
    iou = iou_3d(iou_mode, pred["srt"][pi], pred["sizes"][pi], gt["srt"][gi], gt["sizes"][gi],
                 symmetric).astype(np.float32)
    degrees, shift = rotation_translation_errors(pred["srt"][pi], gt["srt"][gi], symmetric)
    return PairCriteria(groups, iou_mode, iou, degrees, shift)


def subset(crit: PairCriteria, pred_in: np.ndarray, gt_in: np.ndarray
           ) -> tuple[PairCriteria, np.ndarray]:
    """The criteria restricted to some predictions and ground truth (orders kept).

    Args:
        crit: the criteria.
        pred_in: (Np,) bool over the group-ordered prediction slots.
        gt_in: (Ng,) bool over the group-ordered ground-truth slots.

    Returns:
        the restricted criteria (same groups, fewer members) and (Np',) the old slot of each
        remaining prediction.
    """
    gr = crit.groups
    counts = gr.n_pred * gr.n_gt
    owner = np.repeat(np.arange(len(gr)), counts)
    local = np.arange(int(counts.sum())) - np.repeat(gr.pair_offset, counts)
    n_gt = np.maximum(np.repeat(gr.n_gt, counts), 1)
    p_slot = gr.pred_offset[owner] + local // n_gt
    g_slot = gr.gt_offset[owner] + local % n_gt
    keep = pred_in[p_slot] & gt_in[g_slot]
    pred_group = np.repeat(np.arange(len(gr)), gr.n_pred)
    gt_group = np.repeat(np.arange(len(gr)), gr.n_gt)
    n_pred_new = np.bincount(pred_group[pred_in], minlength=len(gr)).astype(np.int64)
    n_gt_new = np.bincount(gt_group[gt_in], minlength=len(gr)).astype(np.int64)

    def starts(a: np.ndarray) -> np.ndarray:
        return (np.cumsum(a) - a).astype(np.int64)

    groups = Groups(gr.frame, gr.class_id, n_pred_new, n_gt_new, starts(n_pred_new),
                    starts(n_gt_new), starts(n_pred_new * n_gt_new), gr.pred_scores[pred_in],
                    gr.pred_index[pred_in], gr.gt_index[gt_in])
    sub = PairCriteria(groups, crit.iou_mode, crit.iou[keep], crit.degrees[keep],
                       crit.shift_cm[keep])
    return sub, np.flatnonzero(pred_in)
