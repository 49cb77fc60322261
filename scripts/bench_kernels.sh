#!/usr/bin/env bash
# `bopah bench klac-step` of several builds side by side on one core, alternated round by round
# (default: 3 rounds), so that a speed-up is a ratio measured in one run:
#
#   ROUNDS=3 scripts/bench_kernels.sh BIN_A BIN_B [BIN_C ...] > steps.jsonl
#
# For a kernel, two builds of one commit: the default build and `--features bench,avx512` (copy
# each target/release/bopah away before building the next); for a baseline, an older commit's
# build (a binary whose klac-step has no --threads runs without it). Each line: {"binary",
# "round", "report"}. Pause background protocols while it runs (kill -STOP / -CONT), or the
# figures are theirs too.
set -euo pipefail
rounds=${ROUNDS:-3}
core=${BENCH_CORE:-1}
for r in $(seq 1 "$rounds"); do
  for bin in "$@"; do
    threads=()
    "$bin" bench klac-step --help | grep -q -- --threads && threads=(--threads 1)
    report=$(taskset -c "$core" "$bin" bench klac-step --steps 50 --repeats 3 --vae-warm-steps 0 "${threads[@]}")
    printf '{"binary": "%s", "round": %d, "report": %s}\n' "$bin" "$r" "$report"
  done
done
