"""Shared fixtures: the repository, the `skein` command (to compare with), the paper's run."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess

import pytest

import skein

REPO = pathlib.Path(__file__).resolve().parents[3]

#: Under SKEIN_REQUIRE_PYTHON_MODULE=1 (CI, and `cargo test` via tests/python_module.rs when it
#: is set) nothing may skip: a test that would skip for want of a tool fails instead.
REQUIRE = os.environ.get("SKEIN_REQUIRE_PYTHON_MODULE") == "1"


def missing(what: str) -> None:
    """Skips the calling test for want of `what`, or fails it under SKEIN_REQUIRE_PYTHON_MODULE=1."""
    if REQUIRE:
        pytest.fail(f"SKEIN_REQUIRE_PYTHON_MODULE=1 but {what}", pytrace=False)
    pytest.skip(what)


def import_or_missing(name: str, install: str):
    """The module `name`, or the test skips (fails under the require flag) saying how to get it."""
    try:
        return __import__(name)
    except ImportError as e:
        missing(f"the Python package {name!r} is not installed ({e}): {install}")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Under SKEIN_REQUIRE_PYTHON_MODULE=1 a skip from anywhere (a marker, importorskip, a
    fixture) is reported as a failure, never as a pass."""
    outcome = yield
    report = outcome.get_result()
    if REQUIRE and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"skipped under SKEIN_REQUIRE_PYTHON_MODULE=1, which allows no skip: {reason}"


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
        missing("no skein binary (set SKEIN_BIN or run cargo build)")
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
