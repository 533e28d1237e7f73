"""The package's layers point one way (docs/ARCHITECTURE.md "Layers"): a module imports only from its own package
or a lower layer, deferred imports inside functions included, and no modules import each other in a circle."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).parents[1] / "hulc2_app"
# lowest first; the foundation's modules may import one another (the circle check still holds for them)
LAYERS: tuple[tuple[str, ...], ...] = (
    ("__init__", "errors", "config", "files", "untrusted", "wording", "language_adapter", "language"),
    ("sim",), ("tasks",), ("record",), ("training",), ("annotate",), ("affordance",), ("policy",), ("model_kinds",),
    ("planning",),
    ("agent",), ("evaluate",), ("ui",), ("cli",),
)
RANK = {unit: rank for rank, units in enumerate(LAYERS) for unit in units}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The package's modules this file imports, anywhere in it (a name imported from a package counts as its module
    when it is one)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "hulc2_app":
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names if f"{node.module}.{alias.name}" in modules)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.split(".")[0] == "hulc2_app")
    return {name for name in found if name in modules}


def _unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(path, modules) - {name} for name, path in modules.items()}


def test_every_package_and_top_level_module_has_a_layer():
    units = {_unit(name) for name in _modules()}
    assert units <= set(RANK), f"give these a layer in LAYERS and in docs/ARCHITECTURE.md: {sorted(units - set(RANK))}"


def test_no_module_imports_from_a_higher_layer():
    upward = sorted(f"{source} imports {target}" for source, targets in _graph().items() for target in targets
                    if _unit(target) != _unit(source) and RANK[_unit(target)] >= RANK[_unit(source)]
                    and not (RANK[_unit(target)] == RANK[_unit(source)] == 0))
    assert not upward, "imports against the layer order:\n" + "\n".join(upward)


def test_no_modules_import_each_other_in_a_circle():
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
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
                circles.append(sorted(component))

    for module in graph:
        if module not in index:
            visit(module)
    assert not circles, f"modules that import each other in a circle: {circles}"


def test_the_checks_see_an_upward_import(tmp_path):
    # the reader finds a deferred import inside a function, which is how an upward one usually hides
    source = tmp_path / "probe.py"
    source.write_text("def f():\n    from hulc2_app.ui.app import App\n    import hulc2_app.cli\n")
    assert _imports(source, _modules()) == {"hulc2_app.ui.app", "hulc2_app.cli"}


MAX_LINES = 400  # one concept a module: past this it usually holds two
LONG_FOR_NOW = {"hulc2_app/ui/agent.py": "the agent's run becomes a session of the acting layer, the controller thinner"}


def test_no_module_grows_past_one_concept():
    root = PACKAGE.parent
    long = {str(path.relative_to(root)): n for path in PACKAGE.rglob("*.py")
            if (n := len(path.read_text().splitlines())) > MAX_LINES}
    assert set(long) <= set(LONG_FOR_NOW), f"split these (lines): { {k: v for k, v in long.items() if k not in LONG_FOR_NOW} }"
