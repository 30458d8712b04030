"""Browser benchmark of the dashboard: ``python -m app.bench_browser [--changes 20] [--loads 3]``.

Starts the app on a free loopback port in a child process, drives headless Chromium (Python
playwright, ``CSFILTER_CHROMIUM`` or ``/usr/bin/chromium``) and prints:

- first chart: navigation start to the first chart drawn, cold (a fresh browser profile) and
  warm (a reload: the assets come from the browser's cache), with the kernels already compiled;
- slider change to charts redrawn, median and 90th percentile over ``--changes`` clicks on a
  slider (the lines as SVG, the page's default, or with ``--render gl|both`` as WebGL traces), split into server compute (the engine's time, as the server reports it), transfer
  (the rest of the time until the page has the last data: debounce, websocket, JSON) and
  Plotly (the page's drawing); for the default 5 filters and for 10 (both contact models);
- what the page's assets weigh on the wire (gzip) and their cache headers.

Figures, not pass/fail: the targets (< 150 ms per change, < 1.5 s to the first chart) are
printed beside them. The machine's load changes the numbers; run it on an idle machine.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from typing import Any

CHROMIUM = os.environ.get("CSFILTER_CHROMIUM", "/usr/bin/chromium")
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]


def _serve() -> None:
    import uvicorn

    from .main import create_app

    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    print(sock.getsockname()[1], flush=True)
    uvicorn.Server(uvicorn.Config(create_app(), log_level="warning")).run(sockets=[sock])


def _start() -> tuple[subprocess.Popen[str], str]:
    p = subprocess.Popen(
        [sys.executable, "-m", __spec__.name if __spec__ else "app.bench_browser", "--serve"],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    line: list[str] = []
    t = threading.Thread(target=lambda: line.append(p.stdout.readline()), daemon=True)  # type: ignore[union-attr]
    t.start()
    t.join(120)
    if not line or not line[0].strip().isdigit():
        p.kill()
        raise SystemExit("the server did not start")
    url = f"http://127.0.0.1:{int(line[0])}"
    import httpx

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + "/api/schema", timeout=2).status_code == 200:
                return p, url
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    p.kill()
    raise SystemExit("the server did not answer")


def _q(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


# In viser's page (the scene's iframe): note when the scene tree next changes after being armed,
# and the time two frames later (the frame drawn with the change), as epoch ms.
_SCENE_HOOK = """() => {
    const st = window.__viserSceneTree;
    if (!st || !st.subscribe) return false;
    if (window.__csfUnsub) window.__csfUnsub();
    window.__csfSceneAt = window.__csfSceneAt || [];
    window.__csfUnsub = st.subscribe(() => {
        if (!window.__csfArmed) return;
        window.__csfArmed = false;
        requestAnimationFrame(() => requestAnimationFrame(() =>
            window.__csfSceneAt.push(performance.timeOrigin + performance.now())));
    });
    return true;
}"""
PARTS = (
    ("total", "slider input → charts painted"),
    ("debounce", "page: debounce before sending"),
    ("up", "websocket up (page → server)"),
    ("server", "server: change → steps sent"),
    ("build", "  of which: engine built"),
    ("compute", "  of which: engine compute"),
    ("down", "websocket down (frame → page)"),
    ("page", "page: decode, wait for a frame"),
    ("plotly", "Plotly drawing"),
    ("paint", "browser painting that frame"),
)


def _scene_frame(page: Any) -> Any:
    return next((fr for fr in page.frames if "/viser/" in fr.url), None)


def _changes(page: Any, n: int) -> tuple[list[dict[str, float]], list[float]]:
    slider = page.locator('.param[data-param="input_noise"] input[type=range]')
    slider.scroll_into_view_if_needed()
    box = slider.bounding_box()
    out: list[dict[str, float]] = []
    scene: list[float] = []
    frame = _scene_frame(page)
    hooked = frame is not None and frame.evaluate(_SCENE_HOOK)
    for i in range(n):
        k = page.evaluate("window.csf.bench.length")
        if hooked:
            frame.evaluate("window.__csfArmed = true; window.__csfSceneAt.length")
        s0 = frame.evaluate("window.__csfSceneAt.length") if hooked else 0
        frac = 0.25 + 0.3 * (i % 2) + 0.01 * i  # a new value every time
        page.mouse.click(box["x"] + frac * box["width"], box["y"] + box["height"] / 2)
        page.wait_for_function(f"window.csf.bench.length > {k}", timeout=30_000)
        rec = page.evaluate("window.csf.bench.at(-1)")
        out.append(rec)
        if hooked:
            try:
                frame.wait_for_function(f"window.__csfSceneAt.length > {s0}", timeout=10_000)
                scene.append(frame.evaluate("window.__csfSceneAt.at(-1)") - rec["at"])
            except Exception:  # no scene change seen in time: counted as missing
                pass
        page.wait_for_timeout(250)  # an idle server between changes
    return out, scene


def _load() -> str:
    try:
        a, b, c = os.getloadavg()
        return f"load average {a:.2f} {b:.2f} {c:.2f}"
    except OSError:
        return "load average unknown"


def _first_chart(b: Any, url: str, loads: int) -> None:
    """The first chart's time after a page load, with a fresh profile and on a reload."""
    cold, warm, scene_cold = [], [], []
    for _ in range(loads):
        ctx = b.new_context(viewport={"width": 1600, "height": 900})
        pg = ctx.new_page()
        pg.goto(url)
        pg.wait_for_function("window.csf && window.csf.firstChart !== null", timeout=60_000)
        cold.append(pg.evaluate("window.csf.firstChart"))
        pg.wait_for_function("window.csf.sceneClients > 0", timeout=60_000)
        scene_cold.append(pg.evaluate("performance.now()"))
        pg.wait_for_timeout(1500)
        pg.reload()
        pg.wait_for_function("window.csf && window.csf.firstChart !== null", timeout=60_000)
        warm.append(pg.evaluate("window.csf.firstChart"))
        ctx.close()
    if cold:
        print("first chart after load (navigation start → first chart drawn), kernels compiled; target < 1500 ms")
        print(f"  fresh profile: median {statistics.median(cold):.0f} ms, max {max(cold):.0f} ms ({len(cold)} loads)")
        print(f"  reload (cached assets): median {statistics.median(warm):.0f} ms, max {max(warm):.0f} ms")
        print(f"  3-D scene connected (fresh profile): median {statistics.median(scene_cold):.0f} ms; {_load()}")


