"""A parameter sweep of a skein scenario, fanned out over a dask.distributed cluster.

Takes a scenario (default: the built-in ``paper``), writes it as a dict of its TOML tables
(``skein.scenario_dict``), and for every point of a grid of settings — by default the CBF's
decay rate γ (``safety.gamma``) × the safety distance D_s (``safety.safety_distance_m``), 4 × 2
= 8 runs — sets them in a copy of the dict, validates it (``skein.Scenario.from_dict``) and runs
it (``skein.run``) as one dask task. Each task returns a small dict: the point's settings and
the fields of its summary (closest approach, steps with a pair closer than D_s, QP counts, tracking error
in each steady-state window, the worker that ran it). The script prints them as a table and,
with ``--csv FILE``, writes them as CSV.

By default the cluster is a ``LocalCluster`` of 2 worker processes with one thread each, started
and stopped by the script. ``--scheduler ADDRESS`` (e.g. ``tcp://10.0.0.5:8786``) connects the
same code to a running cluster instead; its workers need the ``skein`` module installed (the
script asks each worker for its version first). The scenario travels as data, so a scenario
file given with ``--scenario`` need only exist where the script runs.

    python dask_sweep.py                                        # 8 runs of paper, local cluster
    python dask_sweep.py --duration 30 --csv sweep.csv
    python dask_sweep.py --param gains.k1=0.5,1,2 --param gains.k2=1,2
    python dask_sweep.py --scheduler tcp://scheduler:8786 --param safety.gamma=0.25,0.5,1,2,4,8
"""

from __future__ import annotations

import argparse
import copy
import csv
import itertools
import os
import sys
import time
import tomllib
from typing import Any

DEFAULT_GRID = ["safety.gamma=0.5,1,2,4", "safety.safety_distance_m=1.5,2"]


