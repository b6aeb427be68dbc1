#!/usr/bin/env python3
"""Time per call of arm's generic dynamics beside Pinocchio's, on the same
URDF in the same run: forward dynamics (ours: bias + CRBA + Cholesky;
Pinocchio: aba), the mass matrix (crba) and the bias (ours: one RNEA pass;
Pinocchio: nonLinearEffects). Pinocchio is called from Python: the cost of
a call that computes nothing (aba on a model with no joint, the same
binding and argument conversion) is timed too and subtracted (below).

    arm/examples/dynamics_speed.py [ROBOT|URDF [TIP]] ...

Defaults to the Panda to panda_link8 and the UR5 of example-robot-data.
Needs pin and example-robot-data (pip), and builds the Rust side with
cargo (arm/examples/dynamics_speed.rs). A benchmark, not a test: the
figures are this machine's, now.
"""
import json
import pathlib
import random
import statistics
import subprocess
import sys
import time

import numpy as np
import pinocchio as pin

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "oracle"))
import pinocchio_oracle as oracle  # noqa: E402

STATES, BATCHES = 1000, 21


def per_call(fn, args):
    """Median over batches of ns per call of fn(*a) for a in args."""
    runs = []
    for _ in range(BATCHES):
        t = time.perf_counter_ns()
        for a in args:
            fn(*a)
        runs.append((time.perf_counter_ns() - t) / len(args))
    return statistics.median(runs)


def pinocchio(text):
    model = pin.buildModelFromXML(text)
    data = model.createData()
    rng = random.Random(1)
    states = []
    for _ in range(STATES):
        q, qd, tau = oracle.sample(model, rng)
        states.append((oracle.to_pin_q(model, q), np.array(qd), np.array(tau)))
    # Two calls that compute next to nothing: aba on a model with no joint
    # (the same binding, empty vectors), and integrate on this model (the
    # same vectors in, a new one out, n additions). The larger is taken as
    # the overhead, which favours Pinocchio.
    empty = pin.Model()
    ed = empty.createData()
    z = np.zeros(0)
    overhead = max(
        per_call(lambda: pin.aba(empty, ed, z, z, z), [()] * STATES),
        per_call(lambda q, v, t: pin.integrate(model, q, v), states),
    )
    return model.nv, overhead, {
        "forward_ns": per_call(lambda q, v, t: pin.aba(model, data, q, v, t), states) - overhead,
        "mass_matrix_ns": per_call(lambda q, v, t: pin.crba(model, data, q), states) - overhead,
        "bias_ns": per_call(lambda q, v, t: pin.nonLinearEffects(model, data, q, v), states)
        - overhead,
    }


def main():
    args = sys.argv[1:] or ["panda", "panda_link8", "ur5"]
    robots, i = [], 0
    while i < len(args):
        tip = args[i + 1] if i + 1 < len(args) and args[i + 1].startswith("panda_") else None
        robots.append((args[i], tip))
        i += 2 if tip else 1
    print(f"pinocchio {pin.__version__}; ns per call, the median of {BATCHES} batches of {STATES} states")
    print(f"{'robot':<18}{'joints':>7}{'call':>13}{'ours':>10}{'pinocchio':>11}{'ratio':>8}")
    for robot, tip in robots:
        path = oracle.robots_dir() / oracle.ROBOTS[robot] if robot in oracle.ROBOTS else pathlib.Path(robot)
        text = path.read_text()
        if tip:
            text = oracle.pruned(text, tip)
        pruned = pathlib.Path("/tmp") / f"dynamics-speed-{path.stem}.urdf"
        pruned.write_text(text)
        ours = json.loads(subprocess.run(
            ["cargo", "run", "--release", "-q", "-p", "arm", "--example", "dynamics_speed", "--", str(pruned)],
            check=True, capture_output=True, text=True).stdout)
        n, overhead, theirs = pinocchio(text)
        for call in ["forward_ns", "mass_matrix_ns", "bias_ns"]:
            print(f"{robot:<18}{n:>7}{call.removesuffix('_ns'):>13}{ours[call]:>10.0f}"
                  f"{theirs[call]:>11.0f}{ours[call] / theirs[call]:>8.2f}")
        print(f"{'':<18}{'':>7}  (Python's call overhead, subtracted: {overhead:.0f} ns)")


if __name__ == "__main__":
    main()
