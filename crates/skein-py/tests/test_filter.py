"""skein.SafetyFilter: every CBF row holds, the answer is the QP's optimum (a second solver
says so), and it is the engine's own filter."""

from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest

import skein
from cbf_rows import hold_min_distance, hold_rate, pair_rows, worst_violation
from conftest import import_or_missing


@pytest.fixture(scope="module")
def cvxopt_filter():
    """min ‖u − û‖² subject to rows·u ≤ rhs, by cvxopt's interior-point QP: the second solver.
    Only the tests that compare with it need cvxopt (the package's `test` extra); without it
    they skip, or fail under SKEIN_REQUIRE_PYTHON_MODULE=1."""
    cvxopt = import_or_missing("cvxopt", "pip install './crates/skein-py[test]'")
    from cvxopt import solvers

    solvers.options.update({"show_progress": False, "abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10})

    def solve(u_hat, rows, rhs):
        n = u_hat.size
        m = cvxopt.matrix
        sol = solvers.qp(m(np.eye(n)), m(-u_hat.reshape(-1)), m(rows), m(rhs))
        assert sol["status"] == "optimal"
        return np.array(sol["x"]).reshape(u_hat.shape)

    return solve


def scenario_with(paper, **safety):
    d = skein.scenario_dict(paper)
    d["safety"].update(safety)
    return skein.Scenario.from_dict(d)


@pytest.fixture(scope="module")
def active_steps(paper_run):
    """Recorded steps at which the engine's filter changed the input."""
    changed = np.linalg.norm(paper_run.u - paper_run.u_nominal, axis=-1).max(axis=1) > 1e-9
    steps = np.flatnonzero(changed)
    assert len(steps) > 20, "the paper's filter acts at many steps"
    return steps


def test_every_row_holds_on_the_papers_states(paper, paper_run):
    f = skein.SafetyFilter.from_scenario(paper)
    worst = -np.inf
    for k in range(0, paper_run.t.size):
        p, v = paper_run.p[k], paper_run.v[k]
        u, info = f.filter(p, v, paper_run.u_nominal[k])
        assert not info.infeasible and not info.failed
        rows, rhs = pair_rows(p, v, 2.0, 2.0, paper.dt)
        worst = max(worst, worst_violation(u, rows, rhs))
    assert worst <= 1e-9


def test_equals_the_engines_filter_centralized(paper, paper_run):
    f = skein.SafetyFilter.from_scenario(paper)
    assert f.mode == "centralized" and f.n_agents == paper.agents and f.dt == paper.dt
    diff = 0.0
    for k in range(paper_run.t.size):
        u, _ = f.filter(paper_run.p[k], paper_run.v[k], paper_run.u_nominal[k])
        diff = max(diff, np.abs(u - paper_run.u[k]).max())
    assert diff <= 1e-9


@pytest.mark.parametrize("safety", [{"mode": "decentralized"}, {"mode": "decentralized", "sensing_range_m": 8.0}])
def test_equals_the_engines_filter_decentralized(paper, safety):
    sc = scenario_with(paper, **safety)
    r = skein.run(sc)
    assert np.linalg.norm(r.u - r.u_nominal, axis=-1).max() > 1e-3, "the filter acts in this run"
    f = skein.SafetyFilter.from_scenario(sc)
    assert f.mode == "decentralized"
    diff = 0.0
    for k in range(r.t.size):
        u, _ = f.filter(r.p[k], r.v[k], r.u_nominal[k])
        diff = max(diff, np.abs(u - r.u[k]).max())
    assert diff <= 1e-9


def test_optimum_equals_a_second_solver_on_independent_rows(paper, paper_run, active_steps, cvxopt_filter):
    f = skein.SafetyFilter.from_scenario(paper)
    worst = 0.0
    for k in active_steps[:: max(1, len(active_steps) // 40)]:
        p, v, uh = paper_run.p[k], paper_run.v[k], paper_run.u_nominal[k]
        f.reset()
        u, info = f.filter(p, v, uh)
        assert info.active and info.solves == 1
        rows, rhs = pair_rows(p, v, 2.0, 2.0, paper.dt)
        worst = max(worst, np.abs(u - cvxopt_filter(uh, rows, rhs)).max())
    assert worst <= 1e-6


def test_captured_qps_are_the_rows(paper, paper_run, active_steps):
    f = skein.SafetyFilter.from_scenario(paper, capture=True)
    k = active_steps[len(active_steps) // 2]
    p, v, uh = paper_run.p[k], paper_run.v[k], paper_run.u_nominal[k]
    u, info = f.filter(p, v, uh)
    (qp,) = info.qps
    assert qp["agent"] is None and qp["G"].shape[1] == 3 * paper.agents
    assert np.array_equal(qp["target"], uh.reshape(-1))
    rows, rhs = pair_rows(p, v, 2.0, 2.0, paper.dt)
    # The same rows, in the same order (the pairs i < j; the sample row, then the hold rows).
    assert np.allclose(qp["G"], rows, rtol=1e-12, atol=1e-12) and np.allclose(qp["h"], rhs, rtol=1e-12, atol=1e-12)
    assert (qp["G"] @ u.reshape(-1) - qp["h"]).max() <= 1e-9 * max(1.0, np.abs(qp["h"]).max())


def test_active_constraints_name_the_pair(paper, paper_run, active_steps):
    f = skein.SafetyFilter.from_scenario(paper)
    k = active_steps[0]
    p = paper_run.p[k]
    u, info = f.filter(p, paper_run.v[k], paper_run.u_nominal[k])
    held = info.active_constraints
    assert held, "an active filter holds some agent"
    for c in held:
        assert c["kind"] == "agent" and c["index"] != c["agent"]
        d = p[c["index"]] - p[c["agent"]]
        assert np.allclose(c["towards"], d / np.linalg.norm(d), atol=1e-9)
    assert info.modification.shape == (paper.agents,)
    assert np.allclose(info.modification, np.linalg.norm(u - paper_run.u_nominal[k], axis=1))


def random_swarm(rng, n, spread, speed):
    p = rng.uniform(-spread, spread, (n, 3))
    v = -p / np.linalg.norm(p, axis=1, keepdims=True) * speed * rng.uniform(0.2, 1.0, (n, 1))
    return p, v


@pytest.mark.parametrize(
    "mode, share_rule, gamma, dt",
    [
        ("centralized", None, 1.5, 0.02),
        ("decentralized", "fixed", 1.5, 0.02),
        ("decentralized", "brake", 1.5, 0.02),
        # γ·dt = 0.78: the hold rate γ_h = 7 /s is below γ, and the brake split's fallback
        # −2γ_h·v must still meet every row (issue 23: it used to relax the end-of-hold rows).
        ("decentralized", "brake", 15.6, 0.05),
        ("centralized", None, 15.6, 0.05),
    ],
)
def test_random_swarms_satisfy_every_row_or_say_why(mode, share_rule, gamma, dt, request):
    # The second solver checks the joint QP's optimum (centralized only).
    cvxopt_filter = request.getfixturevalue("cvxopt_filter") if mode == "centralized" else None
    rng = np.random.default_rng(7)
    ds = 1.0
    gh = hold_rate(gamma, dt)
    checked = in_safe_set = 0
    for trial in range(60):
        n = int(rng.integers(2, 9))
        p, v = random_swarm(rng, n, 3.0, 2.0)
        rows, rhs = pair_rows(p, v, gamma, ds, dt)
        dist = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(n) * 9
        if dist.min() < ds:
            continue  # outside the safe set: no barrier promises anything there
        uh = rng.normal(0, 3, (n, 3))
        extra = {} if share_rule is None else {"share_rule": share_rule}
        f = skein.SafetyFilter(n, dt=dt, gamma=gamma, safety_distance=ds, mode=mode, **extra)
        u, info = f.filter(p, v, uh)
        if info.infeasible or info.failed:
            assert info.relaxed and info.max_slack > 0
            continue
        checked += 1
        # Each agent keeps its share of every pair's bound; together they keep the pair's rows.
        assert worst_violation(u, rows, rhs) <= 1e-9
        if mode == "centralized":
            assert np.abs(u - cvxopt_filter(uh, rows, rhs)).max() <= 1e-6
        # From the safe set {h ≥ 0, ḣ + γ_h·h ≥ 0}, every pair stays D_s apart over the hold.
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        psi = [2 * (p[i] - p[j]) @ (v[i] - v[j]) + gh * (dist[i, j] ** 2 - ds * ds) for i, j in pairs]
        if min(psi) >= 0:
            in_safe_set += 1
            for i, j in pairs:
                d = hold_min_distance(p[i] - p[j], v[i] - v[j], u[i] - u[j], dt)
                assert d >= ds - 1e-9, (trial, i, j, d)
    assert checked >= 30
    assert in_safe_set >= 5


def test_the_brake_split_at_large_gamma_and_dt_meets_the_rows():
    # The state of ../shared/repro/python/brake_filter_rows.py (issue 23): three agents closing
    # at up to 26 m/s, γ = 15.6 /s, dt = 0.05 s. Decentralized with brake shares the filter used
    # to relax the end-of-hold rows its fallback missed and say nothing; now its answer meets
    # every row of model §7.1, or the step says it was infeasible.
    kw = {"dt": 0.05, "gamma": 15.56740484010374, "safety_distance": 2.241566672946857}
    p = np.array(
        [
            [-1.6104227771056305, -0.9361775195259422, -1.3738433428739814],
            [-0.039202706041617144, 0.2980089837249585, 1.1896622764506244],
            [0.19198594235934419, -2.877588098472022, 0.39551284615298893],
        ]
    )
    v = np.array(
        [
            [12.085762881166854, -3.5341563079568123, 19.715357295193588],
            [-8.18420551713536, -10.687777459924664, -21.905871585702815],
            [5.545252859307487, 15.698369908086763, -11.787032757369367],
        ]
    )
    u0 = np.array(
        [
            [-8.20502671021288, 5.187036312973463, 23.674423589387374],
            [-8.519588488291184, 0.6597328134999693, 8.695242101400503],
            [0.3498817525724145, -0.17525291860059025, 2.410428023328687],
        ]
    )
    rows, rhs = pair_rows(p, v, kw["gamma"], kw["safety_distance"], kw["dt"])
    for mode, extra in [("decentralized", {"share_rule": "brake"}), ("centralized", {})]:
        f = skein.SafetyFilter(3, mode=mode, **kw, **extra)
        u, info = f.filter(p, v, u0)
        assert info.infeasible or worst_violation(u, rows, rhs) <= 1e-9, (mode, worst_violation(u, rows, rhs))


def test_infeasible_is_reported_not_hidden():
    # Two agents 2.05 m apart closing at 10 m/s with at most 1 m/s² to brake: with γ = 5 the
    # paper's row asks Δa_x ≤ −50 m/s², so the QP is relaxed and says so.
    p = np.array([[0.0, 0.0, 0.0], [2.05, 0.0, 0.0]])
    v = np.array([[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]])
    rows, rhs = pair_rows(p, v, 5.0, 2.0, 0.01)
    assert rhs[0] < -200
    f = skein.SafetyFilter(2, dt=0.01, gamma=5.0, safety_distance=2.0, accel_max=1.0)
    u, info = f.filter(p, v, np.zeros((2, 3)))
    assert info.infeasible and info.max_slack > 0 and info.relaxed == [0, 1]
    assert np.abs(u).max() <= 1.0 + 1e-9  # the box stays hard
    assert "infeasible=True" in repr(info)


def test_agrees_with_itself_across_dtypes_and_layouts(paper_run, paper, active_steps):
    k = active_steps[0]
    p, v, uh = paper_run.p[k], paper_run.v[k], paper_run.u_nominal[k]
    f = skein.SafetyFilter.from_scenario(paper)
    u, _ = f.filter(p, v, uh)
    f.reset()
    # Fortran order, a strided view and lists are converted, not refused.
    u2, _ = f.filter(np.asfortranarray(p), np.repeat(v, 2, axis=0)[::2], uh.tolist())
    assert np.array_equal(u, u2)
    out = np.empty((paper.agents, 3))
    f.reset()
    u3, _ = f.filter(p, v, uh, out=out)
    assert u3 is out and np.array_equal(out, u)


def test_bad_inputs_are_named():
    f = skein.SafetyFilter(3)
    ok = np.zeros((3, 3))
    ok_p = np.array([[0.0, 0, 0], [5, 0, 0], [0, 5, 0]])
    with pytest.raises(ValueError, match=r"p: expected shape \(3, 3\), found \[4, 3\]"):
        f.filter(np.zeros((4, 3)), ok, ok)
    with pytest.raises(ValueError, match=r"v: expected shape"):
        f.filter(ok_p, np.zeros(9), ok)
    bad = ok.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"u_nominal\[2, 1\] is NaN"):
        f.filter(ok_p, ok, bad)
    with pytest.raises(TypeError, match="u_nominal"):
        f.filter(ok_p, ok, "fast")
    u = np.zeros((3, 3))
    with pytest.raises(ValueError, match="out"):
        f.filter(ok_p, ok, u, out=u)  # shares memory with an input
    with pytest.raises(ValueError, match="out"):
        f.filter(ok_p, ok, ok, out=np.zeros((3, 3), dtype=np.float32))


def test_bad_settings_name_the_key():
    with pytest.raises(skein.ScenarioError) as e:
        skein.SafetyFilter(3, gamma=-1.0)
    assert str(e.value) == "SafetyFilter: safety.gamma: -1 is invalid: must be finite and > 0"
    assert e.value.key_path == "safety.gamma"
    with pytest.raises(skein.ScenarioError, match=r"^SafetyFilter: safety\.accel_max: the braking-distance CBF needs"):
        skein.SafetyFilter(3, cbf="braking")
    with pytest.raises(skein.ScenarioError, match=r"unknown field `gama`"):
        skein.SafetyFilter(3, gama=1.0)
    with pytest.raises(skein.ScenarioError, match=r"safety\.mode"):
        skein.SafetyFilter(3, mode="sideways")
    with pytest.raises(skein.ScenarioError, match="given twice"):
        skein.SafetyFilter(3, safety_distance=1.0, safety_distance_m=2.0)
    with pytest.raises(skein.ScenarioError, match=r"safety\.deadlock: the deadlock rule changes the nominal input"):
        skein.SafetyFilter(3, deadlock={"enabled": True})
    with pytest.raises(ValueError, match="n_agents"):
        skein.SafetyFilter(0)
    with pytest.raises(ValueError, match="dt"):
        skein.SafetyFilter(3, dt=0.0)
    f = skein.SafetyFilter(4, dt=0.05, gamma=3.0, safety_distance=1.5, mode="decentralized", accel_max=4.0)
    s = f.settings
    assert (s["gamma"], s["safety_distance_m"], s["mode"], s["accel_max"]) == (3.0, 1.5, "decentralized", 4.0)


def test_more_agents_than_a_scenario_may_have_is_a_clear_error():
    # SafetyFilter(10**12) asked for a 24 TB workspace and aborted the interpreter (issue 23).
    with pytest.raises(ValueError, match=r"^n_agents = 1000000000000: at most 100000 agents \(the limit"):
        skein.SafetyFilter(10**12, dt=0.01)
    with pytest.raises(ValueError, match=r"n_agents = 100001: at most 100000 agents"):
        skein.SafetyFilter(100_001)
    with pytest.raises(OverflowError):
        skein.SafetyFilter(10**30)  # beyond a machine integer: Python's own error
    assert skein.SafetyFilter(100_000, mode="decentralized").n_agents == 100_000
    # And in a process of its own: an exception, not an abort (exit 134).
    p = subprocess.run(
        [sys.executable, "-c", "import skein; skein.SafetyFilter(10**12, dt=0.01)"], capture_output=True, text=True
    )
    assert p.returncode == 1 and "ValueError: n_agents = 1000000000000" in p.stderr, (p.returncode, p.stderr)


def grid_swarm(n):
    p = np.stack(np.meshgrid(*[np.arange(4)] * 3), -1).reshape(-1, 3)[:n] * 2.2
    v = np.random.default_rng(0).normal(size=(n, 3))
    return p, v


def test_one_filter_shared_by_threads_takes_turns():
    # 40 threads on one filter raised RuntimeError('Already borrowed') (issue 23). Now the calls
    # take turns, and each gives the answer a filter of its own gives for the same input.
    n = 50
    p, v = grid_swarm(n)
    inputs = [np.random.default_rng(k).normal(size=(n, 3)) * 5 for k in range(8)]
    expected = []
    for uh in inputs:
        u, info = skein.SafetyFilter(n, dt=0.01, mode="centralized").filter(p, v, uh)
        expected.append(u)
    assert any(np.abs(u - uh).max() > 1e-6 for u, uh in zip(expected, inputs)), "the filter acts on these inputs"
    shared = skein.SafetyFilter(n, dt=0.01, mode="centralized")
    errors, worst = [], []

    def work(t):
        try:
            for c in range(20):
                k = (t + c) % len(inputs)
                u, _ = shared.filter(p, v, inputs[k])
                worst.append(np.abs(u - expected[k]).max())
                if c == 10 and t % 8 == 0:
                    shared.reset()
                assert shared.solver == "dual-active-set"
        except Exception as e:  # noqa: BLE001 - every failure is reported below
            errors.append(repr(e))

    threads = [threading.Thread(target=work, args=(t,)) for t in range(40)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert len(worst) == 40 * 20
    # Warm starts from the call before change the path to the optimum, not the optimum.
    assert max(worst) <= 1e-9
