"""The house plan: docs/architecture.md names every module of jamjax, protocols and rigidity (in the
table of its package or sub-package), and the modules import each other without a circle (at
module level, where a circle breaks an import)."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("jamjax", "protocols", "rigidity")
DOC = (ROOT / "docs" / "architecture.md").read_text()


def _packages() -> list[pathlib.Path]:
    """Every package and sub-package (a folder with an ``__init__.py``)."""
    return sorted(p.parent for top in PACKAGES for p in (ROOT / top).rglob("__init__.py"))


def _section(package: str) -> str:
    """The part of docs/architecture.md that describes ``package`` (``jamjax/dem``): from its bold
    heading ``**`jamjax/dem/`...`` to the next bold heading."""
    head = f"**`{package}/`"
    assert head in DOC, f"docs/architecture.md has no section {head}...**"
    start = DOC.index(head) + len(head)
    end = DOC.find("\n**", start)
    return DOC[start : end if end >= 0 else len(DOC)]


@pytest.mark.parametrize("package", [str(p.relative_to(ROOT)) for p in _packages()])
def test_every_module_is_named_in_the_architecture_doc(package):
    section = _section(package)
    modules = sorted(p.name for p in (ROOT / package).glob("*.py") if p.name != "__init__.py")
    assert modules
    missing = [m for m in modules if f"`{m}`" not in section]
    assert missing == [], f"docs/architecture.md, section {package}/, does not name {missing}"
    # and every sub-package has its row in its parent's table
    for sub in (ROOT / package).iterdir():
        if (sub / "__init__.py").exists():
            assert f"`{sub.name}/`" in section, f"docs/architecture.md, section {package}/, does not name {sub.name}/"


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _top_level_imports(tree: ast.Module):
    """Import statements run when the module is imported: its body, and ``if`` / ``try`` blocks
    there (not functions or classes)."""
    todo = list(tree.body)
    while todo:
        node = todo.pop(0)
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, (ast.If, ast.Try)):
            todo.extend(node.body + node.orelse + getattr(node, "finalbody", []))
            todo.extend(b for h in getattr(node, "handlers", []) for b in h.body)


def import_graph() -> dict[str, set[str]]:
    """module -> the house's modules it imports at module level (``from a.b import c`` counts as
    importing ``a.b.c`` where that is a module, else ``a.b``; parent packages are not counted)."""
    paths = {_module_name(p): p for top in PACKAGES for p in (ROOT / top).rglob("*.py")}
    graph = {}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        out = set()
        for node in _top_level_imports(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in paths else base for a in node.names]
            out |= {t for t in targets if t in paths and t != name}
        graph[name] = out
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                return stack[stack.index(d) :] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_the_module_import_graph_has_no_circle():
    graph = import_graph()
    assert len(graph) > 50 and "jamjax.minimize.minimizer" in graph["jamjax.minimize"]
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_circle_finder_finds_a_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
