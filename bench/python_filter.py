#!/usr/bin/env python3
"""One safety-filter call from Python: skein's `SafetyFilter.filter` against a numpy + cvxopt
CBF-QP on the same states (the case `peer/python-filter` of `skein bench --peers`).

What is compared. The paper scenario is run once with `skein.run`; its recorded states
(p, v, û at every step, dt = 0.01 s, 5 agents) are the inputs. For each state:

- skein: `SafetyFilter.from_scenario(paper).filter(p, v, u_nominal)`, called from Python and
  timed around the call with `time.perf_counter_ns`, so the time includes everything a Python
  user pays: argument checks, the arrays in and out, the `FilterInfo` and the QP itself.
- peer: what a Robotarium-style user writes for the same filter, as bench/peers/
  paper_robotarium.py does each step: numpy builds the second-order CBF rows of every pair —
  the paper's row at the sample and the hold rows that keep ψ₁ ≥ 0 through the hold
  (docs/model.md §7.1, written out in crates/skein-py/tests/cbf_rows.py) — and
  `cvxopt.solvers.qp` solves min ‖u − û‖² subject to them. Building the rows and solving are
  both timed (a user pays both at every call); each part is also reported alone.

Why it is fair. Both solve the same problem — the paper's filter has no acceleration box,
speed, altitude or obstacle rows, and unlimited sensing range, so the pair rows are all of it —
and the script checks it: the two answers must agree to 1e-5 m/s² at every state, or it exits
with status 1 (the benchmark would then compare different problems). At cvxopt's default
stopping tolerances (abstol 1e-7, reltol 1e-6) its interior-point answer is off by up to ~1e-3
m/s² on the paper's states, so the headline peer asks cvxopt for abstol = reltol = 1e-9 (one
more iteration, ~10 % more time), which brings it within a few 1e-6 of skein: both are then
timed for the same answer. The peer at cvxopt's defaults — what bench/peers/
paper_robotarium.py runs — is timed as well and reported under `peer_cvxopt_defaults`, with its
(larger) difference; its ratio is the lower of the two.

The states are swept in run order, repeatedly, so skein's warm start sees the previous state
of the set as it would in a simulation, not the same state again (the paper's peer gives cvxopt
no warm start either). Garbage collection is off while either is timed. The reported time is
the median over every timed call.

Two sets of states: the steps where the filter was active (u differs from û by more than
1e-9 m/s² — the calls where a QP is really solved), and every step. On a step where û already
satisfies every row, skein checks the rows and returns û without solving; the peer, like
paper_robotarium.py, solves its QP at every call anyway.

Prints one JSON object on stdout. `--quick` uses a tenth of the states and fewer repetitions.
Needs numpy, cvxopt and the skein module (crates/skein-py).
"""

import argparse
import gc
import json
import platform
import sys
import time

from pathlib import Path

import cvxopt
import numpy as np
from cvxopt import solvers

import skein

try:  # beside this script: `skein bench` writes it there
    from cbf_rows import pair_rows
except ImportError:  # run from the repository
    sys.path.append(str(Path(__file__).resolve().parents[1] / "crates" / "skein-py" / "tests"))
    from cbf_rows import pair_rows

TOLERANCE = 1e-5  # m/s²: the largest |Δu| between the two answers that still means "same QP"
# cvxopt stopping tolerances: the headline peer's, and cvxopt's own defaults.
TIGHT = {"show_progress": False, "abstol": 1e-9, "reltol": 1e-9}
DEFAULTS = {"show_progress": False}


class NumpyCbfQp:
    """The centralized CBF-QP the numpy + cvxopt way, built anew at every call."""

    def __init__(self, n, dt, gamma, distance, options):
        self.n, self.dt, self.gamma, self.distance, self.options = n, dt, gamma, distance, options
        self.pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        self.P = cvxopt.matrix(np.eye(3 * n))  # ‖u − û‖² = ½ uᵀ(2I)u − 2ûᵀu + const: same argmin

    def build(self, p, v):
        """The rows G u ≤ h over u = (u_1x, u_1y, u_1z, u_2x, …)."""
        G, h = pair_rows(p, v, self.gamma, self.distance, self.dt)
        return cvxopt.matrix(G), cvxopt.matrix(h)

    def solve(self, G, h, u_nominal):
        sol = solvers.qp(self.P, cvxopt.matrix(-u_nominal.reshape(-1)), G, h, options=self.options)
        if sol["status"] != "optimal":
            raise RuntimeError(f"cvxopt: {sol['status']}")
        return np.array(sol["x"]).reshape(self.n, 3)

    def filter(self, p, v, u_nominal):
        G, h = self.build(p, v)
        return self.solve(G, h, u_nominal)


def time_skein(f, states, rounds):
    """Per-call times (ns) of `f.filter` over `rounds` sweeps of `states` in run order, and
    the answers of the last sweep."""
    f.reset()
    for p, v, uh in states:  # one untimed sweep: first-touch allocations, warm starts
        f.filter(p, v, uh)
    times, answers = [], [None] * len(states)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for _ in range(rounds):
            for k, (p, v, uh) in enumerate(states):
                t0 = clock()
                u, _info = f.filter(p, v, uh)
                times.append(clock() - t0)
                answers[k] = u
    finally:
        gc.enable()
    return times, answers


