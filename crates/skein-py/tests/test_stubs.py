"""The type stubs describe the native module as it is: no name missing, none invented."""

from __future__ import annotations

import ast
import inspect
import pathlib

import skein
from skein import _skein

STUB = pathlib.Path(skein.__file__).with_name("_skein.pyi")


def stub_names():
    tree = ast.parse(STUB.read_text())
    top, members = set(), {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            top.add(node.name)
        elif isinstance(node, ast.AnnAssign):
            top.add(node.target.id)
        if isinstance(node, ast.ClassDef):
            names = set()
            for m in node.body:
                if isinstance(m, ast.FunctionDef):
                    names.add(m.name)
                elif isinstance(m, ast.AnnAssign):
                    names.add(m.target.id)
            members[node.name] = names
    return top, members


def test_stubs_match_the_module():
    top, members = stub_names()
    public = {n for n in dir(_skein) if not n.startswith("__") or n == "__version__"}
    assert top == public
    for cls, names in members.items():
        obj = getattr(_skein, cls)
        if issubclass(obj, BaseException):
            continue  # exceptions get their attributes when raised
        own = {n for n in vars(obj) if not n.startswith("_")}
        assert {n for n in names if not n.startswith("_")} == own, cls


def test_everything_public_has_a_docstring():
    for name in dir(_skein):
        if name.startswith("_"):
            continue
        obj = getattr(_skein, name)
        if inspect.isclass(obj) or callable(obj):
            assert obj.__doc__ and obj.__doc__.strip(), name
        if inspect.isclass(obj) and not issubclass(obj, BaseException):
            for m, member in vars(obj).items():
                if not m.startswith("_"):
                    assert member.__doc__ and member.__doc__.strip(), f"{name}.{m}"
