#!/usr/bin/env bash
# Per-call cost and verdict rate of the C++ example controller (examples/controller.cpp) on the
# controller-scale bundle, for each kernel path and each per-call budget:
#
#   [FORESIGHT_PATHS="avx2 avx512-vnni"] core/ffi/examples/measure.sh [OUT_DIR] [SECONDS]
#
# FORESIGHT_PATHS lists the kernel paths (fs_kernels_name: scalar, avx2, avx-vnni-256,
# avx512-vnni, amx, or detect, the default: the fastest this CPU has without AMX); the controller
# sets each with fs_monitor_set_kernels, and a path this CPU cannot run is reported and skipped.
# Builds the staticlib in release (portable: no `-C target-cpu`), links the example with g++, and
# runs its 1 kHz loop (real sleeps) for SECONDS (default 10) per budget, from the smallest budget up until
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

paths="${FORESIGHT_PATHS:-detect}"

target="$out/target"
RUSTFLAGS="-C llvm-args=-x86-cmov-converter=false" CARGO_TARGET_DIR="$target" cargo build --quiet --release -p foresight-ffi --lib
g++ -std=c++17 -O2 -I core/ffi/include core/ffi/examples/controller.cpp "$target/release/libforesight_ffi.a" \
  -lpthread -ldl -lm -o "$out/controller"
summary=""
for path in $paths; do
  echo "== $path"
  status=0
  "$out/controller" "$bundle" --seconds 0.01 --budget 1 --kernels "$path" > /dev/null || status=$?
  if [ "$status" = 3 ]; then
    echo "skipped: this CPU cannot run $path"
    summary+="$path: skipped (not available on this CPU)"$'\n'
    continue
  fi
  [ "$status" = 0 ] || exit "$status"
  best_wall="" best_cpu=""
  for b in $budgets; do
    report="$("$out/controller" "$bundle" --seconds "$seconds" --budget "$b" --kernels "$path")"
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
