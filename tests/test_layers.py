"""The package's layers (mtaps_jax/*/): each imports only from the layers below it,
no module imports itself back through others, and every import of the package's own
modules stands at its module's top.

The graph is read from the source (the `import` statements), not from a running
interpreter, so a planted upward import fails here before it could cycle at run time.
"""

import ast
import shutil
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "mtaps_jax"
LAYERS = (
    ("_errors", "_xla", "_resources", "_schema", "_memory"),
    ("sea",),
    ("model",),
    ("analysis",),
    ("identification",),
    ("viz",),
    ("tuning",),
    ("paper",),
    ("commands",),
    ("cli", "__init__"),
)
"""Bottom to top. A layer is a subpackage of mtaps_jax (or a top-level module); the
package's own `__init__` re-exports the public names and so sits at the top."""
LAZY_ALLOWED = ("matplotlib", "tqdm", "capytaine", "xarray", "PIL")
"""External packages a function may import inside itself: the plotting and progress
libraries and the `[hydro]` extra, which most runs never use."""


def _rank(layer):
    for i, names in enumerate(LAYERS):
        if layer in names:
            return i
    raise AssertionError(f"module layer {layer!r} is in no layer of LAYERS; add it")


def _modules(root: Path) -> dict:
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def import_graph(root: Path) -> tuple[dict, list]:
    """(edges, lazy): module -> {(imported module, line)}; imports inside functions
    as (module, line, imported)."""
    mods = _modules(root)
    top = root.name
    edges, lazy = {}, []
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                targets = [f"{target}.{a.name}" if f"{target}.{a.name}" in mods else target for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            for t in targets:
                ours = t == top or t.startswith(top + ".")
                if node.col_offset > 0 and (ours or t.split(".")[0] not in LAZY_ALLOWED):
                    lazy.append((name, node.lineno, t))
                if ours and t != name:
                    edges.setdefault(name, set()).add((t, node.lineno))
    return edges, lazy


def _cycles(edges: dict) -> list:
    graph = {m: {t for t, _ in es} for m, es in edges.items()}
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in list(graph):
        if v not in index:
            visit(v)
    return found


def violations(root: Path = PACKAGE) -> list[str]:
    """Every upward import, every cycle and every import inside a function that
    should stand at its module's top, one line each."""
    edges, lazy = import_graph(root)
    out = []
    for module, es in sorted(edges.items()):
        for target, line in sorted(es):
            if target == root.name and _layer(module) != "__init__":
                out.append(f"{module}:{line} imports the package {target} (import from its modules instead)")
            elif target != root.name and _rank(_layer(target)) > _rank(_layer(module)):
                out.append(f"{module}:{line} imports {target}, a layer above it ({_layer(target)} over {_layer(module)})")
    out += [f"import cycle: {' -> '.join(c)}" for c in _cycles(edges)]
    out += [f"{m}:{line} imports {t} inside a function; import it at the module's top" for m, line, t in lazy]
    return out


def test_layers_import_only_downward_without_cycles():
    found = violations()
    print("\n".join(["layers, bottom to top:", *("  " + " ".join(names) for names in LAYERS)]))
    assert found == [], "\n".join(found)


def test_every_module_belongs_to_a_layer():
    for name in _modules(PACKAGE):
        _rank(_layer(name))


@pytest.fixture
def planted(tmp_path):
    """A copy of the package to plant bad imports in."""
    root = tmp_path / PACKAGE.name
    shutil.copytree(PACKAGE, root, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def _plant(path: Path, line: str, *, inside: bool = False):
    text = path.read_text()
    if inside:
        path.write_text(text + f"\n\ndef _planted():\n    {line}\n")
    else:
        head, sep, rest = text.partition("\nfrom ")
        path.write_text(head + f"\n{line}" + sep + rest)


def test_an_upward_import_fails(planted):
    _plant(planted / "sea" / "waves.py", "from ..tuning import table")
    found = violations(planted)
    assert any("mtaps_jax.sea.waves" in v and "a layer above it (tuning over sea)" in v for v in found), found


def test_a_cycle_fails(planted):
    _plant(planted / "model" / "kinematics.py", "from .dynamics import energy")  # dynamics imports kinematics
    found = violations(planted)
    assert any(v.startswith("import cycle:") and "mtaps_jax.model.kinematics" in v for v in found), found


def test_an_import_inside_a_function_fails(planted):
    _plant(planted / "analysis" / "metrics.py", "from ..model.simulate import simulate", inside=True)
    _plant(planted / "analysis" / "batch.py", "import scipy", inside=True)
    found = [v for v in violations(planted) if "inside a function" in v]
    assert len(found) == 2, found
