"""The layout of ``jaxwork/``: no import cycles, and no module importing another module's private names.

Both checks read the sources with :mod:`ast` (nothing is imported), so they are cheap and see every import,
function-level ones included.
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "jaxwork"


def _modules() -> dict[str, Path]:
    """Every module of the package by dotted name (``jaxwork.sim.shell``; a package by its own name)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _resolve(module: str, path: Path, level: int, target: str | None) -> str:
    """The absolute name of ``from <level dots><target> import ...`` written in ``module`` (at ``path``)."""
    if level == 0:
        return target or ""
    base = module.split(".")
    if not _is_package(path):
        base = base[:-1]  # a plain module's relative imports start from its package
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([target] if target else []))


def _imports(modules: dict[str, Path]):
    """Yield ``(module, imported module, imported name or None, line)`` for every import in the package.

    ``from . import x`` where ``x`` is a submodule names that submodule (not the package ``__init__``);
    ``from .m import y`` names module ``m`` and the name ``y``."""
    for module, path in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    name = alias.name
                    while name and name not in modules:
                        name = name.rpartition(".")[0]
                    if name:
                        yield module, name, None, node.lineno
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(module, path, node.level, node.module)
                if base.split(".")[0] != "jaxwork":
                    continue
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    if sub in modules:
                        yield module, sub, None, node.lineno
                    else:
                        target = base
                        while target and target not in modules:
                            target = target.rpartition(".")[0]
                        if target:
                            yield module, target, alias.name, node.lineno


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for module, target, _, _ in _imports(modules):
        if target != module:
            graph[module].add(target)
    return graph


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules (first == last), or None when it is acyclic."""
    white, grey, black = 0, 1, 2
    colour = dict.fromkeys(graph, white)
    stack: list[str] = []

    def visit(node):
        colour[node] = grey
        stack.append(node)
        for nxt in sorted(graph[node]):
            if colour[nxt] == grey:
                return stack[stack.index(nxt):] + [nxt]
            if colour[nxt] == white and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        colour[node] = black
        return None

    for node in sorted(graph):
        if colour[node] == white and (cycle := visit(node)):
            return cycle
    return None


def test_no_import_cycles():
    cycle = _find_cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_cycle_finder_finds_a_cycle():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _owner(module: str) -> str:
    """The package a private module belongs to (``jaxwork.solver._dual`` -> ``jaxwork.solver``)."""
    return module.rpartition(".")[0]


def test_no_private_imports_across_modules():
    """``from .x import _y`` only within one module's family: a private module (``_dual``) may be used by the
    modules of its own package, and nothing else imports names that start with an underscore."""
    modules = _modules()
    bad = []
    for module, target, name, line in _imports(modules):
        if target == module:
            continue
        leaf = target.rpartition(".")[2]
        if name is None:
            # ``from . import _m`` / ``import jaxwork._m``: a private module, only for its own package
            if _private(leaf) and not (module == _owner(target) or module.startswith(_owner(target) + ".")):
                bad.append(f"{modules[module].relative_to(PACKAGE.parent)}:{line} imports module {target}")
            continue
        if not _private(name):
            continue
        own_package = _private(leaf) and (module == _owner(target) or module.startswith(_owner(target) + "."))
        if not own_package:
            bad.append(f"{modules[module].relative_to(PACKAGE.parent)}:{line} imports {name} from {target}")
    assert not bad, "private names imported across modules:\n" + "\n".join(bad)
