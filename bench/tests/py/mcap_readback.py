"""Reads a `bench run` folder's samples.mcap with the `mcap` Python package
(the Foxglove team's reader), as Foxglove would, and checks it against the
run's report and CSV files:

- the file is indexed (a summary with statistics and chunk indexes, which
  Foxglove uses to seek) and every channel has a JSON Schema;
- message counts per topic equal the observer's counts in report.json;
- the first state is trial 1's first tick (the observer was there from the start);
- the first and last state equal the first and last rows of
  samples-state.csv, field by field and float by float (bit for bit).

Usage: python3 mcap_readback.py RUN_DIR. Exit 0 on success, 1 on the first
difference.
"""
import csv
import json
import sys

from mcap.reader import make_reader


def fail(msg):
    print("FAIL: " + msg)
    sys.exit(1)


def main(run_dir):
    report = json.load(open(f"{run_dir}/report.json"))
    obs = report["observer"]
    with open(f"{run_dir}/samples.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None or not summary.chunk_indexes:
            fail("no summary, statistics or chunk indexes: tools cannot seek in the file")
        counts, first, last = {}, None, None
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.encoding != "jsonschema" or channel.message_encoding != "json":
                fail(f"{channel.topic}: schema {schema.encoding!r}, messages {channel.message_encoding!r}")
            if json.loads(schema.data).get("type") != "object":
                fail(f"{channel.topic}: schema is not an object schema")
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/plant/state":
                state = json.loads(message.data)
                if first is None:
                    first = state
                last = state
        stats = summary.statistics.channel_message_counts
        by_topic = {c.topic: stats[i] for i, c in summary.channels.items() if stats.get(i, 0) > 0}
    if by_topic != counts:
        fail(f"summary statistics {by_topic} != messages read {counts}")
    want = {
        "/plant/state": obs["states_logged"],
        "/controller/torque": obs["torques_logged"],
        "/plant/misses": obs["miss_events"],
    }
    for topic, n in want.items():
        if counts.get(topic, 0) != n:
            fail(f"{topic}: {counts.get(topic, 0)} messages, the observer counted {n}")
    if (first["trial"], first["index"]) != (1, 0):
        fail(f"the first state recorded is trial {first['trial']} tick {first['index']}: the observer missed the start")
    rows = list(csv.DictReader(open(f"{run_dir}/samples-state.csv")))
    for name, msg, row in (("first", first, rows[0]), ("last", last, rows[-1])):
        for key in ("seq", "trial", "index", "t_sched_ns", "t_wake_ns", "t_publish_ns", "flags", "misses"):
            if msg[key] != int(row[key]):
                fail(f"{name} state: {key} {msg[key]} in MCAP, {row[key]} in CSV")
        for j in range(3):
            for key, col in (("q", f"q{j + 1}"), ("qd", f"qd{j + 1}")):
                if msg[key][j] != float(row[col]) or repr(msg[key][j]) != repr(float(row[col])):
                    fail(f"{name} state: {key}[{j}] {msg[key][j]!r} in MCAP, {row[col]} in CSV")
    print(f"ok samples.mcap: {counts}; first state seq {first['seq']} and last seq {last['seq']} equal the CSV's")


if __name__ == "__main__":
    main(sys.argv[1])