def parse_param(text: str) -> tuple[str, list[Any]]:
    """``KEY=V1,V2,…`` → (KEY, [values]); each value read as a TOML value (1, 0.5, true, "s"),
    else taken as a string."""
    key, sep, values = text.partition("=")
    if not sep or not key.strip() or not values.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=V1,V2,… (e.g. safety.gamma=0.5,1,2)")

    def value(v: str) -> Any:
        try:
            return tomllib.loads(f"v = {v.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            return v.strip()

    return key.strip(), [value(v) for v in values.split(",")]


def positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{text}: must be a positive number of seconds")
    return v


def set_path(d: dict, key: str, value: Any) -> None:
    """Sets ``d[a][b]…`` for the dotted key ``a.b…``; a number takes the type of the value it
    replaces (an int for an int, a float for a float)."""
    *head, last = key.split(".")
    for part in head:
        d = d.setdefault(part, {})
        if not isinstance(d, dict):
            raise KeyError(f"{key}: `{part}` is not a table")
    old = d.get(last)
    if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    d[last] = value


def with_params(base: dict, params: dict[str, Any]) -> dict:
    """A copy of the scenario dict `base` with `params` (dotted key → value) set."""
    d = copy.deepcopy(base)
    for key, value in params.items():
        set_path(d, key, value)
    return d


def run_point(base: dict, params: dict[str, Any], duration: float | None) -> dict[str, Any]:
    """One task: the scenario `base` with `params` set, run; its summary as a flat dict."""
    import skein  # on the worker

    try:
        from distributed import get_worker

        worker = get_worker().address
    except (ImportError, ValueError):  # called outside a dask worker
        worker = f"pid {os.getpid()}"
    sc = skein.Scenario.from_dict(with_params(base, params))
    t0 = time.perf_counter()
    # The summary alone (no samples kept); a diverged run is a row too.
    run = skein.run(sc, duration=duration, check=False, record=False)
    wall = time.perf_counter() - t0
    s = run.summary
    row: dict[str, Any] = dict(params)
    i, j = s["min_distance_pair"]
    row.update(
        status=s["status"],
        min_distance_m=s["min_distance_m"],
        closest_pair=f"{i}-{j}",
        at_s=s["min_distance_time_s"],
        violations=s["violations"],
        qp_solves=s["qp"]["solves"],
        infeasible_steps=s["qp"]["infeasible_steps"],
    )
    for w in s["tracking_windows"]:
        row[f"err_{w['start_s']:g}_{w['end_s']:g}_m"] = w["max_error_m"]  # None: beyond the run
    row.update(final_error_m=s["final_tracking_error_m"], wall_s=wall, worker=worker)
    return row


def fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e-3 and v != 0 else f"{v:.4f}"
    return str(v)


def print_table(rows: list[dict[str, Any]], columns: list[str], params: list[str]) -> None:
    """The rows as a table; the swept settings as given (``g``), the rest by `fmt`."""
    show = lambda c, v: f"{v:g}" if c in params and isinstance(v, float) else fmt(v)
    cells = [[show(c, r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[k]) for row in cells)) for k, c in enumerate(columns)]
    print("  ".join(c.rjust(w) for c, w in zip(columns, widths)))
    print("  ".join("-" * w for w in widths))
    for row in cells:
        print("  ".join(v.rjust(w) for v, w in zip(row, widths)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper", help="a built-in scenario's name or a scenario file (default paper)")
    ap.add_argument("--param", action="append", type=parse_param, metavar="KEY=V1,V2,…",
                    help="a setting to sweep, by its dotted key in the scenario's tables (repeat for a grid; "
                         f"default {' '.join(DEFAULT_GRID)})")
    ap.add_argument("--duration", type=positive, default=None, help="simulated time of each run (s; default the scenario's)")
    ap.add_argument("--scheduler", metavar="ADDRESS", help="connect to this dask scheduler instead of starting a LocalCluster")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    ap.add_argument("--csv", metavar="FILE", help="write the rows as CSV")
    args = ap.parse_args(argv)

    import skein
    from distributed import Client, LocalCluster

    grid = dict(args.param or [parse_param(p) for p in DEFAULT_GRID])
    sc = skein.Scenario.load(args.scenario) if os.path.exists(args.scenario) else skein.Scenario.builtin(args.scenario)
    base = skein.scenario_dict(sc)
    for key, values in grid.items():  # 1 for a float setting is 1.0, in the table too
        *head, last = key.split(".")
        old = base
        for part in head:
            old = old.get(part, {}) if isinstance(old, dict) else {}
        old = old.get(last) if isinstance(old, dict) else None
        if isinstance(old, float):
            grid[key] = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in values]
    points = [dict(zip(grid, values)) for values in itertools.product(*grid.values())]
    # Validate every point here first (it takes microseconds): a misspelt key or a bad value
    # stops the sweep before it starts, with the message `skein validate` would give.
    problems: dict[str, list[dict]] = {}
    for p in points:
        try:
            skein.Scenario.from_dict(with_params(base, p))
        except (skein.ScenarioError, KeyError) as e:
            problems.setdefault(str(e), []).append(p)
    if problems:
        for msg, ps in problems.items():
            print(f"dask_sweep.py: {len(ps)} of {len(points)} points are not valid scenarios, e.g. {ps[0]}:\n  {msg}",
                  file=sys.stderr)
        return 2

    cluster = None
    if args.scheduler:
        client = Client(args.scheduler)
        where = f"scheduler {args.scheduler}"
    else:
        # No dashboard (it would need bokeh and a free port); a random scheduler port.
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        where = f"LocalCluster of {args.workers} worker processes, 1 thread each"
    try:
        client.wait_for_workers(1, timeout=60)  # a fresh cluster's workers may still be joining
        versions = client.run(lambda: __import__("skein").__version__)
        print(f"{where}: {len(versions)} workers, skein {', '.join(sorted(set(versions.values())))} on each "
              f"(here {skein.__version__})")
        dur = f"{args.duration:g} s" if args.duration is not None else f"{sc.duration:g} s (the scenario's)"
        axes = " × ".join(k + " ∈ {" + ", ".join(map(str, v)) + "}" for k, v in grid.items())
        print(f"sweeping {sc.name}: {axes} = {len(points)} runs of {dur}")
        t0 = time.perf_counter()
        [base_f] = client.scatter([base], broadcast=True)  # sent to each worker once
        futures = [client.submit(run_point, base_f, p, args.duration, pure=False) for p in points]
        rows = client.gather(futures)
        elapsed = time.perf_counter() - t0
    finally:
        client.close()
        if cluster is not None:
            cluster.close()

    columns = list(rows[0])
    print()
    print_table(rows, columns, list(grid))
    print()
    workers = sorted({r["worker"] for r in rows})
    print(f"{len(rows)} runs in {elapsed:.2f} s on {len(workers)} workers")
    diverged = [r for r in rows if r["status"] != "completed"]
    if diverged:
        print(f"{len(diverged)} runs diverged: {', '.join(str({k: r[k] for k in grid}) for r in diverged)}")
    if args.csv:
        os.makedirs(os.path.dirname(os.path.abspath(args.csv)), exist_ok=True)
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=columns)
            w.writeheader()
            w.writerows(rows)
        print(f"wrote {args.csv}")
    print(f"rows = {len(rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
