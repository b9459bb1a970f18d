#!/usr/bin/env bash
# Regenerates a bundled hand-held recording (see its README.md). With no argument (or
# `handheld`): replay_data/handheld_seed3
# with calibd_render_sequence: the seed paper's camera at half resolution (the Manta G-201's
# 2 x 2 binning, 812 x 617), four distinct poses held with hand tremor, one of them out of
# focus, motion-blurred moves, two of them out of view. Rendering is deterministic: the pixels
# and sequence_truth.json come out identical (the PNG bytes too, with Debian 12's libpng/zlib).
# With `charuco`: replay_data/charuco_seed1, the seed camera at 0.4 of its resolution
# (650 x 494), the default 12x9 ChArUco board held at the image centre and then pushed past each
# of the image's four corners, with hand tremor, at 20 fps; PNG at compression 9, to keep it
# small.
#   BUILD_DIR=build-mine tools/make_replay_sequence.sh [handheld|charuco]   # BUILD_DIR: build
set -euo pipefail
cd "$(dirname "$0")/.."
build="${BUILD_DIR:-build}"
if [ ! -x "$build/tools/calibd_render_sequence" ]; then
  cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo > /dev/null
  cmake --build "$build" --target calibd_render_sequence -j"$(nproc)"
fi
case "${1:-handheld}" in
  handheld)
    out=replay_data/handheld_seed3
    args=(--poses 4 --seed 3 --hold 7 --move 6 --scale 0.5 --tremor 0.15 --defocus 0.25
          --distinct 1 --away-probability 0.35) ;;
  charuco)
    out=replay_data/charuco_seed1
    args=(--charuco 1 --poses 5 --seed 1 --hold 7 --move 1 --scale 0.4 --tremor 0.1
          --away-probability 0 --fps 20) ;;
  *) echo "usage: $0 [handheld|charuco]" >&2; exit 2 ;;
esac
mkdir -p "$out"
rm -f "$out"/frame*.png "$out"/sequence_truth.json
"$build/tools/calibd_render_sequence" --out "$out" "${args[@]}"
du -sh "$out"
du -sh replay_data
