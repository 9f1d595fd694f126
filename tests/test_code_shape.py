"""The code reads easily: short functions, and layers that import only from the ones above.

Complexity (ruff's C901, at most 15) is checked by ``ruff check`` in CI (pyproject.toml); these
are the two rules ruff has no check for.
"""

from __future__ import annotations

import ast
import pathlib

PACKAGE = pathlib.Path(__file__).resolve().parent.parent / "jaxplan"
MAX_LINES = 100
# The layers, top first: a module imports from its own top-level package or module and from
# layers above its own, never from one below (DESIGN.md's layout). ``viz`` draws numbers it is
# handed, so it sits above the evaluation that computes them.
LAYERS = (
    ("params", "config", "configs", "runtime", "registration"),
    ("io", "geometry"),
    ("planning",),
    ("sim",),
    ("agents",),
    ("viz",),
    ("experiment",),
    ("evaluation",),
    ("train", "eval", "play", "__init__", "__main__"),
)
LAYER = {name: i for i, names in enumerate(LAYERS) for name in names}


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        yield path, ast.parse(path.read_text())


def _part(path: pathlib.Path) -> str:
    """The top-level package or module of ``jaxplan`` that ``path`` belongs to."""
    return path.relative_to(PACKAGE).parts[0].removesuffix(".py")


def _imported_parts(tree: ast.AST) -> set[str]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            mod = node.module.split(".")
            if mod[0] != "jaxplan":
                continue
            out.update(a.name for a in node.names) if len(mod) == 1 else out.add(mod[1])
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[1] for a in node.names if a.name.startswith("jaxplan."))
    return out


def test_every_part_of_the_package_has_a_layer():
    parts = {_part(p) for p, _ in _modules()}
    assert parts <= set(LAYER), sorted(parts - set(LAYER))


def test_no_import_from_a_layer_below():
    bad = []
    for path, tree in _modules():
        own = _part(path)
        for part in _imported_parts(tree):
            if part != own and part in LAYER and LAYER[part] > LAYER[own]:
                bad.append(f"{path.relative_to(PACKAGE.parent)} imports jaxplan.{part}")
    assert not bad, bad


def test_no_function_longer_than_100_lines():
    long = [
        f"{path.relative_to(PACKAGE.parent)}:{node.lineno} {node.name} "
        f"({node.end_lineno - node.lineno + 1} lines)"
        for path, tree in _modules()
        for node in ast.walk(tree)
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        and node.end_lineno - node.lineno + 1 > MAX_LINES
    ]
    assert not long, long


def test_the_checks_can_fail(tmp_path):
    """The rules above catch what they are for, on code made to break them."""
    tree = ast.parse("from jaxplan.evaluation import run\nfrom jaxplan import sim, config\n")
    assert _imported_parts(tree) == {"evaluation", "sim", "config"}
    assert LAYER["evaluation"] > LAYER["viz"] > LAYER["sim"]
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    fn = ast.parse(f"def f():\n{body}\n").body[0]
    assert fn.end_lineno - fn.lineno + 1 == MAX_LINES + 1
