#!/usr/bin/env bash
# Runs clang-tidy (.clang-tidy's checks) over calibd's own sources, using the build's
# compile_commands.json (configure first: tools/build.sh). Exit 1 on any finding.
#   tools/tidy.sh [BUILD_DIR] [FILE...]
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build}
shift || true
if [ $# -gt 0 ]; then
  files=("$@")
else
  mapfile -t files < <(find commands core ctl daemon drivers protocol runtime -name '*.cpp' | sort)
fi
jobs=$(nproc)
printf '%s\n' "${files[@]}" |
  xargs -P "$jobs" -n 4 clang-tidy -p "$build" --quiet 2> /dev/null
echo "clang-tidy: ${#files[@]} files clean"