def _slider_cases(b: Any, url: str, changes: int, renders: tuple[str, ...]) -> None:
    """A slider change's latency, by part, for each case of filters, models and wall, with the
    lines drawn as each of ``renders`` (gl: WebGL, svg)."""
    cases: tuple[tuple[str, dict[str, str]], ...] = (
        ("5 filters × 1 model (default)", {}),
        ("5 filters × 2 models", {"models": "both"}),
        ("5 filters × 1 model, wall estimated", {"wall": "estimated"}),
    )
    for label, how, render in [(c[0], c[1], r) for c in cases for r in renders]:
        ctx = b.new_context(viewport={"width": 1600, "height": 900})
        pg = ctx.new_page()
        pg.goto(url + ("/?render=gl" if render == "gl" else "/"))
        pg.wait_for_function("window.csf && window.csf.run && window.csf.sceneClients > 0", timeout=60_000)
        for group, value in how.items():
            g = pg.evaluate("window.csf.gen")
            pg.click(f'#{"models" if group == "models" else "wall-mode"} label:has(input[value="{value}"])')
            pg.wait_for_function(f"window.csf.gen > {g}")
        pg.click("#to-end")
        pg.wait_for_function("window.csf.drawn.rows === window.csf.run.steps", timeout=30_000)
        pg.wait_for_timeout(800)
        rs, scene = _changes(pg, changes)
        print(
            f"slider change, {label}, lines as {'WebGL' if render == 'gl' else 'SVG'}, 150 particles, "
            f"playhead at step 500; target median < 150 ms; {_load()}"
        )
        for k, what in PARTS:
            xs = [r[k] for r in rs]
            print(f"  {what:<38} median {statistics.median(xs):6.1f} ms   p90 {_q(xs, 0.9):6.1f} ms")
        if scene:
            print(
                f"  {'slider input → 3-D scene redrawn':<38} median {statistics.median(scene):6.1f} ms   "
                f"p90 {_q(scene, 0.9):6.1f} ms ({len(scene)} of {len(rs)} seen)"
            )
        else:
            print("  slider input → 3-D scene redrawn: not measured (no scene frame or hook)")
        ctx.close()


def _wire(url: str) -> None:
    """The assets' sizes on the wire, raw and gzipped, and their cache headers."""
    import httpx

    print("assets on the wire (Accept-Encoding: gzip)")
    html = httpx.get(url + "/").text
    for path in ("/vendor/plotly.min.js", "/static/app.js", "/static/style.css"):
        v = html.split(f'"{path}?v=')[1].split('"')[0] if f'"{path}?v=' in html else ""
        raw = httpx.get(url + path, headers={"Accept-Encoding": "identity"})
        gz = httpx.get(f"{url}{path}?v={v}", headers={"Accept-Encoding": "gzip"})
        print(
            f"  {path}: {len(raw.content) / 1024:7.0f} KiB → {int(gz.headers['content-length']) / 1024:6.0f} KiB gzip; "
            f"Cache-Control: {gz.headers['cache-control']}"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m app.bench_browser", description=__doc__.split("\n\n")[0])
    ap.add_argument("--changes", type=int, default=20, help="slider changes per case (default 20)")
    ap.add_argument("--loads", type=int, default=3, help="page loads for the first-chart time (default 3)")
    ap.add_argument(
        "--render",
        choices=("gl", "svg", "both"),
        default="svg",
        help="the charts' lines as SVG (the page's default), as WebGL traces (?render=gl), or both in turn",
    )
    ap.add_argument("--only", choices=("all", "first", "changes"), default="all", help="what to measure")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.serve:
        _serve()
        return 0
    from playwright.sync_api import sync_playwright

    print(f"{time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} CPUs, {_load()} (before)")
    proc, url = _start()
    try:
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
            _first_chart(b, url, a.loads if a.only != "changes" else 0)
            if a.only != "first":
                _slider_cases(b, url, a.changes, ("gl", "svg") if a.render == "both" else (a.render,))
            b.close()
        _wire(url)
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
    print(f"{_load()} (after)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
