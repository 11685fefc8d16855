"""The layering of the code base, read from the source with ``ast``.

Dependencies point one way::

    dynamics  <-  planner, controllers  <-  slung  (<- benchmarks, tests, notebooks)

``planner`` and ``controllers`` never import each other; the core (``dynamics``, ``planner``,
``controllers``) never imports the shell (``slung``). Every import counts: top-level ones,
imports inside functions, and ``importlib.import_module("...")`` / ``__import__("...")``
calls with a literal name; relative imports are resolved against the importing module.
A lazy-export table (a dict of module names in ``__init__``) counts as an import too.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: package -> the project packages it may import (besides itself).
ALLOWED = {
    "dynamics": set(),
    "planner": {"dynamics"},
    "controllers": {"dynamics"},
    "slung": {"dynamics", "planner", "controllers", "benchmarks"},
    "benchmarks": {"dynamics", "planner", "controllers", "slung"},
}
PROJECT = set(ALLOWED)

#: Largest module (lines) in the packages the layout covers.
MAX_MODULE_LINES = 500


def _modules(package: str, root: pathlib.Path = ROOT) -> list[pathlib.Path]:
    return sorted((root / package).rglob("*.py"))


def _module_name(path: pathlib.Path, root: pathlib.Path = ROOT) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _resolve(node: ast.ImportFrom, path: pathlib.Path, root: pathlib.Path) -> str:
    if node.level == 0:
        return node.module or ""
    base = _module_name(path, root).split(".")
    if path.name != "__init__.py":
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imported_names(path: pathlib.Path, root: pathlib.Path = ROOT) -> list[tuple[int, str]]:
    """(line, dotted module) of every import in ``path``, wherever it stands."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: list[tuple[int, str]] = []
    lazy_tables = path.name == "__init__.py"
    pkg = _module_name(path, root) if path.name == "__init__.py" else None
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = _resolve(node, path, root)
            out.append((node.lineno, mod))
            if node.module is None:  # "from . import x": x may be a submodule
                out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            if name in ("import_module", "__import__") and node.args and isinstance(
                    node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                target = node.args[0].value
                if target.startswith(".") and pkg is None:
                    target = _module_name(path, root).rsplit(".", 1)[0] + target
                elif target.startswith(".") and pkg is not None:
                    target = pkg + target
                out.append((node.lineno, target))
        elif lazy_tables and isinstance(node, ast.Dict):
            for v in node.values:
                if isinstance(v, ast.Constant) and isinstance(v.value, str) and \
                        v.value.split(".")[0] in PROJECT and "." in v.value:
                    out.append((v.lineno, v.value))
    return out


def breaches(package: str, root: pathlib.Path = ROOT) -> list[str]:
    found = []
    for path in _modules(package, root):
        for line, mod in imported_names(path, root):
            top = mod.split(".")[0]
            if top in PROJECT and top != package and top not in ALLOWED[package]:
                found.append(f"{path.relative_to(root)}:{line} imports {mod}")
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_dependencies_point_one_way(package):
    assert breaches(package) == []


def test_the_checker_sees_every_kind_of_import(tmp_path):
    """A breach hidden in a function, behind importlib or a relative import is found."""
    fake = tmp_path / "planner"
    fake.mkdir()
    (fake / "__init__.py").write_text('_LAZY = {"x": "slung.viz"}\n')
    (fake / "a.py").write_text(
        "import importlib\n"
        "def f():\n    from controllers import hybrid\n"
        "def g():\n    return importlib.import_module('slung.io')\n"
        "def h():\n    return __import__('controllers.gains')\n")
    (fake / "b.py").write_text("from .a import f\nfrom dynamics import so3\n")
    found = breaches("planner", tmp_path)
    assert sorted(f.split(" imports ")[1] for f in found) == \
        ["controllers", "controllers.gains", "slung.io", "slung.viz"]


@pytest.mark.parametrize("package", ["dynamics", "planner", "controllers", "slung"])
def test_modules_are_small(package):
    big = [f"{p.relative_to(ROOT)}: {n} lines" for p in _modules(package)
           if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES]
    assert big == []


def test_no_importorskip_of_the_project():
    """A broken import of the project's own code must fail the suite, not skip tests."""
    bad = []
    for path in sorted((ROOT / "tests").glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "importorskip" \
                    and node.args and isinstance(node.args[0], ast.Constant) \
                    and str(node.args[0].value).split(".")[0] in PROJECT:
                bad.append(f"{path.name}:{node.lineno} {node.args[0].value}")
    assert bad == []
