#!/usr/bin/env bash
# The synthetic rooms that trained assets/demo.ckpt, written under data/ (DATA=DIR to change) by `monomrn synth`
# (MONOMRN_BIN, or target/release/monomrn), then gathered by links into the two data sets its stages read:
#
#   data/depth-train   the depth stage's: 4,592 training rooms (192 with NYU's camera, 400 with random cameras,
#                      lighting and textures, 2,000 more random ones, 800 more with NYU's camera, 1,200 random
#                      ones whose lenses span 30-75 degrees) and, as its validation split (NYUtest), 200 other
#                      rooms: 100 random-camera and 100 NYU-camera ones
#   data/mix-scene     the scene model's: the first 592 of those training rooms, and as NYUtest the test split,
#                      48 NYU-camera rooms that neither stage ever sees
#
# A set already written is kept. Scene numbers are offset per set (NYU2001..., NYU3001..., ...) so that no two
# rooms share a name. About 18 minutes on 2 cores, 6.4 GB.
#
#   scripts/demo-data.sh
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${MONOMRN_BIN:-target/release/monomrn}
DATA=${DATA:-data}

synth() { # NAME SYNTH-ARGS...: writes $DATA/NAME unless it is there
  local out=$DATA/$1
  shift
  [ -d "$out" ] || "$BIN" synth --kind nyu "$@" --out "$out"
}
synth synth-nyu --scenes 240 --seed 1
synth synth-nyu-rand --scenes 500 --seed 2 --camera random --appearance random
synth synth-nyu-s3 --scenes 100 --seed 3
synth synth-nyu-rand4 --scenes 2000 --seed 4 --camera random --appearance random
synth synth-nyu-s5 --scenes 800 --seed 5
synth synth-nyu-w6 --scenes 1200 --seed 6 --camera random --appearance random --hfov-deg 30,75

gather() { # DEST OFFSET SOURCE-FOLDER...: links every scene file into DEST, NYUnnnn renamed NYU(nnnn + OFFSET)
  local dest=$1 offset=$2
  shift 2
  mkdir -p "$dest"
  local folder file name number
  for folder in "$@"; do
    for file in "$folder"/NYU*; do
      name=$(basename "$file")
      number=$((10#${name:3:4} + offset))
      ln -sfr "$file" "$dest/$(printf 'NYU%04d' "$number")${name:7}"
    done
  done
}
gather "$DATA/depth-train/NYUtrain" 0 "$DATA/synth-nyu/NYUtrain"
gather "$DATA/depth-train/NYUtrain" 2000 "$DATA/synth-nyu-rand/NYUtrain"
gather "$DATA/depth-train/NYUtrain" 4000 "$DATA/synth-nyu-rand4/NYUtrain" "$DATA/synth-nyu-rand4/NYUtest"
gather "$DATA/depth-train/NYUtrain" 6000 "$DATA/synth-nyu-s5/NYUtrain" "$DATA/synth-nyu-s5/NYUtest"
gather "$DATA/depth-train/NYUtrain" 8000 "$DATA/synth-nyu-w6/NYUtrain" "$DATA/synth-nyu-w6/NYUtest"
gather "$DATA/depth-train/NYUtest" 2000 "$DATA/synth-nyu-rand/NYUtest"
gather "$DATA/depth-train/NYUtest" 3000 "$DATA/synth-nyu-s3/NYUtrain" "$DATA/synth-nyu-s3/NYUtest"
gather "$DATA/mix-scene/NYUtrain" 0 "$DATA/synth-nyu/NYUtrain"
gather "$DATA/mix-scene/NYUtrain" 2000 "$DATA/synth-nyu-rand/NYUtrain"
gather "$DATA/mix-scene/NYUtest" 0 "$DATA/synth-nyu/NYUtest"
for set in depth-train mix-scene; do
  for split in NYUtrain NYUtest; do
    echo "$DATA/$set/$split: $(find "$DATA/$set/$split" -name '*.bin' | wc -l) rooms"
  done
done
