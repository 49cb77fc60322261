#!/usr/bin/env bash
# The conservative valid critic (job parameter `valid_conservatism`, docs/results.md "A
# conservative valid critic") on Figure 2's protocol and data (Pendulum: 200,000 steps, 30
# evaluation episodes every 10,000 steps), or on Figure 4's Hopper (300,000 steps, 10 episodes):
# AC-BOPAH or single-alpha AC-BOPAH with beta 10, 5 seeds (CONSERVATIVE_SEEDS), in the
# background and at the lowest priority; paired by seed with scripts/figure2.sh's or
# scripts/figure4.sh's plain runs (`bopah bench compare`). It resumes like scripts/figure2.sh: finished runs are kept in
# docs/results/conservative-valid/VARIANT-beta10/runs, unfinished ones restart from their last
# checkpoint. Stop it with `pkill -f target/conservative-VARIANT/bopah` (SIGTERM).
#
#   scripts/conservative_valid.sh VARIANT              start (or resume); log in target/conservative-VARIANT.log
#   scripts/conservative_valid.sh VARIANT --kept-only  tables and plots from the kept runs
# VARIANT: full, single (Pendulum), hopper-full, hopper-single.
set -euo pipefail
cd "$(dirname "$0")/.."
variant=${1:?full, single, hopper-full or hopper-single}
shift
case "$variant" in
  full | hopper-full) algorithm=ac-bopah ;;
  single | hopper-single) algorithm=ac-bopah-single ;;
  *) echo "the variant is full, single, hopper-full or hopper-single, not '$variant'" >&2; exit 2 ;;
esac
out="docs/results/conservative-valid/$variant-beta10"
case "$variant" in
  hopper-*)
    # Figure 4's Hopper data, from its protocol's folder where that has them.
    data=(--data-from docs/results/figure4/hopper-v4)
    protocol=(bench mujoco --env hopper-v4 --episodes 1000 --behaviour-steps 500000 --steps 300000
      --eval-episodes 10) ;;
  *)
    data=()
    protocol=(bench pendulum --behaviour-steps 7000 --steps 200000 --eval-episodes 30) ;;
esac
exec scripts/background.sh "${data[@]}" "conservative-$variant" "${protocol[@]}" \
  --algorithms "$algorithm" --params '{"valid_conservatism": 10}' \
  --seeds "${CONSERVATIVE_SEEDS:-5}" --eval-interval 10000 --jobs 1 --out "$out" "$@"
