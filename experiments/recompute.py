#!/usr/bin/env python3
"""An independent recomputation of a committed run's headline numbers.

What it reads: every MCAP segment of one run, RUN_DIR/log-000.mcap,
log-001.mcap, ... (merged, in the order of their manifests' segment
numbers), and of those only the JSON payloads of three topics:

- `/run/manifest`: the experiment file as it ran (`experiment_toml`, parsed
  here with `tomllib`) and, per segment, the jobs it re-made (`remade`);
- `/job/plan`: every planned job id (and the seeds in the specs, used only to
  check this script's seed derivation);
- `/job/result`: each job's output. One result is kept per job: the first one
  from a segment whose manifest does not list the job as re-made (else the
  first at all); a job with more than one result counts as re-made.

What it recomputes, from the job ids and outputs alone:

(a) jobs planned, jobs with a result, re-made jobs;
(b) each seed's transfer matrix (`eval.S.T`: pre-trained on S, fine-tuned on
    T's few demos, evaluated on T), and its mean over seeds;
(c) the primary analysis named in `[analysis] primary`: its per-seed values,
    their mean with a Student t 95% interval (scipy.stats.t), the exact
    two-sided sign-flip p over all 2^k sign patterns (exact rational
    arithmetic, so no tie tolerance is needed) and the one-sample t p.
    Supported: ata_minus_same_spot, transfer_minus_lfs, lfs_most_minus_fewest,
    ata_minus_lfs, ata_minus_multi, ata_minus_random, affinity_minus_layout.
    Every other primary this run's data allows is printed too, as secondary;
(d) table 3's arms (LFS at the few-shot budget, Multi, Random-k, ATA) per
    seed, pooled over targets, with their paired differences; table 4's
    Top-k arms; table 2's LFS rates. ATA's sources are ranked here from the
    affinity jobs' outputs (the `[ata]` method's `sign_safe` or `paper`
    score, averaged over the entries of a source and target if there are
    several, most similar first, ties in file order), then checked against
    the planned jobs. The Random-k arm's sources are drawn by the seed, so
    that draw is the one place this script must follow the coordinator's
    algorithm (SplitMix64 / FNV-1a seed derivation, xoshiro256++,
    Fisher-Yates); the derivation is checked against every seed the plan
    holds before it is used;
(e) then reads RUN_DIR/report/report.md, finds the same numbers there, and
    prints MATCH or MISMATCH for each at the report's printed precision;
    it exits 1 on any mismatch (or a number the report lacks).

It shares no code with the Rust report (`coordinator/src/report/`): written
in Python from the definitions in docs/experiments.md and the report's own
prose, reading nothing the Rust side computed beyond each job's raw output.

Usage:
    .deps/venv/bin/python experiments/recompute.py docs/main-fewshot
    .deps/venv/bin/python experiments/recompute.py RUN_DIR --quiet   # only the checks
"""

import argparse
import glob
import json
import math
import os
import re
import sys
import tomllib
from fractions import Fraction
from itertools import product

from mcap.reader import NonSeekingReader, make_reader
from scipy import stats

SPOT = {
    **dict.fromkeys(["alphabet_soup", "milk", "butter", "chocolate_pudding", "ketchup"], "A"),
    **dict.fromkeys(
        ["tomato_sauce", "orange_juice", "cream_cheese", "bbq_sauce", "salad_dressing"], "B"
    ),
}

TOPICS = ("/run/manifest", "/job/plan", "/job/result")


# ---------------------------------------------------------------- the log


def read_segment(path):
    """(manifest, [(topic, payload)]) of one segment, in log-time order."""
    messages = []
    with open(path, "rb") as f:
        try:
            for _, channel, message in make_reader(f).iter_messages(topics=TOPICS):
                messages.append((channel.topic, json.loads(message.data)))
        except Exception as err:  # a segment cut short: read what is whole
            print(f"warning: {path}: {err}; reading it as a stream", file=sys.stderr)
            messages = []
            f.seek(0)
            try:
                for _, channel, message in NonSeekingReader(f).iter_messages():
                    if channel.topic in TOPICS:
                        messages.append((channel.topic, json.loads(message.data)))
            except Exception as err2:
                print(f"warning: {path}: stopped at {err2}", file=sys.stderr)
    manifests = [m for t, m in messages if t == "/run/manifest"]
    return (manifests[0] if manifests else None), messages


