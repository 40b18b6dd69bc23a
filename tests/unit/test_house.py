"""The shape of the house, checked over the source itself: no import circles (counting imports
inside functions and under ``TYPE_CHECKING``: they tie modules just the same), no module over
400 lines, no function over 60 lines outside tables, no two modules with one name, and ``sitl/``
standing on its own (it never imports ``companion``)."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {"companion": ROOT / "companion", "swarm_sitl": ROOT / "sitl", "bench": ROOT / "bench"}
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60


def modules() -> dict[str, Path]:
    """Every module of the three packages, by dotted name (``sitl/`` installs as ``swarm_sitl``)."""
    found: dict[str, Path] = {}
    for top, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            parts = [top, *path.relative_to(folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _resolve(name: str, package: str, level: int) -> str:
    if level == 0:
        return name
    base = package.split(".")
    base = base[: len(base) - level + 1]
    return ".".join([*base, name] if name else base)


def imported(mod: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The known modules that ``mod`` imports anywhere in its file (top level, in functions,
    under ``TYPE_CHECKING``): ``from a import b`` counts ``a.b`` where that is a module, else
    ``a``."""
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name in known)
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node.module or "", package, node.level)
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in known:
                    out.add(sub)
                elif base in known:
                    out.add(base)
    out.discard(mod)
    return out


def graph() -> dict[str, set[str]]:
    known = modules()
    return {m: imported(m, p, known) for m, p in known.items()}


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def functions(path: Path) -> Iterator[tuple[str, int]]:
    """Each function's qualified name and length in lines (decorators excluded)."""
    def walk(node: ast.AST, prefix: str) -> Iterator[tuple[str, int]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                assert child.end_lineno is not None
                yield f"{prefix}{child.name}", child.end_lineno - child.lineno + 1
                yield from walk(child, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, f"{prefix}{child.name}.")
    yield from walk(ast.parse(path.read_text("utf-8")), "")


def test_the_checker_finds_a_circle_and_a_long_function(tmp_path: Path) -> None:
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []
    src = tmp_path / "m.py"
    src.write_text("def f():\n" + "    x = 1\n" * 70 + "class C:\n    def g(self):\n        pass\n")
    assert dict(functions(src)) == {"f": 71, "C.g": 2}
    pkg = tmp_path / "p"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from p import b\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                              "    from .a import f\n")
    known = {"p": pkg / "__init__.py", "p.a": pkg / "a.py", "p.b": pkg / "b.py"}
    edges = {m: imported(m, p, known) for m, p in known.items()}
    assert circles(edges) == [["p.a", "p.b"]]


def test_no_import_circles_counting_function_and_type_checking_imports() -> None:
    assert circles(graph()) == []


def test_the_sitl_never_imports_the_companion() -> None:
    offenders = {m: sorted(i for i in deps if i.startswith("companion"))
                 for m, deps in graph().items() if m.startswith("swarm_sitl")}
    assert {m: d for m, d in offenders.items() if d} == {}


def test_no_module_over_400_lines() -> None:
    big = {m: n for m, p in modules().items()
           if (n := len(p.read_text("utf-8").splitlines())) > MAX_MODULE_LINES}
    assert big == {}


def test_no_function_over_60_lines() -> None:
    long = {f"{m}.{name}": n for m, p in modules().items()
            for name, n in functions(p) if n > MAX_FUNCTION_LINES}
    assert long == {}


def test_no_two_modules_share_a_name() -> None:
    by_name: dict[str, list[str]] = {}
    for m in modules():
        leaf = m.rpartition(".")[2]
        if leaf not in {"__main__"} and m not in PACKAGES:
            by_name.setdefault(leaf, []).append(m)
    assert {k: v for k, v in by_name.items() if len(v) > 1} == {}


def test_objects_of_more_than_five_fields_are_built_with_keywords() -> None:
    """A call to a class (a capitalised name) passes at most five arguments by position;
    pymavlink's message constructors (``MAVLink_*_message``, its generated API) aside."""
    positional = {}
    for m, p in modules().items():
        for node in ast.walk(ast.parse(p.read_text("utf-8"))):
            if not isinstance(node, ast.Call) or len(node.args) <= 5:
                continue
            f = node.func
            name = (f.id if isinstance(f, ast.Name)
                    else f.attr if isinstance(f, ast.Attribute) else "")
            if name[:1].isupper() and not name.startswith("MAVLink_"):
                positional[f"{m}:{node.lineno}"] = f"{name} with {len(node.args)}"
    assert positional == {}
