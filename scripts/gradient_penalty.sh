#!/usr/bin/env bash
# Figure 2's protocol for the KLAC family with the gradient penalty loosened to Lipschitz 300
# (docs/results.md "The gradient penalty"): AC-BOPAH, single-alpha AC-BOPAH and KLAC at alpha
# 1, 10 and 100 on Figure 2's Pendulum data, 5 seeds (GRADIENT_PENALTY_SEEDS: a count, or A..B
# for a share run beside another process, as target/NAME-seeds-A-B) x 200,000 steps,
# 30 evaluation episodes every 10,000 steps, two runs at a time, in the background and at the
# lowest priority. At the authors' Lipschitz 30 the penalty binds on every sample of Pendulum's
# reward critic; the baselines (BC, VAE-BC, BCQ, BEAR) have no such penalty, and their runs in
# docs/results/figure2 are on the same data. It resumes like scripts/figure2.sh: finished runs
# are kept in docs/results/gradient-penalty/lipschitz-300/runs, unfinished ones restart from
# their last checkpoint (commit both at the end of a session). Stop it with
# `pkill -f target/gradient-penalty/bopah` (SIGTERM).
#
#   scripts/gradient_penalty.sh              start (or resume); log in target/gradient-penalty.log
#   scripts/gradient_penalty.sh --kept-only  tables and plots from the kept runs
#   scripts/gradient_penalty.sh conservative [--kept-only]  AC-BOPAH and single-alpha with
#       valid_conservatism 10 as well (docs/results/gradient-penalty/lipschitz-300-beta10): at
#       lipschitz 300 alone the valid critic still points alpha below the return's peak
set -euo pipefail
cd "$(dirname "$0")/.."
name=gradient-penalty
out=docs/results/gradient-penalty/lipschitz-300
algorithms=ac-bopah,ac-bopah-single,klac
klac=(--klac-alphas 1,10)
params='{"lipschitz": 300}'
if [ "${1:-}" = conservative ]; then
  shift
  name=gradient-penalty-conservative
  out=docs/results/gradient-penalty/lipschitz-300-beta10
  algorithms=ac-bopah-single,ac-bopah
  klac=()
  params='{"lipschitz": 300, "valid_conservatism": 10}'
fi
# Figure 2's data where this machine has them.
exec scripts/background.sh --data-from docs/results/figure2 "$name" bench pendulum --behaviour-steps 7000 \
  --algorithms "$algorithms" "${klac[@]}" --params "$params" \
  --seeds "${GRADIENT_PENALTY_SEEDS:-5}" --steps 200000 --eval-interval 10000 --eval-episodes 30 \
  --jobs "${GRADIENT_PENALTY_JOBS:-2}" --out "$out" "$@"
