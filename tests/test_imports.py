"""The import rule: protocols -> jamjax, rigidity; rigidity never imports JAX; jamjax never imports
protocols. Checked on the source (every import statement) and in a fresh interpreter."""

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


def test_importing_rigidity_loads_no_jax():
    code = "import sys, rigidity; print(sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"
