"""The second-order CBF's rows written out from docs/model.md §7.1, in numpy: an independent
statement of what the filter must satisfy (the tests check skein's answers against it)."""

from __future__ import annotations

import numpy as np

# The largest γ_h·dt (model §7.1): γ_h = min(γ, HOLD_RATE_DT_MAX / dt).
HOLD_RATE_DT_MAX = 0.35


def hold_rate(gamma, dt):
    """γ_h = min(γ, 0.35 / dt), the rate of the safe set {h ≥ 0, ḣ + γ_h·h ≥ 0} (1/s)."""
    return min(gamma, HOLD_RATE_DT_MAX / dt) if dt > 0 else gamma


def pair_terms(gamma, dt):
    """Per row (α, β, ε, η) of −(αΔp + βΔv)ᵀ(u_i − u_j) ≤ α‖Δv‖² + εΔpᵀΔv + η·h: the paper's
    row at the sample (2, 0, 4γ, γ²), then the hold rows k = 1, 2, 3 — the Bernstein
    coefficients on [0, dt] of the lower bound of ψ₁(τ) = ḣ + γ_h·h under a held input."""
    g, t = gamma, dt
    terms = [(2.0, 0.0, 4 * g, g * g)]
    if dt > 0:
        gh = hold_rate(gamma, dt)
        x = gh * t
        terms += [
            (2 * t / 3, 0.0, 2 + 2 * x / 3, gh),
            (4 * t / 3 + gh * t * t / 3, t * t, 2 + 4 * x / 3, gh),
            (2 * t + gh * t * t, 3 * t * t + gh * t**3, 2 + 2 * x, gh),
        ]
    return terms


def one_pair(dp, dv, gamma, ds, dt, omit_implied=True):
    """The rows of one pair as (c, k): −cᵀΔa ≤ k. Outside the safe set (ψ₁ < 0) the hold rows'
    bounds are lifted by −ψ₁ (they ask ψ₁ to fall no further). With `omit_implied`, hold row 1
    (direction −Δp, as the sample row) is left out where the sample row implies it."""
    h = dp @ dp - ds * ds
    psi1 = 2 * (dp @ dv) + hold_rate(gamma, dt) * h
    lift = max(0.0, -psi1)
    out = []
    for k, (a, b, e, eta) in enumerate(pair_terms(gamma, dt)):
        c = a * dp + b * dv
        bound = a * (dv @ dv) + e * (dp @ dv) + eta * h + (lift if k > 0 else 0.0)
        out.append((c, bound))
    if omit_implied and len(out) > 1:
        (_, k0), (_, k1) = out[0], out[1]
        a1 = pair_terms(gamma, dt)[1][0]
        # Row 1's coefficient is (a₁/2) times the sample row's: implied when 2·k₁ ≥ a₁·k₀.
        if not 2 * k1 < a1 * k0:
            del out[1]
    return out


def pair_rows(p, v, gamma, ds, dt, sensing_range=None, omit_implied=True):
    """Rows G·u ≤ h over the 3N inputs (u_1x, u_1y, u_1z, u_2x, …): for every pair i < j within
    range, its rows (`one_pair`) in order, on Δa = u_i − u_j with Δp = p_i − p_j,
    Δv = v_i − v_j, h = ‖Δp‖² − D_s²."""
    n = len(p)
    rows, rhs = [], []
    for i in range(n):
        for j in range(i + 1, n):
            dp, dv = p[i] - p[j], v[i] - v[j]
            if sensing_range is not None and np.linalg.norm(dp) > sensing_range:
                continue
            for c, k in one_pair(dp, dv, gamma, ds, dt, omit_implied):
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


def hold_min_distance(dp, dv, da, dt, samples=20001):
    """The smallest ‖Δp + Δvτ + ½Δaτ²‖ over τ ∈ [0, dt], by dense sampling (m)."""
    tau = np.linspace(0.0, dt, samples)[:, None]
    return float(np.min(np.linalg.norm(dp + dv * tau + 0.5 * da * tau * tau, axis=1)))
