"""The paper's Figs. 3 and 5, drawn with matplotlib from skein's Python module.

Runs the built-in ``paper`` scenario (docs/model.md §8: five UAVs fly a V, switch at 20 s to a
pentagon over a 5 s transition whose slot order makes paths cross; topologies G1, G2, G3 every
3 s; second-order CBF, γ = 2, D_s = 2 m) twice, with and without the CBF-QP safety filter, with
``skein.run``, and draws from the arrays it returns:

- ``fig3.png`` — Fig. 3: every pairwise distance ‖p_i − p_j‖ over time, (a) with the filter and
  (b) without it, with the line D_s and each run's closest approach marked (the summary's, which
  also looks between samples). With the filter no pair comes closer than D_s; without it pairs
  all but collide in the crossing.
- ``fig5.png`` — Fig. 5: the tracking error ‖p_i − r_ip‖ of each UAV with the filter, on a
  linear and a logarithmic scale, with the formation switch and the steady-state windows the
  summary measures marked.
- ``fig4.png`` — and, for good measure, Fig. 4: the 3-D trajectories over their references,
  with and without the filter (one scale on x and y, z stretched).

These are the figures ``skein run paper`` draws as fig3_distances.svg, fig5_tracking_error.svg
and fig4_trajectories.svg (``skein compare paper`` overlays the closest pair of both runs).

    python paper_figures.py                      # into out/python-figures/
    python paper_figures.py --out /tmp/figs --pdf
"""

from __future__ import annotations

import argparse
import os
import sys
from itertools import combinations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

import skein  # noqa: E402


def pair_distances(p: np.ndarray) -> tuple[list[tuple[int, int]], np.ndarray]:
    """The pairs i < j (0-based) and ‖p_i − p_j‖ at every sample, shape (S, pairs)."""
    pairs = list(combinations(range(p.shape[1]), 2))
    d = np.stack([np.linalg.norm(p[:, i] - p[:, j], axis=1) for i, j in pairs], axis=1)
    return pairs, d


def closest_text(summary: dict) -> str:
    """The closest approach as the summary reports it (its pair is 1-based, as in summary.json)."""
    i, j = summary["min_distance_pair"]
    return f"closest {summary['min_distance_m']:.4f} m: UAVs {i} and {j} at t = {summary['min_distance_time_s']:.2f} s"


def formation_switches(sc: skein.Scenario) -> list[float]:
    """The start times (s) of the scenario's phases after the first."""
    return [ph["start_s"] for ph in skein.scenario_dict(sc).get("phases", [])[1:]]


