"""Tables of an ``ab_rounds.sh`` folder: each round's old and new figures, then the medians.

    .venv/bin/python benchmarks/summarize_ab.py OUT_DIR

Reads ``OUT_DIR/{old,new}_<round>.json`` written by ``spdpose bench --json`` or by
``benchmarks/bench_deformnet.py`` (its stdout, saved as the round's .txt when no {json} was
given). Prints Markdown.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from pathlib import Path

BENCH_KEYS = ("frames_per_second", "frame_ms", "network_ms_per_instance", "network_over_bound",
              "ransac_ms_per_instance")
DEFORMNET_KEYS = ("network_ms_per_instance_batch1", "ratio_to_bound_batch1",
                  "network_ms_per_instance_batch4", "ratio_to_bound_batch4")


def _load(path_json: Path, path_txt: Path) -> dict | None:
    for path in (path_json, path_txt):
        if path.is_file():
            text = path.read_text()
            start = text.find("{")
            if start >= 0:
                try:
                    return json.loads(text[start:])
                except json.JSONDecodeError:
                    continue
    return None


def rows_of(doc: dict) -> dict[str, dict[str, float]]:
    """{model name: {figure: value}} of one run, with the run's matrix-product rate."""
    out = {}
    if "schema" in doc:  # spdpose bench
        rate = doc["matmul"]["gflops"]
        for m in doc["models"]:
            out[m["model"]] = {k: m[k] for k in BENCH_KEYS} | {"matmul_gflops": rate}
    else:  # bench_deformnet.py
        for m in doc["models"]:
            out[m["model"]] = {k: m[k] for k in DEFORMNET_KEYS} | {
                "matmul_gflops": doc["matmul_gflops"]}
    return out


def main() -> int:  # noqa: D103
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    args = parser.parse_args()
    runs: dict[str, dict[int, dict]] = {"old": {}, "new": {}}
    for path in sorted(args.folder.glob("*_*.txt")):
        match = re.fullmatch(r"(old|new)_(\d+)", path.stem)
        if not match:
            continue
        doc = _load(path.with_suffix(".json"), path)
        if doc is None:
            print(f"summarize_ab: {path}: no JSON figures", file=sys.stderr)
            return 2
        runs[match[1]][int(match[2])] = rows_of(doc)
    if not runs["old"] or not runs["new"]:
        print(f"summarize_ab: {args.folder}: no old_N/new_N runs", file=sys.stderr)
        return 2
    models = sorted({m for side in runs.values() for r in side.values() for m in r})
    for model in models:
        keys = next(iter(r[model] for r in runs["old"].values() if model in r)).keys()
        print(f"\n{model}\n")
        print("| run | round | " + " | ".join(keys) + " |")
        print("|---|---|" + "---|" * len(keys))
        for side in ("old", "new"):
            for rnd in sorted(runs[side]):
                row = runs[side][rnd].get(model)
                if row:
                    print(f"| {side} | {rnd} | " + " | ".join(f"{row[k]:g}" for k in keys) + " |")
        for side in ("old", "new"):
            vals = [r[model] for r in runs[side].values() if model in r]
            print(f"| {side} | median | "
                  + " | ".join(f"{statistics.median(v[k] for v in vals):.3g}" for k in keys)
                  + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
