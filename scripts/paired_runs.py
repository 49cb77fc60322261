#!/usr/bin/env python3
"""Runs of two protocol directories (`bench pendulum` / `bench mujoco` outputs) paired by seed:
for each algorithm label kept in both `runs/` folders (or the two labels given), per seed and
over the seeds, the final return by the mean action and by the best of 10, the mean over all
evaluations by the mean action, and where alpha ended (the mean of xi), with B minus A and its
standard error over the paired seeds. The two directories must hold the same behaviour data
(the `sha256` of their `behaviour.json`), which the script checks.
Usage: scripts/paired_runs.py A_DIR B_DIR [LABEL_A LABEL_B]
"""
import json
import pathlib
import statistics
import sys


def runs(directory):
    out = {}
    for path in sorted(pathlib.Path(directory, "runs").glob("*.json")):
        if path.name.endswith(".checkpoint.json"):
            continue
        record = json.loads(path.read_text())
        s = record["summary"]
        out[(s["algorithm"], s["seed"])] = record
    return out


def mean_se(values):
    m = statistics.mean(values)
    se = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else float("nan")
    return m, se


def measures(record):
    s = record["summary"]
    xi = s.get("xi")
    return {
        "final, mean action": s["final_mean_action_return"],
        "final, best of 10": s["final_best_of_n_return"],
        "all evaluations, mean action": statistics.mean(e["mean_action_return"] for e in s["evaluations"]),
        "mean xi": statistics.mean(xi) if xi else float("nan"),
    }


def main(a_dir, b_dir, label_a=None, label_b=None):
    data = [json.loads(pathlib.Path(d, "behaviour.json").read_text())["sha256"] for d in (a_dir, b_dir)]
    if data[0] != data[1]:
        sys.exit(f"the two directories hold different behaviour data ({data[0]} and {data[1]})")
    a, b = runs(a_dir), runs(b_dir)
    pairs = {}
    for (alg, seed), record in a.items():
        other = (label_b or alg, seed)
        if (label_a is None or alg == label_a) and other in b:
            pairs.setdefault((alg, other[0]), []).append((seed, measures(record), measures(b[other])))
    if not pairs:
        sys.exit("no run kept in both directories")
    print(f"A: {a_dir}, B: {b_dir}\n")
    print("| A | B | measure | seeds | A per seed | B per seed | B - A, mean ± s.e. |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for (la, lb), rows in sorted(pairs.items()):
        for key in rows[0][1]:
            places = 2 if key == "mean xi" else 1
            per = lambda i: " / ".join(f"{r[i][key]:.{places}f}" for r in rows)
            m, se = mean_se([r[2][key] - r[1][key] for r in rows])
            seeds = ", ".join(str(r[0]) for r in rows)
            print(f"| {la} | {lb} | {key} | {seeds} | {per(1)} | {per(2)} | {m:+.{places}f} ± {se:.{places}f} |")


if __name__ == "__main__":
    if len(sys.argv) not in (3, 5):
        sys.exit(__doc__)
    main(*sys.argv[1:])
