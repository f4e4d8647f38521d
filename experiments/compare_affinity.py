#!/usr/bin/env python3
"""How far two runs' affinity matrices are from each other, method by method.

For two runs of the same tasks, seeds and methods that differ in one
setting (experiments/affinity_pilot_minilm.toml against
experiments/affinity_pilot.toml: the instruction encoder), per method:
Spearman's rho between the two runs' matrices (sign-safe scores, the mean
over seeds), over every cell and over the double-centred off-diagonal
cells (each source's and each target's main effect removed by least
squares, as the report's test-retest does), next to each run's own
test-retest between seeds on the same double-centred cells. A method whose
matrices agree across the runs about as well as each run agrees with
itself did not notice the change.

Usage: experiments/compare_affinity.py RUN_A RUN_B (needs numpy, scipy
and mcap: .deps/venv/bin/python)
"""

import itertools
import sys
from collections import defaultdict

import numpy as np
from scipy.stats import spearmanr

from main_analysis import load, segments


def by_method(run):
    _, affinity, _ = load(segments([run]))
    out = defaultdict(dict)  # method -> seed -> (source, target) -> score
    for (seed, method), cells in affinity.items():
        out[method][seed] = cells
    return out


def tasks_of(cells):
    names = []
    for s, t in cells:
        for x in (s, t):
            if x not in names:
                names.append(x)
    return names


def centred(cells, tasks):
    pairs = [(s, t) for s in tasks for t in tasks if s != t]
    x = np.zeros((len(pairs), 1 + 2 * len(tasks)))
    for row, (s, t) in enumerate(pairs):
        x[row, 0] = 1
        x[row, 1 + tasks.index(s)] = 1
        x[row, 1 + len(tasks) + tasks.index(t)] = 1
    y = np.array([cells[p] for p in pairs])
    beta, *_ = np.linalg.lstsq(x, y, rcond=None)
    return y - x @ beta


def mean_cells(per_seed):
    keys = set.intersection(*(set(c) for c in per_seed.values()))
    return {k: float(np.mean([c[k] for c in per_seed.values()])) for k in keys}


def retest(per_seed, tasks):
    rs = [spearmanr(centred(per_seed[a], tasks), centred(per_seed[b], tasks))[0]
          for a, b in itertools.combinations(sorted(per_seed), 2)]
    return float(np.mean(rs))


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    a, b = by_method(sys.argv[1]), by_method(sys.argv[2])
    print("| method | rho between the runs, every cell | rho between the runs, double-centred | "
          "test-retest A | test-retest B |\n| --- | --- | --- | --- | --- |")
    for method in [m for m in a if m in b]:
        ma, mb = mean_cells(a[method]), mean_cells(b[method])
        tasks = tasks_of(ma)
        keys = sorted(ma.keys() & mb.keys())
        every = spearmanr([ma[k] for k in keys], [mb[k] for k in keys])[0]
        dc = spearmanr(centred(ma, tasks), centred(mb, tasks))[0]
        print(f"| {method} | {every:.3f} | {dc:.3f} | {retest(a[method], tasks):.3f} | "
              f"{retest(b[method], tasks):.3f} |")


if __name__ == "__main__":
    main()
