#!/usr/bin/env bash
# Checks (default) or applies (--fix) the project's .clang-format to every tracked C++
# file. scripts/test.sh runs the check first. Formulas that must keep their layout are
# fenced with // clang-format off / on.
#   scripts/format.sh [--fix]
set -euo pipefail
cd "$(dirname "$0")/.."
command -v clang-format > /dev/null ||
  { echo "format.sh: clang-format not found (scripts/install-deps.sh installs it)" >&2; exit 1; }
mode=check
case "${1:-}" in
  "") ;;
  --fix) mode=fix ;;
  -h|--help) sed -n '2,5p' "$0"; exit 0 ;;
  *) echo "format.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
esac
mapfile -t files < <(git ls-files '*.cpp' '*.h')
if [ "$mode" = fix ]; then
  clang-format -i "${files[@]}"
  exit 0
fi
bad=()
for f in "${files[@]}"; do
  clang-format --dry-run "$f" 2>&1 | grep -q "warning:" && bad+=("$f")
done
if [ ${#bad[@]} -gt 0 ]; then
  echo "format.sh: ${#bad[@]} file(s) differ from .clang-format (scripts/format.sh --fix):" >&2
  printf '  %s\n' "${bad[@]}" >&2
  exit 1
fi
echo "format.sh: ${#files[@]} files formatted"
