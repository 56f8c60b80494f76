"""The package layout's rules, read from the source: no import circles, nothing below the CLI imports it,
filter/ and sequences/ stay below reloc/ (filter/ uses only reloc_io's settings mechanism besides itself), and
reloc_io/ (the output policy and the settings mechanism) is the bottom: it imports no other package of the project,
only the standard library and pydantic, and no module outside it defines the policy's helpers."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("reloc", "reloc_io", "filter", "sequences")


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def all_imports_of(path: Path) -> set[str]:
    """Every module ``path`` imports, at any depth of its code (function-level imports count too)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)  # `from pkg import module`
    return found


def imports_of(path: Path) -> set[str]:
    """Every project module ``path`` imports (see ``all_imports_of``)."""
    return {m for m in all_imports_of(path) if m.split(".")[0] in PACKAGES}


def graph() -> dict[str, set[str]]:
    files = {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    return {name: {m for m in imports_of(path) if m in files and m != name} for name, path in files.items()}


def test_the_graph_is_read_from_real_modules():
    g = graph()
    assert "filter" in g["reloc.localization.pipeline"]  # `from filter import ParticleFilter`
    assert "reloc.models.cvae" in g["reloc.models"]
    assert "reloc.cli.args" in g["reloc.cli.train"] or "reloc.cli.args" in g["reloc.cli.localize"]
    assert "reloc_io" in g["sequences.folder"]  # `from reloc_io import atomic_output`
    assert "reloc_io.atomic" in g["reloc_io"]


def _cycle(g: dict[str, set[str]]) -> list[str] | None:
    """A cycle among modules, ignoring the arrow from a package's __init__ to its own submodules' parents."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(g[n]):
            if n.startswith(m + "."):  # a submodule's import of its parent package runs the __init__ first
                continue
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(g):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_no_import_circle():
    assert _cycle(graph()) is None, " -> ".join(_cycle(graph()))


def test_a_circle_is_found_where_there_is_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


@pytest.mark.parametrize("rule", ["cli", "filter", "sequences", "reloc_io"])
def test_layers(rule):
    bad = []
    for name, deps in graph().items():
        for dep in deps:
            if rule == "cli" and not name.startswith("reloc.cli") and dep.startswith("reloc.cli"):
                bad.append((name, dep))
            if rule == "filter" and name.startswith("filter") and not dep.startswith(
                    ("filter", "sequences.geometry", "reloc_io.settings")):
                bad.append((name, dep))
            if rule == "sequences" and name.startswith("sequences") and not dep.startswith(("sequences", "reloc_io")):
                bad.append((name, dep))
            if rule == "reloc_io" and in_package(name, "reloc_io") and not in_package(dep, "reloc_io"):
                bad.append((name, dep))
    assert not bad


def in_package(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def test_reloc_io_imports_only_the_standard_library_and_pydantic():
    """The bottom of the graph: whatever it imports is there for every layer above, and costs little to load (the
    settings mechanism is pydantic; nothing else outside the standard library)."""
    allowed = set(sys.stdlib_module_names) | {"pydantic", "pydantic_core", "annotated_types"}
    bad = {(module_name(path), m) for path in (ROOT / "reloc_io").rglob("*.py") for m in all_imports_of(path)
           if not in_package(m, "reloc_io") and m.split(".")[0] not in allowed}
    assert not bad


def _defined_names(path: Path, *, nested: bool = True) -> set[str]:
    """The functions and classes ``path`` defines (also inside functions and classes with ``nested``) and the names
    it assigns at the top level."""
    tree = ast.parse(path.read_text())
    nodes = ast.walk(tree) if nested else tree.body
    names = {n.name for n in nodes if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)}
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) \
            else []
        names.update(t.id for t in targets if isinstance(t, ast.Name))
    return names


def test_the_output_policy_has_one_home():
    """``atomic_output``, ``OutputSet``, ``check_output``, ``OutputError``, ... are defined in reloc_io/ only, and
    no module elsewhere is named ``atomic`` (one re-exporting them would be a second door to the same policy)."""
    policy = {n for path in (ROOT / "reloc_io").rglob("*.py") for n in _defined_names(path, nested=False)
              if not n.startswith("_")}
    assert {"atomic_output", "OutputSet", "check_output", "OutputError", "OutputExistsError"} <= policy
    elsewhere = [p for d in (*PACKAGES, "benchmarks", "tests") if d != "reloc_io" for p in (ROOT / d).rglob("*.py")]
    assert not [p.relative_to(ROOT).as_posix() for p in elsewhere if p.stem == "atomic"]
    bad = {(p.relative_to(ROOT).as_posix(), n) for p in elsewhere for n in _defined_names(p) & policy}
    assert not bad


def test_filter_never_imports_rerun():
    for path in (ROOT / "filter").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.split(".")[0] == "rerun" for n in names), path
