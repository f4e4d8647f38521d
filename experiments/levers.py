#!/usr/bin/env python3
"""Tables of experiments/learner_levers.sh: per-seed successes of every
policy, their mean, the standard deviation over seeds and the spread (best
seed minus worst), which the science issue's first gate bounds at 0.15."""
import json
import statistics
import sys
from pathlib import Path

out = Path(sys.argv[1])


def rate(label, task, sampling):
    p = out / f"{label}.{task}.{sampling}.json"
    if not p.exists():
        return None
    r = json.loads(p.read_text())
    return r["successes"] / r["trials"]


def row(name, rates):
    have = [r for r in rates if r is not None]
    cells = ", ".join("-" if r is None else f"{r:.2f}" for r in rates)
    if len(have) < 2:
        return f"| {name} | {cells} | - | - | - |"
    return (f"| {name} | {cells} | {statistics.mean(have):.2f} | "
            f"{statistics.stdev(have):.2f} | {max(have) - min(have):.2f} |")


seeds = [0, 1, 2]
head = "| policy | per seed | mean | SD over seeds | spread |\n| --- | --- | --- | --- | --- |"
print("## Sources: milk, 30 demos, own-task success (20 rollouts)\n")
print(head)
for e in [30, 60, 120]:
    for s in ["mode", "low-noise", "full"]:
        print(row(f"{e} epochs, {s}", [rate(f"src-e{e}-s{k}", "milk", s) for k in seeds]))
print("\n## Fine-tunes: 20 epochs at 1e-4 on ten target demos\n")
print(head)
for e in [60, 120]:
    for t in ["milk", "alphabet_soup", "orange_juice"]:
        for s in ["mode", "low-noise"]:
            print(row(f"{e}-epoch source -> {t}, {s}", [rate(f"ft-e{e}-s{k}-{t}", t, s) for k in seeds]))
            if t != "milk":
                print(row(f"  ... milk kept, {s}", [rate(f"ft-e{e}-s{k}-{t}", "milk", s) for k in seeds]))