class Run:
    def __init__(self, run_dir):
        paths = sorted(glob.glob(os.path.join(run_dir, "log-*.mcap")))
        if not paths:
            sys.exit(f"no log-*.mcap in {run_dir}")
        segments = [(path, *read_segment(path)) for path in paths]
        segments.sort(key=lambda s: (s[1] or {}).get("segment", 1 << 30))
        self.segments = [os.path.basename(p) for p, _, _ in segments]
        self.manifest = next(m for _, m, _ in segments if m is not None)
        self.plan = {}  # job id -> its first plan message
        self.plan_order = []
        found = {}  # job id -> [(remade in its segment?, result)]
        for _, manifest, messages in segments:
            remaking = set((manifest or {}).get("remade") or [])
            for topic, m in messages:
                if topic == "/job/plan" and m["job"] not in self.plan:
                    self.plan[m["job"]] = m
                    self.plan_order.append(m["job"])
                elif topic == "/job/result":
                    found.setdefault(m["job"], []).append((m["job"] in remaking, m))
        self.results = {}
        self.remade = sorted(j for j, rs in found.items() if len(rs) > 1)
        for job, rs in found.items():
            originals = [r for remake, r in rs if not remake]
            self.results[job] = (originals or [r for _, r in rs])[0]
        self.experiment = Experiment(tomllib.loads(self.manifest["experiment_toml"]))

    def output(self, job):
        r = self.results.get(job)
        return None if r is None else r["output"]

    def counts(self, job):
        """(successes, trials) of an evaluation with a result, else None."""
        out = self.output(job)
        if not out or "evaluate" not in out:
            return None
        e = out["evaluate"]
        return e["successes"], e["trials"]

    def rate(self, job):
        c = self.counts(job)
        return None if c is None else Fraction(c[0], max(c[1], 1))


class Experiment:
    """The fields of the experiment file this script needs, with the defaults
    docs/experiments.md gives."""

    def __init__(self, toml):
        self.name = toml.get("name")
        self.seeds = toml["seeds"] if "seeds" in toml else [toml["seed"]]
        s = toml.get("scale", {})
        self.tasks = list(s.get("tasks", []))
        self.target_demos = s.get("target_demos")
        self.pretrain_steps = s.get("pretrain_steps")
        self.has_transfer = "transfer_matrix" in toml
        a = toml.get("affinity_matrix")
        self.affinity = a is not None
        if a is not None:
            self.few_shot_target = a.get("few_shot_target", True)
            self.methods = [m["name"] for m in a["methods"]] if "methods" in a else ["lookahead"]
        t = toml.get("ata")
        self.ata = t is not None
        if t is not None:
            self.k = t.get("k", 1)
            self.top = t.get("top", [1, 3, 5])
            self.random = t.get("random", 3)
            self.score = t.get("score", "sign_safe")
            self.method = t.get("method") or self.methods[0]
            self.multi_equal_epochs = t.get("multi_equal_epochs", False)
        lfs = toml.get("lfs_demos")
        self.lfs_demos = list(lfs.get("demos", [])) if lfs is not None else None
        self.primary = toml.get("analysis", {}).get("primary")

    # Job ids, as docs/experiments.md's table names them.
    def prefix(self, seed):
        return f"seed-{seed}." if len(self.seeds) > 1 else ""

    def label(self, sources):
        return "-".join(t for t in self.tasks if t in sources)

    def eval_of(self, seed, sources, target, ep=False):
        return f"{self.prefix(seed)}eval.{'ep-' if ep else ''}{self.label(sources)}.{target}"

    def lfs_of(self, seed, n, target):
        return f"{self.prefix(seed)}eval.lfs-{n}.{target}"

    def affinity_of(self, seed, source, target):
        if self.few_shot_target:
            return f"{self.prefix(seed)}affinity.{source}.{target}"
        return f"{self.prefix(seed)}affinity.{source}"

    def others(self, target):
        return [t for t in self.tasks if t != target]


# ------------------------------------------------- the Random arm's draw

MASK = (1 << 64) - 1
GOLDEN = 0x9E3779B97F4A7C15


def splitmix_final(z):
    z = (z + GOLDEN) & MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def child_seed(seed, labels):
    """A seed and a path of labels to a child seed: FNV-1a over each label's
    bytes, a 0xFF terminator after each, mixed by SplitMix64's finaliser."""
    h = splitmix_final(seed & MASK)
    for label in labels:
        for b in label.encode():
            h = ((h ^ b) * 0x100000001B3) & MASK
        h = splitmix_final(h ^ 0xFF)
    return h


