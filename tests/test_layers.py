"""The one-way layering, checked on the source: robots <- twin <- {scenarios, monitors} <- viz
<- twin.cli (the composition root, the only code that imports upward). monitors never imports
scenarios; nothing but the CLI imports viz. Every import counts, function-local ones too.

Inside the packages, the subpackages by role (docs/architecture.md): the monitor's parts
(envelope, context, detect, alarms) never import the runtime, learn or evaluation; the runtime
(monitor, trace, types) never imports evaluation; learn never imports evaluation; the twin's
core never imports its adapters (logs, jigsaws, ros) and the adapters never import each other
but logs. Inside the product a name is imported from the module that defines it, never through
a package's lazy re-exports (which would hide the role it comes from). No installed module
imports benchmarks/, and no benchmark imports a private name."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("robots", "twin", "scenarios", "monitors", "viz")
RANK = {"robots": 0, "twin": 1, "scenarios": 2, "monitors": 2, "viz": 3, "twin.cli": 4}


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
    assert not found, "imports against the layering:\n" + "\n".join(
        f"  {m}:{line} imports {t}" for m, t, line in found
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
    # pure functions on arrays (the method's metrics): usable by any part, and by training
    ("monitors.detect", "monitors.evaluation.metrics"),
    ("monitors.learn", "monitors.evaluation.metrics"),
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


def allowed(mine: str, target: str) -> bool:
    return any(mine == m and (target == t or target.startswith(t + ".")) for m, t in ALLOWED)


def role_violations(root: Path = ROOT) -> list[tuple[str, str, int]]:
    """(module, imported name, line) of every import against the roles inside a package."""
    bad = []
    for pkg in ("monitors", "twin"):
        for path in sorted((root / pkg).rglob("*.py")):
            me = module_name(path, root)
            mine = role(me)
            if mine is None:
                continue
            for target, line in imports(path, root):
                theirs = role(target)
                if theirs is None or theirs == mine or not role_forbidden(mine, theirs):
                    continue
                if not allowed(mine, target):
                    bad.append((me, target, line))
    return bad


def lazy_packages(root: Path = ROOT) -> set[str]:
    """The packages whose __init__ re-exports names lazily (twin.exports.lazy)."""
    return {
        module_name(init, root)
        for pkg in PACKAGES
        for init in (root / pkg).rglob("__init__.py")
        if "lazy(" in init.read_text()
    }


def re_export_imports(root: Path = ROOT) -> list[tuple[str, str, int]]:
    """(module, name, line) where a product module imports a name from a lazy package
    instead of from the module that defines it (submodules may be imported as modules)."""
    lazy, bad = lazy_packages(root), []
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if not isinstance(node, ast.ImportFrom) or node.module not in lazy:
                    continue
                base = root.joinpath(*node.module.split("."))
                for a in node.names:
                    if not ((base / f"{a.name}.py").exists() or (base / a.name).is_dir()):
                        bad.append(
                            (module_name(path, root), f"{node.module}.{a.name}", node.lineno)
                        )
    return bad


def test_subpackages_import_by_role():
    found = role_violations() + re_export_imports()
    assert not found, "imports against the roles:\n" + "\n".join(
        f"  {m}:{line} imports {t}" for m, t, line in found
    )


TRAIN, METRICS = "monitors.learn.train", "monitors.evaluation.metrics"
PROBES = {  # module path -> source breaking one rule, and the import it must be found for
    "monitors/context/probe.py": (f"from {TRAIN} import train\n", TRAIN),  # part -> learn
    "monitors/trace.py": (f"def f():\n    from {TRAIN} import train\n", TRAIN),  # runtime
    "monitors/monitor.py": (f"import {METRICS}\n", METRICS),  # runtime -> evaluation
    "monitors/learn/probe.py": (
        "from monitors.evaluation import report\n",
        METRICS[:-8] + ".report",
    ),
    "twin/fk.py": ("def f():\n    from twin.logs import read_log\n", "twin.logs"),  # core
    "twin/ros/probe.py": ("from twin.jigsaws.task import read_task\n", "twin.jigsaws.task"),
    "twin/jigsaws/probe.py": ("from twin.cli import main\n", "twin.cli"),  # adapter -> cli
}


def test_each_role_rule_can_fail(tmp_path):
    for rel, (src, _) in PROBES.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(src)
    (tmp_path / "monitors" / "alarms").mkdir()
    (tmp_path / "monitors" / "alarms" / "ok.py").write_text("from monitors.envelope import rules\n")
    found = {(m, t) for m, t, _ in role_violations(tmp_path)}
    for rel, (_, target) in PROBES.items():
        assert (module_name(tmp_path / rel, tmp_path), target) in found, rel
    assert not [v for v in found if v[0] == "monitors.alarms.ok"]  # parts may use parts
    # the allowed exceptions hold only for their own module names, on a dot boundary
    assert allowed("monitors.runtime", "monitors.learn.recording.Recording")
    assert not allowed("monitors.runtime", "monitors.learn.recordings")


def test_a_lazy_re_export_import_is_found(tmp_path):
    (tmp_path / "monitors" / "learn").mkdir(parents=True)
    (tmp_path / "monitors" / "__init__.py").write_text("__getattr__ = lazy(__name__, {})\n")
    (tmp_path / "monitors" / "learn" / "train.py").write_text("")
    (tmp_path / "monitors" / "learn" / "probe.py").write_text(
        "from monitors import run_protocol\nfrom monitors import learn\n"
    )
    assert [t for _, t, _ in re_export_imports(tmp_path)] == ["monitors.run_protocol"]


def test_an_installed_module_importing_benchmarks_is_found(tmp_path):
    (tmp_path / "viz").mkdir()
    (tmp_path / "viz" / "probe.py").write_text("def f():\n    import benchmarks.results\n")
    assert benchmark_imports(tmp_path) == [("viz.probe", "benchmarks.results")]


def benchmark_imports(root: Path = ROOT) -> list[tuple[str, str]]:
    return [
        (module_name(path, root), t)
        for pkg in PACKAGES
        for path in sorted((root / pkg).rglob("*.py"))
        for t, _ in imports(path, root)
        if t.split(".")[0] in ("benchmarks", "research")
    ]


def test_installed_modules_never_import_benchmarks():
    assert not benchmark_imports()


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
