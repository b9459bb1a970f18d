#!/usr/bin/env bash
# Regenerates the bundled hand-held recording replay_data/handheld_seed3 (see its README.md)
# with calibd_render_sequence: the seed paper's camera at half resolution (the Manta G-201's
# 2 x 2 binning, 812 x 617), four distinct poses held with hand tremor, one of them out of
# focus, motion-blurred moves, two of them out of view. Rendering is deterministic: the pixels
# and sequence_truth.json come out identical (the PNG bytes too, with Debian 12's libpng/zlib).
#   BUILD_DIR=build-mine tools/make_replay_sequence.sh     # default BUILD_DIR: build
set -euo pipefail
cd "$(dirname "$0")/.."
build="${BUILD_DIR:-build}"
if [ ! -x "$build/tools/calibd_render_sequence" ]; then
  cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo > /dev/null
  cmake --build "$build" --target calibd_render_sequence -j"$(nproc)"
fi
out=replay_data/handheld_seed3
mkdir -p "$out"
rm -f "$out"/frame*.png "$out"/sequence_truth.json
"$build/tools/calibd_render_sequence" --out "$out" --poses 4 --seed 3 --hold 7 --move 6 \
  --scale 0.5 --tremor 0.15 --defocus 0.25 --distinct 1 --away-probability 0.35
du -sh "$out"
du -sh replay_data
