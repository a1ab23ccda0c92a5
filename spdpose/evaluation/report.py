"""Presenting an :class:`~spdpose.evaluation.ap.EvaluationResult`: Rich table, JSON, plot."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table

from spdpose.categories import CATEGORIES
from spdpose.errors import InputError
from spdpose.evaluation.ap import EvaluationResult
from spdpose.evaluation.readers import EvaluationInput

#: The reported columns, in table order.
COLUMNS = ("3D25", "3D50", "3D75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm")

#: What each IoU mode means, for the report header.
MODE_NOTES = {
    "legacy": "published routine, axis bug included (comparable with published tables)",
    "fixed": "axis bug fixed: axis-aligned boxes around the rotated corners",
    "exact": "exact oriented-box intersection volume",
}


def _clean(values: np.ndarray) -> list[float | None]:
    return [None if math.isnan(float(v)) else round(100.0 * float(v), 6) for v in values]


def curves(result: EvaluationResult) -> dict:
    """AP curves in percent, per category and for the mean (``mAP``).

    Against IoU; against rotation with no translation limit; against translation with no
    rotation limit (the reference's figure).
    """
    th = result.thresholds
    last_d, last_s = th.degrees.size - 1, th.shift_cm.size - 1
    rows = {cat: c for c, cat in enumerate(CATEGORIES)}
    iou = {cat: _clean(result.iou_ap[c]) for cat, c in rows.items()}
    iou["mAP"] = _clean(result.mean("iou_ap"))
    mean_pose = result.mean("pose_ap")
    rot = {cat: _clean(result.pose_ap[c, :last_d, last_s]) for cat, c in rows.items()}
    rot["mAP"] = _clean(mean_pose[:last_d, last_s])
    shift = {cat: _clean(result.pose_ap[c, last_d, :last_s]) for cat, c in rows.items()}
    shift["mAP"] = _clean(mean_pose[last_d, :last_s])
    return {
        "iou": {"thresholds_percent": [round(100 * float(v), 6) for v in th.iou], "ap": iou},
        "rotation": {"thresholds_deg": [float(v) for v in th.degrees[:last_d]], "ap": rot},
        "translation": {"thresholds_cm": [float(v) for v in th.shift_cm[:last_s]], "ap": shift},
    }


def result_document(result: EvaluationResult, inputs: EvaluationInput | None = None) -> dict:
    """The ``--json`` document (values in percent; null for categories without ground truth)."""
    ap = result.headline("ap")
    acc = result.headline("acc")
    doc = {
        "iou_mode": result.iou_mode,
        "iou_mode_note": MODE_NOTES[result.iou_mode],
        "n_frames": result.n_frames,
        "mAP": ap.pop("mAP"),
        "per_category": ap,
        "accuracy": {"mAP": acc.pop("mAP"), "per_category": acc},
        "categories_in_mean": [c for c, p in zip(CATEGORIES, result.present, strict=True) if p],
        "n_gt": {c: int(v) for c, v in zip(CATEGORIES, result.n_gt, strict=True)},
        "n_pred": {c: int(v) for c, v in zip(CATEGORIES, result.n_pred, strict=True)},
        "pose_iou_threshold": result.thresholds.pose_iou,
        "curves": curves(result),
    }
    if inputs is not None:
        doc["source"] = inputs.source
        doc["frames_without_ground_truth"] = list(inputs.only_predictions)
        doc["frames_without_predictions"] = list(inputs.only_ground_truth)
    return doc


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"


#: Columns of the error table: (key in a summary row, header, format).
ERROR_COLUMNS = (
    ("matched", "matched", "{:d}"),
    ("iou", "IoU", "{:.2f}"),
    ("degrees", "deg", "{:.1f}"),
    ("shift_cm", "cm", "{:.1f}"),
    ("size_ratio", "size", "{:.2f}"),
    ("scale_ratio", "scale", "{:.2f}"),
    ("extent_ratio", "extent", "{:.2f}"),
    ("volume_off_2x_percent", ">2x %", "{:.1f}"),
)


def print_errors(console: Console, summary: dict, iou_mode: str, pose_iou: float) -> None:
    """Print :func:`~spdpose.evaluation.errors.summarize`'s medians as a table."""
    table = Table(title=f"Medians over the pairs matched at 3D IoU > {pose_iou:g} ('{iou_mode}'); "
                  "size = scale x extent, predicted / true; >2x: volumes apart by over 2x")
    table.add_column("category")
    table.add_column("GT", justify="right")
    for _, header, _ in ERROR_COLUMNS:
        table.add_column(header, justify="right")
    for name, row in summary.items():
        cells = ["-" if row[key] is None else fmt.format(row[key])
                 for key, _, fmt in ERROR_COLUMNS]
        table.add_row(name, str(row["n_gt"]), *cells, style="bold" if name == "all" else None)
    console.print(table)


def print_table(console: Console, result: EvaluationResult, accuracy: bool = False) -> None:
    """Print the AP table (and the accuracy table when asked) with the IoU mode in the title."""
    kinds = [("ap", "AP (%)")] + ([("acc", "accuracy (%)")] if accuracy else [])
    for name, label in kinds:
        table = Table(title=f"NOCS {label}, IoU mode '{result.iou_mode}' "
                      f"({MODE_NOTES[result.iou_mode]}), {result.n_frames} frame(s)")
        table.add_column("category", no_wrap=True)
        table.add_column("GT", justify="right")
        for col in COLUMNS:  # "5°2cm" on screen (the table fits 80 columns), "5deg2cm" in JSON
            table.add_column(col.replace("deg", "°"), justify="right", no_wrap=True)
        rows = result.headline(name)
        for c, cat in enumerate(CATEGORIES):
            table.add_row(cat, str(int(result.n_gt[c])), *(_fmt(rows[cat][k]) for k in COLUMNS))
        table.add_row("mAP", str(int(result.n_gt.sum())), *(_fmt(rows["mAP"][k]) for k in COLUMNS),
                      style="bold", end_section=True)
        console.print(table)
    missing = [c for c, p in zip(CATEGORIES, result.present, strict=True) if not p]
    if missing:
        console.print(f"no ground truth for {', '.join(missing)}: left out of the mean")


# --------------------------------------------------------------------------------------------
# Plot (OpenCV, no plotting dependency)
# --------------------------------------------------------------------------------------------

#: BGR colours of the categories and of the mean.
_COLOURS = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (194, 119, 227), (34, 189, 188),
            (189, 103, 148), (40, 39, 214)]
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.45,
          align: str = "left") -> None:
    (w, h), _ = cv2.getTextSize(text, _FONT, scale, 1)
    x, y = org
    if align == "center":
        x -= w // 2
    elif align == "right":
        x -= w
    cv2.putText(img, text, (x, y + h // 2), _FONT, scale, (40, 40, 40), 1, cv2.LINE_AA)


def _dashed(img: np.ndarray, pts: np.ndarray, colour: tuple[int, int, int]) -> None:
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        length = float(np.hypot(*(b - a)))
        n = max(1, int(length // 6))
        for i in range(0, n, 2):
            p = a + (b - a) * (i / n)
            q = a + (b - a) * (min(i + 1, n) / n)
            cv2.line(img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), colour, 2, cv2.LINE_AA)


def render_plot(result: EvaluationResult) -> np.ndarray:
    """The paper-style figure: AP against 3D IoU, rotation and translation thresholds.

    Returns:
        (H, W, 3) uint8 BGR image.
    """
    data = curves(result)
    panels = [("3D IoU", "IoU (%)", data["iou"]["thresholds_percent"], data["iou"]["ap"],
               (0, 100), (0, 25, 50, 75, 100)),
              ("Rotation", "degrees", data["rotation"]["thresholds_deg"],
               data["rotation"]["ap"], (0, 60), (0, 20, 40, 60)),
              ("Translation", "cm", data["translation"]["thresholds_cm"],
               data["translation"]["ap"], (0, 10), (0, 5, 10))]
    pw, ph, left, top, gap = 380, 320, 70, 50, 40
    width = left + 3 * pw + 2 * gap + 30
    height = top + ph + 70
    img = np.full((height, width, 3), 255, np.uint8)
    _text(img, f"AP (%), IoU mode '{result.iou_mode}', {result.n_frames} frames",
          (width // 2, 15), 0.55, "center")
    names = [*CATEGORIES, "mAP"]
    for p, (title, xlabel, xs, series, (x0, x1), ticks) in enumerate(panels):
        ox = left + p * (pw + gap)
        oy = top

        def to_px(x: float, y: float, ox: int = ox, oy: int = oy, x0: float = x0,
                  x1: float = x1) -> tuple[float, float]:
            return ox + (x - x0) / (x1 - x0) * pw, oy + ph - y / 100.0 * ph

        for yv in (0, 20, 40, 60, 80, 100):
            _, py = to_px(x0, yv)
            cv2.line(img, (ox, int(py)), (ox + pw, int(py)), (225, 225, 225), 1)
            if p == 0:
                _text(img, str(yv), (ox - 8, int(py)), align="right")
        for xv in ticks:
            px, _ = to_px(xv, 0)
            cv2.line(img, (int(px), oy), (int(px), oy + ph), (225, 225, 225), 1)
            _text(img, str(xv), (int(px), oy + ph + 14), align="center")
        cv2.rectangle(img, (ox, oy), (ox + pw, oy + ph), (60, 60, 60), 1)
        _text(img, title, (ox + pw // 2, oy - 14), 0.55, "center")
        _text(img, xlabel, (ox + pw // 2, oy + ph + 36), align="center")
        for i, name in enumerate(names):
            ys = series[name]
            pts = np.array([to_px(x, y) for x, y in zip(xs, ys, strict=True) if y is not None])
            if pts.shape[0] < 2:
                continue
            if name == "mAP":
                _dashed(img, pts, _COLOURS[i])
            else:
                cv2.polylines(img, [pts.astype(np.int32).reshape(-1, 1, 2)], False, _COLOURS[i],
                              2, cv2.LINE_AA)
    # Legend in the lower right of the last panel, as in the paper's figure.
    lx, ly = left + 2 * (pw + gap) + pw - 110, top + ph - 14 * len(names) - 10
    for i, name in enumerate(names):
        y = ly + 14 * i
        cv2.line(img, (lx, y), (lx + 22, y), _COLOURS[i], 2, cv2.LINE_AA)
        _text(img, name, (lx + 28, y), 0.4)
    _text(img, "AP (%)", (8, top - 14), align="left")
    return img


def write_plot(result: EvaluationResult, path: str | Path) -> Path:
    """Render the figure and write it as PNG (or any format OpenCV knows from the suffix)."""
    path = Path(path)
    ext = path.suffix.lower() or ".png"
    try:
        ok, buf = cv2.imencode(ext, render_plot(result))
    except cv2.error:
        ok = False
    if not ok:
        raise InputError("--plot", f"cannot encode an image as {ext!r} (use .png)")
    try:
        path.write_bytes(buf.tobytes())
    except OSError as err:
        raise InputError(path, f"cannot write the plot ({err.strerror or err})") from None
    return path
