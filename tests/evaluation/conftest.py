"""Fixtures of the evaluation tests: scenes of boxes written as predictions and labels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spdpose.categories import CATEGORIES

from .synthetic import axis_rotation, random_rotation, srt


def object_entry(category: str, matrix: np.ndarray, nocs_size, score: float = 1.0,
                 status: str = "ok", instance_id: int = 1) -> dict:
    """One object of an spdpose frame document (every required field)."""
    m = np.asarray(matrix, np.float64)
    scale = float(np.cbrt(np.linalg.det(m[:3, :3])))
    rot = m[:3, :3] / scale
    nocs_size = np.asarray(nocs_size, np.float64)
    return {
        "instance_id": instance_id, "category": category,
        "class_id": CATEGORIES.index(category) + 1, "score": float(score),
        "bbox": [0, 0, 10, 10], "n_points": 100, "status": status,
        "rotation": rot.tolist(), "translation": m[:3, 3].tolist(), "scale": scale,
        "size": (scale * nocs_size).tolist(), "nocs_size": nocs_size.tolist(),
        "sRT": m.tolist(), "quaternion": [1.0, 0.0, 0.0, 0.0], "inlier_ratio": 0.9,
        "reconstruction": None,
    }


def frame_document(name: str, objects: list[dict]) -> dict:
    """A complete spdpose frame document."""
    return {
        "schema": "spdpose.frame/1", "frame": name,
        "inputs": {"rgb": f"{name}_color.png", "depth": f"{name}_depth.png", "depth_scale": 1000.0},
        "image": {"width": 640, "height": 480},
        "intrinsics": {"fx": 591.0, "fy": 590.0, "cx": 320.0, "cy": 240.0, "source": "test"},
        "model": {"kind": "nocs-map"}, "software": {"spdpose": "test"}, "seed": 0,
        "timings_ms": None, "warnings": [], "objects": objects,
    }


def label_document(instances: list[dict]) -> dict:
    """A label document in the layout ``spdpose synth`` writes."""
    return {"format": "spdpose-synth-label/1", "instances": instances}


def label_instance(category: str, matrix: np.ndarray, extent, handle_visibility: int = 1,
                   instance_id: int = 1) -> dict:
    m = np.asarray(matrix, np.float64)
    scale = float(np.cbrt(np.linalg.det(m[:3, :3])))
    return {"instance_id": instance_id, "category": category,
            "class_id": CATEGORIES.index(category) + 1, "model_id": "box", "scale": scale,
            "rotation": (m[:3, :3] / scale).tolist(), "translation": m[:3, 3].tolist(),
            "sRT": m.tolist(), "nocs_extent": list(map(float, extent)),
            "size": (scale * np.asarray(extent)).tolist(),
            "handle_visibility": handle_visibility, "visible_pixels": 500}


def grid_scene(rng: np.random.Generator, n_objects: int = 6) -> list[dict]:
    """Well separated objects (50 cm apart) of all categories, upright-ish, 12-30 cm."""
    objects = []
    for i in range(n_objects):
        cat = CATEGORIES[(i + int(rng.integers(6))) % 6]
        extent = rng.uniform(0.6, 1.0, 3)
        extent /= np.linalg.norm(extent)
        tilt = axis_rotation(rng.normal(size=3), np.radians(rng.uniform(0, 20)))
        yaw = axis_rotation([0, 1, 0], rng.uniform(0, 2 * np.pi))
        t = [-0.75 + 0.5 * (i % 4), -0.25 + 0.5 * (i // 4), 1.5]
        objects.append({"category": cat, "sRT": srt(rng.uniform(0.2, 0.4), tilt @ yaw, t),
                        "extent": extent, "hv": int(rng.integers(2))})
    return objects


def write_scene_set(root: Path, scenes: dict[str, list[dict]], shift_m=(0.0, 0.0, 0.0),
                    jsonl: bool = False) -> tuple[Path, Path]:
    """Write ground truth (synth labels) and predictions equal to it, optionally shifted."""
    gt_dir, pred_dir = root / "gt", root / "pred"
    gt_dir.mkdir(parents=True)
    pred_dir.mkdir(parents=True)
    lines = []
    for name, objs in scenes.items():
        insts, preds = [], []
        for k, o in enumerate(objs):
            insts.append(label_instance(o["category"], o["sRT"], o["extent"], o["hv"], k + 1))
            m = np.array(o["sRT"], np.float64)
            m[:3, 3] += shift_m
            preds.append(object_entry(o["category"], m, o["extent"], 0.5 + 0.05 * k,
                                      instance_id=k + 1))
        (gt_dir / f"{name}_label.json").write_text(json.dumps(label_document(insts)))
        doc = frame_document(name, preds)
        if jsonl:
            lines.append(json.dumps(doc))
        else:
            (pred_dir / f"{name}.json").write_text(json.dumps(doc))
    if jsonl:
        path = root / "pred.jsonl"
        path.write_text("\n".join(lines) + "\n")
        return path, gt_dir
    return pred_dir, gt_dir


@pytest.fixture(scope="session")
def scenes() -> dict[str, list[dict]]:
    rng = np.random.default_rng(7)
    return {f"{i:04d}": grid_scene(rng, 8) for i in range(6)}


__all__ = ["frame_document", "label_document", "label_instance", "object_entry", "random_rotation",
           "write_scene_set"]
