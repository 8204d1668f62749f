"""skein.Scenario: the `skein` command's loader and validator, messages included."""

from __future__ import annotations

import pickle
import subprocess

import numpy as np
import pytest

import skein
from conftest import REPO

MALFORMED = sorted((REPO / "crates" / "skein-cli" / "tests" / "malformed").glob("*.toml"))


def test_builtins_load(paper):
    names = skein.builtin_names()
    assert "paper" in names and "sphere-swap" in names
    for name in names:
        sc = skein.Scenario.builtin(name, agents=20) if name == "sphere-swap" else skein.Scenario.builtin(name)
        assert sc.agents >= 1 and sc.steps >= 1 and sc.dt > 0
    assert paper.name == "paper" and paper.agents == 5 and paper.origin == "<built-in paper>"
    assert paper.steps == round(paper.duration / paper.dt)


def test_load_file_equals_builtin(paper):
    sc = skein.Scenario.load(REPO / "scenarios" / "paper.toml")
    assert sc.to_toml() == paper.to_toml()
    assert sc.origin.endswith("paper.toml")


def test_toml_and_dict_round_trips(paper):
    again = skein.Scenario.from_toml(paper.to_toml())
    assert again.to_toml() == paper.to_toml()
    d = skein.scenario_dict(paper)
    assert isinstance(d, dict) and d["name"] == "paper"
    assert skein.Scenario.from_dict(d).to_toml() == paper.to_toml()
    # numpy values are taken as their values.
    d["agents"][0]["p"] = np.array(d["agents"][0]["p"])
    d["gains"]["k1"] = np.float64(d["gains"]["k1"])
    assert skein.Scenario.from_dict(d).to_toml() == paper.to_toml()


def test_pickle_round_trip(paper):
    for sc in (paper, skein.Scenario.builtin("sphere-swap", agents=12), skein.Scenario.from_dict(skein.scenario_dict(paper))):
        back = pickle.loads(pickle.dumps(sc))
        assert back.to_toml() == sc.to_toml() and back.origin == sc.origin


def _cli(cli, *args):
    out = subprocess.run([str(cli), *args], capture_output=True, text=True, cwd=REPO)
    return out.returncode, out.stderr


@pytest.mark.parametrize("path", MALFORMED, ids=[p.stem for p in MALFORMED])
def test_malformed_files_give_the_cli_message(path, cli, tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    rel = path.relative_to(REPO)
    code, stderr = _cli(cli, "validate", str(rel))
    if code == 2:
        # `skein run` stops at validation and prints the message after "error: ".
        code, stderr = _cli(cli, "run", str(rel), "--out", str(tmp_path / "out"), "--quiet", "--no-figures")
        assert code == 2
        with pytest.raises(skein.ScenarioError) as e:
            skein.Scenario.load(rel)
        assert f"error: {e.value}\n" in stderr
        assert e.value.errors and e.value.key_path == e.value.errors[0]["path"]
    else:
        assert code == 0, stderr
        sc = skein.Scenario.load(rel)
        for w in sc.warnings:
            assert f"warning: {w}\n" in stderr
        assert stderr.count("warning: ") == len(sc.warnings)


def test_key_path_and_placement():
    text = '[gains]\nk1 = 1.0\nk2 = 2.0\nk3 = -0.5\nk4 = 1.0\n'
    base = skein.scenario_dict(skein.Scenario.builtin("paper"))
    base["gains"]["k3"] = -0.5
    with pytest.raises(skein.ScenarioError) as e:
        skein.Scenario.from_dict(base)
    assert e.value.key_path == "gains.k3"
    assert "gains.k3" in str(e.value) and "-0.5" in str(e.value)
    # A dict has no lines of its own: none are given.
    assert e.value.errors[0]["line"] is None and str(e.value).startswith("<dict>: gains.k3:")
    with pytest.raises(skein.ScenarioError) as e:
        skein.Scenario.from_toml(text, origin="mine.toml")
    assert str(e.value).startswith("mine.toml:")
    assert isinstance(e.value, ValueError)


def test_dict_values_without_toml_form(paper):
    d = skein.scenario_dict(paper)
    d["safety"]["gamma"] = None
    with pytest.raises(skein.ScenarioError, match=r"safety\.gamma.*None") as e:
        skein.Scenario.from_dict(d)
    assert "leave the key out" in str(e.value)
    d = skein.scenario_dict(paper)
    d["safety"]["gamma"] = object()
    with pytest.raises(skein.ScenarioError, match=r"safety\.gamma"):
        skein.Scenario.from_dict(d)
    d = skein.scenario_dict(paper)
    d["safety"]["gamma"] = "fast"
    with pytest.raises(skein.ScenarioError, match=r"safety\.gamma.*expected a number") as e:
        skein.Scenario.from_dict(d)
    assert e.value.key_path == "safety.gamma"
    with pytest.raises(TypeError):
        skein.Scenario.from_dict([1, 2])


def test_unknown_names_and_missing_files():
    with pytest.raises(skein.ScenarioError, match="did you mean `paper`"):
        skein.Scenario.builtin("papr")
    with pytest.raises(skein.ScenarioError, match="applies only to sphere-swap"):
        skein.Scenario.builtin("paper", agents=10)
    with pytest.raises(FileNotFoundError):
        skein.Scenario.load("/no/such/file.toml")
    with pytest.raises(skein.ScenarioError, match="folder"):
        skein.Scenario.load(REPO / "scenarios")


def test_run_overrides_are_validated(paper):
    with pytest.raises(skein.ScenarioError, match=r"duration=.*simulation\.duration_s") as e:
        skein.run(paper, duration=-1.0)
    assert e.value.key_path == "simulation.duration_s"


def test_panics_arrive_as_internal_error():
    with pytest.raises(skein.InternalError, match="boom"):
        skein._skein._panic("boom")
    # An InternalError is an ordinary exception, not a BaseException-only PanicException.
    assert issubclass(skein.InternalError, Exception)
