#!/usr/bin/env bash
# Issue 16's Figure 4 protocol on a MuJoCo task (Hopper first), in the background and at the
# lowest priority: the project's SAC for 5x10^5 steps, 1,000 behaviour episodes (20% held out
# for AC-BOPAH's validation), then AC-BOPAH (reference profile, 20 centres), single-alpha
# AC-BOPAH, KLAC at alpha 1, BC, VAE-BC, BCQ and BEAR, 5 seeds x 300,000 steps, 10 evaluation
# episodes every 10,000 steps. It runs for days on 2 cores and resumes like scripts/figure2.sh:
# finished runs are kept in docs/results/figure4/TASK/runs, unfinished ones restart from their
# last checkpoint (commit both at the end of a session), so just run it again after a restart.
# Stop it with `pkill -f target/figure4-TASK/bopah` (SIGTERM): the run in flight checkpoints
# the step it is at (after its hypergradient under way) and the process exits; commit after that.
# The behaviour data are kept in the output folder too (behaviour.npz, behaviour.json): a later
# sitting on this machine reads them instead of training SAC again (about 6 minutes); a fresh
# clone trains it again, and the same seed gives the same file (the runs check its sha256).
#
#   scripts/figure4.sh [TASK]              start (or resume); log in target/figure4-TASK.log
#   scripts/figure4.sh [TASK] --kept-only  tables and plots from the kept runs, in the foreground
#   FIGURE4_JOBS=2 scripts/figure4.sh      runs in parallel (default 1, beside Figure 2)
#   PROTOCOL_FEATURES=avx512 scripts/figure4.sh   on gemm's AVX-512 kernels (scripts/background.sh)
set -euo pipefail
cd "$(dirname "$0")/.."
task=${1:-hopper-v4}
[ $# -gt 0 ] && shift
exec scripts/background.sh "figure4-$task" bench mujoco --env "$task" --episodes 1000 --behaviour-steps 500000 \
  --algorithms ac-bopah,ac-bopah-single,klac,bc,vae-bc,bcq,bear \
  --seeds 5 --steps 300000 --eval-interval 10000 --eval-episodes 10 --jobs "${FIGURE4_JOBS:-1}" \
  --out "docs/results/figure4/$task" "$@"