class Xoshiro:
    """xoshiro256++ seeded by four SplitMix64 outputs."""

    def __init__(self, seed):
        self.s = [splitmix_final((seed + i * GOLDEN) & MASK) for i in range(4)]

    def next(self):
        s = self.s
        rotl = lambda x, k: ((x << k) | (x >> (64 - k))) & MASK  # noqa: E731
        out = (rotl((s[0] + s[3]) & MASK, 23) + s[0]) & MASK
        t = (s[1] << 17) & MASK
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = rotl(s[3], 45)
        return out

    def shuffle(self, items):
        for i in range(len(items) - 1, 0, -1):
            j = (self.next() * (i + 1)) >> 64
            items[i], items[j] = items[j], items[i]


def random_sources(ex, seed, target):
    pool = ex.others(target)
    Xoshiro(child_seed(seed, ["random", target])).shuffle(pool)
    return pool[: ex.random]


def check_seed_derivation(run):
    """How many of the plan's demos and evaluation seeds `child_seed`
    reproduces (they are derived from the replicate's seed and the task)."""
    ex, hits, total = run.experiment, 0, 0
    for seed in ex.seeds:
        for task in ex.tasks:
            demos = run.plan.get(f"{ex.prefix(seed)}demos.{task}")
            if demos:
                total += 1
                hits += demos["spec"]["demos"]["seed"] == child_seed(seed, ["demos", task])
            ev = run.plan.get(f"{ex.prefix(seed)}eval.lfs-{ex.target_demos}.{task}") or next(
                (
                    m
                    for j, m in run.plan.items()
                    if j.startswith(f"{ex.prefix(seed)}eval.") and j.endswith(f".{task}")
                ),
                None,
            )
            if ev:
                total += 1
                hits += ev["spec"]["evaluate"]["seed"] == child_seed(seed, ["eval", task])
    return hits, total


# ------------------------------------------------------------ statistics


def mean(xs):
    return sum(xs, Fraction(0)) / len(xs)


def sample_var(xs):
    m = mean(xs)
    return sum(((x - m) ** 2 for x in xs), Fraction(0)) / (len(xs) - 1)


def t_interval(xs):
    """(mean, lo, hi) with Student's t 95% interval; None under two values."""
    if len(xs) < 2:
        return None
    m = float(mean(xs))
    half = stats.t.ppf(0.975, len(xs) - 1) * math.sqrt(float(sample_var(xs)) / len(xs))
    return m, m - half, m + half


def sign_flip_p(xs):
    """Share of the 2^k sign patterns whose |sum| reaches the observed |sum|,
    in exact integers (every value is a rational)."""
    if not xs or len(xs) > 20:
        return None
    den = math.lcm(*(x.denominator for x in xs))
    ints = [int(x * den) for x in xs]
    observed = abs(sum(ints))
    hits = sum(
        abs(sum(s * v for s, v in zip(signs, ints))) >= observed
        for signs in product((1, -1), repeat=len(ints))
    )
    return hits / 2 ** len(ints)


def t_test_p(xs):
    if len(xs) < 2:
        return None
    var = sample_var(xs)
    if var == 0:
        return None
    t = float(mean(xs)) / math.sqrt(float(var) / len(xs))
    return 2 * stats.t.sf(abs(t), len(xs) - 1)


def wilson(k, n):
    z = stats.norm.ppf(0.975)
    p = k / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


def estimate(per_seed):
    """A rate over seeds from [(k, n)]: (mean, lo, hi, k, n). Several seeds:
    the per-seed rates' mean (the pooled rate when every seed has the same
    trials) with its t interval clipped to [0, 1]; one seed: Wilson's."""
    per_seed = [(k, n) for k, n in per_seed if n > 0]
    if not per_seed:
        return None
    k = sum(c[0] for c in per_seed)
    n = sum(c[1] for c in per_seed)
    if len(per_seed) == 1:
        return (k / n, *wilson(k, n), k, n)
    rates = [Fraction(a, b) for a, b in per_seed]
    m, lo, hi = t_interval(rates)
    return m, max(lo, 0.0), min(hi, 1.0), k, n


def ranks(xs):
    """Average ranks (1-based), ties sharing the mean of their places."""
    order = sorted(range(len(xs)), key=lambda i: xs[i])
    r = [0.0] * len(xs)
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and xs[order[j + 1]] == xs[order[i]]:
            j += 1
        for p in range(i, j + 1):
            r[order[p]] = (i + j) / 2 + 1
        i = j + 1
    return r


