"""The import rules of docs/architecture.md, read from the source: the library never imports
``commands/`` (nor ``demo/``, outside the demo and the commands), and no module imports a private
name (``_x``) from another module."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "sculptjax"


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.lineno, node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, []


def test_no_upward_imports_and_no_private_names_across_modules():
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG.parent).as_posix()
        top = rel.split("/")[1]
        for line, module, names in _imports(path):
            where = f"{rel}:{line}"
            if module.startswith("sculptjax.commands") and top not in ("commands", "cli.py"):
                bad.append(f"{where} imports {module}")
            if module.startswith("sculptjax.demo") and top not in ("demo", "commands", "cli.py"):
                bad.append(f"{where} imports {module}")
            bad += [f"{where} imports the private {n} from {module}" for n in names
                    if n.startswith("_") and not n.startswith("__")]
    assert not bad, "\n".join(bad)


def _package(path: Path) -> str:
    rel = path.relative_to(PKG).parts
    return rel[0].removesuffix(".py")


def test_packages_form_no_import_cycle():
    """The package map is a hierarchy: no chain of imports (lazy ones too) leads a package back to
    itself, e.g. demo -> sweep -> demo."""
    import networkx as nx

    graph = nx.DiGraph()
    for path in sorted(PKG.rglob("*.py")):
        src = _package(path)
        for line, module, _ in _imports(path):
            parts = module.split(".")
            if parts[0] == "sculptjax" and len(parts) > 1 and parts[1] != src:
                graph.add_edge(src, parts[1], where=f"{path.relative_to(PKG.parent).as_posix()}:{line}")
    cycles = list(nx.simple_cycles(graph))
    assert not cycles, "\n".join(
        " -> ".join(f"{c[i]} ({graph.edges[c[i], c[(i + 1) % len(c)]]['where']})" for i in range(len(c)))
        for c in cycles)
