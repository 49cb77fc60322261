#!/usr/bin/env python3
"""The markdown table of the conservative valid critic's check: `examples/true_hypergradient_check.rs`
run with `{"valid_conservatism": beta}` and no Monte Carlo part (EPISODES 0), one file per beta,
beside the check's plain runs (beta 0, with the Monte Carlo true hypergradient), joined on
(alpha, seed) over the seeds that every file holds. With alpha frozen the valid critic does not
touch the actor, so all runs of one (alpha, seed) must have the same policy: the script checks
that their mean-action returns are equal to the last digit and stops if not.
Per alpha, over seeds: the true hypergradient, the valid critic's with beta 0 and with each beta,
how many seeds have it positive, and the valid critic's V(s_0) (means ± standard errors).
Usage: scripts/conservative_valid_table.py PLAIN.jsonl CONSERVATIVE.jsonl [CONSERVATIVE.jsonl ...]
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


def beta_of(runs):
    betas = {r["params"]["valid_conservatism"] for r in runs.values()}
    if len(betas) != 1:
        sys.exit(f"one beta per file, got {sorted(betas)}")
    return betas.pop()


def main(plain_path, *paths):
    plain = load(plain_path)
    columns = [(0, plain)] + [(beta_of(c), c) for c in map(load, paths)]
    keys = set.intersection(*(set(c) for _, c in columns[1:]))
    for key in keys:
        for beta, c in columns:
            if key not in c:
                sys.exit(f"alpha {key[0]} seed {key[1]}: no run with beta {beta:g}")
            if c[key]["return_mean_action"] != plain[key]["return_mean_action"]:
                sys.exit(f"alpha {key[0]} seed {key[1]}: the policies with beta 0 and {beta:g} differ")
    seeds = sorted({s for _, s in keys})
    print(f"Seeds {', '.join(map(str, seeds))}.\n")
    head = "| alpha | mean action (the same policy for every beta) | true hypergradient | > 0 |"
    for beta, _ in columns:
        head += f" valid critic's, beta {beta:g} | > 0 | V_valid(s_0), beta {beta:g} |"
    print(head)
    print("|" + " --- |" * (4 + 3 * len(columns)))
    for alpha in sorted({a for a, _ in keys}):
        ks = sorted(k for k in keys if k[0] == alpha)
        digits = 3 if alpha >= 10 else 2

        def cell(runs, key, places=digits):
            m, se = mean_se([r[key] for r in runs])
            return f"{m:.{places}f}" if len(runs) == 1 else f"{m:.{places}f} ± {se:.{places}f}"

        def up(runs, key):
            return f"{sum(r[key] > 0 for r in runs)} of {len(runs)}"

        p = [plain[k] for k in ks]
        row = f"| {alpha:g} | {cell(p, 'return_mean_action', 0)} | {cell(p, 'hypergradient_true')} " \
              f"| {up(p, 'hypergradient_true')} |"
        for _, c in columns:
            runs = [c[k] for k in ks]
            row += f" {cell(runs, 'hypergradient_valid_critic')} | {up(runs, 'hypergradient_valid_critic')} " \
                   f"| {cell(runs, 'valid_critic_value', 1)} |"
        print(row)


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(*sys.argv[1:])
