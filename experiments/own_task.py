#!/usr/bin/env python3
"""Own-task success of sources trained under several arms, per training
seed: the table of experiments/learner_arms.sh.
Reads OUT/{task}-{arm}-s{seed}.{acting}.json (`ata-worker eval --json`) and
prints per task, arm and acting rule the per-seed rates, their mean, SD
over seeds and spread (best seed minus worst), then each arm pooled.

Usage: own_task.py OUT ARM... [--acting mode,low-noise]"""
import argparse
import json
import statistics
from pathlib import Path

parser = argparse.ArgumentParser()
parser.add_argument("out", type=Path)
parser.add_argument("arms", nargs="+")
parser.add_argument("--acting", default="mode,low-noise")
parser.add_argument("--tasks", default="alphabet_soup,milk,tomato_sauce,orange_juice")
parser.add_argument("--seeds", default="0,1,2")
args = parser.parse_args()
acting = args.acting.split(",")
seeds = [int(s) for s in args.seeds.split(",")]


def rate(label, sampling):
    p = args.out / f"{label}.{sampling}.json"
    if not p.exists():
        return None
    r = json.loads(p.read_text())
    return r["successes"] / r["trials"]


print("| task | arm | acting | per seed | mean | SD | spread |")
print("| --- | --- | --- | --- | --- | --- | --- |")
pooled = {}
for t in args.tasks.split(","):
    for arm in args.arms:
        for m in acting:
            rates = [rate(f"{t}-{arm}-s{s}", m) for s in seeds]
            have = [r for r in rates if r is not None]
            pooled.setdefault((arm, m), []).extend(have)
            cells = ", ".join("-" if r is None else f"{r:.2f}" for r in rates)
            if len(have) < 2:
                print(f"| {t} | {arm} | {m} | {cells} | - | - | - |")
                continue
            print(f"| {t} | {arm} | {m} | {cells} | {statistics.mean(have):.2f} | "
                  f"{statistics.stdev(have):.2f} | {max(have) - min(have):.2f} |")
print()
print("| arm | acting | sources | mean | at least 0.8 |")
print("| --- | --- | --- | --- | --- |")
for (arm, m), rs in pooled.items():
    if rs:
        print(f"| {arm} | {m} | {len(rs)} | {statistics.mean(rs):.2f} | "
              f"{sum(r >= 0.8 for r in rs)} of {len(rs)} |")
