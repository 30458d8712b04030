"""``csfilter startup``: how long csfilter takes to start, measured in fresh processes.

Figures (median and minimum of ``--repeat`` fresh processes, each listed; on a shared machine the
minimum is the closest to an idle one):

- import: ``import csfilter`` in a fresh interpreter (the engine, numpy and numba);
- cache load: ``ensure_compiled()`` on the warm cache (check the manifest and every file) plus
  the kernels' first load (the first small run minus a second one);
- port: from starting ``csfilter serve`` to its first HTTP answer;
- ready: from the start to ``/api/startup`` saying ready (the dashboard line is printed);
- page usable: from the start to a headless Chromium, opened at the port as soon as it answers,
  showing the dashboard: controls built, charts drawn for its first run and the 3-D scene
  connected (without Chromium or Python playwright: to the live WebSocket's first steps,
  marked "no browser").

``--cold`` also starts once on an empty cache folder: the first start's compile. The warm figures
use the kernel cache every command uses (it is compiled first if it is not there).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "main"]

CHROMIUM = os.environ.get("CSFILTER_CHROMIUM", "/usr/bin/chromium")
# The dashboard has its run (controls built from the schema), drew its charts for it and
# connected its 3-D scene (it starts paused at t = 0).
_USABLE = (
    "window.csf && window.csf.run && window.csf.drawn && window.csf.drawn.gen === window.csf.gen "
    "&& window.csf.sceneClients > 0"
)
_ENGINE = """
import json, time
t0 = time.perf_counter()
import csfilter
t1 = time.perf_counter()
from csfilter import kernel_cache
kernel_cache.ensure_compiled()
t2 = time.perf_counter()
cfg = csfilter.RunConfig.from_dict({"trials": 2, "params": {"steps": 20, "particles": 20}})
csfilter.run(cfg)
t3 = time.perf_counter()
csfilter.run(cfg)
t4 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "verify": t2 - t1, "first_run": t3 - t2, "second_run": t4 - t3,
                  "compiled_s": kernel_cache._compile_s}))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _csfilter() -> str:
    exe = Path(sys.executable).with_name("csfilter")
    return str(exe) if exe.exists() else "csfilter"


def engine_start(env: dict[str, str]) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", _ENGINE], env=env, capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    d: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    d["cache_load"] = d["verify"] + max(0.0, d["first_run"] - d["second_run"])
    return d


def serve_start(env: dict[str, str], page_of: Any, timeout: float = 600) -> dict[str, Any]:
    """Start ``csfilter serve``; seconds from the start to the port, to ready and to a usable page.
    ``page_of(url)`` opens a page and returns when it is usable (None: no browser)."""
    import threading

    import httpx

    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [_csfilter(), "serve", "--port", str(port)],
        env={**env, "CSFILTER_WORKERS": "1"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    res: dict[str, Any] = {}
    try:
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"csfilter serve exited with code {proc.returncode}")
            try:
                httpx.get(url + "/api/startup", timeout=5)
                break
            except httpx.TransportError:
                time.sleep(0.005)
        res["port"] = time.monotonic() - t0
        ready: list[float] = []
        final: list[dict[str, Any]] = []

        def watch() -> None:
            while time.monotonic() - t0 < timeout:
                with contextlib.suppress(httpx.HTTPError, ValueError):
                    st = httpx.get(url + "/api/startup", timeout=5).json()
                    if st["ready"]:
                        ready.append(time.monotonic() - t0)
                        final.append(st)
                        return
                time.sleep(0.02)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        if page_of is not None:
            page_of(url, timeout)
            res["page"] = time.monotonic() - t0
        watcher.join(timeout)
        if not ready:
            raise RuntimeError(f"csfilter serve was not ready within {timeout:.0f} s")
        res["ready"] = ready[0]
        res["compile"] = final[0]["timings_s"].get("kernels")
        if page_of is None:
            from websockets.sync.client import connect

            with connect(f"ws://127.0.0.1:{port}/api/live/ws", open_timeout=30) as ws:
                while json.loads(ws.recv(timeout=60))["type"] != "steps":
                    pass
            res["page"] = time.monotonic() - t0
            res["page_note"] = "no browser: to the live WebSocket's first steps"
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return res


@contextlib.contextmanager
def _chromium() -> Iterator[Any]:
    """page_of(url, timeout) on a headless Chromium, or None without one."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        yield None
        return
    if not Path(CHROMIUM).exists():
        yield None
        return
    args = [
        "--no-sandbox",
        "--disable-gpu",
        "--use-gl=angle",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--disable-background-networking",
        "--no-first-run",
    ]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=args, headless=True)

        def page_of(url: str, timeout: float) -> None:
            ctx = browser.new_context(viewport={"width": 1600, "height": 900})
            try:
                page = ctx.new_page()
                page.goto(url + "/")
                page.wait_for_function(_USABLE, timeout=timeout * 1000, polling=20)
            finally:
                ctx.close()

        try:
            yield page_of
        finally:
            browser.close()


def _fmt(xs: list[float]) -> str:
    return f"{statistics.median(xs):6.2f} s median, {min(xs):5.2f} min  (" + ", ".join(f"{x:.2f}" for x in xs) + ")"


def main(args: argparse.Namespace) -> int:
    from csfilter import __version__, kernel_cache
    from csfilter.cli import compile_kernels

    compile_kernels()  # the warm figures need a warm cache
    env = dict(os.environ)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    doc: dict[str, Any] = {
        "csfilter": __version__,
        "nproc": os.cpu_count(),
        "load_1min": load,
        "cache": str(kernel_cache.cache_root()),
        "warm": [],
        "cold": None,
    }
    print(f"csfilter {__version__} start-up, {os.cpu_count()} CPUs, load {load:.1f}; warm cache {doc['cache']}")
    engine = [engine_start(env) for _ in range(args.repeat)]
    doc["engine"] = engine
    with _chromium() as page_of:
        for _ in range(args.repeat):
            doc["warm"].append(serve_start(env, page_of))
        if args.cold:
            with tempfile.TemporaryDirectory(prefix="csfilter-cold-") as tmp:
                doc["cold"] = serve_start({**env, "CSFILTER_CACHE_DIR": tmp}, page_of)
    warm = doc["warm"]
    print(f"  import csfilter                 {_fmt([e['import'] for e in engine])}")
    print(f"  cache load (check + first load) {_fmt([e['cache_load'] for e in engine])}")
    print(f"  serve: port answers             {_fmt([w['port'] for w in warm])}   target < 1 s")
    print(f"  serve: ready (dashboard line)   {_fmt([w['ready'] for w in warm])}")
    note = f"   [{warm[0]['page_note']}]" if "page_note" in warm[0] else ""
    print(f"  serve: page usable              {_fmt([w['page'] for w in warm])}   target < 3 s{note}")
    if doc["cold"] is not None:
        c = doc["cold"]
        print(
            f"  empty cache: port {c['port']:.2f} s, kernels compiled in {c['compile']:.1f} s, ready "
            f"{c['ready']:.1f} s, page usable {c['page']:.1f} s"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2))
    return 0


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "startup",
        help="measure start-up: import, kernel cache load, port, usable page",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--repeat", type=int, default=3, help="fresh processes per figure (default 3)")
    p.add_argument("--cold", action="store_true", help="also start once on an empty kernel cache (compiles, 15-40 s)")
    p.add_argument("--json", help="also write every figure to this JSON file")
    p.set_defaults(func=main)
