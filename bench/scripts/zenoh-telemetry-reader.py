#!/usr/bin/env python3
"""An outside reader of a bridged loop's telemetry (docs/cross-host.md,
"Reading the telemetry from outside"), written against that page alone:
the key expression and the byte layout are read from it, and nothing of
the project's code is used. It connects to the plant-side bridge as a
zenoh client (QUIC with mutual TLS, or plain TCP), decodes each snapshot
and writes them as JSON lines.

    zenoh-telemetry-reader.py --doc docs/cross-host.md --connect quic/10.77.0.1:7447 \\
        --ca ca.pem --cert reader.pem --key reader-key.pem \\
        --key-prefix puma-ilc --services-prefix puma-ilc --count 5 --out telemetry.jsonl

Needs the Python package eclipse-zenoh (pip install eclipse-zenoh).
Exit 0 after --count snapshots, 1 when --timeout-s passes first.
"""
import argparse
import json
import re
import struct
import sys
import time

import zenoh

TYPES = {"u32": ("I", 4), "u64": ("Q", 8), "f64": ("d", 8)}


def layout(doc):
    """The (offset, name, type, count) rows of the page's telemetry table."""
    block = re.search(r"<!-- telemetry-layout.*?-->(.*?)<!-- end telemetry-layout -->", doc, re.S)
    if not block:
        sys.exit("no telemetry-layout table in the page")
    rows = []
    for line in block.group(1).splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 4 and cells[0].isdigit():
            rows.append((int(cells[0]), cells[1], cells[2], int(cells[3])))
    return rows


def telemetry_key(doc, key_prefix, services_prefix):
    """The telemetry's key, from the page's pattern KEY-PREFIX/SERVICES-PREFIX/vN/{...}."""
    m = re.search(r"`KEY-PREFIX/SERVICES-PREFIX/(v\d+)/\{([a-z,]+)\}`", doc)
    if not m or "telemetry" not in m.group(2).split(","):
        sys.exit("no key pattern with telemetry in the page")
    return f"{key_prefix}/{services_prefix}/{m.group(1)}/telemetry"


def decode(rows, payload):
    """One snapshot as a dict; a payload of another length is refused."""
    size = max(off + TYPES[t][1] * n for off, _, t, n in rows)
    if len(payload) != size:
        raise ValueError(f"{len(payload)} bytes, the layout has {size}")
    out = {}
    for off, name, t, n in rows:
        code, width = TYPES[t]
        values = struct.unpack_from(f"<{n}{code}", payload, off)
        out[name] = values[0] if n == 1 else list(values)
    return out


def session(args):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if args.ca:
        tls = "transport/link/tls"
        conf.insert_json5(f"{tls}/root_ca_certificate", json.dumps(args.ca))
        conf.insert_json5(f"{tls}/connect_certificate", json.dumps(args.cert))
        conf.insert_json5(f"{tls}/connect_private_key", json.dumps(args.key))
        conf.insert_json5(f"{tls}/enable_mtls", "true")
        conf.insert_json5(f"{tls}/verify_name_on_connect", "true")
    return zenoh.open(conf)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--doc", required=True, help="docs/cross-host.md")
    p.add_argument("--connect", required=True, help="the plant-side bridge's endpoint")
    p.add_argument("--ca")
    p.add_argument("--cert")
    p.add_argument("--key")
    p.add_argument("--key-prefix", required=True)
    p.add_argument("--services-prefix", required=True)
    p.add_argument("--count", type=int, default=5)
    p.add_argument("--timeout-s", type=float, default=60.0)
    p.add_argument("--out", required=True)
    args = p.parse_args()
    doc = open(args.doc, encoding="utf-8").read()
    rows = layout(doc)
    key = telemetry_key(doc, args.key_prefix, args.services_prefix)
    s = session(args)
    sub = s.declare_subscriber(key)
    got = 0
    deadline = time.monotonic() + args.timeout_s
    with open(args.out, "w", encoding="utf-8") as out:
        while got < args.count and time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.02)
                continue
            snap = decode(rows, sample.payload.to_bytes())
            snap["key"] = str(sample.key_expr)
            out.write(json.dumps(snap) + "\n")
            out.flush()
            got += 1
    s.close()
    print(f"zenoh-telemetry-reader: {got} snapshots from {key} via {args.connect}", file=sys.stderr)
    sys.exit(0 if got >= args.count else 1)


if __name__ == "__main__":
    main()
