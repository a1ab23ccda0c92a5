#!/usr/bin/env bash
# Times a command alternately on a git revision and on the working tree, in rounds, so that both
# see the same periods of this VM's changing speed (only interleaved runs compare reliably here).
#
#   benchmarks/ab_rounds.sh REV ROUNDS OUT_DIR -- COMMAND [ARGS...]
#
# COMMAND runs from the root of each tree with PYTHONPATH set to it, so `python -m spdpose ...`
# and `python benchmarks/...` use that tree's code (the same .venv: run from a tree whose
# dependencies match). The literal {json} in ARGS becomes OUT_DIR/<old|new>_<round>.json; the
# output goes to OUT_DIR/<old|new>_<round>.txt. A job named by the PAUSE_PATTERN environment
# variable (pgrep -f) is stopped with SIGSTOP for the duration and continued afterwards.
#
# Example (the figures of BENCHMARKS.md, "BLAS threads"):
#   benchmarks/ab_rounds.sh HEAD 3 /tmp/ab -- .venv/bin/python -m spdpose bench --frames 20 \
#       --objects 4 --json {json}
set -euo pipefail
rev=${1:?REV}; rounds=${2:?ROUNDS}; out=${3:?OUT_DIR}; shift 3
[ "${1:-}" = "--" ] && shift
[ $# -gt 0 ] || { echo "ab_rounds: no command" >&2; exit 2; }
root=$(cd "$(dirname "$0")/.." && pwd)
git -C "$root" rev-parse --verify -q "$rev^{commit}" >/dev/null \
    || { echo "ab_rounds: $rev: not a revision of $root" >&2; exit 2; }
mkdir -p "$out"
old=$(mktemp -d)
paused=""
cleanup() {
    [ -n "$paused" ] && kill -CONT $paused 2>/dev/null || true
    git -C "$root" worktree remove --force "$old/tree" >/dev/null 2>&1 || true
    rm -rf "$old"
}
trap cleanup EXIT
git -C "$root" worktree add -q --detach "$old/tree" "$rev"
if [ -n "${PAUSE_PATTERN:-}" ]; then
    paused=$(pgrep -f "$PAUSE_PATTERN" | tr '\n' ' ' || true)
    [ -n "$paused" ] && kill -STOP $paused && sleep 1
fi
echo "ab_rounds: $rev (old) against the working tree (new), $rounds rounds, $(date -u +%H:%M:%S)" >&2
for r in $(seq 1 "$rounds"); do
    for side in old new; do
        tree=$root; [ "$side" = old ] && tree=$old/tree
        args=()
        for a in "$@"; do args+=("${a//\{json\}/$out/${side}_$r.json}"); done
        # The command's own path (.venv/bin/python) is the working tree's environment.
        [ -x "$root/${args[0]}" ] && args[0]="$root/${args[0]}"
        (cd "$tree" && PYTHONPATH="$tree" "${args[@]}" > "$out/${side}_$r.txt" 2>&1) \
            || { echo "ab_rounds: $side round $r failed (see $out/${side}_$r.txt)" >&2; exit 1; }
        echo "ab_rounds: $side round $r done $(date -u +%H:%M:%S)" >&2
    done
done
