#!/usr/bin/env python3
"""Estimates the A/B gate's failure rate from measured rounds, beyond what a
few dozen whole gates can show.

Pools the paired rounds of every `bench ci --against` run of one kind in a
folder made by ab-sensitivity.sh (aa-*, busy2-*, ...), then draws N
simulated gates of R rounds each, with replacement, and judges each with
the gate's own rules (the same shift bound and thresholds as
bench/src/ab/judge.rs: TIMING_RULES, the counter margins, alpha 0.01).
The rounds of one pool are treated as exchangeable, which is what the gate
itself assumes of its rounds.

Usage: bench/scripts/ab-resample.py FOLDER KIND [GATES] [ROUNDS]
e.g.   bench/scripts/ab-resample.py out/ab-sens aa 20000 10
"""
import json, os, random, re, sys

ALPHA = 0.01
# (histogram, percentile key, absolute us, relative): judge.rs TIMING_RULES.
TIMING = [
    ("controller_compute", "p50-ns", 0.5, 0.10),
    ("controller_compute", "p99-ns", 2.0, 0.25),
    ("plant_cycle_exec", "p50-ns", 1.0, 0.10),
    ("plant_cycle_exec", "p99-ns", 5.0, 0.25),
    ("state_to_torque_latency", "p50-ns", 2.0, 0.10),
    ("state_to_torque_latency", "p99-ns", 10.0, 0.25),
    ("plant_wake_latency", "p50-ns", 3.0, 0.15),
    ("plant_wake_latency", "p99-ns", 20.0, 0.50),
    ("controller_wake_latency", "p50-ns", 3.0, 0.15),
]
# (hygiene key, margin): judge.rs COUNTER_RULES, for each process.
COUNTERS = [
    ("voluntary-switches-per-cycle", 0.1),
    ("involuntary-switches-per-cycle", 0.1),
    ("syscalls-per-cycle", 0.5),
    ("ipc-allocations-per-cycle", 0.1),
    ("page-faults", 0.5),
]


def critical(n, alpha=ALPHA):
    counts = [1] + [0] * (n * (n + 1) // 2)
    for rank in range(1, n + 1):
        for t in range(len(counts) - 1, rank - 1, -1):
            counts[t] += counts[t - rank]
    c, cum = None, 0
    for t, k in enumerate(counts):
        cum += k
        if cum / 2**n <= alpha:
            c = t
        else:
            break
    return c


def lower_bound(d, c):
    w = sorted((d[i] + d[j]) / 2 for i in range(len(d)) for j in range(i, len(d)))
    return w[c]


def median(v):
    s = sorted(v)
    n = len(s)
    return s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2


def figures(side):
    """Every judged figure of one side report, by name."""
    out = {}
    for f in side["figures"]:
        for name, key, _, _ in TIMING:
            if f["name"] == name:
                out[(name, key)] = f[key] / 1000.0
    for h in side["hygiene"]:
        for key, _ in COUNTERS:
            if h.get(key) is not None:
                out[(h["process"], key)] = float(h[key])
    out["compute-misses"] = float(side["outcome"]["compute-misses"])
    return out


def checks():
    for name, key, a, r in TIMING:
        yield (name, key), (lambda base, a=a, r=r: a + r * max(median(base), 0.0))
    for p in ("plant", "controller"):
        for key, m in COUNTERS:
            yield (p, key), (lambda base, m=m: m)
    yield "compute-misses", (lambda base: 0.5)


folder, kind = sys.argv[1], sys.argv[2]
gates = int(sys.argv[3]) if len(sys.argv) > 3 else 20000
rounds = int(sys.argv[4]) if len(sys.argv) > 4 else 10
pool = []
for name in sorted(os.listdir(folder)):
    path = os.path.join(folder, name, "gate.json")
    if re.sub(r"-\d+$", "", name) != kind or not os.path.isfile(path):
        continue
    for r in json.load(open(path))["rounds"]:
        if r["base"] and r["candidate"]:
            pool.append((figures(r["base"]), figures(r["candidate"])))
if not pool:
    sys.exit(f"no {kind}-* runs with rounds in {folder}")
c = critical(rounds)
rng = random.Random(1)
failures, by_check = 0, {}
for _ in range(gates):
    draw = [rng.choice(pool) for _ in range(rounds)]
    failed = False
    for key, threshold in checks():
        base = [b[key] for b, x in draw if key in b and key in x]
        cand = [x[key] for b, x in draw if key in b and key in x]
        if len(base) < rounds:
            continue
        low = lower_bound([y - x for x, y in zip(base, cand)], c)
        if low > threshold(base):
            failed = True
            by_check[key] = by_check.get(key, 0) + 1
    failures += failed
print(f"{kind}: {len(pool)} measured rounds pooled; {gates} simulated gates of {rounds} rounds")
print(f"failed: {failures} ({100.0 * failures / gates:.3f} %)")
for key, n in sorted(by_check.items(), key=lambda kv: -kv[1]):
    print(f"  {key}: {n} ({100.0 * n / gates:.3f} %)")