def time_peer(qp, states, rounds):
    """Per-call times (ns) of the numpy + cvxopt filter (build + solve, and each alone) over
    `rounds` sweeps of `states`, and the answers of the last sweep."""
    for p, v, uh in states[:10]:  # warm-up: imports, caches
        qp.filter(p, v, uh)
    total, build, solve, answers = [], [], [], [None] * len(states)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for _ in range(rounds):
            for k, (p, v, uh) in enumerate(states):
                t0 = clock()
                G, h = qp.build(p, v)
                t1 = clock()
                u = qp.solve(G, h, uh)
                t2 = clock()
                total.append(t2 - t0)
                build.append(t1 - t0)
                solve.append(t2 - t1)
                answers[k] = u
    finally:
        gc.enable()
    return total, build, solve, answers


def median_us(ns):
    return float(np.median(ns)) / 1e3


def max_diff(us, ws):
    return max(float(np.abs(a - b).max()) for a, b in zip(us, ws))


def compare(f, peers, states, skein_rounds, peer_rounds, recorded):
    """Times skein and each peer (name -> NumpyCbfQp) on `states`; the first peer is the
    headline one."""
    s_times, s_u = time_skein(f, states, skein_rounds)
    skein_us = median_us(s_times)
    out = {
        "states": len(states),
        "skein_us_per_call": skein_us,
        "skein_p90_us": float(np.percentile(s_times, 90)) / 1e3,
        "skein_calls": len(s_times),
        # The filter called from Python against the inputs the engine's own run applied.
        "skein_max_abs_diff_vs_run": max_diff(s_u, recorded),
    }
    for k, (name, qp) in enumerate(peers.items()):
        total, build, solve, p_u = time_peer(qp, states, peer_rounds)
        r = {
            "us_per_call": median_us(total),
            "build_us": median_us(build),
            "solve_us": median_us(solve),
            "calls": len(total),
            "ratio": median_us(total) / skein_us,
            "max_abs_diff": max_diff(s_u, p_u),
        }
        if k == 0:
            out.update({f"peer_{key}": value for key, value in r.items() if key not in ("ratio", "max_abs_diff")})
            out["ratio"] = r["ratio"]
            out["max_abs_diff"] = r["max_abs_diff"]
        else:
            out[name] = r
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a tenth of the states, fewer repetitions")
    args = ap.parse_args()

    scenario = skein.Scenario.builtin("paper")
    run = skein.run(scenario)
    f = skein.SafetyFilter.from_scenario(scenario)
    s = f.settings
    plain = (
        s["cbf"] == "second-order"
        and s["mode"] == "centralized"
        and s["accel_max"] is None
        and s["sensing_range_m"] is None
        and s["speed_max_mps"] is None
        and s["altitude_min_m"] is None
        and s["altitude_max_m"] is None
        and not s["obstacles"]
    )
    if not plain:
        sys.exit(f"python_filter.py: the paper's filter has rows the numpy peer does not build: {s}")
    if run.summary["qp"]["infeasible_steps"]:
        sys.exit("python_filter.py: the paper's run had infeasible steps; the peer has no slack")
    shape = (f.n_agents, f.dt, s["gamma"], s["safety_distance_m"])
    peers = {"peer": NumpyCbfQp(*shape, TIGHT), "peer_cvxopt_defaults": NumpyCbfQp(*shape, DEFAULTS)}

    active = np.flatnonzero(np.abs(run.u - run.u_nominal).max(axis=(1, 2)) > 1e-9)
    every = np.arange(len(run.step))
    stride = 10 if args.quick else 1
    sets = {
        # name: (states, sweeps of skein, sweeps of each peer)
        "active": (active[::stride], 10 if args.quick else 100, 1 if args.quick else 2),
        "all_steps": (every[::stride], 3 if args.quick else 20, 1),
    }
    results = {}
    for name, (idx, skein_rounds, peer_rounds) in sets.items():
        states = [(run.p[k], run.v[k], run.u_nominal[k]) for k in idx]
        results[name] = compare(f, peers, states, skein_rounds, peer_rounds, [run.u[k] for k in idx])

    a = results["active"]
    worst = max(r["max_abs_diff"] for r in results.values())
    out = {
        "scenario": "paper",
        "compared": "SafetyFilter.filter from Python vs numpy rows + cvxopt.solvers.qp, per call",
        "quick": args.quick,
        "states": a["states"],
        "skein_us_per_call": a["skein_us_per_call"],
        "peer_us_per_call": a["peer_us_per_call"],
        "ratio": a["ratio"],
        "max_abs_diff": worst,
        "tolerance": TOLERANCE,
        "peer_cvxopt_options": TIGHT,
        "active": a,
        "all_steps": results["all_steps"],
        "skein_solver": f.solver,
        "versions": {
            "skein": skein.__version__,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "cvxopt": cvxopt.__version__,
        },
    }
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")
    if worst > TOLERANCE:
        print(
            f"python_filter.py: skein and the peer disagree by {worst:.3g} m/s² (> {TOLERANCE:g}): "
            "they are not solving the same QP",
            file=sys.stderr,
        )
        sys.exit(1)


if __name__ == "__main__":
    main()
