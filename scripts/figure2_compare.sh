#!/usr/bin/env bash
# Figure 2 at the jobs' defaults, as far as the kept runs go: AC-BOPAH and single-alpha AC-BOPAH
# (lipschitz 300 + valid_conservatism 10, docs/results/gradient-penalty/lipschitz-300-beta10),
# KLAC at alpha 100 (its default), 10 and 1 (lipschitz 300, .../lipschitz-300), and BC, VAE-BC,
# BCQ and BEAR (no gradient penalty, so Figure 2's own runs, docs/results/figure2), all on the
# same behaviour data; AC-BOPAH minus each paired by seed (`bopah bench compare`). Writes
# docs/results/gradient-penalty/figure2-compare.{md,json}; trains nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/mujoco.sh cargo build --release --features bench,mujoco --bin bopah
gp=docs/results/gradient-penalty
f2=docs/results/figure2
scripts/mujoco.sh target/release/bopah bench compare \
  --run "ac-bopah=$gp/lipschitz-300-beta10:ac-bopah" \
  --run "ac-bopah-single=$gp/lipschitz-300-beta10:ac-bopah-single" \
  --run "klac-alpha-100=$gp/lipschitz-300:klac" \
  --run "klac-alpha-10=$gp/lipschitz-300:klac-alpha-10" \
  --run "klac-alpha-1=$gp/lipschitz-300:klac-alpha-1" \
  --run "bc=$f2:bc" --run "vae-bc=$f2:vae-bc" --run "bcq=$f2:bcq" --run "bear=$f2:bear" \
  --reference ac-bopah --out "$gp/figure2-compare.json" >"$gp/figure2-compare.md"
echo "wrote $gp/figure2-compare.md"
