"""The wheel, as a new user meets it: ``pip install`` of the built wheel (not editable) into a
fresh venv serves the dashboard.

The source is copied out of the checkout and built there (``pip wheel``, in pip's isolated build
environment: the build backend pyproject.toml names), then installed with its dependencies into a
new venv from the package index (the pip cache makes both fast). In the wheel: the engine ``csfilter``,
the app as ``csfilter_app`` (no top-level ``app``), the dashboard's files as its package data. A
server started from the installed ``csfilter`` script, in a folder away from the checkout and
without its path, bound to 127.0.0.1, answers ``/``, the static assets the page names and
``/api/health``; it is stopped by its PID (its process group: the workers it started).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import httpx
import pytest
from conftest_web import free_port
from needs import missing

ROOT = Path(__file__).resolve().parents[2]
SOURCE = ("pyproject.toml", "setup.py", "README.md", "LICENSE", "csfilter", "app", "static")
INSTALL_TIMEOUT_S = 900  # a fresh venv's dependencies (numba, scipy, mujoco, dask, …) from the pip cache
SERVE_TIMEOUT_S = 300  # the kernels load from the tests' cache (the same sources: the same key) or compile
# What pip says when no index answers (no network, no cache): the one reason to skip
_OFFLINE = re.compile(
    r"(No matching distribution found|Could not find a version|NewConnectionError|Network is unreachable)"
)


def _run(cmd: list[str], timeout: float, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False, **kw)  # type: ignore[call-overload, no-any-return]


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment without the checkout's path: the installed packages alone."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    return {**env, **extra}


@pytest.mark.slow
@pytest.mark.server
def test_the_wheel_installs_into_a_fresh_venv_and_serves_the_dashboard(tmp_path: Path) -> None:
    started = time.monotonic()
    src = tmp_path / "src"
    for name in SOURCE:
        s = ROOT / name
        if s.is_dir():
            shutil.copytree(s, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            src.mkdir(exist_ok=True)
            shutil.copy2(s, src / name)
    dist = tmp_path / "dist"
    built = _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(dist), str(src)], timeout=300, cwd=tmp_path
    )
    if built.returncode != 0 and _OFFLINE.search(built.stderr):
        missing(f"no package index or cache reachable for the build backend: {built.stderr[-300:]}")
    assert built.returncode == 0, built.stdout + built.stderr
    (wheel,) = dist.glob("csfilter-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"csfilter", "csfilter_app"}, tops
    static = sorted(p.name for p in (ROOT / "static").iterdir() if p.is_file())
    assert {f"csfilter_app/static/{n}" for n in static} <= set(names)
    build_s = time.monotonic() - started

    venv = tmp_path / "venv"
    made = _run([sys.executable, "-m", "venv", str(venv)], timeout=120, env=_clean_env())
    assert made.returncode == 0, made.stderr
    py = venv / "bin" / "python"
    # --no-compile: no .pyc for the dependencies (numba, scipy, dask, …), 36 → 20 s of the install;
    # the one server started from it compiles what it imports in memory.
    installed = _run(
        [str(py), "-m", "pip", "install", "-q", "--no-compile", str(wheel)],
        timeout=INSTALL_TIMEOUT_S,
        cwd=tmp_path,
        env=_clean_env(),
    )
    if installed.returncode != 0 and _OFFLINE.search(installed.stderr):
        missing(f"no package index or cache reachable to install the wheel's dependencies: {installed.stderr[-300:]}")
    assert installed.returncode == 0, installed.stderr[-3000:]
    install_s = time.monotonic() - started - build_s

    site = _run(
        [
            str(py),
            "-c",
            "import csfilter, csfilter_app, importlib.util as u; print(csfilter.__file__); print(u.find_spec('app'))",
        ],
        timeout=120,
        cwd=tmp_path,
        env=_clean_env(),
    )
    assert site.returncode == 0, site.stderr
    where, app_spec = site.stdout.split()[:2]
    assert str(venv) in where and app_spec == "None", site.stdout  # the installed copy; no package named app

    port = free_port()
    log = (tmp_path / "serve.log").open("w")
    server = subprocess.Popen(
        [str(venv / "bin" / "csfilter"), "serve", "--host", "127.0.0.1", "--port", str(port)],
        cwd=tmp_path,
        env=_clean_env(CSFILTER_WORKERS="1"),
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + SERVE_TIMEOUT_S
        health = None
        with httpx.Client(base_url=base, timeout=10) as client:
            while time.monotonic() < deadline and server.poll() is None:
                try:
                    health = client.get("/api/health")
                    if health.status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                time.sleep(0.5)
            assert health is not None and health.status_code == 200, (
                health.text if health is not None else "",
                (tmp_path / "serve.log").read_text()[-3000:],
            )
            page = client.get("/")
            assert page.status_code == 200 and "text/html" in page.headers["content-type"], page.text[:500]
            assets = re.findall(r'(?:src|href)="(/static/[^"]+)"', page.text)
            assert assets, page.text[:2000]
            for url in assets:
                got = client.get(url)
                assert got.status_code == 200 and got.content, url
            js = client.get("/static/controls.js")
            assert js.status_code == 200 and "buildControls" in js.text
            # Plotly.js: the page's partial bundle travels in the wheel; the full one is the plotly package's.
            part, full = client.get("/vendor/plotly.min.js"), client.get("/vendor/plotly-full.min.js")
            assert part.status_code == 200 and b"plotly.js (basic - minified)" in part.content[:200]
            assert full.status_code == 200 and len(full.content) > 3 * len(part.content)
        serve_s = time.monotonic() - started - build_s - install_s
    finally:
        os.killpg(server.pid, signal.SIGTERM)  # the server we started and the workers it started
        exited = True
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            exited = False
            os.killpg(server.pid, signal.SIGKILL)
            server.wait(timeout=30)
        log.close()
    # SIGTERM to the group reaches the workers still starting too: once the server waited for
    # them until SIGKILL (30 s here), a start it now gives up (test_sigterm)
    assert exited, f"still running 30 s after SIGTERM: {(tmp_path / 'serve.log').read_text()[-3000:]}"
    print(f"wheel: build {build_s:.1f} s, fresh venv install {install_s:.1f} s, served in {serve_s:.1f} s")
