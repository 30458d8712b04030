"""The house's rules that an import can break: the engine stands alone, subcommands come from one place.

- Importing ``csfilter.cli`` and every other ``csfilter`` module (the paper's too) loads no module
  of the web app, and no ``csfilter`` source imports ``app``, not even inside a function: the app
  registers its subcommands and its cluster through entry points (:mod:`csfilter.extensions`).
- The CLI names its own subcommands by explicit imports, never by ``__import__`` of strings.
- Dependencies run one way inside the packages too: the paper's reproduction and the benchmark
  stand on the engine, never the engine on the paper (only the CLI, which gathers the
  subcommands, imports it); and the app's settings, which every part of the app reads, import
  nothing of its job system.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import tomllib
from importlib.metadata import entry_points
from pathlib import Path

import csfilter

ROOT = Path(csfilter.__file__).parent

_IMPORT_ALL = """
import importlib, json, pkgutil, sys
import csfilter, csfilter.cli
names = [m.name for m in pkgutil.walk_packages(csfilter.__path__, "csfilter.")]
for name in names:
    importlib.import_module(name)
app = [m for m in sys.modules if m.split(".")[0] in ("app", "csfilter_app")]
print(json.dumps({"imported": names, "app": sorted(app)}))
"""


def test_importing_every_engine_module_loads_no_app_module() -> None:
    proc = subprocess.run([sys.executable, "-c", _IMPORT_ALL], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    assert {"csfilter.cli", "csfilter.paper.reproduce", "csfilter.paper.report", "csfilter.extensions"} <= set(
        doc["imported"]
    )
    assert doc["app"] == []


def _imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in ``path``, lazy ones included, relative ones made absolute;
    ``from M import n`` gives both M and M.n (n may be a submodule)."""
    package = list(path.relative_to(ROOT.parent).parts[:-1])  # what a relative import starts from
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            out.append((node.lineno, module))
            out += [(node.lineno, f"{module}.{a.name}") for a in node.names]
    return out


def _within(mod: str, package: str) -> bool:
    return mod == package or mod.startswith(package + ".")


def test_no_engine_source_imports_app_even_lazily() -> None:
    found = [
        f"{p.relative_to(ROOT.parent)}:{line}: {mod}"
        for p in sorted(ROOT.rglob("*.py"))
        for line, mod in _imported_modules(p)
        if _within(mod, "app") or _within(mod, "csfilter_app")
    ]
    assert found == []


def test_the_engine_imports_nothing_of_the_paper_even_lazily() -> None:
    wings = (ROOT / "paper", ROOT / "bench")
    engine = [p for p in sorted(ROOT.rglob("*.py")) if not any(w in p.parents for w in wings) and p.name != "cli.py"]
    found = [
        f"{p.relative_to(ROOT.parent)}:{line}: {mod}"
        for p in engine
        for line, mod in _imported_modules(p)
        if _within(mod, "csfilter.paper")
    ]
    assert ROOT / "sweep" / "__init__.py" in engine
    assert found == []


def test_the_app_settings_import_nothing_of_the_job_system() -> None:
    settings = ROOT.parent / "app" / "settings.py"
    found = [f"{line}: {mod}" for line, mod in _imported_modules(settings) if _within(mod, "app.jobs")]
    assert found == []


def test_cli_imports_its_subcommands_by_name() -> None:
    tree = ast.parse((ROOT / "cli.py").read_text(encoding="utf-8"))
    dynamic = [
        n.lineno
        for n in ast.walk(tree)
        if isinstance(n, ast.Call)
        and isinstance(n.func, (ast.Name, ast.Attribute))
        and (n.func.id if isinstance(n.func, ast.Name) else n.func.attr) in ("__import__", "import_module")
    ]
    assert dynamic == []


def test_the_app_registers_its_subcommands_and_cluster_through_entry_points() -> None:
    from csfilter.cli import build_parser
    from csfilter.extensions import cluster

    declared = tomllib.loads((ROOT.parent / "pyproject.toml").read_text(encoding="utf-8"))["project"]["entry-points"]
    assert declared["csfilter.commands"] == {
        "fit": "csfilter_app.fit_cli:add_parser",
        "serve": "csfilter_app.main:add_parser",
        "startup": "csfilter_app.startup_bench:add_parser",
        "sweep": "csfilter_app.sweep_cli:add_parser",
    }
    assert declared["csfilter.cluster"] == {"dask": "csfilter_app.jobs.remote:CLUSTER"}
    # the installed metadata says the same (an install made before the app was named csfilter_app
    # says app: in a source checkout both names are the one package)
    commands = {ep.name: ep.value.removeprefix("csfilter_") for ep in entry_points(group="csfilter.commands")}
    assert commands == {name: value.removeprefix("csfilter_") for name, value in declared["csfilter.commands"].items()}
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert list(sub.choices) == [
        "run",
        "reproduce",
        "bench",
        "fit",
        "serve",
        "startup",
        "sweep",
        "kernels",
        "simulate",
        "schema",
    ]  # type: ignore[attr-defined]
    from app.jobs.remote import CLUSTER

    assert cluster() is CLUSTER
