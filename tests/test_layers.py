"""The package's import graph: no cycle, and every import points to the same or a lower layer.

Walks every module of src/oryon with `ast` and collects all `import oryon...` / `from oryon... import`
statements, at module level *and* inside functions (a lazy import is still a dependency). The layer
table is `LAYERS` below; docs/DESIGN.md explains it.
"""
from __future__ import annotations

import ast
from pathlib import Path


SRC = Path(__file__).resolve().parents[1] / "src" / "oryon"

# Lowest first. A module may import modules of its own layer or of any layer below, never above.
# The first matching prefix decides (a module path like "oryon.data.bop" matches "oryon.data").
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("foundation: conventions, files, datasets",
     ("oryon.errors", "oryon.settings", "oryon.io", "oryon.safe_torch", "oryon.geometry", "oryon.parallel",
      "oryon.data")),
    ("stages: network, matching, registration, metrics, baselines",
     ("oryon.model", "oryon.descriptors", "oryon.matching", "oryon.mask_refine", "oryon.registration",
      "oryon.metrics", "oryon.baselines")),
    ("end to end: the pipeline, its settings, pictures",
     ("oryon.config", "oryon.pipeline", "oryon.visualization")),
    ("applications: evaluation, training, demo, command line, web app",
     ("oryon.evaluation", "oryon.training", "oryon.demo", "oryon.doctor", "oryon.cli", "oryon.app")),
]
PACKAGE_ROOT = "oryon"  # oryon/__init__.py: the lazy public API, allowed to name any layer


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def all_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _resolve(node: ast.ImportFrom, importer: str, is_package: bool) -> str:
    if node.level == 0:
        return node.module or ""
    base = importer.split(".") if is_package else importer.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imported_modules(name: str, path: Path, known: set[str]) -> set[str]:
    """Oryon modules that `name` imports anywhere in its file (submodules named in `from x import y` count)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node, name, path.name == "__init__.py")
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # `import oryon.data.bop.x` -> the module that exists
                t = t.rpartition(".")[0]
            if t.startswith(PACKAGE_ROOT) and t != name:
                out.add(t)
    return out


def import_graph() -> dict[str, set[str]]:
    mods = all_modules()
    return {name: imported_modules(name, path, set(mods)) for name, path in mods.items()}


def layer_of(module: str) -> int | None:
    for i, (_, prefixes) in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    return None


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1 = on the stack, 2 = done
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            # A package's __init__ importing its own submodules is how packages work, not a cycle.
            if m.startswith(n + "."):
                continue
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_every_module_has_a_layer():
    missing = [m for m in all_modules() if m != PACKAGE_ROOT and layer_of(m) is None]
    assert not missing, f"add these modules to LAYERS: {missing}"


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_imports_point_down():
    upward = [f"{a} (layer {layer_of(a)}) imports {b} (layer {layer_of(b)})"
              for a, deps in import_graph().items() if a != PACKAGE_ROOT
              for b in deps if b != PACKAGE_ROOT and layer_of(b) > layer_of(a)]
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_the_walker_sees_function_level_imports(tmp_path):
    """The checker itself: a lazy import inside a function is found, and a cycle through it is reported."""
    (tmp_path / "a.py").write_text("def f():\n    from oryon.b import x\n")
    (tmp_path / "b.py").write_text("from oryon import a\n")
    known = {"oryon", "oryon.a", "oryon.b"}
    graph = {"oryon.a": imported_modules("oryon.a", tmp_path / "a.py", known),
             "oryon.b": imported_modules("oryon.b", tmp_path / "b.py", known)}
    assert graph == {"oryon.a": {"oryon.b"}, "oryon.b": {"oryon.a"}}
    assert find_cycle(graph) == ["oryon.a", "oryon.b", "oryon.a"]