def spearman(xs, ys):
    """Spearman's rho; None if either side is constant."""
    rx, ry = ranks(xs), ranks(ys)
    mx, my = sum(rx) / len(rx), sum(ry) / len(ry)
    sxy = sum((a - mx) * (b - my) for a, b in zip(rx, ry))
    sxx = sum((a - mx) ** 2 for a in rx)
    syy = sum((b - my) ** 2 for b in ry)
    if sxx == 0 or syy == 0:
        return None
    return sxy / math.sqrt(sxx * syy)


# ------------------------------------------------- what the run measured


class Analysis:
    def __init__(self, run):
        self.run = run
        ex = self.ex = run.experiment
        self.tasks = ex.tasks
        self.n = len(ex.tasks)

    # The transfer matrix: transfer[i][j] = rate of eval.S_i.T_j.
    def transfer(self, seed):
        return [
            [self.run.rate(self.ex.eval_of(seed, [s], t)) for t in self.tasks] for s in self.tasks
        ]

    def transfer_over_seeds(self):
        ex = self.ex
        out = []
        for s in self.tasks:
            row = []
            for t in self.tasks:
                cs = [self.run.counts(ex.eval_of(seed, [s], t)) for seed in ex.seeds]
                e = estimate([c for c in cs if c])
                row.append(None if e is None else e[0])
            out.append(row)
        return out

    # The affinity and the ranking it gives.
    def affinity(self, seed, method, score):
        """score[i][j] of source i on target j; the mean over the output's
        entries for that (method, target)."""
        m = []
        for s in self.tasks:
            row = []
            for t in self.tasks:
                out = self.run.output(self.ex.affinity_of(seed, s, t))
                values = []
                if out and "affinity" in out:
                    values = [
                        e[score]
                        for e in out["affinity"]["row"]
                        if e["method"] == method and e["target"] == t
                    ]
                row.append(sum(values) / len(values) if values else None)
            m.append(row)
        return m

    def ranked(self, seed):
        """Per target, the other tasks most similar first (ties: file order,
        a NaN score last); None until every off-diagonal entry is in."""
        ex = self.ex
        a = self.affinity(seed, ex.method, ex.score)
        out = []
        for j in range(self.n):
            column = [(i, a[i][j]) for i in range(self.n) if i != j]
            if any(v is None for _, v in column):
                return None
            key = lambda iv: (-(iv[1] if not math.isnan(iv[1]) else -math.inf), iv[0])  # noqa: E731
            out.append([self.tasks[i] for i, _ in sorted(column, key=key)])
        return out

    # Table 3's and 4's arms: per seed and target, the evaluation job.
    def arms(self):
        ex = self.ex
        few = ex.target_demos
        ranked = {seed: self.ranked(seed) for seed in ex.seeds}

        def top(k):
            def job(seed, t):
                r = ranked[seed]
                if r is None:
                    return None
                return ex.eval_of(seed, r[self.tasks.index(t)][:k], t)

            return job

        arms = [
            (f"LFS ({few} demos)", lambda seed, t: ex.lfs_of(seed, few, t)),
            (
                "Multi (equal steps)" if ex.pretrain_steps is not None else "Multi",
                lambda seed, t: ex.eval_of(seed, ex.others(t), t),
            ),
            (
                f"Random-{ex.random}",
                lambda seed, t: ex.eval_of(seed, random_sources(ex, seed, t), t),
            ),
            (f"ATA (top {ex.k}, {ex.method}, {ex.score})", top(ex.k)),
        ]
        if ex.multi_equal_epochs:
            arms.append(
                ("Multi (equal epochs)", lambda seed, t: ex.eval_of(seed, ex.others(t), t, ep=True))
            )
        table4 = [(f"Top {k}", top(k)) for k in ex.top]
        table4.append((f"Random {ex.random}", arms[2][1]))
        return arms, table4

    def per_seed(self, arm):
        """[(seed, (k, n) pooled over targets or None if a target is missing)]."""
        out = []
        for seed in self.ex.seeds:
            cells = [self.run.counts(arm(seed, t)) if arm(seed, t) else None for t in self.tasks]
            if any(c is None for c in cells):
                out.append((seed, None))
            else:
                out.append((seed, (sum(c[0] for c in cells), sum(c[1] for c in cells))))
        return out

    def pooled(self, arm):
        per_seed = self.per_seed(arm)
        complete = min(
            sum(1 for t in self.tasks if arm(seed, t) and self.run.counts(arm(seed, t)))
            for seed in self.ex.seeds
        )
        return estimate([c for _, c in per_seed if c]), complete

    def per_target(self, arm, t):
        cs = [self.run.counts(arm(seed, t)) for seed in self.ex.seeds if arm(seed, t)]
        e = estimate([c for c in cs if c])
        return None if e is None else e[0]

    @staticmethod
    def pooled_rate(c):
        return None if c is None else Fraction(c[0], max(c[1], 1))

    # The primaries: one value per seed (None: incomplete).
    def arm_difference(self, other):
        arms, _ = self.arms()
        ata = self.per_seed(arms[3][1])
        base = self.per_seed(arms[other][1])
        return [
            None if a is None or b is None else self.pooled_rate(a) - self.pooled_rate(b)
            for (_, a), (_, b) in zip(ata, base)
        ]

    def ata_minus_same_spot(self):
        ex = self.ex
        values = []
        for seed in ex.seeds:
            ranked, tr = self.ranked(seed), self.transfer(seed)
            if ranked is None:
                values.append(None)
                continue
            gains = []
            for j, t in enumerate(self.tasks):
                pool = [i for i in range(self.n) if i != j and SPOT[self.tasks[i]] == SPOT[t]]
                if not pool:
                    continue
                pick = self.tasks.index(ranked[j][0])
                cells = [tr[i][j] for i in pool]
                if tr[pick][j] is None or any(c is None for c in cells):
                    gains = None
                    break
                gains.append(tr[pick][j] - mean(cells))
            values.append(mean(gains) if gains else None)
        return values

    def transfer_minus_lfs(self):
        ex = self.ex
        values = []
        for seed in ex.seeds:
            tr = self.transfer(seed)
            gains = []
            for j, t in enumerate(self.tasks):
                cells = [tr[i][j] for i in range(self.n) if i != j]
                lfs = self.run.rate(ex.lfs_of(seed, ex.target_demos, t))
                if any(c is None for c in cells) or lfs is None:
                    gains = None
                    break
                if cells:
                    gains.append(mean(cells) - lfs)
            values.append(mean(gains) if gains else None)
        return values

    def lfs_most_minus_fewest(self):
        ex = self.ex
        if not ex.lfs_demos:
            return [None] * len(ex.seeds)
        most, fewest = max(ex.lfs_demos), min(ex.lfs_demos)
        hi = self.per_seed(lambda seed, t: ex.lfs_of(seed, most, t))
        lo = self.per_seed(lambda seed, t: ex.lfs_of(seed, fewest, t))
        return [
            None if a is None or b is None else self.pooled_rate(a) - self.pooled_rate(b)
            for (_, a), (_, b) in zip(hi, lo)
        ]

    def affinity_minus_layout(self):
        ex = self.ex
        values = []
        for seed in ex.seeds:
            tr = self.transfer(seed)
            a = self.affinity(seed, ex.method, ex.score)
            off = [(i, j) for i in range(self.n) for j in range(self.n) if i != j]
            if any(tr[i][j] is None or a[i][j] is None for i, j in off):
                values.append(None)
                continue

            def within(x):
                rhos = []
                for j in range(self.n):
                    src = [i for i in range(self.n) if i != j]
                    rho = spearman([x(i, j) for i in src], [float(tr[i][j]) for i in src])
                    if rho is not None:
                        rhos.append(rho)
                return sum(rhos) / len(rhos) if rhos else None

            ra = within(lambda i, j: a[i][j])
            rl = within(lambda i, j: float(SPOT[self.tasks[i]] == SPOT[self.tasks[j]]))
            # Floats (Spearman), not exact: the sign-flip test below still works.
            values.append(None if ra is None or rl is None else Fraction(ra - rl))
        return values

    def primary(self, name):
        return {
            "ata_minus_same_spot": self.ata_minus_same_spot,
            "transfer_minus_lfs": self.transfer_minus_lfs,
            "lfs_most_minus_fewest": self.lfs_most_minus_fewest,
            "ata_minus_lfs": lambda: self.arm_difference(0),
            "ata_minus_multi": lambda: self.arm_difference(1),
            "ata_minus_random": lambda: self.arm_difference(2),
            "affinity_minus_layout": self.affinity_minus_layout,
        }[name]()

    def primaries_possible(self):
        ex = self.ex
        names = []
        if ex.lfs_demos and len(set(ex.lfs_demos)) > 1:
            names.append("lfs_most_minus_fewest")
        lfs_at_budget = ex.ata or (ex.lfs_demos and ex.target_demos in ex.lfs_demos)
        if ex.has_transfer and lfs_at_budget:
            names.append("transfer_minus_lfs")
        if ex.ata and ex.affinity:
            names += ["ata_minus_lfs", "ata_minus_multi", "ata_minus_random"]
            if ex.has_transfer:
                names += ["ata_minus_same_spot", "affinity_minus_layout"]
        return names


