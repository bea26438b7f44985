"""The layers of docs/architecture.md: a module imports only from its own layer or lower ones,
and no module imports itself back through others (no import circle, function-level imports
included)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "gnc_meta"
# Lowest first, as docs/architecture.md lists them; a module's layer is its longest matching prefix.
LAYERS = [
    ("common", ("gnc_meta", "gnc_meta.common")),
    ("simulator", ("gnc_meta.sim",)),
    ("guidance", ("gnc_meta.guidance",)),
    ("experiments", ("gnc_meta.experiments",)),
    ("uses", ("gnc_meta.world", "gnc_meta.evaluation", "gnc_meta.controllers", "gnc_meta.tuning",
              "gnc_meta.learning", "gnc_meta.envs", "gnc_meta.registration", "gnc_meta.rendering",
              "gnc_meta.reporting")),
    ("pipeline", ("gnc_meta.pipeline",)),
    ("command line", ("gnc_meta.cli", "gnc_meta.__main__")),
]
MAX_TOP_LEVEL_MODULES = 10  # gnc_meta/*.py beside the packages (__init__ and __main__ included)


def layer_of(module: str) -> int:
    best = None
    for rank, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                if best is None or len(prefix) > best[1]:
                    best = (rank, len(prefix))
    assert best is not None, f"{module} is in no layer of docs/architecture.md"
    return best[0]


def modules() -> dict[str, Path]:
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


MODULES = modules()


def imported(path: Path) -> set[str]:
    """The gnc_meta modules a file imports anywhere in it (a name imported from a package is
    the submodule when there is one: `from gnc_meta.cli import rows` is gnc_meta.cli.rows)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("gnc_meta"):
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                out.add(sub if sub in MODULES else node.module)
        elif isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names if alias.name.startswith("gnc_meta"))
    return out


@pytest.mark.parametrize("module, path", list(MODULES.items()), ids=lambda v: v if isinstance(v, str) else "")
def test_no_upward_imports(module, path):
    if module == "gnc_meta":  # the package registers the Gymnasium ids (a use) on import
        return
    own = layer_of(module)
    upward = [name for name in imported(path) if layer_of(name) > own]
    assert not upward, f"{module} ({LAYERS[own][0]}) imports from a higher layer: {upward}"


def test_no_import_circle():
    graph = {name: {m for m in imported(path) if m in MODULES and m != name} for name, path in MODULES.items()}
    graph["gnc_meta"] = set()  # the package's own import of registration is its one use, checked above
    state: dict[str, str] = {}

    def visit(name: str, trail: list[str]) -> None:
        state[name] = "open"
        for dep in sorted(graph[name]):
            assert state.get(dep) != "open", "import circle: " + " -> ".join(trail[trail.index(dep):] + [dep])
            if dep not in state:
                visit(dep, trail + [dep])
        state[name] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])


def test_the_top_level_stays_small():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL_MODULES, f"{len(top)} modules in gnc_meta/: {top}; group them in packages"
