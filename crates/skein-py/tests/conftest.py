"""Shared fixtures: the repository, the `skein` command (to compare with), the paper's run."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess

import pytest

import skein

REPO = pathlib.Path(__file__).resolve().parents[3]


def _cli() -> pathlib.Path | None:
    env = os.environ.get("SKEIN_BIN")
    if env:
        return pathlib.Path(env)
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    for profile in ("release", "debug"):
        p = target / profile / "skein"
        if p.exists():
            return p
    return None


@pytest.fixture(scope="session")
def cli() -> pathlib.Path:
    """The `skein` binary (SKEIN_BIN, else target/release or target/debug)."""
    p = _cli()
    if p is None or not p.exists():
        if os.environ.get("SKEIN_REQUIRE_CLI") == "1":
            pytest.fail("SKEIN_REQUIRE_CLI=1 but no skein binary: set SKEIN_BIN or build it")
        pytest.skip("no skein binary (set SKEIN_BIN or run cargo build)")
    return p


def cli_run(cli: pathlib.Path, spec: str, out: pathlib.Path, *args: str) -> dict:
    """`skein run SPEC --out OUT --no-figures` and its summary.json."""
    subprocess.run(
        [str(cli), "run", spec, "--out", str(out), "--quiet", "--no-figures", *args],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="session")
def paper() -> skein.Scenario:
    return skein.Scenario.builtin("paper")


@pytest.fixture(scope="session")
def paper_run(paper: skein.Scenario) -> skein.Run:
    return skein.run(paper)
