#!/usr/bin/env python3
"""The dynamics oracle: Pinocchio's M (crba), bias (nonLinearEffects),
gravity (computeGeneralizedGravity) and forward dynamics (aba) of a serial
chain in a URDF, at random states within its joint limits.

    pinocchio_oracle.py ROBOT|URDF [--tip LINK] [--states N] [--seed S]

ROBOT is a description of the Python package example-robot-data (ur5,
panda, double_pendulum); URDF a path. The chain is taken as arm::chain
takes it: from the root link to the tip, links fixed to a body merged
into it, moving joints off the path (beyond the tip) left out. Prints one
JSON object: the URDF's path, the joint names, and per state q, qd, tau
and the four results. Used by arm's oracle test (arm/tests/oracle.rs).
"""
import argparse
import json
import math
import pathlib
import random
import site
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

ROBOTS = {
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "panda": "panda_description/urdf/panda.urdf",
    "double_pendulum": "double_pendulum_description/urdf/double_pendulum.urdf",
}


def robots_dir():
    for p in site.getsitepackages():
        d = pathlib.Path(p) / "cmeel.prefix/share/example-robot-data/robots"
        if d.is_dir():
            return d
    sys.exit("example-robot-data is not installed (pip install example-robot-data)")


def pruned(urdf_text, tip):
    """The URDF with only the chain to `tip` and the links fixed to it."""
    robot = ET.fromstring(urdf_text)
    joints = robot.findall("joint")
    parent_of = {j.find("child").get("link"): j for j in joints}
    path = set()
    at = tip
    while at in parent_of:
        j = parent_of[at]
        path.add(j.get("name"))
        at = j.find("parent").get("link")
    keep_links = {at}
    keep_joints = set()

    def grow(link):
        for j in joints:
            if j.find("parent").get("link") != link:
                continue
            if j.get("name") in path or j.get("type") == "fixed":
                keep_joints.add(j.get("name"))
                child = j.find("child").get("link")
                keep_links.add(child)
                grow(child)

    grow(at)
    for j in joints:
        if j.get("name") not in keep_joints:
            robot.remove(j)
    for link in robot.findall("link"):
        if link.get("name") not in keep_links:
            robot.remove(link)
    return ET.tostring(robot, encoding="unicode")


def to_pin_q(model, q):
    """Pinocchio's configuration: a continuous joint is (cos, sin)."""
    out = []
    for k, jm in enumerate(model.joints[1:]):
        out += [math.cos(q[k]), math.sin(q[k])] if jm.nq == 2 else [q[k]]
    return np.array(out)


def sample(model, rng):
    q, qd, tau = [], [], []
    for k in range(model.nv):
        lo, hi = model.lowerPositionLimit, model.upperPositionLimit
        jm = model.joints[k + 1]
        if jm.nq == 2 or not (math.isfinite(lo[jm.idx_q]) and math.isfinite(hi[jm.idx_q])):
            q.append(rng.uniform(-math.pi, math.pi))
        else:
            q.append(rng.uniform(lo[jm.idx_q], hi[jm.idx_q]))
        qd.append(rng.uniform(-2.0, 2.0))
        tau.append(rng.uniform(-20.0, 20.0))
    return q, qd, tau


def time_aba(model, data, rng, calls):
    """One pin.aba call's time (ns, the best of 5 rounds of `calls` calls
    over random states), and a trivial call's (pin.isNormalized with the
    same model and a configuration): what Python and the bindings take."""
    import time
    inputs = []
    for _ in range(64):
        q, qd, tau = sample(model, rng)
        inputs.append((to_pin_q(model, q), np.array(qd), np.array(tau)))

    def best(call):
        rounds = []
        for _ in range(5):
            t0 = time.perf_counter_ns()
            for k in range(calls):
                call(*inputs[k % 64])
            rounds.append((time.perf_counter_ns() - t0) / calls)
        return min(rounds)

    aba = best(lambda q, v, t: pin.aba(model, data, q, v, t))
    trivial = best(lambda q, v, t: pin.isNormalized(model, q))
    json.dump({"pinocchio": pin.__version__, "calls": calls, "aba_ns": aba,
               "trivial_call_ns": trivial, "aba_minus_call_ns": aba - trivial}, sys.stdout)


def main():
    a = argparse.ArgumentParser()
    a.add_argument("robot")
    a.add_argument("--tip")
    a.add_argument("--states", type=int, default=1000)
    a.add_argument("--seed", type=int, default=1)
    a.add_argument("--time-aba", type=int, metavar="CALLS",
                   help="print the time of one pin.aba call instead (bench scale --robots)")
    args = a.parse_args()
    path = robots_dir() / ROBOTS[args.robot] if args.robot in ROBOTS else pathlib.Path(args.robot)
    text = path.read_text()
    if args.tip:
        text = pruned(text, args.tip)
    model = pin.buildModelFromXML(text)
    data = model.createData()
    rng = random.Random(args.seed)
    if args.time_aba:
        return time_aba(model, data, rng, args.time_aba)
    states = []
    for _ in range(args.states):
        q, qd, tau = sample(model, rng)
        qp, v, t = to_pin_q(model, q), np.array(qd), np.array(tau)
        m = pin.crba(model, data, qp)
        m = np.triu(m) + np.triu(m, 1).T
        states.append({
            "q": q,
            "qd": qd,
            "tau": tau,
            "mass_matrix": m.tolist(),
            "bias": pin.nonLinearEffects(model, data, qp, v).tolist(),
            "gravity": pin.computeGeneralizedGravity(model, data, qp).tolist(),
            "qdd": pin.aba(model, data, qp, v, t).tolist(),
        })
    json.dump({
        "urdf": str(path),
        "pinocchio": pin.__version__,
        "joints": list(model.names)[1:],
        "states": states,
    }, sys.stdout)


if __name__ == "__main__":
    main()
