#!/usr/bin/env python3
"""Rollouts or seeds: what makes a transfer matrix unrepeatable?

Takes two runs of the same policies that differ only in rollouts per
evaluation: a run and its re-evaluation with more rollouts made by
`ata run --reuse` (experiments/within_spot_200.toml against the within-spot
run). An evaluation job's episodes are seeded by the job and the trial
index, and the policy acts the mixture's mode, so the first n trials of the
longer evaluation are the shorter one's episodes again; the rest are fresh.
Checked here: no evaluation of the longer run has fewer successes than the
shorter one, or more than the shorter one's plus its extra trials.

Then, over the off-diagonal transfer cells (source != target, both among
the run's tasks), each seed's matrix double-centred (the additive source
and target effects removed by least squares, so only which source suits
which target is left):

- rollout reliability: per seed, Spearman's rho between the shorter run's
  cells and the same policies' fresh episodes only. How repeatable is one
  policy's cell, when only the rollouts change?
- seed test-retest: Spearman's rho between two seeds' matrices, mean over
  seed pairs, at each run's rollouts. How repeatable is the structure,
  when the training seed changes?
- the cells' SD between seeds beyond their binomial rollout noise.

Usage: experiments/rollout_reliability.py SHORTER_RUN LONGER_RUN (needs
numpy, scipy and mcap: .deps/venv/bin/python)
"""

import itertools
import sys
from collections import defaultdict

import numpy as np
from scipy.stats import spearmanr

from main_analysis import SPOT, load_results, segments


def cells(results):
    """(seed, source, target) -> (successes, trials) of transfer cells."""
    out = {}
    for job, output in results.items():
        seed, kind, *rest = job.split(".")
        if kind != "eval" or len(rest) != 2 or "evaluate" not in output:
            continue
        source, target = rest
        if source in SPOT and target in SPOT and source != target:
            e = output["evaluate"]
            out[(seed, source, target)] = (e["successes"], e["trials"])
    return out


def residuals(rates, tasks):
    """Off-diagonal rates less their least-squares source and target effects."""
    pairs = [(s, t) for s in tasks for t in tasks if s != t]
    x = np.zeros((len(pairs), 1 + 2 * len(tasks)))
    for row, (s, t) in enumerate(pairs):
        x[row, 0] = 1
        x[row, 1 + tasks.index(s)] = 1
        x[row, 1 + len(tasks) + tasks.index(t)] = 1
    y = np.array([rates[p] for p in pairs])
    beta, *_ = np.linalg.lstsq(x, y, rcond=None)
    return y - x @ beta


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    short = cells(load_results(segments([sys.argv[1]])))
    long = cells(load_results(segments([sys.argv[2]])))
    keys = sorted(short.keys() & long.keys())
    if not keys:
        sys.exit("the two runs share no transfer cells")
    bad = [k for k in keys if not (short[k][0] <= long[k][0] <= short[k][0] + long[k][1] - short[k][1])]
    n_short = {short[k][1] for k in keys}
    n_long = {long[k][1] for k in keys}
    print(f"{len(keys)} transfer cells; rollouts {sorted(n_short)} and {sorted(n_long)}; "
          f"inconsistent with repeated episodes: {len(bad)}")
    seeds = sorted({k[0] for k in keys})
    tasks = sorted({k[1] for k in keys} | {k[2] for k in keys}, key=list(SPOT).index)
    first, fresh, whole = defaultdict(dict), defaultdict(dict), defaultdict(dict)
    for k in keys:
        seed, s, t = k
        (a, n), (b, m) = short[k], long[k]
        first[seed][(s, t)] = a / n
        fresh[seed][(s, t)] = (b - a) / (m - n)
        whole[seed][(s, t)] = b / m
    print("\n| measure | per seed or seed pair | mean |\n| --- | --- | --- |")
    rel = [spearmanr(residuals(first[s], tasks), residuals(fresh[s], tasks))[0] for s in seeds]
    print(f"| rollout reliability: {sorted(n_short)[0]} rollouts against "
          f"{sorted(n_long)[0] - sorted(n_short)[0]} fresh ones of the same policies | "
          f"{', '.join(f'{r:.3f}' for r in rel)} | {np.mean(rel):.3f} |")
    for name, rates in (("shorter", first), ("longer", whole)):
        rs = [spearmanr(residuals(rates[x], tasks), residuals(rates[y], tasks))[0]
              for x, y in itertools.combinations(seeds, 2)]
        print(f"| seed test-retest, {name} run's rollouts | {', '.join(f'{r:.3f}' for r in rs)} | {np.mean(rs):.3f} |")
    print("\n| rollouts | between-seed variance of a cell | binomial variance | SD beyond rollout noise |\n| --- | --- | --- | --- |")
    for name, rates, n in (("shorter", first, sorted(n_short)[0]), ("longer", whole, sorted(n_long)[0])):
        var, binom = [], []
        for s, t in {(k[1], k[2]) for k in keys}:
            r = np.array([rates[seed][(s, t)] for seed in seeds])
            var.append(r.var(ddof=1))
            binom.append(np.mean(r * (1 - r) / n))
        excess = max(np.mean(var) - np.mean(binom), 0.0) ** 0.5
        print(f"| {n} | {np.mean(var):.4f} | {np.mean(binom):.4f} | {excess:.3f} |")


if __name__ == "__main__":
    main()
