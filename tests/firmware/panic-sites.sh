#!/bin/sh
# Lists the source lines that still reach a panic in the fw build (run when fw-no-panic does not
# link). Builds fw-no-std with line tables, then prints, for every instruction that calls or jumps
# to a panic call site, the last source line of ours objdump attributes to it ("branch to it
# from" lines are the checks that can fail; "panic call after" lines only say where the compiler
# placed the shared panic call).
set -eu
cd "$(dirname "$0")"
: "${CARGO_TARGET_DIR:=$(pwd)/target}"
export CARGO_TARGET_DIR
CARGO_PROFILE_FW_DEBUG=line-tables-only cargo build --offline --profile fw --bin fw-no-std
asm=$(mktemp)
objdump -d -l -C --no-show-raw-insn "$CARGO_TARGET_DIR/fw/fw-no-std" > "$asm"
# Pass 1: addresses of instructions that call core::panicking::*; pass 2: who gets there.
awk '
    NR == FNR {
        if ($0 ~ /(call|jmp)[ \t]+[0-9a-f]+ <core::panicking::/) { a = $1; sub(":", "", a); site[a] = 1 }
        next
    }
    /^\// { if ($0 !~ /^\/rustc\//) src = $0 }
    /^[ \t]+[0-9a-f]+:/ {
        a = $1; sub(":", "", a)
        if (a in site) print "panic call after " src
        n = split($0, f, /[ \t]+/)
        for (i = 1; i <= n; i++) if (f[i] in site && $0 ~ /[ \t]j[a-z]+[ \t]/) print "branch to it from " src
    }
' "$asm" "$asm" | sort | uniq -c | sort -rn
rm -f "$asm"
