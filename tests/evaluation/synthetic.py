"""Random scenes of NOCS boxes for the evaluation tests (ground truth and noisy predictions)."""

from __future__ import annotations

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.evaluation.readers import Frame, make_instances


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def srt(scale: float, rotation: np.ndarray, translation) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = scale * np.asarray(rotation, np.float64)
    m[:3, 3] = translation
    return m


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def random_gt(rng: np.random.Generator, n: int) -> dict:
    ids = rng.integers(1, len(CATEGORIES) + 1, n)
    mats, sizes = [], []
    for _ in range(n):
        size = rng.uniform(0.4, 1.0, 3)
        size /= np.linalg.norm(size)
        t = [rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(0.6, 1.4)]
        mats.append(srt(rng.uniform(0.1, 0.35), random_rotation(rng), t))
        sizes.append(size)
    hv = rng.integers(0, 2, n)
    return {"class_ids": ids, "srt": np.array(mats).reshape(n, 4, 4),
            "sizes": np.array(sizes).reshape(n, 3), "handle_visibility": hv}


def noisy_predictions(rng: np.random.Generator, gt: dict, n_false: int, keep: float = 0.9,
                      deg: float = 8.0, cm: float = 2.0) -> dict:
    ids, mats, sizes = [], [], []
    for cid, m, s in zip(gt["class_ids"], gt["srt"], gt["sizes"], strict=True):
        if rng.random() > keep:
            continue
        rot = axis_rotation(rng.normal(size=3), np.radians(rng.normal(0, deg)))
        out = m.copy()
        out[:3, :3] = rot @ m[:3, :3] * rng.uniform(0.9, 1.1)
        out[:3, 3] += rng.normal(0, cm / 100 / np.sqrt(3), 3)
        ids.append(cid)
        mats.append(out)
        sizes.append(s * rng.uniform(0.85, 1.15, 3))
    extra = random_gt(rng, n_false)
    ids += list(extra["class_ids"])
    mats += list(extra["srt"])
    sizes += list(extra["sizes"])
    n = len(ids)
    return {"class_ids": np.array(ids, np.int64), "srt": np.array(mats).reshape(n, 4, 4),
            "sizes": np.array(sizes).reshape(n, 3), "scores": rng.random(n)}


def random_frames(seed: int, n_frames: int, n_gt: int = 15, n_false: int = 2) -> list[Frame]:
    rng = np.random.default_rng(seed)
    frames = []
    for f in range(n_frames):
        gt = random_gt(rng, n_gt)
        pred = noisy_predictions(rng, gt, n_false)
        frames.append(Frame(
            f"{f:04d}",
            make_instances("gt", gt["class_ids"], gt["srt"], gt["sizes"], None,
                           gt["handle_visibility"]),
            make_instances("pred", pred["class_ids"], pred["srt"], pred["sizes"], pred["scores"])))
    return frames
