"""The import rule: protocols -> jamjax, rigidity; rigidity never imports JAX; jamjax never imports
protocols; protocols.framework (the run machinery) imports no protocol at module level; inside jamjax,
the DEM (jamjax.dem) and the minimisation (jamjax.minimize) never import each other, and the flat
modules below them import neither. Checked on the source (every import statement) and in a fresh
interpreter."""

import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _imports(package: str) -> dict[str, set[str]]:
    out = {}
    for path in (ROOT / package).rglob("*.py"):
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
        out[str(path.relative_to(ROOT))] = names
    return out


@pytest.mark.parametrize(
    "package, forbidden",
    [
        ("rigidity", {"jax", "jaxlib", "jax_md", "optax", "jamjax", "protocols"}),
        ("jamjax", {"protocols", "rigidity"}),
    ],
)
def test_packages_import_only_downstream(package, forbidden):
    bad = {f: sorted(names & forbidden) for f, names in _imports(package).items() if names & forbidden}
    assert bad == {}


def _dotted_imports(folder: str, flat: bool = False) -> dict[str, set[str]]:
    """file -> every module named by its import statements (dotted, absolute or resolved relative)."""
    out = {}
    for path in (ROOT / folder).glob("*.py") if flat else (ROOT / folder).rglob("*.py"):
        package = ".".join(path.relative_to(ROOT).parent.parts)
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                names |= {base} | {f"{base}.{a.name}" for a in node.names}
        out[str(path.relative_to(ROOT))] = names
    return out


@pytest.mark.parametrize(
    "folder, flat, forbidden",
    [
        ("jamjax/dem", False, ("jamjax.minimize", "protocols", "rigidity")),
        ("jamjax/minimize", False, ("jamjax.dem", "protocols", "rigidity")),
        ("jamjax", True, ("jamjax.dem", "jamjax.minimize", "protocols", "rigidity")),
    ],
)
def test_sub_packages_import_only_downstream(folder, flat, forbidden):
    def hit(name):
        return any(name == f or name.startswith(f + ".") for f in forbidden)

    files = _dotted_imports(folder, flat)
    assert files
    bad = {f: sorted(n for n in names if hit(n)) for f, names in files.items() if any(map(hit, names))}
    assert bad == {}


def test_importing_rigidity_loads_no_jax():
    code = "import sys, rigidity; print(sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"


PHYSICS = ("aqs", "aqs_schema", "dem_run", "frictional_shear", "frictional_schema", "frictional_checks")
PHYSICS += ("relaxation", "prepare", "rigidity_steps")


def _module_level_imports(folder: str) -> dict[str, set[str]]:
    """file -> every module named by the import statements run when it is imported (its body and the
    ``if`` / ``try`` blocks there; not functions or classes)."""
    out = {}
    for path in (ROOT / folder).rglob("*.py"):
        names, todo = set(), list(ast.parse(path.read_text()).body)
        while todo:
            node = todo.pop(0)
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
            elif isinstance(node, (ast.If, ast.Try)):
                todo.extend(node.body + node.orelse + getattr(node, "finalbody", []))
                todo.extend(b for h in getattr(node, "handlers", []) for b in h.body)
        out[str(path.relative_to(ROOT))] = names
    return out


def test_the_framework_imports_no_protocol_at_module_level():
    """protocols.framework (the run machinery) imports no physics protocol, and none of the analysis,
    the ensemble, the sub-commands or the command line, when it is imported: the registry imports a
    protocol when a scene names its kind."""
    above = [f"protocols.{m}" for m in PHYSICS]
    above += ["protocols.analysis", "protocols.ensemble", "protocols.commands", "protocols.cli", "protocols.api"]
    above += ["protocols.tradeoff", "protocols.runner", "protocols.scene", "protocols.analyze"]

    def hit(name):
        return any(name == f or name.startswith(f + ".") for f in above)

    files = _module_level_imports("protocols/framework")
    assert len(files) >= 9
    bad = {f: sorted(filter(hit, names)) for f, names in files.items() if any(map(hit, names))}
    assert bad == {}


def test_the_physics_protocols_are_named_by_the_registry():
    from protocols.framework import registry

    assert {m for m, _ in registry.KINDS.values()} <= {f"protocols.{m}" for m in PHYSICS}
    assert all((ROOT / "protocols" / f"{m}.py").exists() for m in PHYSICS)
