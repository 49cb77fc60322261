#!/usr/bin/env bash
# The conservative valid critic (job parameter `valid_conservatism`, docs/results.md "A
# conservative valid critic") on Figure 2's protocol and data: AC-BOPAH or single-alpha AC-BOPAH
# with beta 10, 5 seeds x 200,000 steps, 30 evaluation episodes every 10,000 steps, in the
# background and at the lowest priority; paired by seed with scripts/figure2.sh's plain runs
# (scripts/paired_runs.py). It resumes like scripts/figure2.sh: finished runs are kept in
# docs/results/conservative-valid/VARIANT-beta10/runs, unfinished ones restart from their last
# checkpoint. Stop it with `pkill -f target/conservative-VARIANT/bopah` (SIGTERM).
#
#   scripts/conservative_valid.sh full|single              start (or resume); log in target/conservative-VARIANT.log
#   scripts/conservative_valid.sh full|single --kept-only  tables and plots from the kept runs
set -euo pipefail
cd "$(dirname "$0")/.."
variant=${1:?full or single}
shift
case "$variant" in
  full) algorithm=ac-bopah ;;
  single) algorithm=ac-bopah-single ;;
  *) echo "the variant is full or single, not '$variant'" >&2; exit 2 ;;
esac
scripts/mujoco.sh cargo build --release --features bench,mujoco --bin bopah
exec scripts/background.sh "conservative-$variant" bench pendulum --behaviour-steps 7000 \
  --algorithms "$algorithm" --params '{"valid_conservatism": 10}' \
  --seeds 5 --steps 200000 --eval-interval 10000 --eval-episodes 30 --jobs 1 \
  --out "docs/results/conservative-valid/$variant-beta10" "$@"
