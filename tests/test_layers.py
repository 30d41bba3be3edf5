"""The one-way layering, checked on the source: robots <- twin <- {scenarios, monitors} <- viz
<- twin.cli (the composition root, the only code that imports upward). monitors never imports
scenarios; nothing but the CLI imports viz. Every import counts, function-local ones too.

Inside the packages, the subpackages by role (docs/architecture.md): the monitor's parts
(envelope, context, detect, alarms) never import the runtime, learn or evaluation; the runtime
(monitor, trace, types) never imports evaluation; learn never imports evaluation; the twin's
core never imports its adapters (logs, jigsaws, ros) and the adapters never import each other
but logs. No installed module imports benchmarks/, and no benchmark imports a private name."""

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
    (tmp_path / "twin" / "up.py").write_text("from .cli import main\nimport monitors.learn.train\n")
    (tmp_path / "twin" / "cli").mkdir()
    (tmp_path / "twin" / "cli" / "__init__.py").write_text("import viz.loops.replay_loop\n")
    found = {(m, t) for m, t, _ in violations(tmp_path)}
    assert {("monitors.probe", "viz"), ("monitors.probe", "scenarios")} <= found
    assert {("twin.up", "twin.cli"), ("twin.up", "monitors.learn.train")} <= found
    assert not [v for v in found if v[0].startswith("twin.cli")]  # the composition root


PARTS = ("envelope", "context", "detect", "alarms")
RUNTIME = ("monitor", "trace", "types")
ADAPTERS = ("logs", "jigsaws", "ros")
# Imports across roles that are part of the design, each with its reason.
ALLOWED = {
    # pure functions on arrays (the method's metrics): usable by any part
    ("monitors.detect", "monitors.evaluation.metrics"),
    # the runtime traces a Recording (the data type), and Monitor.load reads a model folder
    ("monitors.runtime", "monitors.learn.recording"),
    ("monitors.runtime", "monitors.learn.model_folder"),
}


def role(module: str) -> str | None:
    """The role of a module inside monitors/ or twin/: a subpackage, the runtime or the core."""
    parts = module.split(".")
    if parts[0] == "monitors" and len(parts) > 1:
        return f"monitors.{parts[1]}" if parts[1] not in RUNTIME else "monitors.runtime"
    if parts[0] == "twin" and len(parts) > 1:
        return f"twin.{parts[1]}" if parts[1] in (*ADAPTERS, "cli") else "twin.core"
    return None


def role_forbidden(mine: str, theirs: str) -> bool:
    """Whether a module of role `mine` may not import one of role `theirs`."""
    if mine.startswith("monitors."):
        if not theirs.startswith("monitors."):
            return False  # (twin and robots below: the package layering's business)
        below = {f"monitors.{p}" for p in PARTS}
        if mine in below:
            return theirs not in below
        if mine == "monitors.runtime":
            return theirs in ("monitors.learn", "monitors.evaluation")
        return mine == "monitors.learn" and theirs == "monitors.evaluation"
    if mine == "twin.core":
        return theirs != "twin.core"
    if mine in {f"twin.{a}" for a in ADAPTERS}:
        return theirs in {f"twin.{a}" for a in ADAPTERS if a != "logs"} or theirs == "twin.cli"
    return False


def role_violations(root: Path = ROOT) -> list[tuple[str, str, int]]:
    """(module, imported name, line) of every import against the roles inside a package."""
    bad = []
    for pkg in ("monitors", "twin"):
        for path in sorted((root / pkg).rglob("*.py")):
            me = module_name(path, root)
            mine = role(me)
            if mine is None or path.name == "__init__.py":
                continue  # (a package's __init__ re-exports its own modules, lazily)
            for target, line in imports(path, root):
                theirs = role(target)
                if theirs is None or theirs == mine or not role_forbidden(mine, theirs):
                    continue
                if any(mine == m and target.startswith(t) for m, t in ALLOWED):
                    continue
                bad.append((me, target, line))
    return bad


def test_subpackages_import_by_role():
    found = role_violations()
    assert not found, "imports against the roles:\n" + "\n".join(
        f"  {m}:{line} imports {t}" for m, t, line in found
    )


def test_the_role_check_can_fail(tmp_path):
    for d in ("monitors/context", "twin"):
        (tmp_path / d).mkdir(parents=True)
    (tmp_path / "monitors" / "context" / "probe.py").write_text(
        "from monitors.learn.train import train\nfrom monitors.alarms.fusion import Alarm\n"
    )
    (tmp_path / "twin" / "fk.py").write_text("def f():\n    from twin.logs import read_log\n")
    found = {(m, t) for m, t, _ in role_violations(tmp_path)}
    assert ("monitors.context.probe", "monitors.learn.train") in found
    assert ("twin.fk", "twin.logs") in found
    assert not [v for v in found if v[1].startswith("monitors.alarms")]  # parts with parts


def test_installed_modules_never_import_benchmarks():
    found = [
        (module_name(path), t)
        for pkg in PACKAGES
        for path in sorted((ROOT / pkg).rglob("*.py"))
        for t, _ in imports(path)
        if t.split(".")[0] in ("benchmarks", "research")
    ]
    assert not found


def private_imports(folder: Path) -> list[tuple[str, str]]:
    """(file, name) of every private name a script imports from the product."""
    found = []
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and layer(node.module or "") is not None:
                found += [(path.name, a.name) for a in node.names if a.name.startswith("_")]
    return found


def test_benchmarks_import_only_public_names(tmp_path):
    assert not private_imports(ROOT / "benchmarks")
    (tmp_path / "b.py").write_text("from monitors.learn.train import _ticked\n")
    assert private_imports(tmp_path) == [("b.py", "_ticked")]


def test_layers_of_names():
    assert layer("twin.cli.bench") == "twin.cli" and layer("twin.fk") == "twin"
    assert layer("numpy") is None and layer("viz.loops.replay_loop") == "viz"
