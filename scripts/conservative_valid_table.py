#!/usr/bin/env python3
"""The markdown table of the conservative valid critic's check: `examples/true_hypergradient_check.rs`
run with `{"valid_conservatism": beta}` and no Monte Carlo part (EPISODES 0), beside the check's
plain runs (beta 0, with the Monte Carlo true hypergradient), joined on (alpha, seed). With alpha
frozen the valid critic does not touch the actor, so both runs' policies must be the same: the
script checks that their mean-action returns are equal to the last digit and stops if not.
Per alpha, over seeds: the true hypergradient, the valid critic's with beta 0 and with beta, how
many seeds have each sign, and the valid critic's V(s_0) both ways (means ± standard errors).
Usage: scripts/conservative_valid_table.py PLAIN.jsonl CONSERVATIVE.jsonl
"""
import json
import statistics
import sys


def mean_se(values):
    m = statistics.mean(values)
    se = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else float("nan")
    return m, se


def load(path):
    return {(r["alpha"], r["seed"]): r for r in (json.loads(l) for l in open(path) if l.strip())}


def main(plain_path, conservative_path):
    plain, conservative = load(plain_path), load(conservative_path)
    betas = {r["params"]["valid_conservatism"] for r in conservative.values()}
    if len(betas) != 1:
        sys.exit(f"one beta per file, got {sorted(betas)}")
    beta = betas.pop()
    for key, r in conservative.items():
        if key not in plain:
            sys.exit(f"alpha {key[0]} seed {key[1]}: no plain run to pair with")
        if r["return_mean_action"] != plain[key]["return_mean_action"]:
            sys.exit(f"alpha {key[0]} seed {key[1]}: the policies differ")
    print(f"| alpha | seeds | mean action (same policy both ways) | true hypergradient | > 0 "
          f"| valid critic's, beta 0 | > 0 | valid critic's, beta {beta:g} | > 0 "
          f"| V_valid(s_0), beta 0 | V_valid(s_0), beta {beta:g} |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for alpha in sorted({a for a, _ in conservative}):
        keys = sorted(k for k in conservative if k[0] == alpha)
        p = [plain[k] for k in keys]
        c = [conservative[k] for k in keys]
        digits = 3 if alpha >= 10 else 2

        def cell(runs, key, places=digits):
            m, se = mean_se([r[key] for r in runs])
            return f"{m:.{places}f} ± {se:.{places}f}"

        def up(runs, key):
            return f"{sum(r[key] > 0 for r in runs)} of {len(runs)}"

        true = [r for r in p if r.get("hypergradient_true") is not None]
        print(f"| {alpha:g} | {len(keys)} | {cell(p, 'return_mean_action', 0)} "
              f"| {cell(true, 'hypergradient_true')} | {up(true, 'hypergradient_true')} "
              f"| {cell(p, 'hypergradient_valid_critic')} | {up(p, 'hypergradient_valid_critic')} "
              f"| {cell(c, 'hypergradient_valid_critic')} | {up(c, 'hypergradient_valid_critic')} "
              f"| {cell(p, 'valid_critic_value', 1)} | {cell(c, 'valid_critic_value', 1)} |")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
