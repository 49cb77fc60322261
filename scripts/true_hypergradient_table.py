#!/usr/bin/env python3
"""The markdown table of `examples/true_hypergradient_check.rs`'s output: per alpha, over seeds,
the returns, the true hypergradient (eq. 17 with a Monte Carlo Q^pi), the valid critic's, the
one the two critics would give if they agreed, and the correlation of the reward critic with
the Monte Carlo Q^pi (means ± standard errors over seeds; the per-seed true hypergradients with
their Monte Carlo standard errors).
Usage: scripts/true_hypergradient_table.py docs/results/true-hypergradient/runs.jsonl
"""
import json
import statistics
import sys


def mean_se(values):
    m = statistics.mean(values)
    se = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else float("nan")
    return m, se


def main(path):
    rows = [json.loads(line) for line in open(path) if line.strip()]
    print("| alpha | seeds | sampled return | mean action | true hypergradient, per seed "
          "| true, mean ± s.e. | > 0 | valid critic's | < 0 | if the critics agreed "
          "(-Var/alpha^2) | corr(Q_r LCB, MC Q^pi) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for alpha in sorted({r["alpha"] for r in rows}):
        runs = [r for r in rows if r["alpha"] == alpha]
        digits = 3 if alpha >= 10 else 2

        def cell(key, places=digits):
            m, se = mean_se([r[key] for r in runs])
            return f"{m:.{places}f} ± {se:.{places}f}"

        per_seed = " / ".join(
            f"{r['hypergradient_true']:.3g} ± {r['hypergradient_true_se']:.2g}" for r in runs)
        up = sum(r["hypergradient_true"] > 0 for r in runs)
        down = sum(r["hypergradient_valid_critic"] < 0 for r in runs)
        print(f"| {alpha:g} | {len(runs)} | {cell('return_sampled', 0)} "
              f"| {cell('return_mean_action', 0)} | {per_seed} | {cell('hypergradient_true')} "
              f"| {up} of {len(runs)} | {cell('hypergradient_valid_critic')} | {down} of {len(runs)} "
              f"| {cell('hypergradient_if_critics_agreed')} | {cell('corr_reward_critic_true_q', 3)} |")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
