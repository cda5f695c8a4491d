#!/usr/bin/env bash
# The test binaries once more as a fresh clone without ../shared sees them:
# the fixtures folder pointed at an empty directory and CI unset. Every
# fixture test must skip (with its message) and the run must pass. Run after
# ./test.sh, which built everything this uses.
set -euo pipefail
cd "$(dirname "$0")/.."
empty=$(mktemp -d)
log=$(mktemp)
trap 'rm -rf "$empty" "$log"' EXIT
export MUSCLESPACE_SHARED=$empty MUSCLESPACE_SKIP_LOG=$log
unset CI
echo "== tests without fixtures (MUSCLESPACE_SHARED=$empty, CI unset)"
out=$(mktemp)
trap 'rm -rf "$empty" "$log" "$out"' EXIT
if ! cargo test --workspace --all-targets >"$out" 2>&1; then
  grep -E "^test |panicked|FAILED|^error" "$out" | grep -v " ok$" | tail -n 40
  echo "the Rust tests failed without fixtures"; exit 1
fi
grep -E "^test result" "$out"
rust_skips=$(wc -l <"$log")
echo "Rust: $rust_skips fixture skips:"
cut -f1 "$log" | sort | uniq -c
[ "$rust_skips" -gt 0 ] || { echo "no Rust test reported a fixture skip"; exit 1; }
py_report() {
  local out
  out=$("$@" -q -rs -p no:cacheprovider 2>&1) || { echo "$out"; echo "failed: $*"; exit 1; }
  echo "$out" | tail -n 25
  echo "$out" | tail -n 1 | grep -q "skipped" || { echo "no skipped test in: $*"; exit 1; }
}
py_report python3 -m pytest tests/tools
py_report target/pyvenv/bin/python -m pytest tests/python
py_report target/prepvenv/bin/python -m pytest tests/prepare
