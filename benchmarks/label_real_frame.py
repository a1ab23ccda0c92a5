"""How the hand masks of the REAL275 frame ``real275-cppf-demo/0000`` were made.

    python benchmarks/label_real_frame.py ../shared/data/real/real275-cppf-demo \
        tests/data/real275-cppf-demo [--preview preview.png]

The frame has no annotation. Each object got a box drawn by eye on the colour image (below) and
a category; inside its box, an object is the depth points more than 8 mm above the table plane,
off the wall planes, and in the largest Euclidean cluster (Open3D DBSCAN; 7 mm for the bowls,
whose rims touch the table's black back edge, else 12 mm). Objects are labelled front to back,
so the mug in front of the laptop keeps its pixels. The result was checked by eye on the
preview and is committed as ``0000_mask.png`` (instance id in the red channel, NOCS
convention) and ``0000_labels.json``. Depth holes (the laptop's black keys, the table) stay out of
the masks: they have no points.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from spdpose.geometry.camera import backproject, preset
from spdpose.io.images import read_depth

#: id, category, box (x1, y1, x2, y2) px drawn by eye; labelled in this order.
OBJECTS = [
    (2, "mug", (124, 265, 204, 354)),
    (3, "bowl", (288, 192, 367, 245)),
    (4, "bowl", (369, 201, 442, 249)),
    (5, "mug", (435, 190, 505, 248)),
    (6, "can", (376, 113, 409, 184)),
    (1, "laptop", (90, 118, 312, 335)),
]


def _planes(points: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """The table (the largest plane with a near-vertical normal) and the walls (large planes
    facing the camera), each as (a, b, c, d)."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    table, walls = None, []
    for _ in range(4):
        plane, inliers = cloud.segment_plane(0.01, 3, 500)
        plane = np.asarray(plane)
        if abs(plane[1]) > 0.7 and table is None:
            table = plane if plane[1] < 0 else -plane  # up = camera -y
        elif abs(plane[1]) < 0.5 and len(inliers) > 20000:
            walls.append(plane)
        cloud = cloud.select_by_index(inliers, invert=True)
    return table, walls


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("frame_dir", type=Path)
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--preview", type=Path)
    args = ap.parse_args()
    o3d.utility.random.seed(0)
    depth = read_depth(args.frame_dir / "0000_depth.png", 1000.0).metres
    intr = preset("real275")
    rows, cols = np.nonzero(depth > 0)
    points = backproject(depth, intr, rows, cols).astype(np.float64)
    table, walls = _planes(points)
    height = np.full(depth.shape, -1.0)
    h = points @ table[:3] + table[3]
    for wall in walls:
        h[np.abs(points @ wall[:3] + wall[3]) < 0.02] = -1.0
    height[rows, cols] = h
    label = np.zeros(depth.shape, np.uint8)
    for iid, category, (x1, y1, x2, y2) in OBJECTS:
        box = np.zeros(depth.shape, bool)
        box[y1:y2, x1:x2] = True
        r, c = np.nonzero(box & (height > 0.008) & (label == 0))
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
            backproject(depth, intr, r, c).astype(np.float64)))
        clusters = np.asarray(cloud.cluster_dbscan(0.007 if category == "bowl" else 0.012, 8))
        keep = clusters == np.bincount(clusters[clusters >= 0]).argmax()
        label[r[keep], c[keep]] = iid
        print(iid, category, int(keep.sum()), "px")
    args.out_dir.mkdir(parents=True, exist_ok=True)
    red = np.zeros((*depth.shape, 3), np.uint8)
    red[..., 2] = label  # OpenCV writes BGR: the id lands in the red channel
    cv2.imwrite(str(args.out_dir / "0000_mask.png"), red)
    labels = {str(i): c for i, c, _ in sorted(OBJECTS)}
    (args.out_dir / "0000_labels.json").write_text(json.dumps(labels) + "\n")
    if args.preview:
        colours = np.array([[0, 0, 0], [255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0],
                            [255, 0, 255], [0, 255, 255]], np.uint8)
        bgr = cv2.imread(str(args.frame_dir / "0000_color.png"))
        mix = np.where(label[..., None] > 0, 0.4 * bgr + 0.6 * colours[label], bgr)
        cv2.imwrite(str(args.preview), mix.astype(np.uint8))


if __name__ == "__main__":
    main()
