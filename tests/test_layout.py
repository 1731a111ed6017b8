"""The house: imports run one way, from the rooms that compose down to the ones they use.

Every module of ``src/flexpath`` is read with :mod:`ast` (nothing is imported), and each of its
imports of a flexpath module — at module level, under ``TYPE_CHECKING`` or inside a function —
is an arrow.  The rules:

* no arrow points up the layers of :data:`LAYERS` (a package may use only its own layer and
  the ones below it);
* the arrows between modules have no circle;
* nothing is imported inside a function, except an optional heavy dependency named in
  :data:`OPTIONAL` with a comment on the line saying so.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

#: The layers, lowest first: a module imports from its own layer and those below.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("flexpath", "flexpath.conventions", "flexpath.io"),
    ("flexpath.records",),
    ("flexpath.paths",),
    ("flexpath.plant",),
    ("flexpath.robot",),
    ("flexpath.evaluate",),
    ("flexpath.method",),
    ("flexpath.controller",),
    ("flexpath.training",),
    ("flexpath.cell",),
    ("flexpath.twin",),
    ("flexpath.report",),
    ("flexpath.studies",),
    ("flexpath.cli", "flexpath.__main__"),
)

#: Third-party packages that may be imported inside a function: optional extras or heavy
#: back-ends that a plain ``import flexpath`` must not load.
OPTIONAL: frozenset[str] = frozenset({"dask", "distributed", "pandas", "pyarrow", "mujoco"})


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted((SRC / "flexpath").rglob("*.py")):
        parts = list(p.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def layer(module: str) -> int:
    """Index of the layer that ``module`` belongs to (its longest matching prefix)."""
    best, best_len = None, -1
    for i, prefixes in enumerate(LAYERS):
        for pre in prefixes:
            if (module == pre or module.startswith(pre + ".")) and len(pre) > best_len:
                best, best_len = i, len(pre)
    if best is None:
        raise AssertionError(f"{module} is in no layer of tests/test_layout.py LAYERS; add its package")
    return best


def _target(module: str, name: str | None) -> str:
    """The flexpath module an import names: ``from a.b import c`` is ``a.b.c`` if that is a module."""
    if name and f"{module}.{name}" in MODULES:
        return f"{module}.{name}"
    return module


def imports(module: str) -> list[tuple[str, int, bool, str]]:
    """``(imported module, line, inside a function, source line)`` for every import in ``module``."""
    path = MODULES[module]
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    out: list[tuple[str, int, bool, str]] = []

    def walk(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.ImportFrom):
                assert child.level == 0, f"{path}:{child.lineno}: relative import; write it absolute"
                for alias in child.names:
                    out.append((_target(child.module, alias.name), child.lineno, in_function,
                                lines[child.lineno - 1]))
            elif isinstance(child, ast.Import):
                for alias in child.names:
                    out.append((alias.name, child.lineno, in_function, lines[child.lineno - 1]))
            walk(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    walk(ast.parse(text), False)
    return out


def test_every_module_is_in_a_layer():
    for m in MODULES:
        layer(m)


def test_no_import_points_up():
    up = []
    for m in MODULES:
        for target, line, _, _ in imports(m):
            if target.startswith("flexpath") and layer(target) > layer(m):
                up.append(f"{MODULES[m]}:{line}: {m} (layer {layer(m)}) imports {target} "
                          f"(layer {layer(target)})")
    assert not up, "imports that point up:\n" + "\n".join(up)


def test_no_import_inside_a_function():
    inner = []
    for m in MODULES:
        for target, line, in_function, src in imports(m):
            if not in_function:
                continue
            top = target.split(".")[0]
            if top in OPTIONAL and "#" in src:
                continue
            inner.append(f"{MODULES[m]}:{line}: {src.strip()}")
    assert not inner, ("imports inside functions (move them to the top; an optional heavy dependency "
                       "is allowed with a comment naming it):\n" + "\n".join(inner))


def test_the_modules_import_no_circle():
    graph = {m: sorted({t for t, _, _, _ in imports(m) if t in MODULES and t != m}) for m in MODULES}
    # a package imports its own submodules in __init__; a submodule importing its package's
    # __init__ would then be a circle, which is what the search finds
    state: dict[str, int] = {}
    stack: list[str] = []
    circles: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in graph[m]:
            if state.get(t) == 1:
                circles.append(" → ".join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m)
    assert not circles, "import circles:\n" + "\n".join(circles)


@pytest.mark.parametrize("rule", ["up", "inner"])
def test_the_rules_can_fail(rule, tmp_path, monkeypatch):
    """A module that breaks a rule is caught (the test is not blind)."""
    bad = tmp_path / "flexpath" / "method"
    bad.mkdir(parents=True)
    body = ("from flexpath.studies.demo import run_demo\n" if rule == "up"
            else "def f():\n    from flexpath.io import atomic_write_text\n")
    (bad / "bad.py").write_text(body, encoding="utf-8")
    monkeypatch.setitem(MODULES, "flexpath.method.bad", bad / "bad.py")
    check = test_no_import_points_up if rule == "up" else test_no_import_inside_a_function
    with pytest.raises(AssertionError):
        check()
