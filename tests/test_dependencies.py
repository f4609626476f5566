"""pyproject.toml says what the code needs: every third-party module that src/ or app/ imports at module level is
a runtime dependency, one imported only inside a function (an optional feature) is at least in an extra, and
every runtime dependency is imported somewhere. Modules are mapped to distributions with
``importlib.metadata.packages_distributions()``."""

from __future__ import annotations

import ast
import functools
import re
import sys
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = ROOT / "pyproject.toml"
FIRST_PARTY = {"wvc_sim", "wvc_demo", "__future__"}

pytestmark = pytest.mark.skipif(not PYPROJECT.is_file(), reason="needs the checkout's pyproject.toml")


def normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def requirement_name(req: str) -> str:
    """The distribution a requirement string names (``numba>=0.68,<0.69`` -> ``numba``, ``dask[x]`` -> ``dask``)."""
    m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", req)
    assert m, f"cannot parse the requirement {req!r}"
    return normalise(m.group(1))


def declared() -> tuple[set[str], set[str]]:
    """(runtime dependencies, distributions named in any extra, the project itself left out)."""
    project = tomllib.loads(PYPROJECT.read_text())["project"]
    runtime = {requirement_name(r) for r in project["dependencies"]}
    extras = {requirement_name(r) for reqs in project.get("optional-dependencies", {}).values() for r in reqs}
    return runtime, extras - {normalise(project["name"])}


def third_party_imports(source: str) -> list[tuple[str, bool, int]]:
    """(top-level module, inside a function?, line) of every absolute import that is neither stdlib nor ours.
    Module level includes imports under ``if``/``try`` and in class bodies: they run when the module is imported."""
    out = []

    def walk(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                out.extend((a.name.split(".")[0], in_function, child.lineno) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                out.append((child.module.split(".")[0], in_function, child.lineno))
            walk(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    walk(ast.parse(source), False)
    return [(m, f, ln) for m, f, ln in out if m not in sys.stdlib_module_names and m not in FIRST_PARTY]


def distributions_of(module: str, index: dict[str, list[str]]) -> set[str]:
    """The installed distributions that provide ``module``; for one not installed here (``tomli``, imported only on
    Python 3.10), the distribution of the same name."""
    return {normalise(d) for d in index.get(module, [module])}


@functools.cache
def collect() -> dict[str, list[tuple[set[str], bool, str]]]:
    """module -> [(its distributions, inside a function?, 'file:line')] over every .py of src/ and app/."""
    index = packages_distributions()
    found: dict[str, list[tuple[set[str], bool, str]]] = {}
    files = sorted((ROOT / "src").rglob("*.py")) + sorted((ROOT / "app").rglob("*.py"))
    assert len(files) > 20, "src/ and app/ not found"
    for f in files:
        for module, in_function, line in third_party_imports(f.read_text()):
            where = f"{f.relative_to(ROOT)}:{line}"
            found.setdefault(module, []).append((distributions_of(module, index), in_function, where))
    return found


def test_module_level_imports_are_runtime_dependencies():
    runtime, _ = declared()
    missing = [
        f"{module} ({'/'.join(sorted(dists))}) at {where}"
        for module, uses in collect().items()
        for dists, in_function, where in uses
        if not in_function and not dists & runtime
    ]
    assert not missing, "imported at module level but not in [project].dependencies: " + "; ".join(missing)


def test_function_level_imports_are_at_least_in_an_extra():
    runtime, extras = declared()
    missing = [
        f"{module} ({'/'.join(sorted(dists))}) at {where}"
        for module, uses in collect().items()
        for dists, in_function, where in uses
        if in_function and not dists & (runtime | extras)
    ]
    assert not missing, "imported in a function but neither a dependency nor in an extra: " + "; ".join(missing)


def test_every_runtime_dependency_is_imported():
    runtime, _ = declared()
    used = {d for uses in collect().values() for dists, _, _ in uses for d in dists}
    assert not runtime - used, f"runtime dependencies that src/ and app/ never import: {sorted(runtime - used)}"


def test_the_walk_sees_every_kind_of_import():
    """The oracle itself: plain, dotted, from-imports at module level, under if/try, in a method; stdlib, relative
    and first-party imports left out."""
    src = (
        "import os\nimport a.b\nfrom c.d import e\nfrom . import f\nfrom wvc_sim import g\n"
        "if x:\n    import h\ntry:\n    import i\nexcept ImportError:\n    pass\n"
        "class K:\n    def m(self):\n        from j import k\n"
        "def n():\n    import l\n"
    )
    assert third_party_imports(src) == [
        ("a", False, 2),
        ("c", False, 3),
        ("h", False, 7),
        ("i", False, 9),
        ("j", True, 14),
        ("l", True, 16),
    ]
    assert requirement_name("dask[distributed]>=2024.1") == "dask"
    assert requirement_name("tomli>=2.0; python_version < '3.11'") == "tomli"
    assert requirement_name("rerun_sdk>=0.47") == "rerun-sdk"
