#!/usr/bin/env python3
"""The table of experiments/seed_agreement.sh.

Reads OUT/{task}-{arm}-s{seed}.json (`ata-worker eval --json`) and prints,
per source and arm, the per-seed success rates, their spread (best seed
minus worst: the learner's gate asks at most 0.15) and the SD between seeds
beyond rollout noise: sqrt(max(0, var over seeds - mean binomial variance
p(1-p)/n)), the part of the disagreement that retraining, not the finite
number of rollouts, makes. Then per arm: the largest spread, how many
sources meet the gate, the mean excess SD, and the sources at 0.8 or more.
Last, each arm against the first one named, paired by training seed: per
seed the mean over the tasks of the difference in success, then its mean
over the seeds with a t interval (the seed is the replicate).

Usage: seed_agreement.py OUT ARM... [--also DIR]...
(--also: more directories to read results from, after OUT: an arm of an
earlier study compared with this one's.)"""
import argparse
import json
import math
import statistics
from pathlib import Path

parser = argparse.ArgumentParser()
parser.add_argument("out", type=Path)
parser.add_argument("arms", nargs="+")
parser.add_argument("--tasks", default="alphabet_soup,milk,butter,tomato_sauce,orange_juice")
parser.add_argument("--seeds", default="0,1,2")
parser.add_argument("--also", type=Path, action="append", default=[])
args = parser.parse_args()
seeds = [int(s) for s in args.seeds.split(",")]


def result(label):
    for d in [args.out, *args.also]:
        p = d / f"{label}.json"
        if p.exists():
            r = json.loads(p.read_text())
            return r["successes"], r["trials"]
    return None


def excess_sd(results):
    rates = [k / n for k, n in results]
    var = statistics.variance(rates)
    noise = statistics.mean(p * (1 - p) / n for p, (_, n) in zip(rates, results))
    return math.sqrt(max(0.0, var - noise))


print("| task | arm | per seed | mean | spread | SD between seeds beyond rollout noise |")
print("| --- | --- | --- | --- | --- | --- |")
per_arm = {a: [] for a in args.arms}
for t in args.tasks.split(","):
    for arm in args.arms:
        got = [result(f"{t}-{arm}-s{s}") for s in seeds]
        have = [g for g in got if g is not None]
        if len(have) < 2:
            continue
        rates = [k / n for k, n in have]
        spread = max(rates) - min(rates)
        ex = excess_sd(have)
        per_arm[arm].append((spread, ex, rates))
        shown = ", ".join("-" if g is None else f"{g[0] / g[1]:.2f}" for g in got)
        print(f"| {t} | {arm} | {shown} | {statistics.mean(rates):.2f} | {spread:.2f} | {ex:.3f} |")

print()
print("| arm | sources | largest spread | spread at most 0.15 | mean excess SD | policies at 0.8 or more |")
print("| --- | --- | --- | --- | --- | --- |")
for arm, rows in per_arm.items():
    if not rows:
        continue
    spreads = [r[0] for r in rows]
    rates = [x for r in rows for x in r[2]]
    print(f"| {arm} | {len(rows)} | {max(spreads):.2f} | {sum(s <= 0.15 + 1e-9 for s in spreads)} of {len(rows)} | "
          f"{statistics.mean(r[1] for r in rows):.3f} | {sum(x >= 0.8 for x in rates)} of {len(rates)} |")

T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}
base = args.arms[0]
tasks = args.tasks.split(",")
lines = []
for arm in args.arms[1:]:
    diffs = []
    for s in seeds:
        pairs = [(result(f"{t}-{arm}-s{s}"), result(f"{t}-{base}-s{s}")) for t in tasks]
        if any(a is None or b is None for a, b in pairs):
            continue
        diffs.append(statistics.mean(a[0] / a[1] - b[0] / b[1] for a, b in pairs))
    if len(diffs) < 2:
        continue
    m = statistics.mean(diffs)
    h = T975[len(diffs) - 1] * statistics.stdev(diffs) / math.sqrt(len(diffs))
    shown = ", ".join(f"{d:+.3f}" for d in diffs)
    lines.append(f"| {arm} - {base} | {len(diffs)} | {shown} | {m:+.3f} [{m - h:+.3f}, {m + h:+.3f}] |")
if lines:
    print()
    print("| paired by seed | seeds | per seed (mean over tasks) | mean [t 95%] |")
    print("| --- | --- | --- | --- |")
    print("\n".join(lines))
