"""The one-way layering, checked on the source: robots <- twin <- {scenarios, monitors} <- viz
<- twin.cli (the composition root, the only code that imports upward). monitors never imports
scenarios; nothing but the CLI imports viz. Every import counts, function-local ones too."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("robots", "twin", "scenarios", "monitors", "viz")
RANK = {"robots": 0, "twin": 1, "scenarios": 2, "monitors": 2, "viz": 3, "twin.cli": 4}
# Imports that break the rules today in modules other helpers own; each is fixed at merge.
KNOWN: set[tuple[str, str]] = set()


def layer(module: str) -> str | None:
    """The layer a dotted module name belongs to (None: not the project's)."""
    if module == "twin.cli" or module.startswith("twin.cli."):
        return "twin.cli"
    top = module.split(".")[0]
    return top if top in PACKAGES else None


def module_name(path: Path, root: Path = ROOT) -> str:
    return ".".join(path.relative_to(root).with_suffix("").parts).removesuffix(".__init__")


def imports(path: Path, root: Path = ROOT) -> list[tuple[str, int]]:
    """Every module `path` imports (absolute names, relative ones resolved) with its line."""
    tree = ast.parse(path.read_text(), str(path))
    here = module_name(path, root).split(".")
    is_pkg = path.name == "__init__.py"
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = here if is_pkg else here[:-1]
                parent = parent[: len(parent) - (node.level - 1)]
                base = ".".join([*parent, base] if base else parent)
            found.append((base, node.lineno))
            found += [(f"{base}.{a.name}", node.lineno) for a in node.names]  # submodules
    return found


def violations(root: Path = ROOT) -> list[tuple[str, str, int]]:
    """(module, imported name, line) of every import against the layering under `root`."""
    bad = []
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            me = module_name(path, root)
            mine = layer(me)
            for target, line in imports(path, root):
                theirs = layer(target)
                if theirs is None or theirs == mine or mine == "twin.cli":
                    continue
                upward = RANK[theirs] > RANK[mine]
                sideways = mine == "monitors" and theirs == "scenarios"
                if upward or sideways or theirs == "viz":
                    bad.append((me, target, line))
    return bad


def test_no_module_outside_the_cli_imports_a_higher_layer():
    found = violations()
    new = [v for v in found if (v[0], v[1]) not in KNOWN]
    assert not new, "imports against the layering:\n" + "\n".join(
        f"  {m}:{line} imports {t}" for m, t, line in new
    )


def test_the_check_sees_function_local_and_relative_imports(tmp_path):
    """The checker itself: a function-local upward import is found (so the test can fail)."""
    (tmp_path / "monitors").mkdir()
    (tmp_path / "monitors" / "probe.py").write_text(
        "def f():\n    from viz import plots\n    from scenarios import faults\n"
    )
    (tmp_path / "twin").mkdir()
    (tmp_path / "twin" / "up.py").write_text("from .cli import main\nimport monitors.train\n")
    (tmp_path / "twin" / "cli").mkdir()
    (tmp_path / "twin" / "cli" / "__init__.py").write_text("import viz.replay\n")
    found = {(m, t) for m, t, _ in violations(tmp_path)}
    assert {("monitors.probe", "viz"), ("monitors.probe", "scenarios")} <= found
    assert {("twin.up", "twin.cli"), ("twin.up", "monitors.train")} <= found
    assert not [v for v in found if v[0].startswith("twin.cli")]  # the composition root


def test_layers_of_names():
    assert layer("twin.cli.bench") == "twin.cli" and layer("twin.fk") == "twin"
    assert layer("numpy") is None and layer("viz.replay") == "viz"
