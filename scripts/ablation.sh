#!/usr/bin/env bash
# Issue 12 §1's ablation on Pendulum-v1 (Figure 2's data), in the background and at the lowest
# priority: AC-BOPAH with every one of the authors' details beside one run per detail turned
# off, 3 seeds x 20,000 steps (the hypergradient every 50 steps after 10,000, over 10 validation
# trajectories), 30 evaluation episodes every 5,000 steps. 24 runs, about 20 minutes each on a
# core shared with another protocol. It resumes: finished runs are kept in
# docs/results/ablation/runs (commit them as they appear) and unfinished ones restart from their
# last checkpoint, so just run this script again after a restart. Stop it with
# `pkill -f target/ablation/bopah` (SIGTERM): the run in flight checkpoints the
# step it is at, then the process exits; commit after it has exited.
#
#   scripts/ablation.sh              start (or resume) in the background; log in target/ablation.log
#   scripts/ablation.sh --kept-only  tables from the kept runs, in the foreground
#   ABLATION_JOBS=2 scripts/ablation.sh  runs in parallel (default 1)
set -euo pipefail
cd "$(dirname "$0")/.."
exec scripts/background.sh ablation bench ablation --jobs "${ABLATION_JOBS:-1}" --out docs/results/ablation "$@"
