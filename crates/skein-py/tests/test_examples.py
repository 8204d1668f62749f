"""The Python examples (examples/python/) run as a user runs them — a subprocess of this
interpreter, from a directory of their own — exit 0, write what they say, and print numbers
that agree with the module's own run."""

from __future__ import annotations

import csv
import math
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

import skein

EXAMPLES = pathlib.Path(__file__).resolve().parents[3] / "examples" / "python"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_example(script: str, *args: str, cwd: pathlib.Path, expect: int = 0) -> subprocess.CompletedProcess[str]:
    """Runs examples/python/SCRIPT with ARGS in CWD; fails with its output unless it exits `expect`."""
    path = EXAMPLES / script
    assert path.exists(), f"{path}: no such example"
    p = subprocess.run(
        [sys.executable, str(path), *args], cwd=cwd, capture_output=True, text=True, timeout=180
    )
    assert p.returncode == expect, (
        f"{script} {' '.join(args)} exited {p.returncode}, expected {expect}\n"
        f"--- stdout\n{p.stdout}\n--- stderr\n{p.stderr}"
    )
    return p


def value(stdout: str, name: str) -> float:
    """The number the example printed as `NAME = VALUE`."""
    m = re.search(rf"^{re.escape(name)} = (\S+)$", stdout, re.M)
    assert m, f"no `{name} = …` line in\n{stdout}"
    return float(m.group(1))


def assert_png(path: pathlib.Path, min_size: tuple[int, int] = (600, 400)) -> None:
    """A non-empty PNG of at least `min_size` pixels that is not a blank canvas."""
    from PIL import Image

    assert path.is_file(), f"{path} not written"
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path} is not a PNG"
    with Image.open(path) as im:
        assert im.size[0] >= min_size[0] and im.size[1] >= min_size[1], f"{path}: {im.size}"
        px = np.asarray(im.convert("L"), dtype=float)
    assert px.std() > 5.0, f"{path} looks blank"
    # Something drawn beyond axes and text: a good share of the pixels is not white.
    assert (px < 250).mean() > 0.02, f"{path} is almost all white"


@pytest.fixture(scope="module")
def paper_summaries() -> tuple[dict, dict]:
    sc = skein.Scenario.builtin("paper")
    return skein.run(sc).summary, skein.run(sc, cbf=False, check=False).summary


def test_paper_figures(tmp_path: pathlib.Path, paper_summaries: tuple[dict, dict]) -> None:
    out = tmp_path / "figs"
    p = run_example("paper_figures.py", "--out", str(out), "--pdf", cwd=tmp_path)
    for name in ("fig3", "fig5", "fig4"):
        assert_png(out / f"{name}.png")
        assert f"wrote {out / (name + '.png')}" in p.stdout
        pdf = out / f"{name}.pdf"
        assert pdf.read_bytes()[:5] == b"%PDF-", f"{pdf} is not a PDF"
    with_cbf, without = paper_summaries
    ds = with_cbf["safety_distance_m"]
    d = value(p.stdout, "min_distance_m")
    assert d == pytest.approx(with_cbf["min_distance_m"], abs=1e-8)
    assert d >= ds - 1e-6
    d0 = value(p.stdout, "min_distance_without_cbf_m")
    assert d0 == pytest.approx(without["min_distance_m"], abs=1e-8)
    assert d0 < ds
    # The closest pair as the summary has it, 1-based.
    i, j = with_cbf["min_distance_pair"]
    assert f"UAVs {i} and {j} at t = {with_cbf['min_distance_time_s']:.2f} s" in p.stdout
    assert p.stderr.strip() == "", p.stderr


def test_paper_figures_default_out_is_relative_to_the_working_directory(tmp_path: pathlib.Path) -> None:
    p = run_example("paper_figures.py", cwd=tmp_path)
    out = tmp_path / "out" / "python-figures"
    for name in ("fig3", "fig5"):
        assert_png(out / f"{name}.png")
    assert not list(out.glob("*.pdf"))
    assert value(p.stdout, "min_distance_m") >= 2.0 - 1e-6


