#!/usr/bin/env python3
"""The paper scenario (SPEC §7, `skein run paper`) written the Robotarium way: numpy for the
formation protocol and the barrier rows, and a cvxopt QP built and solved at every control step.

This is the peer `skein bench --peers` times as a whole process next to `skein run paper`. It
reproduces the same model as skein (SPEC §1-§7):

- 5 double integrators, exact sample-and-hold steps of dt = 0.01 s for 50 s (5000 steps);
- phase 0: centre c(t) = (0.5t, 1.5 sin 0.1t, 2 + 0.05t), the V offsets; phase 1 from 20 s:
  pentagon of radius 3 about c(t + 5), UAV i at angle 2*pi*i/5; smooth 5 s quintic blend;
- topologies G1 (tree from 1), G2 (ring), G3 (reverse ring), cycled every 3 s;
- protocol eq. 3 with k1 = 1, k2 = 2, k3 = 0.5, k4 = 1;
- second-order CBF, gamma = 2, D_s = 2 m, unlimited range, with skein's rows per pair (the
  paper's row at the sample and the hold rows, docs/model.md §7.1, from cbf_rows.py);
- one centralized QP  min ||u - u_hat||^2  s.t. all pair rows, solved by cvxopt every step;
- skein's deadlock rule with its default settings (`safety::deadlock`).

It prints one JSON object: minimum distance, violations, tracking errors and timings.
Only numpy and cvxopt are needed, and cbf_rows.py (crates/skein-py/tests) beside the script or
in the repository.
"""

import json
import math
import sys
import time

from pathlib import Path

import numpy as np
from cvxopt import matrix, solvers

try:  # beside this script: `skein bench` writes it there
    from cbf_rows import one_pair
except ImportError:  # run from the repository
    sys.path.append(str(Path(__file__).resolve().parents[2] / "crates" / "skein-py" / "tests"))
    from cbf_rows import one_pair

solvers.options["show_progress"] = False

N = 5
DT = 0.01
STEPS = 5000  # 50 s
K1, K2, K3, K4 = 1.0, 2.0, 0.5, 1.0
GAMMA = 2.0
DS = 2.0
P0 = np.array([[0, 0, 2], [2, 2, 2], [-2, 2, 2], [4, 4, 2], [-4, 4, 2]], dtype=float)
OFF0 = np.array([[0, 0, 0], [2, 2, 0], [-2, 2, 0], [4, 4, 0], [-4, 4, 0]], dtype=float)
OFF1 = np.array([[3 * math.cos(2 * math.pi * i / 5), 3 * math.sin(2 * math.pi * i / 5), 0.0] for i in range(1, 6)])
SWITCH_STEP = 2000  # 20 s
BLEND_S = 5.0
DWELL_STEPS = 300  # 3 s
# Edges (from, to), 1-based as in SPEC §7: `to` receives from `from`.
G = [
    [(1, 2), (1, 3), (2, 4), (3, 5)],
    [(1, 2), (2, 3), (3, 4), (4, 5), (5, 1)],
    [(2, 1), (3, 2), (4, 3), (5, 4), (1, 5)],
]
ADJ = []
for edges in G:
    a = np.zeros((N, N))
    for f, t in edges:
        a[t - 1, f - 1] = 1.0
    ADJ.append(a)
# Deadlock rule defaults (skein safety::deadlock).
DL_ERROR, DL_PROGRESS, DL_MOD, DL_HOLD, DL_GAIN = 0.3, 0.05, 0.01, 1.0, 1.0


def centre(t):
    p = np.array([0.5 * t, 1.5 * math.sin(0.1 * t), 2 + 0.05 * t])
    v = np.array([0.5, 0.15 * math.cos(0.1 * t), 0.05])
    a = np.array([0.0, -0.015 * math.sin(0.1 * t), 0.0])
    return p, v, a


def blend(tau):
    if tau <= 0:
        return 0.0, 0.0, 0.0
    if tau >= 1:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    return (t3 * (10 - 15 * tau + 6 * t2), 30 * t2 * (1 - 2 * tau + t2), 60 * tau * (1 - 3 * tau + 2 * t2))


def references(k):
    t = k * DT
    c0p, c0v, c0a = centre(t)
    r0 = (c0p + OFF0, np.tile(c0v, (N, 1)), np.tile(c0a, (N, 1)))
    if k < SWITCH_STEP:
        return r0
    c1p, c1v, c1a = centre(t + 5.0)
    r1 = (c1p + OFF1, np.tile(c1v, (N, 1)), np.tile(c1a, (N, 1)))
    tau = (t - SWITCH_STEP * DT) / BLEND_S
    if tau >= 1.0:
        return r1
    b, db, ddb = blend(tau)
    db, ddb = db / BLEND_S, ddb / BLEND_S**2
    dp, dv = r1[0] - r0[0], r1[1] - r0[1]
    return (r0[0] + dp * b, r0[1] + dv * b + dp * db, r0[2] + (r1[2] - r0[2]) * b + dv * (2 * db) + dp * ddb)


