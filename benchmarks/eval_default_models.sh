#!/usr/bin/env bash
# Accuracy of the bundled default models on a held-out synthetic set: the figures of the model
# card in models/README.md. Usage:
#
#   benchmarks/eval_default_models.sh OUT_DIR [HELDOUT_DIR]
#
# MODEL and SEGMENTER (environment) replace the bundled files; REFINE (default: the library's,
# icp) is passed as --refine (none: the paper's pipeline). HELDOUT_DIR defaults to
# OUT_DIR/heldout, made with a seed the training never saw (99; the bundled models were trained
# on seeds from 11 up, see the model card). Writes, under OUT_DIR:
#   gt_masks/              predictions with the ground-truth masks (PLY in the NOCS frame)
#   seg_<thr>/             predictions with the bundled segmenter at its own threshold (default)
#                          and at --score-threshold <thr> (THRESHOLDS, default "default 0.5 0.4")
#   <run>_<iou>.json       spdpose evaluate, fixed and legacy IoU (fixed: with --errors)
#   chamfer.json           reconstruction and prior Chamfer distances (the paper's Table 3)
# and prints the tables of benchmarks/summarize_eval.py (mAP with the mean of the six columns,
# median errors per category).
set -euo pipefail
out=${1:?OUT_DIR}; data=${2:-$out/heldout}
cd "$(dirname "$0")/.."
bin=.venv/bin
model=${MODEL:-spdpose/models/deformnet_lite.onnx}
seg=${SEGMENTER:-spdpose/models/segmenter_lite.onnx}
refine=(); [ -n "${REFINE:-}" ] && refine=(--refine "$REFINE")
mkdir -p "$out"
[ -d "$data" ] || "$bin/spdpose" synth scenes "$data" --frames 200 --seed 99 --model-points 1024 -q

score() {  # score RUN: evaluate OUT/RUN with both IoU routines
  "$bin/spdpose" evaluate "$out/$1" "$data" --iou fixed --errors --json "$out/$1_fixed.json" -q
  "$bin/spdpose" evaluate "$out/$1" "$data" --iou legacy --json "$out/$1_legacy.json" -q
}

echo "start $(date -u +%H:%M:%S) load $(cut -d' ' -f1-3 /proc/loadavg)"
"$bin/spdpose" batch "$data" -o "$out/gt_masks" -m "$model" "${refine[@]}" --ply -q
score gt_masks
"$bin/python" benchmarks/eval_reconstruction.py "$out/gt_masks" "$data" --model "$model" \
  --json "$out/chamfer.json"
# default: the segmenter file's own threshold (spdpose.score_threshold); 0.5: the reference's
# and the bundled segmenter's own before it had an instance classifier; 0.4: its earlier one
for thr in ${THRESHOLDS:-default 0.5 0.4}; do
  if [ "$thr" = default ]; then flag=(); else flag=(--score-threshold "$thr"); fi
  "$bin/spdpose" batch "$data" -o "$out/seg_$thr" -m "$model" --segmenter "$seg" \
    "${flag[@]}" "${refine[@]}" --no-ply -q
  score "seg_$thr"
done
echo "end $(date -u +%H:%M:%S)"
"$bin/python" benchmarks/summarize_eval.py "$out"
