"""skein's safety filter inside your own simulator loop (the Robotarium way).

A hand-written numpy simulation of N double integrators (default 6) that start evenly spaced
on a circle and swap places with the agent opposite, so that every path runs through the
centre. Each agent follows a saturated PD controller towards its goal (the nominal input
û_i); every step, ``skein.SafetyFilter.filter(p, v, u_nominal)`` turns the nominal inputs into
the closest inputs (least squares) that keep every pair at least D_s apart, and the loop
integrates the held input exactly:

    p ← p + v·dt + ½·u·dt²,    v ← v + u·dt.

The same loop runs twice, with and without the filter, and prints the smallest pairwise
distance of each (without the filter the agents meet in the middle, much closer than D_s;
with it no pair comes closer than D_s), the steps at which the filter changed the input and
the steps whose QP was infeasible (relaxed). ``--plot FILE`` draws the closest pair's
distance over time and the paths in the horizontal plane.

    python filter_loop.py                      # 6 agents, centralized QP
    python filter_loop.py --agents 8 --plot swap.png
    python filter_loop.py --mode decentralized   # each agent its own QP: here they stall

Samples are every step; the distances are those at the steps.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

import skein


def start_and_goals(n: int, radius: float, altitude: float, skew_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Starts evenly spaced on a circle; each goal is the opposite point, turned by `skew_deg`
    so that the exactly symmetric head-on meeting (where every barrier pushes straight back
    and the agents would stall) is avoided."""
    a = 2.0 * np.pi * np.arange(n) / n
    b = a + np.pi + np.deg2rad(skew_deg)
    ring = lambda ang: np.stack([radius * np.cos(ang), radius * np.sin(ang), np.full(n, altitude)], axis=1)
    return ring(a), ring(b)


def pd(p: np.ndarray, v: np.ndarray, goal: np.ndarray, kp: float, kd: float, u_max: float) -> np.ndarray:
    """Nominal input: PD towards the goal, each agent's input clipped to norm u_max (m/s²)."""
    u = kp * (goal - p) - kd * v
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    return u * np.minimum(1.0, u_max / np.maximum(norm, 1e-12))


def min_pair_distance(p: np.ndarray) -> tuple[float, int, int]:
    """Smallest ‖p_i − p_j‖ over i < j, and the pair (0-based)."""
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    d[np.diag_indices(len(p))] = np.inf
    k = int(np.argmin(d))
    i, j = divmod(k, len(p))
    return float(d[i, j]), min(i, j), max(i, j)


def simulate(args: argparse.Namespace, use_filter: bool) -> dict:
    """One run of the loop; returns the history and the counts."""
    n, dt = args.agents, args.dt
    steps = int(round(args.duration / dt))
    p, goal = start_and_goals(n, args.radius, 2.0, args.skew)
    v = np.zeros_like(p)
    settings = {"gamma": args.gamma, "safety_distance": args.safety_distance, "mode": args.mode}
    if args.accel_max is not None:
        settings["accel_max"] = args.accel_max
    safety = skein.SafetyFilter(n, dt=dt, **settings) if use_filter else None
    u = np.zeros_like(p)  # reused as the filter's `out` buffer
    closest = np.empty(steps + 1)
    path = np.empty((steps + 1, n, 3))
    closest[0], path[0] = min_pair_distance(p)[0], p
    best = (np.inf, 0, 0, 0.0)
    active = infeasible = 0
    max_slack = 0.0
    t0 = time.perf_counter()
    for k in range(steps):
        u_nom = pd(p, v, goal, args.kp, args.kd, args.u_max)
        if safety is not None:
            _, info = safety.filter(p, v, u_nom, out=u)
            active += info.active
            infeasible += info.infeasible
            max_slack = max(max_slack, info.max_slack)
        else:
            u[:] = u_nom
        p = p + v * dt + 0.5 * u * dt * dt
        v = v + u * dt
        d, i, j = min_pair_distance(p)
        closest[k + 1], path[k + 1] = d, p
        if d < best[0]:
            best = (d, i, j, (k + 1) * dt)
    return {
        "filter": use_filter,
        "t": np.arange(steps + 1) * dt,
        "closest": closest,
        "path": path,
        "goal": goal,
        "min_distance": best[0],
        "pair": best[1:3],
        "at": best[3],
        "active_steps": active,
        "infeasible_steps": infeasible,
        "max_slack": max_slack,
        "steps": steps,
        "final_error": float(np.max(np.linalg.norm(p - goal, axis=1))),
        "wall_s": time.perf_counter() - t0,
    }