def main():
    t_start = time.perf_counter()
    p, v = P0.copy(), np.zeros((N, 3))
    timer, active = np.zeros(N), np.zeros(N, dtype=bool)
    towards = [None] * N
    modification, blockers = np.zeros(N), [None] * N
    min_d, violations, events = math.inf, 0, 0
    win = {(10.0, 20.0): 0.0, (40.0, 50.0): 0.0}
    qp_time, qps = 0.0, 0
    P = matrix(np.eye(3 * N))
    for k in range(STEPS + 1):
        t = k * DT
        mode = (k // DWELL_STEPS) % 3
        rp, rv, ra = references(k)
        ep, ev = p - rp, v - rv
        # Metrics.
        d = min(np.linalg.norm(p[i] - p[j]) for i in range(N) for j in range(i + 1, N))
        min_d = min(min_d, d)
        violations += d < DS - 1e-6
        emax = np.linalg.norm(ep, axis=1).max()
        for (a, b) in win:
            if a - 1e-9 <= t < b - 1e-9:
                win[(a, b)] = max(win[(a, b)], emax)
        # Protocol, paper eq. 3.
        A = ADJ[mode]
        deg = A.sum(axis=1)[:, None]
        u_hat = ra - K1 * ep - K2 * ev - K3 * (deg * ep - A @ ep) - K4 * (deg * ev - A @ ev)
        # Deadlock rule.
        for i in range(N):
            if blockers[i] is not None:
                towards[i] = blockers[i]
            err = np.linalg.norm(ep[i])
            closing = ep[i] @ ev[i] / err if err > 0 else 0.0
            blocked = modification[i] > DL_MOD
            stalled = err > DL_ERROR and closing > -DL_PROGRESS and blocked
            if active[i]:
                clear = err <= DL_ERROR or not blocked
                timer[i] = timer[i] + DT if clear else 0.0
                if timer[i] >= 0.5 * DL_HOLD:
                    active[i], timer[i] = False, 0.0
            else:
                timer[i] = timer[i] + DT if stalled else 0.0
                if timer[i] >= DL_HOLD:
                    active[i], timer[i] = True, 0.0
                    events += 1
            if active[i] and towards[i] is not None:
                side = np.cross([0.0, 0.0, 1.0], towards[i])
                if np.linalg.norm(side) < 0.1:
                    side = np.cross([1.0, 0.0, 0.0], towards[i])
                u_hat[i] += side / np.linalg.norm(side) * (DL_GAIN * max(np.linalg.norm(u_hat[i]), 0.5))
        # The CBF-QP, built and solved every step.
        rows, rhs, owners = [], [], []
        for i in range(N):
            for j in range(i + 1, N):
                dp, dv = p[i] - p[j], v[i] - v[j]
                tw = -dp / np.linalg.norm(dp)
                for c, bound in one_pair(dp, dv, GAMMA, DS, DT):
                    row = np.zeros(3 * N)
                    row[3 * i : 3 * i + 3] = -c
                    row[3 * j : 3 * j + 3] = c
                    rows.append(row)
                    rhs.append(bound)
                    owners.append((i, j, tw))
        q0 = time.perf_counter()
        sol = solvers.qp(P, matrix(-u_hat.reshape(-1)), matrix(np.array(rows)), matrix(np.array(rhs)))
        qp_time += time.perf_counter() - q0
        qps += 1
        u = np.array(sol["x"]).reshape(N, 3)
        z = np.array(sol["z"]).reshape(-1)
        modification = np.linalg.norm(u - u_hat, axis=1)
        blockers, best = [None] * N, np.zeros(N)
        for m, (i, j, tw) in zip(z, owners):
            if m > 1e-7 and m > best[i]:
                best[i], blockers[i] = m, tw
            if m > 1e-7 and m > best[j]:
                best[j], blockers[j] = m, -tw
        if k == STEPS:
            break
        p = p + v * DT + 0.5 * u * DT * DT
        v = v + u * DT
    wall = time.perf_counter() - t_start
    out = {
        "scenario": "paper",
        "implementation": "python numpy + cvxopt (Robotarium way)",
        "steps": STEPS,
        "min_distance_m": min_d,
        "violations": int(violations),
        "tracking_windows_max_error_m": [win[w] for w in sorted(win)],
        "final_tracking_error_m": float(np.linalg.norm(ep, axis=1).max()),
        "deadlock_events": events,
        "qp_solves": qps,
        "mean_qp_s": qp_time / qps,
        "wall_time_s": wall,
    }
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
