#!/usr/bin/env bash
# Per-call cost and verdict rate of the C++ example controller (examples/controller.cpp) on the
# controller-scale bundle, for each SIMD path this CPU runs and each per-call budget:
#
#   core/ffi/examples/measure.sh [OUT_DIR] [SECONDS]
#
# Builds the staticlib in release once per path (the core picks its kernels at compile time;
# RUSTFLAGS replaces the workspace's target-cpu=native), links the example with g++, and runs its
# 1 kHz loop (real sleeps) for SECONDS (default 10) per budget, from the smallest budget up until
# the worst call's CPU time reaches 100 us. Prints one line per run and the largest budget whose
# worst call stayed under 100 us, by wall clock (includes the OS running other work in between)
# and by the thread's CPU time (the monitor's own cost). Timings are wall-clock on whatever else
# the machine is doing: run it on an idle machine for figures to quote.
set -euo pipefail
cd "$(dirname "$0")/../../.."
out="${1:-target/ffi-measure}"
seconds="${2:-10}"
mkdir -p "$out"
out="$(cd "$out" && pwd)"
budgets="${FORESIGHT_BUDGETS:-1 2 4 6 8 12 16 24 32 48 64}"

bundle="$out/controller.fsgt"
[ -s "$bundle" ] || cargo run --quiet --release -p foresight-ffi --example write_controller_bundle -- "$bundle"

no_cmov="-C llvm-args=-x86-cmov-converter=false"
declare -A flags=(
  [scalar]="$no_cmov"
  [avx2]="-C target-feature=+avx2 $no_cmov"
  [avx-vnni-256]="-C target-feature=+avx2,+avxvnni $no_cmov"
  [avx512-vnni]="-C target-feature=+avx512f,+avx512bw,+avx512vl,+avx512vnni $no_cmov"
)
declare -A cpu=([scalar]=sse2 [avx2]=avx2 [avx-vnni-256]=avx_vnni [avx512-vnni]=avx512_vnni)
paths="${FORESIGHT_PATHS:-scalar avx2 avx-vnni-256 avx512-vnni}"

summary=""
for path in $paths; do
  if ! grep -qw "${cpu[$path]}" /proc/cpuinfo; then
    echo "== $path: not on this CPU, skipped"
    continue
  fi
  echo "== $path"
  target="$out/target-$path"
  RUSTFLAGS="${flags[$path]}" CARGO_TARGET_DIR="$target" cargo build --quiet --release -p foresight-ffi --lib
  g++ -std=c++17 -O2 -I core/ffi/include core/ffi/examples/controller.cpp "$target/release/libforesight_ffi.a" \
    -lpthread -ldl -lm -o "$out/controller-$path"
  best_wall="" best_cpu=""
  for b in $budgets; do
    report="$("$out/controller-$path" "$bundle" --seconds "$seconds" --budget "$b")"
    cost="$(grep '^per-call cost' <<< "$report")"
    cpu="$(grep '^per-call CPU' <<< "$report")"
    verdicts="$(grep '^verdicts' <<< "$report" | sed -E 's/ \(([0-9.]+) per second of loop time.*/ (\1 per s)/')"
    echo "budget $b: wall ${cost#per-call cost (us): } | CPU ${cpu#per-call CPU time (us): } | ${verdicts}"
    worst="$(sed -E 's/.*worst ([0-9.]+) .*/\1/' <<< "$cost")"
    worst_cpu="$(sed -E 's/.*worst ([0-9.]+)$/\1/' <<< "$cpu")"
    if awk -v w="$worst" 'BEGIN { exit !(w < 100) }'; then best_wall="$b: $verdicts"; fi
    if awk -v w="$worst_cpu" 'BEGIN { exit !(w < 100) }'; then
      best_cpu="$b: $verdicts"
    else
      break # a larger budget only costs more per call
    fi
  done
  summary+="$path: largest budget with worst wall-clock call < 100 us = ${best_wall:-none}"$'\n'
  summary+="$path: largest budget with worst CPU time per call < 100 us = ${best_cpu:-none}"$'\n'
done
echo "== summary"
printf '%s' "$summary"
