#!/usr/bin/env bash
# Every speed figure of BENCHMARKS.md ("Speed: spdpose bench ...") in one run: about 5 to 10
# minutes on two idle cores (the int8 files are made first, untimed). Usage:
#
#   benchmarks/bench_speed.sh OUT_DIR [LITE.onnx [SEGMENTER.onnx [LITE_CHECKPOINT.pt]]]
#
# LITE.onnx and SEGMENTER.onnx default to the bundled models, LITE_CHECKPOINT.pt (the training
# checkpoint LITE.onnx was exported from, for the split-heads variant of
# benchmarks/bench_graph_savings.py) to models/checkpoints/deformnet_lite.pt. The official-size DeformNet with
# random weights is made in OUT_DIR by benchmarks/make_official_random.py (PyTorch needed) unless
# OUT_DIR/full.onnx and OUT_DIR/full_allrows.onnx exist. int8 files are made by
# `spdpose export quantize` (calibrated on 16 synthetic frames of seed 1000; the benchmark frames
# use seed 0) unless OUT_DIR holds them, newer than their float32 file. Each step writes
# OUT_DIR/<step>.json; OUT_DIR/log.txt has the steps with their times and load averages, and
# benchmarks/summarize_speed.py OUT_DIR prints the tables (also written to OUT_DIR/summary.md).
#
# Sizes (environment; the defaults are BENCHMARKS.md's): FRAMES_LITE=30 FRAMES_FULL=20
# RANSAC_REPEATS=200 RUNS=5 CALIBRATION=16 THREADS=0 (network threads; 0: all cores). A quick
# check of the script itself: FRAMES_LITE=2 FRAMES_FULL=1 RANSAC_REPEATS=5 RUNS=1 CALIBRATION=2.
set -euo pipefail
frames_lite=${FRAMES_LITE:-30}; frames_full=${FRAMES_FULL:-20}; repeats=${RANSAC_REPEATS:-200}
runs=${RUNS:-5}; calib=${CALIBRATION:-16}; threads=${THREADS:-0}
out=${1:?usage: bench_speed.sh OUT_DIR [LITE.onnx [SEGMENTER.onnx [LITE_CHECKPOINT.pt]]]}
lite=${2:-}; seg=${3:-}
root=$(cd "$(dirname "$0")/.." && pwd)
ckpt=${4:-$root/models/checkpoints/deformnet_lite.pt}
bin=$root/.venv/bin
mkdir -p "$out"
log=$out/log.txt
say() { echo "$(date -u +%FT%T)Z load $(cut -d' ' -f1-3 /proc/loadavg) | $*" | tee -a "$log" >&2; }
defaults=$("$bin/python" -c "from spdpose.bench import default_model_paths as d; print(*(p or '' for p in d()), sep='|')")
[ -n "$lite" ] || lite=${defaults%%|*}
[ -n "$seg" ] || seg=${defaults##*|}
[ -n "$lite" ] && [ -f "$lite" ] || { echo "no light DeformNet (bundled model missing?)" >&2; exit 2; }
[ -n "$seg" ] && [ -f "$seg" ] || { echo "no segmenter (bundled model missing?)" >&2; exit 2; }
say "start: lite $lite, segmenter $seg, $(nproc) cores"

# --- model files (untimed) ---
full=$out/full.onnx; allrows=$out/full_allrows.onnx
if [ ! -f "$full" ] || [ ! -f "$allrows" ]; then
  say "make the official-size DeformNet with random weights"
  "$bin/python" "$root/benchmarks/make_official_random.py" "$out"
fi
q() {  # q FLOAT.onnx SCOPE OUT.onnx
  if [ ! -f "$3" ] || [ "$1" -nt "$3" ]; then
    say "quantise $(basename "$1") ($2)"
    "$bin/spdpose" export quantize "$1" -o "$3" --int8-scope "$2" --calibration-frames "$calib" 2>>"$log"
  fi
}
for s in backbone psp all; do q "$full" "$s" "$out/full_int8_${s}.onnx"; done
for s in backbone backbone+up1 psp all; do q "$lite" "$s" "$out/lite_int8_${s/+/_}.onnx"; done
gs_threads=$([ "$threads" = 0 ] && nproc || echo "$threads")
say "graph saving (split heads), official size: export and time"
"$bin/python" "$root/benchmarks/bench_graph_savings.py" --official-random "$out/split" \
  --compare "$full" --threads "$gs_threads" --runs "$runs" > "$out/graph_savings_full.json" 2>>"$log"
full_split=$out/split/official_random_split.onnx
lite_split=()
if [ -f "$ckpt" ]; then
  say "graph saving (split heads), light network from $ckpt"
  "$bin/python" "$root/benchmarks/bench_graph_savings.py" --checkpoint "$ckpt" "$out/split" \
    --compare "$lite" --threads "$gs_threads" --runs "$runs" > "$out/graph_savings_lite.json" 2>>"$log"
  lite_split=(--model "$out/split/$(basename "${ckpt%.*}")_split.onnx")
fi

# --- timings ---
say "RANSAC-Umeyama: vectorised vs the per-hypothesis loop, and a frame's fits in one call"
"$bin/python" "$root/benchmarks/bench_ransac.py" --repeats "$repeats" \
  --model-frames "$frames_lite" --in-pipeline "$frames_lite" > "$out/ransac.json"

say "whole frames with the default models (segmenter + light DeformNet), 4 objects"
"$bin/spdpose" bench --model "$lite" --segmenter "$seg" --frames "$frames_lite" --objects 4 \
  --threads "$threads" --json "$out/default_models.json" -q

say "peak memory of one spdpose predict process (default models, the example frame)"
/usr/bin/time -f "%M %e" -o "$out/predict_time.txt" "$bin/spdpose" predict \
  "$root/examples/frame/0007_color.png" "$root/examples/frame/0007_depth.png" \
  --model "$lite" --segmenter "$seg" --threads "$threads" -o "$out/predict_out" -q
read -r kb secs < "$out/predict_time.txt"
echo "{\"peak_rss_mb\": $(( kb / 1024 )), \"wall_s\": $secs}" > "$out/predict_memory.json"

say "light DeformNet: float32 and int8, ground-truth masks"
"$bin/spdpose" bench --model "$lite" --model "$out/lite_int8_backbone.onnx" \
  --model "$out/lite_int8_backbone_up1.onnx" --model "$out/lite_int8_psp.onnx" \
  --model "$out/lite_int8_all.onnx" "${lite_split[@]}" --segmenter none --frames "$frames_lite" --objects 4 \
  --threads "$threads" --json "$out/lite.json" -q

say "official-size DeformNet: selected rows, all rows, int8, ground-truth masks"
"$bin/spdpose" bench --model "$full" --model "$allrows" --model "$out/full_int8_backbone.onnx" \
  --model "$out/full_int8_psp.onnx" --model "$out/full_int8_all.onnx" --model "$full_split" \
  --segmenter none \
  --frames "$frames_full" --objects 4 --threads "$threads" --json "$out/full.json" -q

say "official-size DeformNet alone: batch 1 and 4 against the compute bound"
"$bin/python" "$root/benchmarks/bench_deformnet.py" --model "$full" --model "$allrows" \
  --model "$out/full_int8_psp.onnx" --runs "$runs" --threads "$([ "$threads" = 0 ] && nproc || echo "$threads")" \
  > "$out/deformnet.json"

say "onnxruntime session options (official size, batch 4)"
"$bin/python" "$root/benchmarks/bench_session_options.py" --model "$full" --batch 4 --runs "$(( (runs + 1) / 2 ))" \
  --threads "$threads" \
  > "$out/session_options.json"

say "end"
"$bin/python" "$root/benchmarks/summarize_speed.py" "$out" > "$out/summary.md"
say "wrote $out/summary.md"
