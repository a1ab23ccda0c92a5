"""Markdown tables of the JSON files that benchmarks/bench_speed.sh writes.

Usage:

    .venv/bin/python benchmarks/summarize_speed.py OUT_DIR > summary.md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

STAGES = ("decode", "detect", "preprocess", "network", "fit", "write", "frame")


def _load(folder: Path, name: str) -> dict | None:
    path = folder / name
    return json.loads(path.read_text()) if path.is_file() else None


def _f(v, digits: int = 1) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def stages(docs: list[tuple[str, dict]]) -> str:
    """Per-stage medians (p10-p90) of the first model of each bench document."""
    header = ["run", "model", "inst/frame", *STAGES, "frames/s", "pre+fit share", "peak RSS MiB"]
    rows = []
    for label, doc in docs:
        m = doc["models"][0]
        cells = [label, m["model"], _f(m.get("instances_per_frame"), 2)]
        for s in STAGES:
            st = m["stages_ms"][s]
            cells.append(f"{_f(st['median'])} ({_f(st['p10'])}-{_f(st['p90'])})")
        cells += [_f(m["frames_per_second"], 2), f"{100 * m['preprocess_and_fit_share']:.1f} %",
                  _f(m["peak_rss_mb"], 0)]
        rows.append(cells)
    return _table(header, rows)


def bound(docs: list[tuple[str, dict]], deformnet: dict | None) -> str:
    """Network time per instance against the compute bound."""
    header = ["source", "model", "GFLOP/inst", "matmul GFLOP/s", "bound ms", "network ms/inst",
              "ratio"]
    rows = []
    for label, doc in docs:
        for m in doc["models"]:
            rows.append([label, m["model"], _f(m["gflop_per_instance"], 2),
                         _f(doc["matmul"]["gflops"]), _f(m["compute_bound_ms_per_instance"]),
                         _f(m["network_ms_per_instance"]), _f(m["network_over_bound"], 2)])
    if deformnet:
        for m in deformnet["models"]:
            for b in (1, 4):
                rows.append([f"bench_deformnet batch {b}", m["model"],
                             _f(m["gflop_per_instance"], 2), _f(deformnet["matmul_gflops"]),
                             _f(m["compute_bound_ms_per_instance"]),
                             _f(m[f"network_ms_per_instance_batch{b}"]),
                             _f(m[f"ratio_to_bound_batch{b}"], 2)])
    return _table(header, rows)


def answers(label: str, doc: dict) -> str:
    """Speed-up and answer differences of each model against the first of a document."""
    ref = doc["models"][0]
    header = ["run", "model", "network ms/inst", "speed-up (network)", "frame ms",
              "speed-up (frame)", "objects", "status changed", "rotation deg med / max",
              "translation mm med / max", "size mm med / max"]
    rows = []
    for m in doc["models"]:
        c = m.get("answers_vs_first")
        net_x = ref["network_ms_per_instance"] / m["network_ms_per_instance"]
        frame_x = ref["frame_ms"] / m["frame_ms"]
        cells = [label, m["model"], _f(m["network_ms_per_instance"]), f"{net_x:.2f}x",
                 _f(m["frame_ms"]), f"{frame_x:.2f}x"]
        if c and c["objects"]:
            cells += [str(c["objects"]), str(c["status_changed"])]
            for k in ("rotation_deg", "translation_mm", "size_mm"):
                cells.append(f"{c[k]['median']:.3g} / {c[k]['max']:.3g}")
        else:
            cells += ["(reference)" if m is ref else "-"] + ["-"] * 4
        rows.append(cells)
    return _table(header, rows)


def ransac(doc: dict) -> str:
    """RANSAC-Umeyama ms per instance: the synthetic rows as a table, the model rows as a list."""
    synthetic = [r for r in doc["rows"] if isinstance(r["outliers"], (int, float))]
    names = [k for k, v in synthetic[0].items() if isinstance(v, dict) and "median_ms" in v] \
        if synthetic else []
    header = ["outliers", "hypotheses used", *[f"{n} ms (p10-p90)" for n in names]]
    rows = []
    for r in synthetic:
        rows.append([f"{100 * r['outliers']:.0f} %", str(r["hypotheses_used"])]
                    + [f"{r[n]['median_ms']:.3f} ({r[n]['p10_ms']:.3f}-{r[n]['p90_ms']:.3f})"
                       for n in names])
    parts = [_table(header, rows)] if synthetic else []
    for r in doc["rows"]:
        if r in synthetic:
            continue
        cells = [f"{k} {v['median_ms']:.3f}" for k, v in r.items()
                 if isinstance(v, dict) and "median_ms" in v]
        for when in ("run_first", "run_second"):
            cells += [f"{when.replace('_', ' ')}: {k} {v['median_ms']:.3f}"
                      for k, v in r.get(when, {}).items()]
        agree = [v for k, v in r.items() if k.endswith("answers") and isinstance(v, dict)]
        same = all(a.get("same_inliers_and_hypotheses") for a in agree)
        parts.append(f"- {r['outliers']} ({r.get('sets', '?')} sets, {r.get('frames', '?')} "
                     f"frames; medians, ms): " + "; ".join(cells)
                     + ("; answers agree" if agree and same else "; answers differ" if agree
                        else ""))
    return "\n".join(parts)


def session_options(doc: dict) -> str:
    """onnxruntime session option variants."""
    rows = [[v["variant"], _f(v["network_ms_per_instance"]),
             f"{v['spread'][0]:.1f}-{v['spread'][1]:.1f}", f"{v['numpy_after_ms']:.3f}"]
            for v in doc["variants"]]
    return _table(["variant", "network ms/inst", "min-max", "numpy step after, ms"], rows)


def main() -> None:  # noqa: D103
    folder = Path(sys.argv[1])
    parts = []
    benches = [(label, d) for label, d in (
        ("default models", _load(folder, "default_models.json")),
        ("light, GT masks", _load(folder, "lite.json")),
        ("official size, GT masks", _load(folder, "full.json"))) if d]
    if benches:
        d0 = benches[0][1]
        parts.append(f"Machine: {d0['machine']}; threads {d0['threads']}; "
                     + "; ".join(f"{lab}: load {d['load_average']['before']} -> "
                                 f"{d['load_average']['after']}, {d['frames']} frames "
                                 f"({d['frame_source']}), matmul {d['matmul']['gflops']} GFLOP/s"
                                 for lab, d in benches))
        parts.append("## Stages (ms per frame, median (p10-p90))\n\n" + stages(benches))
        parts.append("## Network against the compute bound\n\n"
                     + bound(benches, _load(folder, "deformnet.json")))
        for label, d in benches[1:]:
            note = ("\n\nRandom weights: the poses of this network are arbitrary, so its answer "
                    "differences only show whether a graph computes the same function (all "
                    "rows), not int8's accuracy." if label.startswith("official") else "")
            parts.append(f"## Answers and speed against {d['models'][0]['model']} ({label})\n\n"
                         + answers(label, d) + note)
    for name in ("graph_savings_full.json", "graph_savings_lite.json"):
        g = _load(folder, name)
        if g:
            rows = [[v["variant"], v["file"], _f(v["ms_per_instance"]),
                     f"{v['spread_ms'][0]:.1f}-{v['spread_ms'][1]:.1f}", f"{v['speed_up']:.2f}x",
                     f"{v['max_abs_diff_nocs']:.2g} / {v['max_abs_diff_shape']:.2g}"]
                    for v in g["variants"]]
            cmp = g.get("compare")
            extra = (f"; default export vs {Path(cmp['file']).name}: max |diff| "
                     f"{cmp['max_abs_diff_nocs']:.2g} / {cmp['max_abs_diff_shape']:.2g}"
                     if cmp else "")
            parts.append(f"## Split heads ({g['network']}, batch {g['batch']}, {g['threads']} "
                         f"threads, load {g['load']}; {g['gflop_default']} GFLOP, "
                         f"{g['gflop_saved']} saved{extra})\n\n"
                         + _table(["variant", "file", "ms/inst", "min-max", "speed-up",
                                   "max |diff| NOCS / shape"], rows))
    pm = _load(folder, "predict_memory.json")
    if pm:
        parts.append(f"One `spdpose predict` process (default models, example frame): peak RSS "
                     f"{pm['peak_rss_mb']} MiB, {pm['wall_s']} s wall (start-up included).")
    r = _load(folder, "ransac.json")
    if r:
        parts.append(f"## RANSAC-Umeyama ({r['points']} correspondences, {r['repeats']} "
                     f"repeats, load {r['load_before']})\n\n" + ransac(r))
    s = _load(folder, "session_options.json")
    if s:
        parts.append(f"## Session options ({s['model']}, batch {s['batch']}, load "
                     f"{s['load']})\n\n" + session_options(s))
    print("\n\n".join(parts))


if __name__ == "__main__":
    main()
