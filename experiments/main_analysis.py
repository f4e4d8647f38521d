#!/usr/bin/env python3
"""Two questions of the main run that `ata report` does not ask.

1. Does an affinity method order sources that share the target's spot?

The main run's design (experiments/main.toml) puts tasks on two spots, and
transfer is mostly the spot: a source on the target's spot transfers, one on
the other spot does not. Every affinity method finds the target's spot too
(`ata report`: "top-1 on the target's spot"), so the report's within-target
correlation can be carried by the spot alone. This script asks the harder
question the spot cannot answer: among the sources on the target's own spot,
does the source the affinity prefers transfer better?

For each target with two or more same-spot sources and each seed, every pair
of those sources is one comparison: the affinity's preferred source against
the other, by the difference of their transfer success. Seeds are the
replicates: per seed, the mean difference over the comparisons; then the
mean over seeds with its Student t 95% interval, and a sign count over all
comparisons (ties in transfer left out) with its two-sided binomial p.

With --floor F, a comparison is kept only when both sources reached F on
their own task before fine-tuning in that seed (the report's competence
gate), so that a source that never learned its own task does not decide it.

2. ATA against the average source rather than one random draw: per seed,
the mean over targets of the transfer of the source ATA picked (top 1 by the
method, as the run's ATA arm) minus the mean transfer of every other source
to that target (what Random-1 is in expectation; the run's Random-1 is one
draw per seed, so its paired interval carries the draw's variance too).

Usage: experiments/main_analysis.py [--floor F] RUN_DIR_OR_SEGMENTS... (needs
the `mcap` package: .deps/venv/bin/python)
"""

import itertools
import json
import math
import pathlib
import sys
from collections import defaultdict

from mcap.reader import NonSeekingReader

# Each task's target spot, as common/src/ids.rs's TASK_LAYOUT has it (the
# worker's catalogue asserts the same). This table once had cream cheese
# and chocolate pudding swapped; the main run's tasks were unaffected.
SPOT = {
    "alphabet_soup": "A", "milk": "A", "butter": "A", "chocolate_pudding": "A",
    "ketchup": "A", "tomato_sauce": "B", "orange_juice": "B",
    "salad_dressing": "B", "bbq_sauce": "B", "cream_cheese": "B",
}
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


def segments(args):
    for a in args:
        p = pathlib.Path(a)
        if p.is_dir():
            yield from sorted(p.glob("log-*.mcap"))
        else:
            yield p


def load_results(paths):
    """Every job's first recorded output, by job id."""
    results = {}
    for path in paths:
        with open(path, "rb") as f:
            # Read front to back, so that a segment still being written (or
            # cut by a crash) gives what it holds so far.
            try:
                for _, _, msg in NonSeekingReader(f).iter_messages(topics=["/job/result"]):
                    d = json.loads(msg.data)
                    results[d["job"]] = d["output"]
            except Exception as e:  # noqa: BLE001 - the cut end of a live segment
                print(f"note: {path} read up to {type(e).__name__}", file=sys.stderr)
    return results


def load(paths):
    results = load_results(paths)
    transfer = defaultdict(dict)  # (seed) -> (source, target) -> rate
    own = defaultdict(dict)  # (seed) -> source -> own-task success before fine-tuning
    affinity = defaultdict(dict)  # (seed, method) -> (source, target) -> sign_safe
    for job, out in results.items():
        seed, kind, *rest = job.split(".")
        if kind == "eval" and len(rest) == 2 and "evaluate" in out:
            source, target = rest
            e = out["evaluate"]
            rate = e["successes"] / e["trials"]
            if source in SPOT and target in SPOT:
                transfer[seed][(source, target)] = rate
            elif source.startswith("pre-") and source[4:] == target:
                own[seed][target] = rate
        if kind == "affinity" and "affinity" in out:
            row = out["affinity"]
            for cell in row["row"]:
                affinity[(seed, cell["method"])][(row["source"], cell["target"])] = cell["sign_safe"]
    return transfer, affinity, own


def t_interval(xs):
    n = len(xs)
    m = sum(xs) / n
    if n < 2:
        return m, None
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1))
    h = T95.get(n - 1, 1.96) * sd / math.sqrt(n)
    return m, (m - h, m + h)


def binomial_two_sided(k, n):
    if n == 0:
        return None
    pmf = [math.comb(n, i) / 2**n for i in range(n + 1)]
    return min(1.0, sum(p for p in pmf if p <= pmf[k] + 1e-12))


def main():
    args = sys.argv[1:]
    floor = None
    if args[:1] == ["--floor"]:
        floor, args = float(args[1]), args[2:]
    transfer, affinity, own = load(segments(args))
    methods = sorted({m for (_, m) in affinity})
    seeds = sorted(transfer)
    print("| method | comparisons (seeds x pairs) | preferred better / worse / tied | sign p | "
          "mean transfer gain of the preferred source per seed | mean over seeds [t 95%] |")
    print("| --- | --- | --- | --- | --- | --- |")
    for method in methods:
        per_seed, wins, losses, ties = [], 0, 0, 0
        for seed in seeds:
            aff = affinity.get((seed, method), {})
            tr = transfer[seed]
            diffs = []
            targets = sorted({t for (_, t) in tr})
            for target in targets:
                same = [s for s in SPOT if s != target and SPOT[s] == SPOT[target]
                        and (s, target) in tr and (s, target) in aff
                        and (floor is None or own[seed].get(s, 0.0) >= floor)]
                for a, b in itertools.combinations(sorted(same), 2):
                    if aff[(a, target)] == aff[(b, target)]:
                        continue
                    pref, other = (a, b) if aff[(a, target)] > aff[(b, target)] else (b, a)
                    d = tr[(pref, target)] - tr[(other, target)]
                    diffs.append(d)
                    wins += d > 0
                    losses += d < 0
                    ties += d == 0
            if diffs:
                per_seed.append(sum(diffs) / len(diffs))
        if not per_seed:
            continue
        mean, ci = t_interval(per_seed)
        p = binomial_two_sided(wins, wins + losses)
        ci_text = f"[{ci[0]:+.3f}, {ci[1]:+.3f}]" if ci else "(one seed)"
        print(f"| {method} | {wins + losses + ties} | {wins} / {losses} / {ties} | "
              f"{'-' if p is None else f'{p:.3f}'} | {', '.join(f'{x:+.3f}' for x in per_seed)} | "
              f"{mean:+.3f} {ci_text} |")
    ata_against_the_average(transfer, affinity, methods, seeds)


def ata_against_the_average(transfer, affinity, methods, seeds):
    print()
    print("| method | ATA's pick minus the average other source, per seed | mean over seeds [t 95%] |")
    print("| --- | --- | --- |")
    for method in methods:
        per_seed = []
        for seed in seeds:
            aff = affinity.get((seed, method), {})
            tr = transfer[seed]
            gains = []
            for target in sorted({t for (_, t) in tr}):
                others = [s for s in SPOT if s != target and (s, target) in tr and (s, target) in aff]
                if not others:
                    continue
                pick = max(others, key=lambda s: aff[(s, target)])
                gains.append(tr[(pick, target)] - sum(tr[(s, target)] for s in others) / len(others))
            if gains:
                per_seed.append(sum(gains) / len(gains))
        if per_seed:
            mean, ci = t_interval(per_seed)
            ci_text = f"[{ci[0]:+.3f}, {ci[1]:+.3f}]" if ci else "(one seed)"
            print(f"| {method} | {', '.join(f'{x:+.3f}' for x in per_seed)} | {mean:+.3f} {ci_text} |")


if __name__ == "__main__":
    main()
