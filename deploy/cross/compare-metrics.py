#!/usr/bin/env python3
"""Compares two bench offline metrics.csv files cell by cell.

    compare-metrics.py A.csv B.csv [--limit 1e-12]

Text cells must be equal. For numbers it prints the worst relative
difference |a - b| / max(|a|, |b|) and where it is, and the first cell that
differs at all; it exits 1 when the worst exceeds the limit (or the files
differ in shape or text).
"""
import argparse
import csv
import math
import sys


def rel(a: float, b: float) -> float:
    if a == b:
        return 0.0
    if math.isnan(a) or math.isnan(b):
        return math.inf
    return abs(a - b) / max(abs(a), abs(b))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--limit", type=float, default=1e-12)
    args = ap.parse_args()
    with open(args.a, newline="") as fa, open(args.b, newline="") as fb:
        ra, rb = list(csv.reader(fa)), list(csv.reader(fb))
    if not ra or ra[0] != rb[0] or len(ra) != len(rb):
        print(f"shape differs: {len(ra)} rows against {len(rb)}, headers {ra[:1]} / {rb[:1]}")
        return 1
    header = ra[0]
    worst, where, first, cells, exact = 0.0, "none", None, 0, 0
    for row, (la, lb) in enumerate(zip(ra[1:], rb[1:]), start=1):
        for col, (x, y) in enumerate(zip(la, lb)):
            try:
                fx, fy = float(x), float(y)
            except ValueError:
                if x != y:
                    print(f"row {row}, {header[col]}: {x!r} against {y!r}")
                    return 1
                continue
            cells += 1
            exact += x == y
            r = rel(fx, fy)
            if r > 0 and first is None:
                first = f"row {row} (trial {la[0]}), column {header[col]}, {r:.1e}"
            if r > worst:
                worst, where = r, f"row {row} (trial {la[0]}), column {header[col]}: {x} against {y}"
    print(f"{cells} numbers, {exact} identical as text; worst relative difference {worst:.3e} at {where}")
    if first is not None:
        print(f"first difference: {first}")
    if worst > args.limit:
        print(f"over the limit {args.limit:.0e}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