# ------------------------------------------------------------- the report


def sections(md):
    """{heading line: text up to the next heading of any level}."""
    out, current = {}, None
    for line in md.splitlines():
        if line.startswith("#"):
            current = line
            out[current] = []
        elif current is not None:
            out[current].append(line)
    return {k: "\n".join(v) for k, v in out.items()}


def tables(text):
    """The Markdown tables in `text`: each a list of rows of cells, the
    separator row dropped."""
    found, rows = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not all(re.fullmatch(r"-+", c) for c in cells):
                rows.append(cells)
        elif rows:
            found.append(rows)
            rows = []
    return found


def find_section(secs, prefix):
    for k, v in secs.items():
        if k.startswith(prefix):
            return k, v
    return None, None


class Checks:
    def __init__(self):
        self.items = []

    def __call__(self, label, computed, reported):
        ok = reported is not None and computed == reported
        self.items.append((label, computed, reported, ok))

    def report(self):
        for label, computed, reported, ok in self.items:
            status = "MATCH" if ok else ("MISSING" if reported is None else "MISMATCH")
            extra = "" if ok else f"  (report: {reported!r})"
            print(f"  {status:8} {label}: {computed}{extra}")
        bad = sum(1 for *_, ok in self.items if not ok)
        print(f"\n{len(self.items) - bad} of {len(self.items)} numbers match")
        return bad


