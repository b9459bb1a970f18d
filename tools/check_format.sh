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
bad=()
for f in "${files[@]}"; do
  clang-format --dry-run --Werror "$f" > /dev/null 2>&1 || bad+=("$f")
done
if [ ${#bad[@]} -gt 0 ]; then
  printf '%s\n' "not formatted as .clang-format says (tools/check_format.sh --fix):" "${bad[@]}"
  exit 1
fi
echo "${#files[@]} files formatted as .clang-format says"
