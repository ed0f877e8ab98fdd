#!/usr/bin/env bash
# Runs every fuzz target (or those named) with libFuzzer, one after another, each until it has
# made FUZZ_RUNS executions (default 10 million) or SECONDS have passed, and prints a table: executions, executions per second, corpus size, crashes. Needs a nightly
# toolchain; installs cargo-fuzz when it is missing. Crashing inputs land in
# fuzz/artifacts/TARGET/; copy them to fuzz/regressions/TARGET/ (replayed by
# `cargo test -p flowssc-fuzzing`) once fixed.
#
#   fuzz/run.sh SECONDS [TARGET...]      # e.g. fuzz/run.sh 600
#   FUZZ_RUNS=1000000 fuzz/run.sh 60     # stop each target at a million executions
#   FUZZ_JOBS=2 fuzz/run.sh 600 png      # libFuzzer workers per target (default 1)
#   FUZZ_REPORT=report.json fuzz/run.sh 60   # the table as JSON too
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
seconds="${1:?usage: fuzz/run.sh SECONDS [TARGET...]}"
shift
jobs="${FUZZ_JOBS:-1}"
runs="${FUZZ_RUNS:-10000000}"
cd "$here"
if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
  echo "== installing cargo-fuzz" >&2
  cargo install cargo-fuzz --locked
fi
if [ "$#" -gt 0 ]; then targets=("$@"); else
  mapfile -t targets < <(sed -n 's/^name = "\(.*\)"$/\1/p' Cargo.toml | grep -v '^flowssc-fuzz$')
fi
echo "== building ${#targets[@]} targets (nightly, libFuzzer, -O with debug assertions)" >&2
cargo +nightly fuzz build -O --debug-assertions >&2
# The targets' scratch files go to a private directory removed at the end.
scratch="$(mktemp -d)"
trap 'rm -rf "$scratch"' EXIT
rows=()
# libFuzzer's -jobs mode forks workers that log to ./fuzz-N.log; only ask for it when wanted.
parallel=()
[ "$jobs" -gt 1 ] && parallel=(-jobs="$jobs" -workers="$jobs")
printf '%-14s %12s %8s %10s %8s %8s\n' target executions seconds exec/s corpus crashes
for t in "${targets[@]}"; do
  work="$here/target/corpus/$t"
  mkdir -p "$work" "$here/artifacts/$t"
  log="$here/target/fuzz-$t.log"
  set +e
  TMPDIR="$scratch" XDG_RUNTIME_DIR="$scratch" cargo +nightly fuzz run -O --debug-assertions "$t" \
    "$work" "$here/corpus/$t" -- -max_total_time="$seconds" -runs="$runs" -print_final_stats=1 \
    "${parallel[@]}" -rss_limit_mb=2048 -timeout=10 \
    -artifact_prefix="$here/artifacts/$t/" >"$log" 2>&1
  set -e
  # With -jobs, each worker writes fuzz-N.log in the current directory; sum them.
  logs=("$log")
  [ "$jobs" -gt 1 ] && logs+=(fuzz-*.log)
  execs=$(cat "${logs[@]}" | sed -n 's/^stat::number_of_executed_units: *//p' | awk '{s+=$1} END {print s+0}')
  crashes=$(find "$here/artifacts/$t" -type f | wc -l)
  corpus=$(find "$work" -type f | wc -l)
  took=$(sed -n 's/^stat::.*//; s/^Done [0-9]* runs in \([0-9]*\) second.*/\1/p' "$log" | tail -1)
  took="${took:-$seconds}"
  rate=$(awk -v e="$execs" -v s="$took" 'BEGIN {printf "%.0f", e / (s > 0 ? s : 1)}')
  [ "$jobs" -gt 1 ] && rm -f fuzz-*.log
  printf '%-14s %12s %8s %10s %8s %8s\n' "$t" "$execs" "$took" "$rate" "$corpus" "$crashes"
  rows+=("{\"target\":\"$t\",\"seconds\":$took,\"jobs\":$jobs,\"executions\":$execs,\"corpus\":$corpus,\"crashes\":$crashes}")
done
if [ -n "${FUZZ_REPORT:-}" ]; then
  (IFS=,; echo "[${rows[*]}]") >"$FUZZ_REPORT"
fi
