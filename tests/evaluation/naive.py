"""A direct, loop-per-pair rendering of the NOCS matching and AP, to check the vectorised one."""

from __future__ import annotations

import numpy as np

from spdpose.evaluation.boxes import iou_3d
from spdpose.evaluation.criteria import rotation_translation_errors

SYM = {1, 2, 4}


def _ap(flags: list[bool], scores: list[float], n_gt: int) -> float:
    order = np.argsort(np.asarray(scores), kind="stable")[::-1]
    flags = [flags[i] for i in order]
    tp = 0
    prec, rec = [0.0], [0.0]
    for i, f in enumerate(flags):
        tp += f
        prec.append(tp / (i + 1))
        rec.append(float(np.float32(tp) / np.float32(n_gt)))
    prec.append(0.0)
    rec.append(1.0)
    for i in range(len(prec) - 2, -1, -1):
        prec[i] = max(prec[i], prec[i + 1])
    return sum((rec[i] - rec[i - 1]) * prec[i] for i in range(1, len(rec)) if rec[i] != rec[i - 1])


def naive_map(frames, mode, iou_t, deg_t, cm_t, pose_iou=0.1):
    """Returns iou_ap (6, T) and pose_ap (6, D, S), NaN where a class has no ground truth."""
    iou_ap = np.full((6, len(iou_t)), np.nan)
    pose_ap = np.full((6, len(deg_t), len(cm_t)), np.nan)
    t_pose = int(np.flatnonzero(np.isclose(iou_t, pose_iou))[0])
    for c in range(1, 7):
        iou_flags = [[] for _ in iou_t]
        scores, n_gt = [], 0
        pose_flags = [[[] for _ in cm_t] for _ in deg_t]
        pose_scores, pose_n_gt = [], 0
        for fr in frames:
            p_idx = np.flatnonzero(fr.pred.class_ids == c)
            g_idx = np.flatnonzero(fr.gt.class_ids == c)
            p_idx = p_idx[np.argsort(fr.pred.scores[p_idx], kind="stable")[::-1]]
            n_gt += g_idx.size
            ious = np.zeros((p_idx.size, g_idx.size), np.float32)
            degs = np.zeros((p_idx.size, g_idx.size))
            cms = np.zeros((p_idx.size, g_idx.size))
            for a, i in enumerate(p_idx):
                for b, j in enumerate(g_idx):
                    sym = c in SYM or (c == 6 and fr.gt.handle_visibility[j] == 0)
                    ious[a, b] = iou_3d(mode, fr.pred.srt[i][None], fr.pred.sizes[i][None],
                                        fr.gt.srt[j][None], fr.gt.sizes[j][None],
                                        np.array([sym]))[0]
                    d, s = rotation_translation_errors(fr.pred.srt[i][None], fr.gt.srt[j][None],
                                                       np.array([sym]))
                    degs[a, b], cms[a, b] = d[0], s[0]
            sel_p, sel_g = set(), set()
            for ti, t in enumerate(iou_t):
                used = set()
                for a in range(p_idx.size):
                    prefs = np.argsort(ious[a], kind="stable")[::-1]
                    hit = False
                    for b in prefs:
                        if b in used:
                            continue
                        if ious[a, b] > t:
                            used.add(b)
                            hit = True
                        break
                    iou_flags[ti].append(hit)
                    if hit and ti == t_pose:
                        sel_p.add(a)
                if ti == t_pose:
                    sel_g = set(used)
            scores += list(fr.pred.scores[p_idx])
            pp = sorted(sel_p)
            gg = sorted(sel_g)
            pose_n_gt += len(gg)
            pose_scores += [fr.pred.scores[p_idx[a]] for a in pp]
            for di, d in enumerate(deg_t):
                for si, s in enumerate(cm_t):
                    used = set()
                    for a in pp:
                        prefs = [gg[k] for k in np.argsort(degs[a, gg] + cms[a, gg], kind="stable")]
                        hit = False
                        for b in prefs:
                            if b in used or degs[a, b] > d or cms[a, b] > s:
                                continue
                            used.add(b)
                            hit = True
                            break
                        pose_flags[di][si].append(hit)
        if n_gt == 0:
            continue
        iou_ap[c - 1] = [_ap(f, scores, n_gt) for f in iou_flags]
        for di in range(len(deg_t)):
            for si in range(len(cm_t)):
                pose_ap[c - 1, di, si] = (_ap(pose_flags[di][si], pose_scores, pose_n_gt)
                                          if pose_n_gt else 0.0)
    return iou_ap, pose_ap
