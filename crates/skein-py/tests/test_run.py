"""skein.run against the `skein` command: the same summary, the same samples."""

from __future__ import annotations

import json
import sys
import threading

import numpy as np
import pytest

import skein
from conftest import REPO, cli_run


def test_summary_equals_cli_summary_json(paper_run, cli, tmp_path):
    assert paper_run.summary == cli_run(cli, "paper", tmp_path / "paper")


def test_no_cbf_and_duration_equal_cli(paper, cli, tmp_path):
    r = skein.run(paper, cbf=False, duration=12.5)
    assert r.summary == cli_run(cli, "paper", tmp_path / "off", "--no-cbf", "--duration", "12.5")
    assert r.summary["cbf"] is False and r.summary["duration_s"] == 12.5
    # Without the filter the paper's agents come closer than D_s (that is why it has one).
    full_off = skein.run(paper, cbf=False)
    assert full_off.summary["min_distance_m"] < full_off.summary["safety_distance_m"]


def test_shapes(paper, paper_run):
    n, steps = paper.agents, paper.steps
    s = steps + 1  # the paper records every step, t = 0 included
    assert paper_run.t.shape == (s,) and paper_run.step.shape == (s,) and paper_run.topology.shape == (s,)
    for name in ("p", "v", "u", "u_nominal", "r"):
        a = getattr(paper_run, name)
        assert a.shape == (s, n, 3), name
        assert a.dtype == np.float64
    assert paper_run.t[0] == 0.0 and paper_run.t[-1] == pytest.approx(paper.duration)
    assert np.array_equal(paper_run.step, np.arange(s))
    assert set(np.unique(paper_run.topology)) <= set(range(len(paper_run.topology_names)))
    assert paper_run.agents == n and paper_run.status == "completed"


def read_csv(path):
    header = path.read_text().split("\n", 1)[0].split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return header, data


def check_against_csv(run: skein.Run, csv_path):
    header, data = read_csv(csv_path)
    assert data.shape[0] == run.t.shape[0]
    col = {h: k for k, h in enumerate(header)}
    assert np.array_equal(data[:, col["t_s"]], run.t)
    # trajectory.csv numbers topologies from 1.
    assert np.array_equal(data[:, col["topology"]].astype(int), run.topology + 1)
    n = run.p.shape[1]
    for q, arr in (("p", run.p), ("v", run.v), ("u", run.u), ("uhat", run.u_nominal), ("r", run.r)):
        for i in range(n):
            for a, ax in enumerate("xyz"):
                # The CSV holds shortest round-trip decimals: equal to the bit.
                assert np.array_equal(data[:, col[f"{q}{i + 1}_{ax}"]], arr[:, i, a]), f"{q}{i + 1}_{ax}"


def test_arrays_match_trajectory_csv(paper_run, cli, tmp_path):
    cli_run(cli, "paper", tmp_path / "paper")
    check_against_csv(paper_run, tmp_path / "paper" / "trajectory.csv")


def test_record_every_decimates_like_the_cli(paper, cli, tmp_path):
    text = paper.to_toml().replace("record_every = 1", "record_every = 7")
    assert "record_every = 7" in text
    path = tmp_path / "every7.toml"
    path.write_text(text)
    sc = skein.Scenario.load(path)
    r = skein.run(sc, duration=3.0)
    summary = cli_run(cli, str(path), tmp_path / "out", "--duration", "3")
    assert r.summary == summary
    # Every 7th step and the last one.
    steps = int(round(3.0 / sc.dt))
    expected = list(range(0, steps + 1, 7))
    if expected[-1] != steps:
        expected.append(steps)
    assert r.step.tolist() == expected
    check_against_csv(r, tmp_path / "out" / "trajectory.csv")


def test_record_false_keeps_the_summary_alone(paper, paper_run):
    r = skein.run(paper, record=False)
    assert r.summary == paper_run.summary
    assert r.t.shape == (0,) and r.p.shape == (0, paper.agents, 3)


def test_timing_is_apart_from_the_summary(paper_run):
    timing = paper_run.timing
    assert set(timing) == {"wall_time_s", "mean_solve_us", "max_solve_us"}
    assert "wall_time_s" not in json.dumps(paper_run.summary)
    # The clock's figures agree with one another and with the summary's counts: the run solved
    # QPs (so each has a mean and a longest), one at a time inside the run loop.
    solves = paper_run.summary["qp"]["solves"]
    assert solves > 0
    assert 0 < timing["mean_solve_us"] <= timing["max_solve_us"]
    assert solves * timing["mean_solve_us"] * 1e-6 <= timing["wall_time_s"]