@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_filter_loop(tmp_path: pathlib.Path, mode: str) -> None:
    plot = tmp_path / "plots" / "swap.png"  # a directory the script makes
    p = run_example("filter_loop.py", "--mode", mode, "--plot", str(plot), cwd=tmp_path)
    ds = value(p.stdout, "safety_distance_m")
    assert ds == 2.0
    filtered = value(p.stdout, "min_distance_filtered_m")
    unfiltered = value(p.stdout, "min_distance_unfiltered_m")
    assert filtered >= ds - 1e-6, p.stdout
    assert unfiltered < ds, p.stdout
    assert unfiltered < 0.5 * ds  # they meet in the middle
    steps = value(p.stdout, "active_steps")
    assert 0 < steps <= 2000
    assert value(p.stdout, "infeasible_steps") == 0
    assert_png(plot)
    assert f"wrote {plot}" in p.stdout


def test_filter_loop_other_settings(tmp_path: pathlib.Path) -> None:
    """More agents, a larger D_s and an acceleration bound: still no pair closer than D_s."""
    p = run_example(
        "filter_loop.py", "--agents", "8", "--safety-distance", "2.5", "--accel-max", "3", "--duration", "15",
        cwd=tmp_path,
    )
    assert value(p.stdout, "safety_distance_m") == 2.5
    assert value(p.stdout, "min_distance_filtered_m") >= 2.5 - 1e-6
    assert value(p.stdout, "min_distance_unfiltered_m") < 2.5
    assert value(p.stdout, "infeasible_steps") == 0


def test_dask_sweep(tmp_path: pathlib.Path, paper_summaries: tuple[dict, dict]) -> None:
    table = tmp_path / "sweep.csv"
    p = run_example("dask_sweep.py", "--csv", str(table), cwd=tmp_path)
    assert "LocalCluster of 2 worker processes" in p.stdout
    assert re.search(r": 2 workers, skein ", p.stdout), p.stdout
    assert value(p.stdout, "rows") == 8
    with table.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    grid = {(float(r["safety.gamma"]), float(r["safety.safety_distance_m"])) for r in rows}
    assert grid == {(g, d) for g in (0.5, 1.0, 2.0, 4.0) for d in (1.5, 2.0)}
    for r in rows:
        assert r["status"] == "completed", r
        ds = float(r["safety.safety_distance_m"])
        assert float(r["min_distance_m"]) >= ds - 1e-6, r
        assert int(r["violations"]) == 0, r
        assert int(r["infeasible_steps"]) == 0, r
        assert r["worker"].startswith("tcp://"), r
    # The paper's own point is the paper's run.
    (paper,) = [r for r in rows if float(r["safety.gamma"]) == 2.0 and float(r["safety.safety_distance_m"]) == 2.0]
    assert float(paper["min_distance_m"]) == pytest.approx(paper_summaries[0]["min_distance_m"], abs=1e-12)
    assert int(paper["qp_solves"]) == paper_summaries[0]["qp"]["solves"]


def test_dask_sweep_gains_and_duration(tmp_path: pathlib.Path) -> None:
    table = tmp_path / "gains.csv"
    p = run_example(
        "dask_sweep.py", "--param", "gains.k1=0.5,2", "--param", "gains.k3=0.5,1", "--duration", "25",
        "--csv", str(table), cwd=tmp_path,
    )
    assert value(p.stdout, "rows") == 4
    with table.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert {(float(r["gains.k1"]), float(r["gains.k3"])) for r in rows} == {(0.5, 0.5), (0.5, 1.0), (2.0, 0.5), (2.0, 1.0)}
    for r in rows:
        assert r["status"] == "completed"
        assert float(r["min_distance_m"]) >= 2.0 - 1e-6
        assert r["err_40_50_m"] == ""  # the window lies beyond a 25 s run
        assert math.isfinite(float(r["err_10_20_m"]))


def test_dask_sweep_rejects_a_bad_setting_before_starting(tmp_path: pathlib.Path) -> None:
    p = run_example("dask_sweep.py", "--param", "safety.gama=1,2", cwd=tmp_path, expect=2)
    assert "safety.gama" in p.stderr
    assert "LocalCluster" not in p.stdout