def fig3(with_cbf: skein.Run, without: skein.Run, sc: skein.Scenario) -> plt.Figure:
    ds = with_cbf.summary["safety_distance_m"]
    runs = [(with_cbf, "(a) with the CBF-QP safety filter"), (without, "(b) without the filter")]
    fig, axes = plt.subplots(2, 1, figsize=(12, 8.5), sharex=True, sharey=True)
    cmap = plt.get_cmap("tab10")
    hi = ds
    for (run, title), ax in zip(runs, axes):
        pairs, d = pair_distances(run.p)
        hi = max(hi, float(np.nanmax(d)))
        for c, (i, j) in enumerate(pairs):
            ax.plot(run.t, d[:, c], color=cmap(c % 10), lw=1.5, label=f"UAVs {i + 1}–{j + 1}")
        ax.axhline(ds, color="k", ls="--", lw=1.8, label=f"D_s = {ds:g} m", zorder=5)
        s = run.summary
        ax.plot(s["min_distance_time_s"], s["min_distance_m"], "o", ms=8, mfc="w", mec="k", mew=1.8, zorder=6,
                label="closest approach", clip_on=False)
        # Below the D_s line: empty when the run kept D_s, and clear of the crossing when not.
        ok = s["min_distance_m"] >= ds - 1e-9
        ax.annotate(closest_text(s) + ("" if ok else f"\n{s['violations']} steps with a pair closer than D_s"),
                    xy=(s["min_distance_time_s"], s["min_distance_m"]),
                    xytext=(s["min_distance_time_s"] + 2.0, 0.5 * ds if ok else 0.35 * ds),
                    fontsize=9, arrowprops=dict(arrowstyle="-", color="k", lw=0.8), zorder=7)
        ax.set_title(title, loc="left", fontsize=11)
        ax.set_ylabel("distance ‖p_i − p_j‖ (m)")
        ax.grid(alpha=0.3)
    axes[0].set_ylim(0.0, hi * 1.05)
    axes[-1].set_xlim(with_cbf.t[0], with_cbf.t[-1])
    axes[-1].set_xlabel("t (s)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(0.855, 0.5), fontsize=9)
    switches = formation_switches(sc)
    at = f", formation switch at {', '.join(f'{t:g}' for t in switches)} s" if switches else ""
    fig.suptitle(f"Fig. 3 — pairwise distances, scenario {with_cbf.summary['scenario']!r} "
                 f"({with_cbf.agents} UAVs{at})", fontsize=12)
    fig.tight_layout(rect=(0, 0, 0.85, 1))
    return fig


def fig5(run: skein.Run, sc: skein.Scenario) -> plt.Figure:
    e = np.linalg.norm(run.p - run.r, axis=2)  # (S, N)
    fig, axes = plt.subplots(2, 1, figsize=(12, 7.5), sharex=True)
    cmap = plt.get_cmap("tab10")
    switches = formation_switches(sc)
    windows = run.summary["tracking_windows"]
    for k, ax in enumerate(axes):
        for i in range(e.shape[1]):
            # On the log scale an exact zero (the first sample) has no place: drop it.
            y = e[:, i] if k == 0 else np.where(e[:, i] > 0, e[:, i], np.nan)
            ax.plot(run.t, y, color=cmap(i % 10), lw=1.5, label=f"UAV {i + 1}")
        for w in windows:
            ax.axvspan(w["start_s"], w["end_s"], color="tab:green", alpha=0.08, lw=0)
        for t in switches:
            ax.axvline(t, color="k", ls=":", lw=1.2)
        ax.axhline(0.15, color="tab:gray", ls="--", lw=1.2)
        ax.set_ylabel("tracking error ‖p_i − r_ip‖ (m)")
        ax.grid(alpha=0.3, which="both" if k else "major")
    axes[1].set_yscale("log")
    axes[1].set_ylim(1e-6, None)
    top = float(np.nanmax(e)) * 1.05
    axes[0].set_ylim(0.0, top)
    for w in windows:
        axes[0].text(0.5 * (w["start_s"] + w["end_s"]), top * 0.93,
                     f"steady state [{w['start_s']:g}, {w['end_s']:g}) s\nmax {w['max_error_m']:.4f} m",
                     ha="center", va="top", fontsize=9, color="darkgreen")
    # In the paper's scenario every UAV starts at rest at its slot of a moving V: until the
    # switch their errors are one curve. Say so, lest four of the five seem missing.
    first = switches[0] if switches else run.t[-1]
    before = run.t < first
    if e.shape[1] > 1 and np.allclose(e[before], e[before, :1], atol=1e-9):
        axes[0].text(0.5 * first, top * 0.25, f"before {first:g} s the {e.shape[1]} UAVs' errors coincide",
                     ha="center", fontsize=9, color="0.3")
    axes[0].set_title("(a) linear scale", loc="left", fontsize=11)
    axes[1].set_title("(b) logarithmic scale", loc="left", fontsize=11)
    axes[-1].set_xlim(run.t[0], run.t[-1])
    axes[-1].set_xlabel("t (s)")
    handles, labels = axes[0].get_legend_handles_labels()
    handles += [
        Line2D([], [], color="k", ls=":", lw=1.2),
        Line2D([], [], color="tab:gray", ls="--", lw=1.2),
        plt.Rectangle((0, 0), 1, 1, color="tab:green", alpha=0.15, lw=0),
    ]
    labels += ["formation switch", "0.15 m (the paper's\nsteady-state bound)", "steady-state window"]
    fig.legend(handles, labels, loc="center right", bbox_to_anchor=(0.995, 0.5), fontsize=9)
    fig.suptitle(f"Fig. 5 — tracking error with the safety filter, scenario {run.summary['scenario']!r}", fontsize=12)
    fig.tight_layout(rect=(0, 0, 0.82, 1))
    return fig


def fig4(with_cbf: skein.Run, without: skein.Run, z_scale: float = 3.0) -> plt.Figure:
    from matplotlib.ticker import MaxNLocator

    fig = plt.figure(figsize=(12, 9))
    cmap = plt.get_cmap("tab10")
    runs = [(with_cbf, "(a) with the safety filter"), (without, "(b) without the filter")]
    pts = np.concatenate([np.concatenate([r.p, r.r]).reshape(-1, 3) for r, _ in runs])
    lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    pad = np.maximum(0.03 * (hi - lo), 0.2)
    lo, hi = lo - pad, hi + pad
    for k, (run, title) in enumerate(runs):
        ax = fig.add_subplot(2, 1, k + 1, projection="3d")
        ax.set_proj_type("ortho")
        ax.computed_zorder = False  # draw in call order: references, paths, then the markers
        for i in range(run.p.shape[1]):
            ax.plot(*run.r[:, i].T, color="0.55", ls="--", lw=0.9, clip_on=False)
            ax.plot(*run.p[:, i].T, color=cmap(i % 10), lw=1.8, clip_on=False)
        for i in range(run.p.shape[1]):
            ax.plot(*run.p[:1, i].T, "o", color=cmap(i % 10), mec="k", ms=6, clip_on=False)
            ax.plot(*run.p[-1:, i].T, "s", color="w", mec=cmap(i % 10), mew=1.8, ms=6, clip_on=False)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        # One scale on x and y; z stretched by z_scale (the paper's UAVs climb 2.5 m in 50 s).
        span = np.maximum(hi - lo, 1e-9) * np.array([1.0, 1.0, z_scale])
        # The box fills little of its axes: zoom in, and draw the paths unclipped by the axes' edge.
        ax.set_box_aspect(tuple(span), zoom=1.6)
        ax.zaxis.set_major_locator(MaxNLocator(3))
        ax.set_xlabel("x (m)", labelpad=8)
        ax.set_ylabel("y (m)", labelpad=6)
        ax.set_zlabel("z (m)", labelpad=4)
        ax.view_init(elev=30, azim=-66)
        ax.text2D(0.06, 0.9, title, transform=ax.transAxes, fontsize=11)
    handles = [Line2D([], [], color=cmap(i % 10), lw=1.8, label=f"UAV {i + 1}") for i in range(with_cbf.agents)]
    handles += [
        Line2D([], [], color="0.55", ls="--", lw=0.9, label="reference r_ip"),
        Line2D([], [], marker="o", ls="", color="0.6", mec="k", label="start (t = 0)"),
        Line2D([], [], marker="s", ls="", color="w", mec="0.4", mew=1.8, label=f"end (t = {with_cbf.t[-1]:g} s)"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=9, frameon=False)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.03, top=0.93, hspace=0.0)
    fig.suptitle(f"Fig. 4 — 3-D trajectories (solid) over their references (dashed), scenario "
                 f"{with_cbf.summary['scenario']!r}\none scale on x and y, z stretched ×{z_scale:g}", fontsize=12)
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join("out", "python-figures"),
                    help="directory to write the figures into (default out/python-figures)")
    ap.add_argument("--scenario", default="paper", help="a built-in scenario's name or a scenario file (default paper)")
    ap.add_argument("--pdf", action="store_true", help="write each figure as PDF too")
    ap.add_argument("--dpi", type=int, default=150, help="PNG resolution (default 150)")
    args = ap.parse_args(argv)

    if os.path.exists(args.scenario):
        sc = skein.Scenario.load(args.scenario)
    else:
        sc = skein.Scenario.builtin(args.scenario)
    with_cbf = skein.run(sc, cbf=True)
    # Without the filter nothing keeps the UAVs apart; a run that diverges still has its arrays.
    without = skein.run(sc, cbf=False, check=False)

    print(f"{sc.name}: {sc.agents} UAVs, {sc.duration:g} s at dt = {sc.dt:g} s")
    for run, name in [(with_cbf, "with CBF   "), (without, "without CBF")]:
        s = run.summary
        recorded = float(np.min(pair_distances(run.p)[1]))
        print(f"  {name}  {closest_text(s)} (smallest at a sample {recorded:.4f} m); "
              f"{s['violations']} steps with a pair closer than D_s = {s['safety_distance_m']:g} m")
    for w in with_cbf.summary["tracking_windows"]:
        print(f"  tracking error with CBF in [{w['start_s']:g}, {w['end_s']:g}) s: max {w['max_error_m']:.4f} m")

    os.makedirs(args.out, exist_ok=True)
    figures = {"fig3": fig3(with_cbf, without, sc), "fig5": fig5(with_cbf, sc), "fig4": fig4(with_cbf, without)}
    for name, fig in figures.items():
        for ext in ["png"] + (["pdf"] if args.pdf else []):
            path = os.path.join(args.out, f"{name}.{ext}")
            fig.savefig(path, dpi=args.dpi)
            print(f"wrote {path}")
        plt.close(fig)
    print(f"min_distance_m = {with_cbf.summary['min_distance_m']:.9f}")
    print(f"min_distance_without_cbf_m = {without.summary['min_distance_m']:.9f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
