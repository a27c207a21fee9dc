"""The package's shape: no import cycles (lazy imports included), no private names imported
across modules, and compiled kernels small enough to read against the paper."""

import ast
from pathlib import Path

import vgswarm

PACKAGE = Path(vgswarm.__file__).resolve().parent
MAX_LINES, MAX_PARAMETERS = 120, 12


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = ("vgswarm", *path.relative_to(PACKAGE).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(module: str, path: Path, modules: dict[str, Path]):
    """(imported module, names taken from it) of every import statement, at any depth."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in modules:
                    yield alias.name, []
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [a.name for a in node.names]
            for name in names:
                if f"{target}.{name}" in modules:
                    yield f"{target}.{name}", []
            if target in modules:
                yield target, [n for n in names if f"{target}.{n}" not in modules]


def test_no_import_cycles_lazy_imports_included():
    modules = _modules()
    graph = {m: {t for t, _ in _imports(m, p, modules) if t != m} for m, p in modules.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            assert state.get(t) != 1, "import cycle: " + " -> ".join([*path, m, t])
            if t not in state:
                visit(t, [*path, m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def test_no_private_names_imported_across_modules():
    modules = _modules()
    private = [
        f"{m}: {t}.{n}"
        for m, p in modules.items()
        for t, names in _imports(m, p, modules)
        for n in names
        if t != m and n.startswith("_") and not n.startswith("__")
    ]
    assert not private, private


def test_compiled_functions_are_short_with_few_parameters():
    too_big = []
    for path in sorted((PACKAGE / "compiled").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef):
                a = node.args
                params = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)
                params -= bool(a.args) and a.args[0].arg in ("self", "cls")
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_LINES or params > MAX_PARAMETERS:
                    too_big.append(f"{path.name}:{node.lineno} {node.name} ({lines} lines, "
                                   f"{params} parameters)")  # fmt: skip
    assert not too_big, too_big
