"""batch --segmenter: frames without mask files get their detections from the segmenter."""

import json
import shutil

from ..cli_runner import run_cli


def test_batch_with_segmenter_equals_predict(box_scene, scene_segmenter, tiny_model,
                                            tmp_path):
    folder = tmp_path / "frames" / "rgb_depth"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    shutil.copy(box_scene["rgb"], folder / "rgb" / "0000.png")
    shutil.copy(box_scene["depth"], folder / "depth" / "0000.png")
    shutil.copy(box_scene["intrinsics"], folder / "intrinsics.json")
    out = tmp_path / "out"
    res = run_cli("batch", tmp_path / "frames", "-o", out, "--segmenter", scene_segmenter,
                  "--model", tiny_model, "--no-timings", "--quiet")
    assert res.exit_code == 0, res.stderr
    docs = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(docs) == 1 and [o["category"] for o in docs[0]["objects"]] == ["laptop", "mug", "can"]
    single = run_cli("predict", folder / "rgb" / "0000.png", folder / "depth" / "0000.png",
                     "--segmenter", scene_segmenter, "--model", tiny_model, "--no-timings", "-o", "-")
    # predict to stdout writes no PLY files, so its objects name no reconstruction
    strip = [{k: v for k, v in o.items() if k != "reconstruction"} for o in docs[0]["objects"]]
    assert [{k: v for k, v in o.items() if k != "reconstruction"}
            for o in json.loads(single.stdout)["objects"]] == strip


def test_batch_without_segmenter_explains(box_scene, tmp_path):
    folder = tmp_path / "frames"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    shutil.copy(box_scene["rgb"], folder / "rgb" / "0000.png")
    shutil.copy(box_scene["depth"], folder / "depth" / "0000.png")
    shutil.copy(box_scene["intrinsics"], folder / "intrinsics.json")
    res = run_cli("batch", folder, "-o", tmp_path / "out", "--nocs-maps", "--quiet")
    assert res.exit_code == 1
    err = (tmp_path / "out" / "errors.jsonl").read_text()
    # No masks: the bundled segmenter would detect, but --nocs-maps needs a coordinate map.
    assert "no NOCS map" in err and "NNNN_coord.png" in err
