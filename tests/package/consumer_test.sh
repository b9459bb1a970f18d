#!/usr/bin/env bash
# The installed package, used from outside the tree: `cmake --install` the build into a
# temporary prefix, configure and build tests/package/consumer against it (find_package(calibd)),
# and calibrate the bundled replay_data/manta_seed15 images with it. The consumer's result must
# be usable and within 1 px of the true focal length (ground_truth.json: fx 1891.62).
set -euo pipefail
build_dir=$1
source_dir=$2
work=$(mktemp -d "${TMPDIR:-/tmp}/calibd-consumer-XXXXXX")
trap 'rm -rf "$work"' EXIT
cmake --install "$build_dir" --prefix "$work/prefix" > "$work/install.log"
test -f "$work/prefix/include/calibd/core/calibration.h"
test -f "$work/prefix/lib/cmake/calibd/calibdConfig.cmake" ||
  test -f "$work/prefix/lib/x86_64-linux-gnu/cmake/calibd/calibdConfig.cmake"
cmake -S "$source_dir/tests/package/consumer" -B "$work/build" -DCMAKE_PREFIX_PATH="$work/prefix" \
  -DCMAKE_BUILD_TYPE=Release > "$work/configure.log"
cmake --build "$work/build" -j2 > "$work/build.log" || { cat "$work/build.log"; exit 1; }
"$work/build/calibrate_folder" "$source_dir/replay_data/manta_seed15" 11x8 30 > "$work/result.json"
python3 - "$work/result.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
fx = r["intrinsics"]["fx"]
print("consumer result: usable", r["usable"], "rms_px", r["rms_px"], "fx", fx)
assert r["usable"] is True, "not usable"
assert abs(fx - 1891.62) < 1.0, f"fx {fx} is not within 1 px of 1891.62"
PY
