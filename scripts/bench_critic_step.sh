#!/usr/bin/env bash
# The critic-step benchmark beside the JAX peer, both pinned to core 0 and single-threaded:
#   scripts/bench_critic_step.sh [IN_DIM HIDDEN BATCH]
# The peer is bench/peers/jax_critic_step.py; creates .peer-venv with jax and optax if missing.
set -euo pipefail
cd "$(dirname "$0")/.."
IN=${1:-23}; HID=${2:-100}; B=${3:-64}
PEER=bench/peers/jax_critic_step.py
if [ ! -x .peer-venv/bin/python ]; then
  python3 -m venv .peer-venv && .peer-venv/bin/pip install -q jax optax
fi
cargo build --release --quiet
for round in 1 2 3; do
  RAYON_NUM_THREADS=1 taskset -c 0 target/release/bopah bench critic-step --in-dim "$IN" --hidden "$HID" --batch "$B"
  taskset -c 0 .peer-venv/bin/python "$PEER" --in-dim "$IN" --hidden "$HID" --batch "$B" --steps 5000
done
