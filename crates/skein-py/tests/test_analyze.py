"""skein.analyze: the dict `skein analyze --json` prints, and a certificate numpy can check."""

from __future__ import annotations

import json
import subprocess

import numpy as np

import skein


def test_equals_cli_json(paper, cli):
    a = skein.analyze(paper)
    out = subprocess.run([str(cli), "analyze", "paper", "--json"], check=True, capture_output=True, text=True)
    expected = json.loads(out.stdout)
    got = dict(a)
    got["lyapunov"] = dict(a["lyapunov"], P=[m.tolist() for m in a["lyapunov"]["P"]])
    assert got == expected


def error_matrix(gains, laplacian):
    """F_h = I_N ⊗ [[0, 1], [−k1, −k2]] − L_h ⊗ [[0, 0], [k3, k4]] (docs/model.md §5)."""
    n = laplacian.shape[0]
    own = np.array([[0.0, 1.0], [-gains["k1"], -gains["k2"]]])
    cons = np.array([[0.0, 0.0], [gains["k3"], gains["k4"]]])
    return np.kron(np.eye(n), own) - np.kron(laplacian, cons)


def laplacian(edges, n):
    a = np.zeros((n, n))
    for frm, to in edges:  # 1-based; `to` receives from `frm`
        a[to - 1, frm - 1] = 1.0
    return np.diag(a.sum(axis=1)) - a


def test_the_certificate_checks_out_in_numpy(paper):
    a = skein.analyze(paper)
    lyap = a["lyapunov"]
    assert lyap["certified"] and lyap["coordinates"] == "full"
    d = skein.scenario_dict(paper)
    topo = {t["name"]: t["edges"] for t in d["topologies"]}
    n = paper.agents
    alpha, mu = lyap["alpha"], lyap["mu"]
    ps = lyap["P"]
    assert len(ps) == len(lyap["modes"])
    for name, p in zip(lyap["modes"], ps):
        assert isinstance(p, np.ndarray) and p.shape == (2 * n, 2 * n)
        assert np.allclose(p, p.T, atol=1e-12)
        assert np.linalg.eigvalsh(p).min() > 0
        f = error_matrix(a["gains"], laplacian(topo[name], n))
        m = f.T @ p + p @ f + alpha * p
        # ⪯ 0 up to the certificate's own verification tolerance (relative to ‖P‖).
        assert np.linalg.eigvalsh((m + m.T) / 2).max() <= 1e-6 * np.linalg.norm(p, 2)
        for q in ps:
            assert np.linalg.eigvalsh(mu * q - p).min() >= -1e-6 * np.linalg.norm(p, 2)
    # The decay rates are −max Re eig(F_h). G1 is a tree: L has eigenvalues 0 and 1, so its
    # slowest mode is a root of s² + (k2 + k4)s + (k1 + k3) = s² + 3s + 1.5: (3 − √3)/2.
    # F_h's eigenvalues repeat (the matrix is defective), so any eigensolver — skein's and
    # numpy's — finds them only to about √ε ≈ 1e-8.
    assert abs(lyap["decay_rates"][lyap["modes"].index("G1")] - (3 - np.sqrt(3)) / 2) <= 1e-7
    for name, rate in zip(lyap["modes"], lyap["decay_rates"]):
        f = error_matrix(a["gains"], laplacian(topo[name], n))
        assert abs(-np.linalg.eigvals(f).real.max() - rate) <= 1e-7
