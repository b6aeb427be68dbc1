#!/usr/bin/env python3
"""Summarises a folder of `bench ci --against` runs made by ab-sensitivity.sh:
per kind (aa, busy1, busy2, ...) the runs, how many failed with the 95 %
Clopper-Pearson interval of the rate, which checks failed, the median
controller_compute p50 shift with its median lower bound, and wall times."""
import json, os, re, statistics, sys
from math import comb


def clopper_pearson(k, n, a=0.05):
    def cdf(x, p):  # P(X <= x), X ~ Binomial(n, p)
        return sum(comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(x + 1))

    def solve(f):  # the p in [0, 1] where f changes sign (f increasing)
        lo, hi = 0.0, 1.0
        for _ in range(60):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
        return (lo + hi) / 2

    low = 0.0 if k == 0 else solve(lambda p: (1 - cdf(k - 1, p)) - a / 2)
    high = 1.0 if k == n else solve(lambda p: a / 2 - cdf(k, p))
    return low, high


root = sys.argv[1]
kinds = {}
for name in sorted(os.listdir(root)):
    path = os.path.join(root, name, "gate.json")
    if not os.path.isfile(path):
        continue
    kind = re.sub(r"-\d+$", "", name)
    g = json.load(open(path))
    failed = [c["what"] for c in g["checks"] if c["gated"] and not c["pass"]]
    compute = next(c for c in g["checks"] if c["what"] == "controller_compute p50")
    kinds.setdefault(kind, []).append((failed, compute["effect"]["shift"], g["wall-s"]))

print(f"{'kind':<8} {'runs':>4} {'failed':>6} {'rate':>6} {'95 % interval':>15}  "
      f"{'compute p50 shift':>17} {'lower bound':>11} {'wall s':>7}  failing checks")
for kind, runs in sorted(kinds.items(), key=lambda kv: (kv[0] != "aa", len(kv[0]), kv[0])):
    n = len(runs)
    k = sum(1 for f, _, _ in runs if f)
    lo, hi = clopper_pearson(k, n)
    shift = statistics.median(s["estimate"] for _, s, _ in runs)
    low = statistics.median(s["low"] for _, s, _ in runs)
    wall = statistics.median(w for _, _, w in runs)
    checks = {}
    for f, _, _ in runs:
        for w in f:
            checks[w] = checks.get(w, 0) + 1
    what = ", ".join(f"{w} x{c}" for w, c in sorted(checks.items(), key=lambda x: -x[1]))
    print(f"{kind:<8} {n:>4} {k:>6} {k / n:>6.2f} [{lo:5.3f}, {hi:5.3f}]  "
          f"{shift:>+14.3f} us {low:>+8.3f} us {wall:>7.0f}  {what}")

# How wide the A/A gates' intervals are: the noise each timing check sees,
# beside the smallest shift that fails it.
aa = [n for n in sorted(os.listdir(root)) if n.startswith("aa-") and os.path.isfile(os.path.join(root, n, "gate.json"))]
if aa:
    widths = {}
    for n in aa:
        for c in json.load(open(os.path.join(root, n, "gate.json")))["checks"]:
            e = c.get("effect")
            if e and c["kind"] == "timing" and e["shift"]["high"] is not None:
                widths.setdefault(c["what"], []).append((e["shift"]["high"] - e["shift"]["low"], e["base"], c["limit"]))
    print(f"\nA/A interval widths (at each check's Holm level, median over {len(aa)} gates)")
    print(f"{'check':<48} {'width':>8} {'base median':>12} {'fails above':>12}")
    for what, v in widths.items():
        med = lambda i: statistics.median(x[i] for x in v)
        print(f"{what:<48} {med(0):>8.3f} {med(1):>12.3f} {med(2):>12.3f}")