def plot(file: str, runs: list[dict], ds: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_d, ax_xy) = plt.subplots(1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [1.5, 1]})
    colours = {True: "tab:blue", False: "tab:red"}
    for r in runs:
        name = "with the filter" if r["filter"] else "without the filter"
        ax_d.plot(r["t"], r["closest"], color=colours[r["filter"]], lw=1.8,
                  label=f"{name}: min {r['min_distance']:.3f} m")
        ax_d.plot(r["at"], r["min_distance"], "o", color=colours[r["filter"]], mec="k")
    ax_d.axhline(ds, color="k", ls="--", lw=1.5, label=f"D_s = {ds:g} m")
    ax_d.set_xlabel("t (s)")
    ax_d.set_ylabel("closest pair, min over i < j of ‖p_i − p_j‖ (m)")
    ax_d.set_ylim(bottom=0.0)
    ax_d.set_xlim(runs[0]["t"][0], runs[0]["t"][-1])
    ax_d.grid(alpha=0.3)
    ax_d.legend(loc="lower right")
    ax_d.set_title("Closest pair over time")

    n = runs[0]["path"].shape[1]
    cmap = plt.get_cmap("tab10")
    for r in runs:
        ls = "-" if r["filter"] else ":"
        for i in range(n):
            ax_xy.plot(r["path"][:, i, 0], r["path"][:, i, 1], ls, color=cmap(i % 10), lw=1.6 if r["filter"] else 1.2)
    for i in range(n):
        ax_xy.plot(*runs[0]["path"][0, i, :2], "o", color=cmap(i % 10), mec="k")
        ax_xy.plot(*runs[0]["goal"][i, :2], "s", color="w", mec=cmap(i % 10), mew=2)
    from matplotlib.lines import Line2D

    ax_xy.legend(
        handles=[
            Line2D([], [], color="grey", ls="-", label="with the filter"),
            Line2D([], [], color="grey", ls=":", label="without the filter"),
            Line2D([], [], color="grey", marker="o", ls="", mec="k", label="start"),
            Line2D([], [], color="w", marker="s", ls="", mec="grey", mew=2, label="goal"),
        ],
        loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=4, fontsize=8, frameon=False,
    )
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x (m)")
    ax_xy.set_ylabel("y (m)")
    ax_xy.grid(alpha=0.3)
    ax_xy.set_title(f"Paths in the horizontal plane ({n} agents, a colour each)")
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(file)), exist_ok=True)
    fig.savefig(file, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=6, help="number of agents (default 6)")
    ap.add_argument("--radius", type=float, default=5.0, help="radius of the start circle (m, default 5)")
    ap.add_argument("--skew", type=float, default=5.0,
                    help="goal turned from the antipode by this (deg, default 5; 0 stalls the filtered agents)")
    ap.add_argument("--dt", type=float, default=0.01, help="time step = input hold time (s, default 0.01)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated time (s, default 20)")
    ap.add_argument("--kp", type=float, default=1.0, help="PD position gain (1/s², default 1)")
    ap.add_argument("--kd", type=float, default=2.0, help="PD velocity gain (1/s, default 2)")
    ap.add_argument("--u-max", type=float, default=2.0, help="norm bound on the nominal input (m/s², default 2)")
    ap.add_argument("--gamma", type=float, default=2.0, help="CBF decay rate γ (1/s, default 2)")
    ap.add_argument("--safety-distance", type=float, default=2.0, help="D_s (m, default 2)")
    ap.add_argument("--mode", choices=["centralized", "decentralized"], default="centralized")
    ap.add_argument("--accel-max", type=float, default=None, help="filter's per-axis input bound |u_i|∞ (m/s²; default none)")
    ap.add_argument("--plot", metavar="FILE", help="draw the closest pair over time and the paths into FILE (.png, .pdf)")
    args = ap.parse_args(argv)
    if args.agents < 2:
        ap.error("--agents: at least 2")

    runs = [simulate(args, use_filter=False), simulate(args, use_filter=True)]
    ds = args.safety_distance
    print(f"{args.agents} agents swap places through the centre of a {args.radius:g} m circle; "
          f"{runs[0]['steps']} steps of dt = {args.dt:g} s; D_s = {ds:g} m, γ = {args.gamma:g} 1/s, {args.mode} QP")
    for r in runs:
        i, j = r["pair"]
        print(f"  {'with' if r['filter'] else 'without'} the filter:")
        print(f"    min pairwise distance {r['min_distance']:.4f} m {'>=' if r['min_distance'] >= ds - 1e-6 else '<'} D_s "
              f"(agents {i} and {j}, 0-based, at t = {r['at']:.2f} s)")
        stalled = "  (stalled short of the goals: a deadlock)" if r["final_error"] > 0.1 else ""
        print(f"    at the end, the farthest agent is {r['final_error']:.3f} m from its goal{stalled}")
        if r["filter"]:
            print(f"    the filter acted on {r['active_steps']} of {r['steps']} steps; infeasible (relaxed) steps "
                  f"{r['infeasible_steps']}, max slack {r['max_slack']:.3g}; loop wall time {r['wall_s']:.2f} s")
    # Machine-readable lines (the tests read these).
    print(f"min_distance_unfiltered_m = {runs[0]['min_distance']:.9f}")
    print(f"min_distance_filtered_m = {runs[1]['min_distance']:.9f}")
    print(f"safety_distance_m = {ds:.9f}")
    print(f"active_steps = {runs[1]['active_steps']}")
    print(f"infeasible_steps = {runs[1]['infeasible_steps']}")
    if args.plot:
        plot(args.plot, runs, ds)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
