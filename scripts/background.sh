#!/usr/bin/env bash
# Run a resumable benchmark protocol of the freshly built target/release/bopah in the
# background and at the lowest priority, or in the foreground with --kept-only (tables and
# plots from the kept runs, nothing trained), with MuJoCo at hand (scripts/mujoco.sh). It builds
# the binary first (`--features bench,mujoco`, one build for every protocol). The protocol
# scripts (figure2.sh, figure4.sh, ablation.sh, conservative_valid.sh, gradient_penalty.sh)
# call this.
#
#   scripts/background.sh [--data-from DIR] NAME BOPAH_ARGS...
#
# PROTOCOL_FEATURES=avx512 (the environment): build with that feature too (gemm's AVX-512
# kernels, about 1.5x the default build's steps on a CPU with AVX-512F; the same arithmetic,
# other rounding). Each run records the kernels of its sittings (`matmul_kernels`). The
# behaviour data must come from the default build, so that every run of the protocol trains on
# the same file: with the feature this refuses where `--out` has no behaviour.npz yet (run the
# protocol once without it, `--kept-only` is enough, to write them).
#
# --data-from DIR: another protocol's folder whose behaviour data (behaviour.npz, behaviour.json)
# this one's `--out` folder takes where it has none: the same file either way (the data are
# seed 0's), and without them SAC trains again.
#
# With `--seeds A..B` (a share of the seeds, beside a process running the others) NAME becomes
# NAME-seeds-A-B. The binary is copied to target/NAME/bopah first, so that later builds do not
# replace it under the running protocol; the log is target/NAME.log. A protocol already running
# from that copy is left alone (and this refuses, naming its pid). Stop one with `pkill -f target/NAME/bopah`
# (SIGTERM): the run in flight checkpoints the step it is at, then the process exits.
set -euo pipefail
cd "$(dirname "$0")/.."
data_from=
if [ "${1:-}" = --data-from ]; then
  data_from=$2
  shift 2
fi
name=$1
shift
# The protocol's output folder (its `--out`).
out=
prev=
for a in "$@"; do
  [ "$prev" = --out ] && out=$a
  prev=$a
done
if [ -n "$data_from" ]; then
  [ -n "$out" ] || { echo "--data-from needs the protocol's --out" >&2; exit 2; }
  mkdir -p "$out"
  for f in behaviour.npz behaviour.json; do
    [ -f "$out/$f" ] || [ ! -f "$data_from/$f" ] || cp "$data_from/$f" "$out/$f"
  done
fi
# A share of a protocol's seeds (`--seeds A..B`) runs beside the rest under a name of its own.
prev=
for a in "$@"; do
  if [ "$prev" = --seeds ] && [[ "$a" == *..* ]]; then
    name="$name-seeds-${a/../-}"
  fi
  prev=$a
done
bin="target/$name/bopah"
kept_only=false
for a in "$@"; do
  [ "$a" = "--kept-only" ] && kept_only=true
done
if pid=$(pgrep -f "^([^ ]*/)?$bin " | head -1) && [ -n "$pid" ]; then
  if $kept_only; then
    exec scripts/mujoco.sh "$bin" "$@"
  fi
  echo "$name is already running as pid $pid (log: target/$name.log)" >&2
  exit 1
fi
features=bench,mujoco
if [ -n "${PROTOCOL_FEATURES:-}" ]; then
  features="$features,$PROTOCOL_FEATURES"
  if [ -z "$out" ] || [ ! -f "$out/behaviour.npz" ]; then
    echo "PROTOCOL_FEATURES=$PROTOCOL_FEATURES: ${out:-the --out folder} has no behaviour.npz; write it with the default build first (the same command without PROTOCOL_FEATURES, with --kept-only)" >&2
    exit 2
  fi
fi
scripts/mujoco.sh cargo build --release --features "$features" --bin bopah
mkdir -p "target/$name"
cp target/release/bopah "$bin"
if $kept_only; then
  exec scripts/mujoco.sh "$bin" "$@"
fi
setsid nohup nice -n 19 scripts/mujoco.sh "$bin" "$@" >>"target/$name.log" 2>&1 </dev/null &
pid=$!
# A session's own scheduling group (setsid) ignores plain nice against other groups: lower the
# group's weight too, where the kernel has autogroups (once setsid has made the new group).
sleep 1
[ -w "/proc/$pid/autogroup" ] && echo 19 >"/proc/$pid/autogroup" || true
echo "$name running as pid $pid; log: target/$name.log"
