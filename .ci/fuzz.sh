#!/usr/bin/env bash
# Runs each libFuzzer target in fuzz/ (cargo-fuzz, from crates.io) for SECONDS (default
# 60) on the committed seeds in fuzz/seeds/<target>/, in a working corpus that is not
# committed. Fails on any crash, timeout, leak or out-of-memory; prints the executions.
# cargo-fuzz asks rustc for unstable flags (the sanitizer, coverage instrumentation):
# RUSTC_BOOTSTRAP=1 lets the machine's one (stable) toolchain take them.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-60}
export RUSTC_BOOTSTRAP=1
export LSAN_OPTIONS="suppressions=$PWD/fuzz/lsan.supp:print_suppressions=0"
if ! cargo fuzz --version > /dev/null 2>&1; then
  cargo install cargo-fuzz --locked --version 0.13.2
fi
cargo fuzz build -O
for target in tar multipart photron cine job_spec; do
  mkdir -p "fuzz/corpus/$target"
  log="fuzz/artifacts/$target.log"
  mkdir -p fuzz/artifacts
  echo "-- fuzz $target for $seconds s"
  if ! cargo fuzz run -O "$target" "fuzz/corpus/$target" "fuzz/seeds/$target" -- \
    -max_total_time="$seconds" -seed=1 -timeout=20 -rss_limit_mb=2048 -print_final_stats=1 \
    > "$log" 2>&1; then
    grep -v "^#[0-9]" "$log" | tail -c 8000
    echo "fuzz target $target failed; the input is under fuzz/artifacts/$target/"
    exit 1
  fi
  grep -E "stat::number_of_executed_units|stat::peak_rss_mb|stat::new_units_added" "$log" \
    | sed "s/^/  /"
done