def f(x, spec):
    return "-" if x is None else format(float(x), spec)


def over_seeds_3(values):
    """A paired difference of rates over seeds as the report's tables print
    it: its t interval cut to [-1, 1], where a difference of rates lies."""
    if not values:
        return "-"
    if len(values) == 1:
        return f"{float(values[0]):.3f} (one seed)"
    m, lo, hi = t_interval(values)
    return f"{m:.3f} [{max(lo, -1.0):.3f}, {min(hi, 1.0):.3f}]"


def primary_interval(values, primary_name):
    if len(values) == 1:
        return f"{float(values[0]):+.4f} (one seed: no interval)"
    ti = t_interval(values)
    # Cut to what the value can be: a difference of rates, or of two mean
    # rhos for affinity_minus_layout.
    bound = 2.0 if primary_name == "affinity_minus_layout" else 1.0
    return "-" if ti is None else f"{ti[0]:+.4f} [{max(ti[1], -bound):+.4f}, {min(ti[2], bound):+.4f}]"


def arm_cells(e):
    """success | [lo, hi] | k/n as the tables print them."""
    if e is None:
        return ["-", "-", "-"]
    m, lo, hi, k, n = e
    return [f"{m:.3f}", f"[{lo:.2f}, {hi:.2f}]", f"{k}/{n}"]


