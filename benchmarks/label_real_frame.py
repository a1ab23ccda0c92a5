"""How the hand masks of the REAL275 frame ``real275-cppf-demo/0000`` were made.

    python benchmarks/label_real_frame.py ../shared/data/real/real275-cppf-demo \
        tests/data/real275-cppf-demo [--preview preview.png]

The frame has no annotation. The masks are drawn on the colour image only, so that they owe
nothing to the depth or to the detector they judge:

- the laptop and the can, whose outlines fade into the dark table or the white wall, are
  polygons whose corners were read by eye off enlarged crops of the frame;
- the bowls and the mugs, bright against the black table, are OpenCV GrabCut's foreground in a
  box drawn by eye (the front mug's white handle, which GrabCut loses against its own dark
  hole, is a polygon marked as certain foreground, the hole as certain background).

Objects are labelled front to back, so the mug in front of the laptop keeps its pixels. The
masks hold every pixel of the object, with or without depth; scoring a detector counts only
pixels with depth on both sides (``benchmarks/detect_real.py``). The result was checked by eye
on the preview and is committed as ``0000_mask.png`` (instance id in the red channel, NOCS
convention) and ``0000_labels.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

#: id, category, how: ("poly", corners (x, y)) or ("grabcut", box (x1, y1, x2, y2)); in
#: labelling order (front to back).
OBJECTS = [
    (2, "mug", ("grabcut", (122, 262, 206, 356))),
    (3, "bowl", ("grabcut", (287, 185, 368, 245))),
    (4, "bowl", ("grabcut", (368, 195, 442, 249))),
    (5, "mug", ("grabcut", (436, 187, 506, 248))),
    (6, "can", ("poly", [(381, 116), (405, 115), (406, 122), (406, 178), (401, 182),
                         (383, 182), (378, 178), (378, 125)])),
    (1, "laptop", ("poly", [(93, 133), (253, 120), (274, 222), (307, 283), (307, 292),
                            (118, 318), (108, 300), (107, 245)])),
]

#: Certain foreground / background hints per GrabCut object: polygons (x, y).
HINTS = {
    2: {"fg": [[(185, 275), (195, 277), (199, 283), (201, 300), (200, 311), (195, 317),
                (187, 319), (185, 313)]],
        "bg": [[(186, 282), (192, 283), (194, 290), (194, 308), (190, 311), (186, 311)]]},
}


def polygon_mask(shape: tuple[int, int], corners: list[tuple[int, int]]) -> np.ndarray:
    """(H, W) bool: the filled polygon."""
    out = np.zeros(shape, np.uint8)
    cv2.fillPoly(out, [np.array(corners, np.int32)], 1)
    return out > 0


def grabcut_mask(bgr: np.ndarray, box: tuple[int, int, int, int], hints: dict) -> np.ndarray:
    """(H, W) bool: the largest connected piece of GrabCut's foreground in ``box``."""
    x1, y1, x2, y2 = box
    state = np.full(bgr.shape[:2], cv2.GC_BGD, np.uint8)
    state[y1:y2, x1:x2] = cv2.GC_PR_FGD
    for key, value in (("fg", cv2.GC_FGD), ("bg", cv2.GC_BGD)):
        for poly in hints.get(key, []):
            state[polygon_mask(state.shape, poly)] = value
    bg, fg = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.grabCut(bgr, state, None, bg, fg, 8, cv2.GC_INIT_WITH_MASK)
    sel = ((state == cv2.GC_FGD) | (state == cv2.GC_PR_FGD)).astype(np.uint8)
    _, pieces = cv2.connectedComponents(sel)
    return pieces == np.bincount(pieces[sel > 0]).argmax()


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("frame_dir", type=Path)
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--preview", type=Path)
    args = ap.parse_args()
    bgr = cv2.imread(str(args.frame_dir / "0000_color.png"))
    cv2.setRNGSeed(0)
    label = np.zeros(bgr.shape[:2], np.uint8)
    for iid, category, (how, where) in OBJECTS:
        if how == "poly":
            mask = polygon_mask(label.shape, where)
        else:
            mask = grabcut_mask(bgr, where, HINTS.get(iid, {}))
        mask &= label == 0
        label[mask] = iid
        print(iid, category, int(mask.sum()), "px")
    args.out_dir.mkdir(parents=True, exist_ok=True)
    red = np.zeros((*label.shape, 3), np.uint8)
    red[..., 2] = label  # OpenCV writes BGR: the id lands in the red channel
    cv2.imwrite(str(args.out_dir / "0000_mask.png"), red)
    labels = {str(i): c for i, c, _ in sorted(OBJECTS)}
    (args.out_dir / "0000_labels.json").write_text(json.dumps(labels) + "\n")
    if args.preview:
        colours = np.array([[0, 0, 0], [255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0],
                            [255, 0, 255], [0, 255, 255]], np.uint8)
        mix = np.where(label[..., None] > 0, 0.5 * bgr + 0.5 * colours[label], bgr)
        mix = mix.astype(np.uint8)
        for iid in range(1, 7):
            outline, _ = cv2.findContours((label == iid).astype(np.uint8), cv2.RETR_EXTERNAL,
                                          cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(mix, outline, -1, (0, 0, 255), 1)
        cv2.imwrite(str(args.preview), mix)


if __name__ == "__main__":
    main()
