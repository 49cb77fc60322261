#!/usr/bin/env python3
"""Markdown tables comparing BOPAH with the baselines from a `bopah bench random-mdp` summary.csv.

For every zeta and dataset size: BOPAH (each variant) against the best baseline cell in hindsight
(the best hyperparameter of the best baseline for that very cell, which flatters the baselines),
for the mean, the 10%-CVaR and the 1%-CVaR of the normalised performance.
Usage: scripts/figure3_table.py DIR/summary.csv [bopah-variant ...]
       scripts/figure3_table.py --defaults DIR/summary.csv   (baselines at their default hyperparameter)
"""
import csv
import sys
from collections import defaultdict



def defaults_table(path):
    """Mean / 10%-CVaR / 1%-CVaR of BOPAH and of each baseline at its default hyperparameter."""
    cols = [("bopah", "reference-D50"), ("bopah", "paper-D50"), ("basic-rl", "-"), ("ramdp", "kappa=0.003"),
            ("robust-mdp", "delta=0.1"), ("spibb", "n_wedge=5"), ("spibb-leq", "n_wedge=5")]
    cells = defaultdict(dict)
    for r in csv.DictReader(open(path)):
        cells[(float(r["zeta"]), int(r["n"]))][(r["algorithm"], r["hyperparameter"])] = r
    for zeta in sorted({z for z, _ in cells}, reverse=True):
        print(f"\nzeta = {zeta}: mean / 10%-CVaR / 1%-CVaR of the normalised performance\n")
        head = "| n | " + " | ".join(f"{a} {h}".replace(" -", "") for a, h in cols) + " |"
        print(head)
        print("|" + "---|" * (len(cols) + 1))
        for n in sorted(n for z, n in cells if z == zeta):
            row = cells[(zeta, n)]
            vals = []
            for c in cols:
                r = row.get(c)
                vals.append("-" if r is None else f"{float(r['mean']):.2f} / {float(r['cvar_10']):.2f} / {float(r['cvar_1']):.2f}")
            print(f"| {n} | " + " | ".join(vals) + " |")


def hindsight_table(path, variants):
    cells = defaultdict(list)
    for r in csv.DictReader(open(path)):
        cells[(float(r["zeta"]), int(r["n"]))].append(r)

    for zeta in sorted({z for z, _ in cells}, reverse=True):
        print(f"\nzeta = {zeta} (runs per cell: {cells[(zeta, min(n for z, n in cells if z == zeta))][0]['runs']})\n")
        head = "| n | metric | " + " | ".join(f"BOPAH {v}" for v in variants) + " | best baseline (hindsight) | BOPAH best ≥ baseline? |"
        print(head)
        print("|" + "---|" * (head.count("|") - 1))
        for n in sorted(n for z, n in cells if z == zeta):
            rows = cells[(zeta, n)]
            for metric, name in [("mean", "mean"), ("cvar_10", "10%-CVaR"), ("cvar_1", "1%-CVaR")]:
                bop = []
                for v in variants:
                    m = [r for r in rows if r["algorithm"] == "bopah" and r["hyperparameter"] == v]
                    bop.append(float(m[0][metric]) if m else float("nan"))
                base = [r for r in rows if r["algorithm"] != "bopah"]
                best = max(base, key=lambda r: float(r[metric]))
                b = float(best[metric])
                se = f" ± {float(best['standard_error']):.3f}" if metric == "mean" else ""
                verdict = "yes" if max(bop) >= b - 1e-12 else f"no ({max(bop) - b:+.3f})"
                cols = " | ".join(f"{x:.3f}" for x in bop)
                print(f"| {n} | {name} | {cols} | {b:.3f}{se} ({best['algorithm']} {best['hyperparameter']}) | {verdict} |")


if __name__ == "__main__":
    if sys.argv[1] == "--defaults":
        defaults_table(sys.argv[2])
    else:
        hindsight_table(sys.argv[1], sys.argv[2:] or ["reference-D50", "paper-D50"])
