"""Tables of evaluation folders (``benchmarks/eval_default_models.sh`` writes them): mAP per run
with the mean of the six columns, and the median errors per category. Given several folders
(one per DeformNet, say), the mAP rows of each run come side by side, with the change of the
mean from the first folder.

A folder holds ``<run>_{fixed,legacy}.json`` written by ``spdpose evaluate --json``. The mean is
the plain average of 3D50, 3D75, 5deg2cm, 5deg5cm, 10deg2cm and 10deg5cm, the one figure the
model card uses to compare DeformNets.
"""

from __future__ import annotations

import json
from pathlib import Path

from spdpose.errors import InputError
from spdpose.evaluation.report import ERROR_COLUMNS

KEYS = ("3D50", "3D75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm")
#: The keys of ``spdpose evaluate --errors``' rows, in its table's order.
ERROR_KEYS = tuple(key for key, _, _ in ERROR_COLUMNS)


def mean_map(m_ap: dict) -> float | None:
    """The mean of the six mAP columns (percent), or None when one of them is missing."""
    values = [m_ap.get(k) for k in KEYS]
    if any(v is None for v in values):
        return None
    return sum(values) / len(values)


def runs(folder: Path) -> dict[tuple[str, str], dict]:
    """``(run, iou) -> evaluate document`` of one folder, fixed IoU first."""
    found: dict[tuple[str, str], dict] = {}
    for iou in ("fixed", "legacy"):
        for path in sorted(folder.glob(f"*_{iou}.json")):
            found[(path.stem[: -len(iou) - 1], iou)] = json.loads(path.read_text())
    return found


def _cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def map_table(folders: list[Path], docs: list[dict[tuple[str, str], dict]]) -> list[str]:
    """Markdown rows: each (run, IoU) of the first folder, once per folder (``docs``: their
    :func:`runs`).
    """
    lines = ["| folder | run | IoU | " + " | ".join(KEYS) + " | mean | change of the mean |",
             "|---|---|---|" + "---|" * (len(KEYS) + 2)]
    for key in docs[0]:
        base = mean_map(docs[0][key]["mAP"])
        for folder, doc in zip(folders, docs, strict=True):
            if key not in doc:
                continue
            m_ap = doc[key]["mAP"]
            mean = mean_map(m_ap)
            change = ("" if folder == folders[0] or mean is None or base is None
                      else f"{mean - base:+.1f}")
            lines.append(f"| {folder.name} | {key[0]} | {key[1]} | "
                         + " | ".join(_cell(m_ap.get(k)) for k in KEYS)
                         + f" | {_cell(mean)} | {change} |")
    return lines


def error_table(folder: Path, docs: dict[tuple[str, str], dict]) -> list[str]:
    """Markdown rows of the median errors (``spdpose evaluate --errors``) of one folder
    (``docs``: its :func:`runs`).
    """
    lines = [f"median errors of the pairs matched at IoU > 0.1 (fixed IoU), {folder.name}",
             "| run | category | GT | " + " | ".join(ERROR_KEYS) + " |",
             "|---|---|---|" + "---|" * len(ERROR_KEYS)]
    for (run, iou), doc in docs.items():
        if iou != "fixed":
            continue
        for cat, row in doc.get("errors", {}).items():
            cells = ["-" if row[c] is None else (str(row[c]) if c == "matched"
                                                 else f"{row[c]:.2f}") for c in ERROR_KEYS]
            lines.append(f"| {run} | {cat} | {row['n_gt']} | " + " | ".join(cells) + " |")
    return lines


def summary_tables(folders: list[Path], *, errors: bool = True) -> str:
    """The Markdown mAP table of ``folders`` and, with ``errors``, each folder's error table.

    Raises:
        InputError: a folder holds no evaluation documents.
    """
    docs = [runs(folder) for folder in folders]
    for folder, found in zip(folders, docs, strict=True):
        if not found:
            raise InputError(folder, "no <run>_fixed.json or <run>_legacy.json here")
    parts = ["\n".join(map_table(folders, docs))]
    if errors:
        parts += ["\n".join(error_table(folder, found))
                  for folder, found in zip(folders, docs, strict=True)]
    return "\n\n".join(parts)
