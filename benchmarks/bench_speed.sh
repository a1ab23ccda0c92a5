#!/usr/bin/env bash
# The speed figures of BENCHMARKS.md ("Speed: spdpose bench"), in one short run (a few minutes
# on two cores). Usage:
#
#   benchmarks/bench_speed.sh OUT_DIR FULL.onnx [LITE.onnx]
#
# FULL.onnx: an official-size DeformNet (e.g. random weights: torch.save(DeformNet().state_dict())
# then spdpose export deformnet). LITE.onnx defaults to the bundled model. int8 versions are
# made first (untimed) unless OUT_DIR already holds them. Each step writes OUT_DIR/<step>.json.
set -euo pipefail
out=${1:?OUT_DIR}; full=${2:?FULL.onnx}; lite=${3:-}
bin=$(dirname "$0")/../.venv/bin
mkdir -p "$out"
if [ -z "$lite" ]; then
  lite=$("$bin/python" -c "from spdpose.bench import default_model_paths as d; print(d()[0] or '')")
fi
q() {  # q FLOAT OUT SCOPE
  [ -f "$2" ] || "$bin/spdpose" export quantize "$1" -o "$2" --int8-scope "$3" --calibration-frames 8
}
q "$full" "$out/full_int8_backbone.onnx" backbone
q "$full" "$out/full_int8_backbone_up1.onnx" backbone+up1
if [ -n "$lite" ]; then
  q "$lite" "$out/lite_int8_backbone.onnx" backbone
  q "$lite" "$out/lite_int8_all.onnx" all
fi
echo "start $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg)"
"$bin/python" benchmarks/bench_ransac.py --repeats 100 > "$out/ransac.json"
if [ -n "$lite" ]; then
  "$bin/spdpose" bench --frames 20 --json "$out/default_models.json" -q
  "$bin/spdpose" bench --model "$lite" --model "$out/lite_int8_backbone.onnx" \
    --model "$out/lite_int8_all.onnx" --segmenter none --frames 20 --json "$out/lite_int8.json" -q
fi
"$bin/spdpose" bench --model "$full" --model "$out/full_int8_backbone.onnx" \
  --model "$out/full_int8_backbone_up1.onnx" --segmenter none --frames 10 \
  --json "$out/full.json" -q
"$bin/python" benchmarks/bench_session_options.py --model "$full" --batch 4 --runs 3 \
  > "$out/session_options.json"
echo "end $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg)"
