"""The README's Python examples work where the README says they do: in the venv of its first
command (``pip install -e .``, no extras). Every module they import is the standard library,
csfilter, or a main dependency of the package; and the REST client example runs as written
against a real server (only its address changed)."""

from __future__ import annotations

import ast
import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from server_util import LiveServer, wait_for_workers

README = Path(__file__).resolve().parents[2] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def main_requirements() -> set[str]:
    reqs = importlib.metadata.requires("csfilter") or []
    names = {re.split(r"[ <>=!~;\[]", r, maxsplit=1)[0].lower() for r in reqs if "extra ==" not in r}
    return {n.replace("_", "-") for n in names}


def test_every_module_the_readme_imports_comes_with_the_first_command() -> None:
    dists = importlib.metadata.packages_distributions()
    main = main_requirements()
    blocks = python_blocks()
    assert len(blocks) >= 2
    for block in blocks:
        for node in ast.walk(ast.parse(block)):
            if isinstance(node, ast.Import):
                modules = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                modules = [node.module.split(".")[0]]
            else:
                continue
            for mod in modules:
                if mod in sys.stdlib_module_names or mod == "csfilter":
                    continue
                provided = {d.lower().replace("_", "-") for d in dists.get(mod, [])}
                assert provided & main, f"the README imports {mod!r}, which `pip install -e .` does not install"


@pytest.mark.server
def test_the_rest_client_example_runs_as_written(tmp_path: Path) -> None:
    (block,) = [b for b in python_blocks() if "httpx.Client" in b]
    (tmp_path / "my_robot.csv").write_text(
        "time,position,force,contact\n"
        + "".join(f"{i * 0.002:.3f},{min(i * 2e-4, 0.05):.5f},2.0,{int(i * 2e-4 >= 0.05)}\n" for i in range(400))
    )
    with LiveServer(env={"CSFILTER_WORKERS": "1", "CSFILTER_SMALL_WORKERS": "1"}) as s:
        with httpx.Client(base_url=s.url, timeout=60) as c:
            wait_for_workers(c)
        code = block.replace("http://127.0.0.1:8000", s.url)
        code += "\nprint('upload', sorted(doc['metrics']))\n"
        proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    # the filters, the Kalman baseline and the four baseline detectors (tuned in-sample on the log)
    assert lines[-1] == "upload ['cusum', 'force', 'imm', 'kalman', 'nipf/compliant', 'nipf/rigid', 'position']", lines
    delay = ast.literal_eval(lines[-2])  # the example prints the detection-delay summary (a dict)
    assert set(delay) == {"mean", "std", "p10", "p50", "p90", "n"} and delay["n"] == 20
