#!/usr/bin/env bash
# The whole GPU check, on a machine with a GPU (or on lavapipe, as a rehearsal): build the `wgpu` binary (or use
# MONOMRN_BIN), print the adapter, run the wgpu tests, time configs/nyu.toml forward and forward + backward with
# the masked-sparse and the dense GRU, and train configs/synth-tiny.toml for 5 minutes. Everything lands in
# target/gpu-check/ (OUT=DIR to change): the logs, the bench JSON and the training run.
#
#   scripts/gpu-check.sh                         # build, test, time, train (about 25 min cold, 8 min warm)
#   MONOMRN_BIN=path/to/monomrn scripts/gpu-check.sh   # a prebuilt binary: skips the build and the tests
#   TRAIN_MINUTES=2 REPEAT=1 scripts/gpu-check.sh      # shorter
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-target/gpu-check}
REPEAT=${REPEAT:-3}
TRAIN_MINUTES=${TRAIN_MINUTES:-5}
mkdir -p "$OUT"
step() { echo "== $* ($(date +%T))" >&2; }

if [ -z "${MONOMRN_BIN:-}" ]; then
  step "build (cargo build --release --locked --features wgpu)"
  cargo build --release --locked --features wgpu -p monomrn-cli
  BIN=target/release/monomrn
  step "wgpu tests"
  cargo test --release --locked --features wgpu -p ssc-sparse -p monomrn -p monomrn-cli --test wgpu \
    2>&1 | tee "$OUT/tests.log"
else
  BIN=$MONOMRN_BIN
fi

step "nyu.toml forward, masked-sparse and dense GRU (the adapter is the first line)"
"$BIN" bench model --device wgpu --config configs/nyu.toml --repeat "$REPEAT" --json "$OUT/nyu-forward.json" \
  2>&1 | tee "$OUT/nyu-forward.log"
step "nyu.toml forward + backward"
"$BIN" bench model --device wgpu --config configs/nyu.toml --repeat "$REPEAT" --backward \
  --json "$OUT/nyu-backward.json" 2>&1 | tee "$OUT/nyu-backward.log"

step "synth-tiny training, $TRAIN_MINUTES minutes"
if [ ! -d "$OUT/synth-nyu" ]; then
  "$BIN" synth --kind nyu --scenes 240 --seed 1 --out "$OUT/synth-nyu"
fi
rm -rf "$OUT/train"
"$BIN" train --device wgpu --config configs/synth-tiny.toml --data "$OUT/synth-nyu" --out "$OUT/train" \
  --max-minutes "$TRAIN_MINUTES" --max-val-samples 0 2>&1 | tee "$OUT/train.log"
tail -n 1 "$OUT/train/metrics.jsonl"
step "done: $OUT"
