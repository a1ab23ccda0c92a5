"""What a ``spdpose predict`` document holds, object by object, and the angles between the
y (up) axes of every pair of posed objects: for judging boxes on a frame without ground truth
(upright objects on one table should agree).

    python benchmarks/real_frame_report.py OUT/0000.json
"""

from __future__ import annotations

import json
import sys
from itertools import combinations

import numpy as np


def main() -> None:  # noqa: D103
    doc = json.loads(open(sys.argv[1]).read())
    up = {}
    for o in doc["objects"]:
        t = np.round(o["translation"], 3) if o.get("translation") else None
        size = np.round(o["size"], 3) if o.get("size") else None
        print(o["instance_id"], o["category"], f"score {o['score']:.2f}", o["status"],
              "bbox", o["bbox"], "t", t, "size", size)
        if o.get("rotation") is not None:
            up[(o["instance_id"], o["category"])] = np.asarray(o["rotation"])[:, 1]
    for a, b in combinations(up, 2):
        cos = float(np.clip(abs(up[a] @ up[b]), 0.0, 1.0))
        print(a, b, f"y-axis angle {np.degrees(np.arccos(cos)):.1f} deg")


if __name__ == "__main__":
    main()
