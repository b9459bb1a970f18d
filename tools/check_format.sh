#!/usr/bin/env bash
# Fails when a C++ source differs from .clang-format, naming each file (the suite runs this as
# style.ClangFormatClean). `tools/check_format.sh --fix` formats them in place instead.
set -euo pipefail
cd "$(dirname "$0")/.."
mapfile -t files < <(find bench commands core ctl daemon drivers protocol runtime tests tools \
  \( -name '*.cpp' -o -name '*.h' \) -not -path '*/fuzz_corpus/*' | sort)
if [ "${1:-}" = "--fix" ]; then
  clang-format -i "${files[@]}"
  exit 0
fi
# One clang-format process for every file (one per file costs a process start each); only
# when that fails, one per file, to name them.
if clang-format --dry-run --Werror "${files[@]}" > /dev/null 2>&1; then
  echo "${#files[@]} files formatted as .clang-format says"
  exit 0
fi
bad=()
for f in "${files[@]}"; do
  clang-format --dry-run --Werror "$f" > /dev/null 2>&1 || bad+=("$f")
done
if [ ${#bad[@]} -gt 0 ]; then
  printf '%s\n' "not formatted as .clang-format says (tools/check_format.sh --fix):" "${bad[@]}"
else
  echo "clang-format failed on the whole set but on no single file: run it by hand to see why"
fi
exit 1
