"""Training losses of DeformNet runs side by side, by windows of steps.

    .venv/bin/python benchmarks/compare_train_logs.py LOG [LOG ...] [--window 2000]

Reads the progress lines that ``spdpose train deformnet --log`` appends (``step S/T samples N
lr L total X chamfer C corr R entropy E deform D``, each the mean of the steps since the line
before) and prints, per log and window of ``--window`` steps, the mean of each loss and the
learning rate. A run resumed from another's checkpoint (a continuation, a grown network) can
then be read against the run it continues, window by window. The losses of one window are means
over different batches for different runs, so differences of about 0.001 in ``total`` are
within the window-to-window noise; look at several windows.
"""

from __future__ import annotations

import argparse
import re
import statistics
from pathlib import Path

LINE = re.compile(r"step (\d+)/\d+ samples \d+ lr ([\d.e+-]+) total ([\d.]+) chamfer ([\d.]+) "
                  r"corr ([\d.]+) entropy ([\d.]+) deform ([\d.]+)")
KEYS = ("lr", "total", "chamfer", "corr", "entropy", "deform")


def read_log(path: Path) -> list[tuple[int, dict[str, float]]]:
    """(step, {lr, total, chamfer, corr, entropy, deform}) of each progress line."""
    rows = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        m = LINE.search(line)
        if m:
            rows.append((int(m[1]), dict(zip(KEYS, map(float, m.groups()[1:]), strict=True))))
    return rows


def windows(rows: list[tuple[int, dict[str, float]]], width: int) -> list[tuple[int, int, dict]]:
    """(first step of the window, lines in it, mean of each key) for every non-empty window."""
    groups: dict[int, list[dict[str, float]]] = {}
    for step, values in rows:
        groups.setdefault((step - 1) // width * width, []).append(values)
    return [(start, len(g), {k: statistics.fmean(v[k] for v in g) for k in KEYS})
            for start, g in sorted(groups.items())]


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", type=Path, nargs="+")
    ap.add_argument("--window", type=int, default=2000, help="steps per window")
    args = ap.parse_args()
    if args.window < 1:
        ap.error("--window must be positive")
    print("| log | steps | lines | lr | total | chamfer | corr | entropy | deform |")
    print("|---|---|---|---|---|---|---|---|---|")
    for path in args.logs:
        rows = read_log(path)
        if not rows:
            raise SystemExit(f"{path}: no progress lines of `spdpose train deformnet --log`")
        for start, n, mean in windows(rows, args.window):
            print(f"| {path.parent.name}/{path.name} | {start + 1}-{start + args.window} | {n} | "
                  f"{mean['lr']:.2e} | {mean['total']:.4f} | {mean['chamfer']:.5f} | "
                  f"{mean['corr']:.4f} | {mean['entropy']:.3f} | {mean['deform']:.4f} |")


if __name__ == "__main__":
    main()
