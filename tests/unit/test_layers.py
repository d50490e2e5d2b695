"""The layering, read from the source with ``ast`` (nothing is imported):

(a) no import cycle among the modules of uvms/, orchestrator/ and analysis/, counting the
    imports inside functions (a late import is still an import: a cycle hidden in a
    function is a cycle), and so none among the module-level imports (what runs when a
    module is imported);
(b) nothing outside orchestrator/fmi.py uses a private (``_underscore``) name that fmi
    defines (its module's or its objects'): the FMI host layer owns every status check and buffer;
(c) the core (uvms/) imports no fmpy, pythonfmu or python-control.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _modules(package: str) -> dict[str, Path]:
    out = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _resolve(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    base = base if is_package else base[:-1]
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def module_imports(module: str, path: Path, known: set[str], *, top_level: bool) -> set[str]:
    """The modules of ``known`` that ``module`` imports (``top_level``: only the
    statements run at import time, i.e. not inside a function)."""
    tree = _tree(path)
    nodes = (_top_level_nodes(tree) if top_level else ast.walk(tree))
    out = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, node, path.name == "__init__.py")
            names = [f"{base}.{a.name}" for a in node.names]
            # ``from . import sibling`` needs no more of an enclosing package than that it
            # is being imported (it always is, before its modules): no edge to it
            if not (module.startswith(base + ".") and all(n in known for n in names)):
                names.append(base)
        else:
            continue
        out |= {n for n in names if n in known and n != module}
    return out


def _top_level_nodes(tree: ast.Module):
    """Statements outside any function (class bodies, if/try blocks included)."""
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        yield node
        stack.extend(ast.iter_child_nodes(node))


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (module -> imported modules), or None."""
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(n):
        state[n] = 1
        path.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return path[path.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        state[n] = 2
        path.pop()
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


#: the packages whose modules form one import graph
PACKAGES = ("uvms", "orchestrator", "analysis")
# No allow-list: the graph of every import, those inside functions included, has no cycle
# (the two late edges the core had, steps -> _cfuncs and disturbance -> steps, were cut:
# the component asks _cfuncs for its C entry; the disturbance's layouts and sample kernels
# live beside its law, imported by steps). A late import kept for start-up time that
# closes a cycle would need one, with its reason.


def _graph(*, top_level: bool) -> dict[str, set[str]]:
    mods = {m: p for package in PACKAGES for m, p in _modules(package).items()}
    return {m: module_imports(m, p, set(mods), top_level=top_level) for m, p in mods.items()}


def test_no_import_cycle_counting_imports_inside_functions():
    cycle = find_cycle(_graph(top_level=False))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_no_import_cycle_among_module_level_imports():
    cycle = find_cycle(_graph(top_level=True))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_cycle_finder_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_an_import_inside_a_function_is_an_edge(tmp_path):
    """A late import (inside a function, at any depth) is in the graph of every import,
    not in the module-level one; ``from . import sibling`` is an edge to the sibling."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("class K:\n    def f(self):\n        if True:\n"
                              "            from .a import x\n")
    known = {"pkg", "pkg.a", "pkg.b"}
    assert module_imports("pkg.a", pkg / "a.py", known, top_level=True) == {"pkg.b"}
    assert module_imports("pkg.b", pkg / "b.py", known, top_level=True) == set()
    assert module_imports("pkg.b", pkg / "b.py", known, top_level=False) == {"pkg.a"}
    graph = {m: module_imports(m, pkg / f"{m.split('.')[-1]}.py", known, top_level=False)
             for m in ("pkg.a", "pkg.b")}
    assert find_cycle(graph) == ["pkg.a", "pkg.b", "pkg.a"]


def fmi_private_names() -> set[str]:
    """The private names fmi.py defines: module-level ones and every ``self._x`` its
    classes set or define."""
    tree = _tree(ROOT / "orchestrator" / "fmi.py")
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id == "self":
            names.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
    return {n for n in names if n.startswith("_") and not n.startswith("__")}


def private_fmi_uses(path: Path, private: set[str]) -> list[str]:
    """Uses of fmi's private names in a module: ``x._name`` (x not ``self``: a module's
    own private parts are its business) and ``from ...fmi import _name``."""
    out = []
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Attribute) and node.attr in private and not (
                isinstance(node.value, ast.Name) and node.value.id == "self"):
            out.append(f"{path.name}:{node.lineno}: .{node.attr}")
        elif isinstance(node, ast.ImportFrom) and (node.module or "").endswith("fmi"):
            out += [f"{path.name}:{node.lineno}: import {a.name}" for a in node.names
                    if a.name.startswith("_")]
    return out


def test_nothing_outside_fmi_touches_its_private_parts():
    private = fmi_private_names()
    assert {"_alive", "_set_real", "_c", "_vr", "_buf", "_slave"} <= private
    files = {**_modules("orchestrator"), **_modules("tests"), **_modules("benchmarks")}
    found = []
    for module, path in files.items():
        if module != "orchestrator.fmi":
            found += private_fmi_uses(path, private)
    assert not found, "private fmi names used outside orchestrator/fmi.py:\n" + "\n".join(found)


def test_the_private_use_check_can_fail(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from orchestrator.fmi import _hot_calls\n"
                   "def f(i):\n    self._c = 1\n    return i._set_real(i._c)\n")
    assert [u.split(": ")[1] for u in private_fmi_uses(bad, fmi_private_names())] == \
        ["import _hot_calls", "._set_real", "._c"]


@pytest.mark.parametrize("banned", ["fmpy", "pythonfmu", "control"])
def test_core_imports_no_fmi_or_python_control(banned):
    mods = _modules("uvms")
    found = []
    for module, path in mods.items():
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            else:
                continue
            found += [f"{module}: {n}" for n in names if n.split(".")[0] == banned]
    assert not found, f"the core imports {banned}: {found}"


def _imported_names(path: Path) -> list[str]:
    """Every absolute module name a file imports, at any depth (lazy imports included)."""
    names = []
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names.append(node.module or "")
    return names


def test_python_control_only_in_the_analysis():
    """Only analysis/ imports python-control; the host reaches the analysis from three
    callers that pass its figures in (the CLI's commands, the Python API, a grid cell's
    worker), never from the runner, the master or the FMU layer."""
    users, callers = [], set()
    for package in ("uvms", "orchestrator", "analysis"):
        for module, path in _modules(package).items():
            names = _imported_names(path)
            if any(n.split(".")[0] == "control" for n in names):
                users.append(module)
            if package != "analysis" and any(n.split(".")[0] == "analysis" for n in names):
                callers.add(module)
    assert users and all(m.startswith("analysis.") for m in users), users
    assert callers == {"orchestrator.commands", "orchestrator", "orchestrator.batch.worker",
                       "orchestrator.cli"}   # the CLI: analysis.L_SAMPLES, a default


def test_the_analysis_never_imports_the_orchestrator():
    """The analysis computes and draws; the orchestrator writes (plots.write_figure, the
    one writing rule): analysis -> orchestrator would be a cycle."""
    bad = {module: names for module, path in _modules("analysis").items()
           if (names := [n for n in _imported_names(path)
                         if n.split(".")[0] == "orchestrator"])}
    assert bad == {}, bad
