#!/usr/bin/env bash
# Issue 12's Figure 2 protocol on Pendulum-v1, in the background and at the lowest priority:
# AC-BOPAH (reference profile, 10 centres), single-alpha AC-BOPAH, KLAC at alpha 1 and 10, BC,
# VAE-BC, BCQ and BEAR, 5 seeds x 200,000 steps, 30 evaluation episodes every 10,000 steps.
# It runs for days on 2 cores. It resumes: finished runs are kept in docs/results/figure2/runs
# (commit them as they appear) and unfinished ones restart from their last checkpoint, so just
# run this script again after a restart. The checkpoints of the runs in flight are committed
# too, once, at the end of a session (git add docs/results/figure2/runs): a later session may
# start on a new machine, where an uncommitted checkpoint is lost. Only once: every version of a
# 14 MB checkpoint counts against the session's submission limit (scripts/submission_size.sh). Stop it with
# `pkill -f target/figure2/bopah` (SIGTERM): the run in flight checkpoints the step
# it is at, then the process exits (within a minute), so nothing is lost; commit after it has exited.
# With --kept-only it writes the tables and plots from the finished runs and trains nothing.
#
#   scripts/figure2.sh              start (or resume) in the background; log in target/figure2.log
#   scripts/figure2.sh --kept-only  tables and plots from the kept runs, in the foreground
#   FIGURE2_JOBS=2 scripts/figure2.sh  runs in parallel (default 1, beside Figure 4's one)
set -euo pipefail
cd "$(dirname "$0")/.."
exec scripts/background.sh figure2 bench pendulum --behaviour-steps 7000 \
  --algorithms ac-bopah,ac-bopah-single,klac,bc,vae-bc,bcq,bear --klac-alphas 1,10 \
  --seeds 5 --steps 200000 --eval-interval 10000 --eval-episodes 30 --jobs "${FIGURE2_JOBS:-1}" \
  --out docs/results/figure2 "$@"