# --------------------------------------------------------------- the run


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--quiet", action="store_true", help="print only the checks")
    args = p.parse_args()

    run = Run(args.run_dir)
    ex = run.experiment
    an = Analysis(run)
    say = (lambda *a: None) if args.quiet else print

    # (a) jobs.
    say(f"run {run.manifest.get('run')} ({ex.name}), segments: {', '.join(run.segments)}")
    say(f"seeds {ex.seeds}, tasks {ex.tasks}")
    say(f"(a) jobs planned: {len(run.plan)}, with a result: {len(run.results)}, "
        f"re-made: {len(run.remade)}{' ' + str(run.remade) if run.remade else ''}")
    unplanned = [j for j in run.results if j not in run.plan]
    if unplanned:
        say(f"    results of jobs not planned: {unplanned}")

    # (b) transfer matrices.
    if ex.has_transfer:
        say("\n(b) transfer matrix, rows source, columns target")
        w = max(len(t) for t in ex.tasks)
        for seed in ex.seeds + ["mean"]:
            m = an.transfer_over_seeds() if seed == "mean" else an.transfer(seed)
            say(f"  seed {seed}:" if seed != "mean" else "  mean over seeds:")
            say("    " + " " * w + " " + " ".join(f"{t[:6]:>6}" for t in ex.tasks))
            for s, row in zip(ex.tasks, m):
                say(f"    {s:>{w}} " + " ".join(f"{f(v, '.2f'):>6}" for v in row))

    # Seed derivation and ATA's sources against the plan.
    ranked = {}
    if ex.ata and ex.affinity:
        hits, total = check_seed_derivation(run)
        say(f"\nseed derivation (for the Random arm): {hits} of {total} planned seeds reproduced")
        arms, table4 = an.arms()
        explained, missing = set(), []
        for seed in ex.seeds:
            ranked[seed] = an.ranked(seed)
            for t in ex.tasks:
                for _, arm in arms + table4:
                    job = arm(seed, t)
                    if job is None:
                        continue
                    explained.add(job)
                    if job not in run.plan:
                        missing.append(job)
        # Multi-source evaluations no arm of ours explains (the transfer
        # matrix explains the single-source ones).
        unexplained = [
            j
            for j in run.plan
            if run.plan[j]["kind"] == "evaluate"
            and ".eval.pre-" not in "." + j
            and ".eval.lfs-" not in "." + j
            and j not in explained
            and "-" in j.split(".")[-2]
            and not j.split(".")[-2].startswith("full-")
        ]
        say(f"ATA/Top-k/Random jobs implied by the recomputed ranking: {len(explained)}, "
            f"not in the plan: {len(missing)} {missing[:5]}; planned multi-source "
            f"evaluations none of them explains: {len(unexplained)} {unexplained[:5]}")

    # (c) the primary and every other primary the data allows.
    possible = an.primaries_possible()
    names = ([ex.primary] if ex.primary else []) + [n for n in possible if n != ex.primary]
    values_of = {}
    for name in names:
        values = an.primary(name)
        values_of[name] = values
        done = [v for v in values if v is not None]
        tag = "primary" if name == ex.primary else "secondary"
        say(f"\n(c) {name} ({tag})")
        for seed, v in zip(ex.seeds, values):
            say(f"    seed {seed}: {f(v, '+.4f') if v is not None else '- (incomplete)'}")
        say(f"    over {len(done)} seeds: mean [t 95%] {primary_interval(done, name) if done else '-'}, "
            f"sign-flip p {f(sign_flip_p(done), '.4f')}, t p {f(t_test_p(done), '.4f')}")

    # (d) tables 3, 4 and 2.
    if ex.ata and ex.affinity:
        arms, table4 = an.arms()
        for title, group in (("table 3", arms), ("table 4", table4)):
            say(f"\n(d) {title}: per seed (pooled over targets), pooled over seeds")
            for name, arm in group:
                ps = an.per_seed(arm)
                e, _ = an.pooled(arm)
                cells = ", ".join(f"{c[0]}/{c[1]}" if c else "-" for _, c in ps)
                say(f"    {name}: {cells}; {' | '.join(arm_cells(e))}")
    if ex.lfs_demos:
        say("\n(d) table 2: learning from scratch, per seed (pooled over tasks)")
        for n in ex.lfs_demos:
            arm = lambda seed, t, n=n: ex.lfs_of(seed, n, t)  # noqa: E731
            ps = an.per_seed(arm)
            e, _ = an.pooled(arm)
            say(f"    LFS-{n}: " + ", ".join(f"{c[0]}/{c[1]}" if c else "-" for _, c in ps)
                + f"; {' | '.join(arm_cells(e))}")

    # (e) the report.
    path = os.path.join(args.run_dir, "report", "report.md")
    print(f"\n(e) against {path}")
    md = open(path, encoding="utf-8").read()
    secs = sections(md)
    check = Checks()

    m = re.search(r"Jobs with a result: (\d+) of (\d+) planned\.", md)
    check("jobs with a result", str(len(run.results)), m and m.group(1))
    check("jobs planned", str(len(run.plan)), m and m.group(2))
    m = re.search(r" (\d+) of them were made again", md)
    check("jobs re-made", str(len(run.remade)), m.group(1) if m else "0")

    if ex.primary:
        head, text = find_section(secs, "## Primary analysis:")
        check("primary's name", f"`{ex.primary}`", head and head.split(": ", 1)[1])
        t = tables(text or "")
        per_seed = {r[0]: r[1] for r in (t[0][1:] if t else [])}
        values = values_of[ex.primary]
        for seed, v in zip(ex.seeds, values):
            mine = f(v, "+.4f") if v is not None else "- (incomplete)"
            check(f"primary, seed {seed}", mine, per_seed.get(str(seed)))
        done = [v for v in values if v is not None]
        summary = {r[0]: r[1] for r in (t[1] if len(t) > 1 else [])}
        check("primary, seeds with a value", f"over {len(done)} seeds",
              t[1][0][0] if len(t) > 1 else None)
        interval = summary.get("mean [Student t 95% interval]")
        mine = primary_interval(done, ex.primary) if done else "-"
        mp = re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", mine)
        rp = interval and re.fullmatch(r"(\S+) \[(\S+), (\S+)\]", interval)
        if mp and rp:
            for i, what in enumerate(("mean", "interval low", "interval high"), 1):
                check(f"primary, {what}", mp.group(i), rp.group(i))
        else:
            check("primary, mean and interval", mine, interval)
        sf = next((v for k, v in summary.items() if k.startswith("exact sign-flip p")), None)
        check("primary, sign-flip p", f(sign_flip_p(done), ".4f"), sf)
        check("primary, t p", f(t_test_p(done), ".4f"), summary.get("one-sample t p (two-sided)"))

    def check_arm_table(prefix, group, label):
        head, text = find_section(secs, prefix)
        t = tables(text or "")
        pooled = {r[0]: r for r in (t[0][1:] if t else [])}
        per_target = {r[0]: r[1:] for r in (t[1][1:] if len(t) > 1 else [])}
        for name, arm in group:
            e, complete = an.pooled(arm)
            row = pooled.get(name)
            for what, mine, i in zip(("success", "95% interval", "successes"), arm_cells(e), (1, 2, 3)):
                check(f"{label} {name}, {what}", mine, row[i] if row else None)
            check(f"{label} {name}, targets", f"{complete}/{len(ex.tasks)}", row[5] if row else None)
            cells = per_target.get(name)
            for j, task in enumerate(ex.tasks):
                check(f"{label} {name}, {task}", f(an.per_target(arm, task), ".2f"),
                      cells[j] if cells and j < len(cells) else None)
        return t

    if ex.ata and ex.affinity:
        arms, table4 = an.arms()
        t = check_arm_table("## Table 3:", arms, "table 3")
        diffs = {r[0]: r[1:] for r in (t[2][1:] if len(t) > 2 else [])}
        ata_ps = an.per_seed(arms[3][1])
        for name, arm in arms:
            if name == arms[3][0]:
                continue
            d = [
                an.pooled_rate(a) - an.pooled_rate(b)
                for (_, a), (_, b) in zip(ata_ps, an.per_seed(arm))
                if a is not None and b is not None
            ]
            row = diffs.get(f"ATA - {name}")
            label = f"ATA - {name}"
            cells = [", ".join(f(v, "+.3f") for v in d) or "-", over_seeds_3(d),
                     f(sign_flip_p(d), ".3f"), f(t_test_p(d), ".3f")]
            for what, mine, i in zip(("per seed", "mean [95%]", "sign-flip p", "t p"), cells, range(4)):
                check(f"{label}, {what}", mine, row[i] if row else None)
        layout = [v for v in an.ata_minus_same_spot() if v is not None] if ex.has_transfer else []
        if layout:
            row = next((v for k, v in diffs.items() if k.startswith("ATA's pick - a random same-spot")), None)
            cells = [", ".join(f(v, "+.3f") for v in layout), over_seeds_3(layout),
                     f(sign_flip_p(layout), ".3f"), f(t_test_p(layout), ".3f")]
            for what, mine, i in zip(("per seed", "mean [95%]", "sign-flip p", "t p"), cells, range(4)):
                check(f"ATA's pick - same-spot, {what}", mine, row[i] if row else None)
        check_arm_table("## Table 4:", table4, "table 4")
        # The full ranking, as the report lists it.
        listed = dict(re.findall(r"^- (seed \d+, \S+): (.*)$", md, flags=re.M))
        for seed in ex.seeds:
            for j, task in enumerate(ex.tasks):
                mine = ", ".join(ranked[seed][j]) if ranked.get(seed) else "affinity incomplete"
                check(f"ranking, seed {seed}, {task}", mine, listed.get(f"seed {seed}, {task}"))

    if ex.lfs_demos:
        group = [(f"LFS-{n}", lambda seed, t, n=n: ex.lfs_of(seed, n, t)) for n in ex.lfs_demos]
        check_arm_table("## Table 2:", group, "table 2")

    if ex.has_transfer:
        _, text = find_section(secs, "## Transfer matrix")
        t = tables(text or "")
        rows = {r[0]: r[1:] for r in (t[0][1:] if t else [])}
        for s, row in zip(ex.tasks, an.transfer_over_seeds()):
            for j, target in enumerate(ex.tasks):
                got = rows.get(s)
                check(f"transfer mean {s} -> {target}", f(row[j], ".2f"),
                      got[j] if got and j < len(got) else None)

    bad = check.report()
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
