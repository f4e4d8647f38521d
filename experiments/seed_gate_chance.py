"""How often the seed gate (issue 11: the seeds of one source within 0.15 of
each other in own-task success) passes when the seeds do not differ at all:
three seeds of one policy whose true success is p, each measured on n
rollouts, and five sources at once. What is left is the rollouts' binomial
noise, so this is the gate's ceiling at a given number of rollouts.

    .deps/venv/bin/python experiments/seed_gate_chance.py [SEEDS] [SOURCES]
"""

import sys

import numpy as np
from scipy.stats import binom


def within(n: int, p: float, seeds: int, width: float = 0.15) -> float:
    """P(max - min of `seeds` Binomial(n, p) / n is at most `width`)."""
    cdf = np.cumsum(binom.pmf(np.arange(n + 1), n, p))
    w = int(np.floor(width * n + 1e-9))

    def all_in(lo: int, hi: int) -> float:
        if lo > hi:
            return 0.0
        hi = min(hi, n)
        return (cdf[hi] - (cdf[lo - 1] if lo > 0 else 0.0)) ** seeds

    # The smallest draw is lo: all in [lo, lo + w], not all in [lo + 1, lo + w].
    return sum(all_in(lo, lo + w) - all_in(lo + 1, lo + w) for lo in range(n + 1))


def main() -> None:
    seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    sources = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    print(f"| rollouts | true success | one source, {seeds} seeds within 0.15 | all {sources} sources |")
    print("| --- | --- | --- | --- |")
    for n in (20, 50, 100, 200):
        for p in (0.8, 0.9, 0.95):
            one = within(n, p, seeds)
            print(f"| {n} | {p:.2f} | {one:.3f} | {one ** sources:.3f} |")


if __name__ == "__main__":
    main()