def test_the_summary_names_its_scenario_by_hash(paper_run):
    # summary.json's scenario_fnv1a64 is FNV-1a 64 of the scenario.toml the run writes,
    # computed here from its definition.
    h = 0xCBF29CE484222325
    for b in paper_run.scenario_toml.encode():
        h = ((h ^ b) * 0x100000001B3) % 2**64
    assert paper_run.summary["scenario_fnv1a64"] == f"{h:016x}"


def test_arrays_are_read_only(paper_run):
    with pytest.raises(ValueError):
        paper_run.p[0, 0, 0] = 1.0


def test_run_takes_names_and_paths(tmp_path):
    by_name = skein.run("paper", duration=1.0)
    path = REPO / "scenarios" / "paper.toml"
    by_path = skein.run(path, duration=1.0)
    assert by_name.summary == by_path.summary
    with pytest.raises(FileNotFoundError, match="built-ins"):
        skein.run("no-such-scenario")


def test_filter_keeps_the_paper_safe(paper_run):
    s, p, v, u = paper_run.summary, paper_run.p, paper_run.v, paper_run.u
    d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)
    n = p.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    # The summary's minimum at the samples is the samples' own (measured independently here).
    assert d.min() == pytest.approx(s["min_distance_sampled_m"], abs=1e-12)
    # Its closest approach is over continuous time: the held motion p + v t + u t^2 / 2 of
    # every step, sampled densely here, comes no closer, and does come that close.
    assert s["measured"] == "continuous (exact under zero-order hold)"
    dt = s["dt_s"]
    tau = np.linspace(0.0, dt, 101)[None, :, None]
    lowest = np.inf
    for i in range(n):
        for j in range(i + 1, n):
            dp, dv, du = (x[:-1, i] - x[:-1, j] for x in (p, v, u))
            held = dp[:, None, :] + dv[:, None, :] * tau + 0.5 * du[:, None, :] * tau**2
            lowest = min(lowest, float(np.linalg.norm(held, axis=-1).min()))
    assert s["min_distance_m"] <= lowest + 1e-12
    i, j = (k - 1 for k in s["min_distance_pair"])
    k = int(np.floor(s["min_distance_time_s"] / dt + 1e-9))
    t = s["min_distance_time_s"] - k * dt
    at = p[k, i] - p[k, j] + (v[k, i] - v[k, j]) * t + 0.5 * (u[k, i] - u[k, j]) * t**2
    assert float(np.linalg.norm(at)) == pytest.approx(s["min_distance_m"], abs=1e-9)
    assert s["min_distance_m"] <= s["min_distance_sampled_m"]
    assert s["min_distance_m"] >= s["safety_distance_m"] - 1e-6


def test_divergence_raises_with_the_run(paper):
    d = skein.scenario_dict(paper)
    d["gains"]["k1"] = 1e6
    sc = skein.Scenario.from_dict(d)
    with pytest.raises(skein.DivergedError, match="diverged|not finite|NaN|inf") as e:
        skein.run(sc, duration=5.0)
    r = e.value.run
    assert r.status == "diverged" and r.summary["status"] == "diverged"
    assert r.summary["divergence"] is not None
    # Everything before the divergence is there, and finite.
    assert r.t.shape[0] >= 2 and np.isfinite(r.p[:-1]).all()
    quiet = skein.run(sc, duration=5.0, check=False)
    assert quiet.summary == r.summary


def test_the_gil_is_released_during_a_run():
    """Structural, by events, not durations: with a switch interval longer than the test, a thread
    that holds the GIL keeps it until it blocks or releases it. The main thread waits for the
    worker to start; the worker, still holding the GIL, reads the main thread's tick count,
    calls skein.run and reads it again as soon as the call returns. Ticks between the two reads
    were made by Python code that ran while the call was in progress — impossible if the call
    held the GIL."""
    sc = skein.Scenario.builtin("sphere-swap", agents=2000)
    ticks = 0
    seen = {}
    started, done = threading.Event(), threading.Event()

    def work():
        started.set()
        seen["before"] = ticks
        skein.run(sc, duration=2.0, record=False)
        seen["after"] = ticks
        done.set()

    old = sys.getswitchinterval()
    sys.setswitchinterval(1000.0)
    try:
        t = threading.Thread(target=work)
        t.start()
        started.wait()
        while not done.is_set():
            ticks += 1
            done.wait(0.001)  # blocks, releasing the GIL, so that the worker can take it back
        t.join()
    finally:
        sys.setswitchinterval(old)
    assert seen["before"] == 0, "the main thread ran before the worker reached skein.run"
    assert seen["after"] > seen["before"], f"no Python ran during skein.run: {seen}"
