#!/usr/bin/env bash
# `bopah bench klac-step` of two builds of one commit side by side on one core, alternated
# (default: 3 rounds), so that a kernel's speed-up is a ratio measured in one run:
#
#   scripts/bench_kernels.sh BIN_A BIN_B [ROUNDS] > kernels.jsonl
#
# Build the two first, e.g. the default build and `--features bench,avx512` (copy each
# target/release/bopah away before building the next). Each line: {"binary", "round", "report"}.
# Pause background protocols while it runs (kill -STOP / -CONT), or the figures are theirs too.
set -euo pipefail
a=$1
b=$2
rounds=${3:-3}
core=${BENCH_CORE:-1}
for r in $(seq 1 "$rounds"); do
  for bin in "$a" "$b"; do
    report=$(taskset -c "$core" "$bin" bench klac-step --steps 50 --repeats 3 --vae-warm-steps 0 --threads 1)
    printf '{"binary": "%s", "round": %d, "report": %s}\n' "$bin" "$r" "$report"
  done
done
