"""The package's import graph has no circles, counting every import — at module level and inside
functions alike (a circle held apart by an import inside a function is still a circle: the two
modules cannot be understood, tested or moved one without the other). And an import inside a
function in the product code says why it is there (a comment on it or just above its group: it
defers a heavy or optional dependency); any other import belongs at the top of the module."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PRODUCT = ("datafiles", "plant", "bus", "firmware_sim", "tools")


def modules(root: Path, tops: tuple[str, ...] = PRODUCT) -> dict[str, Path]:
    """Module name (`finhil.plant.dynamics`; a package by its own name) → its file."""
    out = {}
    for top in tops:
        for p in sorted((root / top).rglob("*.py")):
            parts = list(p.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(["finhil", *parts])] = p
    return out


def _imported(node: ast.Import | ast.ImportFrom, here: str, is_pkg: bool) -> list[str]:
    """The dotted names an import statement loads (`from a import b`: a.b and a)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:  # relative: from the module's package
        pkg = here.split(".") if is_pkg else here.split(".")[:-1]
        pkg = pkg[:len(pkg) - node.level + 1]
        base = ".".join([*pkg, base] if base else pkg)
    return [f"{base}.{a.name}" for a in node.names] + [base]


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Module → the package modules it imports anywhere in its file (ast: every Import and
    ImportFrom, at module level, in functions, under `if` or `try`)."""
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            names = _imported(node, name, path.name == "__init__.py")
            if isinstance(node, ast.ImportFrom):  # `from pkg import module` names the module
                names = [n for n in names[:-1] if n in mods] or names[-1:]
            for target in names:
                while target and target not in mods:  # a name inside a module: the module
                    target = target.rpartition(".")[0]
                if target and target != name:
                    deps.add(target)
        graph[name] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles: strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def uncommented_function_imports(path: Path) -> list[int]:
    """Lines of imports inside functions with no comment on them or on the lines just above
    their group (the imports and comments right before them)."""
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    tree = ast.parse(text)
    spans: set[int] = set()
    inner: list[ast.stmt] = []
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    inner.append(node)
                    spans.update(range(node.lineno, node.end_lineno + 1))
    bad = set()
    for node in inner:
        said = any("#" in lines[k - 1] for k in range(node.lineno, node.end_lineno + 1))
        k = node.lineno - 1
        while not said and k >= 1 and (k in spans or lines[k - 1].strip().startswith("#")):
            said = lines[k - 1].strip().startswith("#")
            k -= 1
        if not said:
            bad.add(node.lineno)
    return sorted(bad)


def test_no_import_circles() -> None:
    mods = modules(ROOT)
    assert len(mods) > 100, "the package's modules were not found"
    found = cycles(import_graph(mods))
    assert not found, "import circles (all imports counted): " + "; ".join(
        " ⇄ ".join(c) for c in found)


def test_every_function_level_import_says_why() -> None:
    missing = [f"{p.relative_to(ROOT)}:{line}" for p in modules(ROOT).values()
               for line in uncommented_function_imports(p)]
    assert not missing, ("imports inside functions without a comment saying what they defer "
                         "(move them to the top otherwise): " + ", ".join(missing))


def test_a_circle_through_a_function_level_import_is_found(tmp_path: Path) -> None:
    """The check itself: a circle closed only inside a function, and a relative import."""
    pkg = tmp_path / "plant"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from finhil.plant import b\n")
    (pkg / "b.py").write_text("def f():\n    from .c import g  # deferred\n    return g\n")
    (pkg / "c.py").write_text("import math\n\ndef g():\n    from finhil.plant.a import x\n")
    (pkg / "d.py").write_text("from finhil.plant.a import b\n")
    mods = modules(tmp_path, ("plant",))
    graph = import_graph(mods)
    assert graph["finhil.plant.b"] == {"finhil.plant.c"}
    assert graph["finhil.plant.d"] == {"finhil.plant.a"}
    assert cycles(graph) == [["finhil.plant.a", "finhil.plant.b", "finhil.plant.c"]]
    assert uncommented_function_imports(pkg / "b.py") == []
    assert uncommented_function_imports(pkg / "c.py") == [4]
    (pkg / "c.py").write_text("def g():\n    # deferred: heavy\n    import math\n"
                              "    import json\n")  # a group under one comment
    assert cycles(import_graph(modules(tmp_path, ("plant",)))) == []
    assert uncommented_function_imports(pkg / "c.py") == []
