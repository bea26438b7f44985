"""The layers of docs/architecture.md: a module imports only from its own layer or lower ones."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "gnc_meta"
# Lowest first; a module's layer is the first prefix that matches it.
LAYERS = [
    ("base", ("gnc_meta", "gnc_meta.errors", "gnc_meta.io", "gnc_meta.layout")),
    ("simulator", ("gnc_meta.sim",)),
    ("guidance", ("gnc_meta.guidance",)),
    ("experiments", ("gnc_meta.experiments",)),
    ("uses", ("gnc_meta.evaluation", "gnc_meta.learning", "gnc_meta.controllers", "gnc_meta.tuning",
              "gnc_meta.tables", "gnc_meta.plots", "gnc_meta.envs", "gnc_meta.registration", "gnc_meta.terrain",
              "gnc_meta.shapes",
              "gnc_meta.altimeter_accuracy", "gnc_meta.rendering", "gnc_meta.report")),
    ("stages", ("gnc_meta.stages",)),
    ("plans", ("gnc_meta.plan", "gnc_meta.cluster")),
    ("command line", ("gnc_meta.cli", "gnc_meta.cli_exp3", "gnc_meta.cli_exp6", "gnc_meta.cli_reproduce",
                      "gnc_meta.__main__")),
]


def layer_of(module: str) -> int:
    best = None
    for rank, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                if best is None or len(prefix) > best[1]:
                    best = (rank, len(prefix))
    assert best is not None, f"{module} is in no layer of docs/architecture.md"
    return best[0]


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        yield ".".join(parts[:-1] if parts[-1] == "__init__" else parts), path


def imported(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("gnc_meta"):
            if node.module == "gnc_meta":
                yield from (f"gnc_meta.{alias.name}" for alias in node.names)
            else:
                yield node.module
        elif isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names if alias.name.startswith("gnc_meta"))


@pytest.mark.parametrize("module, path", list(modules()), ids=lambda v: v if isinstance(v, str) else "")
def test_no_upward_imports(module, path):
    if module == "gnc_meta":  # the package registers the Gymnasium ids (a use) on import
        return
    own = layer_of(module)
    upward = [name for name in imported(path) if layer_of(name) > own]
    assert not upward, f"{module} ({LAYERS[own][0]}) imports from a higher layer: {upward}"
