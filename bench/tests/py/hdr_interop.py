"""Reads a `bench run` folder with HdrHistogram's own Python package (`hdrh`,
PyPI `hdrhistogram`), as a user's tool would, and checks it against the
report:

- every histogram embedded in report.json decodes, and its percentiles equal
  the report's summary;
- latency.hlog reads with hdrh's HistogramLogReader; its intervals, summed
  per tag, equal the embedded histogram of the same name (count, percentiles
  and max).

Usage: python3 hdr_interop.py RUN_DIR. Exit 0 and one line per histogram on
success; a message and exit 1 on the first difference.
"""
import json
import math
import sys

from hdrh.histogram import HdrHistogram
from hdrh.log import HistogramLogReader

PERCENTILES = [("p50_ns", 50.0), ("p90_ns", 90.0), ("p99_ns", 99.0), ("p999_ns", 99.9), ("p9999_ns", 99.99)]


def fail(msg):
    print("FAIL: " + msg)
    sys.exit(1)


def value_at_rank(h, percentile):
    """The report's percentile definition (Rust hdrhistogram): the highest
    equivalent value of the first value whose cumulative count reaches
    ceil(q * N). hdrh's own get_value_at_percentile rounds the rank to the
    nearest instead, as Java does, so the two differ only where q * N has a
    fractional part below one half (p99.99 of 6007 values, say): the counts
    below are compared bucket by bucket, so the figures agree under either
    definition."""
    total = h.get_total_count()
    rank = max(1, math.ceil(percentile / 100.0 * total - 1e-9))
    for item in h.get_recorded_iterator():
        if item.total_count_to_this_value >= rank:
            return h.get_highest_equivalent_value(item.value_iterated_to)
    return h.get_max_value()


def check_against(name, h, summary, what):
    if h.get_total_count() != summary["count"]:
        fail(f"{name} ({what}): count {h.get_total_count()} != report {summary['count']}")
    if summary["count"] == 0:
        return
    for key, p in PERCENTILES:
        v = value_at_rank(h, p)
        if v != summary[key]:
            fail(f"{name} ({what}): p{p} {v} != report {key} {summary[key]}")
    if abs(h.get_mean_value() - summary["mean_ns"]) > 1e-6 * max(1.0, summary["mean_ns"]):
        fail(f"{name} ({what}): mean {h.get_mean_value()} != report {summary['mean_ns']}")
    if h.get_max_value() != summary["max_ns"]:
        fail(f"{name} ({what}): max {h.get_max_value()} != report {summary['max_ns']}")


def main(run_dir):
    report = json.load(open(f"{run_dir}/report.json"))
    stored = []
    for side in ("plant", "controller"):
        stored += report[side]["histograms"]
    embedded = {}
    for s in stored:
        h = HdrHistogram.decode(s["hdr_v2_compressed_base64"])
        check_against(s["name"], h, s["summary"], "embedded")
        embedded[s["name"]] = s["summary"]
    ref = HdrHistogram(1, 10_000_000_000, 3)
    reader = HistogramLogReader(f"{run_dir}/latency.hlog", ref)
    sums, intervals = {}, {}
    while True:
        h = reader.get_next_interval_histogram()
        if h is None:
            break
        tag = h.get_tag()
        if tag not in sums:
            sums[tag] = HdrHistogram(1, 10_000_000_000, 3)
            intervals[tag] = 0
        sums[tag].add(h)
        intervals[tag] += 1
    if set(sums) != set(embedded):
        fail(f"tags in latency.hlog {sorted(sums)} != histograms in report.json {sorted(embedded)}")
    for name, summary in embedded.items():
        check_against(name, sums[name], summary, "latency.hlog, summed")
        print(f"ok {name}: {summary['count']} values, {intervals[name]} intervals, p99 {summary['p99_ns']} ns")


if __name__ == "__main__":
    main(sys.argv[1])
