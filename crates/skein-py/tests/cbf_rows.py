"""The second-order CBF's rows written out from docs/model.md §7.1, in numpy: an independent
statement of what the filter must satisfy (the tests check skein's answers against it)."""

from __future__ import annotations

import numpy as np


def pair_rows(p, v, gamma, ds, dt, sensing_range=None):
    """Rows G·u ≤ h over the 3N inputs (u_1x, u_1y, u_1z, u_2x, …): for every pair i < j within
    range and τ ∈ {0, dt}, −c(τ)ᵀ(u_i − u_j) ≤ k(τ) with c(τ) = αΔp + βΔv,
    α = 2 + 4γτ + γ²τ², β = 6τ + 6γτ² + γ²τ³, k(τ) = α‖Δv‖² + (4γ + 2γ²τ)ΔpᵀΔv + γ²h,
    h = ‖Δp‖² − D_s², Δp = p_i − p_j, Δv = v_i − v_j."""
    n = len(p)
    rows, rhs = [], []
    g = gamma
    for i in range(n):
        for j in range(i + 1, n):
            dp, dv = p[i] - p[j], v[i] - v[j]
            if sensing_range is not None and np.linalg.norm(dp) > sensing_range:
                continue
            h = dp @ dp - ds * ds
            for tau in (0.0, dt):
                alpha = 2 + 4 * g * tau + g * g * tau**2
                beta = 6 * tau + 6 * g * tau**2 + g * g * tau**3
                c = alpha * dp + beta * dv
                k = alpha * (dv @ dv) + (4 * g + 2 * g * g * tau) * (dp @ dv) + g * g * h
                row = np.zeros(3 * n)
                row[3 * i : 3 * i + 3] = -c
                row[3 * j : 3 * j + 3] = c
                rows.append(row)
                rhs.append(k)
    return np.array(rows).reshape(-1, 3 * n), np.array(rhs)


def worst_violation(u, rows, rhs):
    """The largest (G·u − h) / max(1, |h|): ≤ 0 when every row holds."""
    if len(rhs) == 0:
        return -np.inf
    return float(np.max((rows @ u.reshape(-1) - rhs) / np.maximum(1.0, np.abs(rhs))))
