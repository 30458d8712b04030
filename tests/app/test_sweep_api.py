"""REST sweeps and the dashboard's sweep page against a real uvicorn server (embedded cluster).

POST /api/sweeps → poll → results as JSON and CSV equal to the same sweep run in this process;
the server's cell cache makes a second identical sweep free; invalid grids are 422 naming the
field; DELETE cancels a running sweep; and in Chromium the sweep page submits a grid, follows its
progress and draws heatmaps whose values are the table's.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from conftest_web import browser  # noqa: F401  (fixture)
from server_util import OWNER, LiveServer, poll

from csfilter import sweep as S

pytestmark = pytest.mark.server

GRID = {
    "name": "api",
    "base": {
        "filters": ["nipf", "fspf"],
        "models": ["rigid"],
        "trials": 2,
        "kalman": False,
        "preset": "physical-like",
        "params": {"steps": 150, "particles": 50},
    },
    "grid": {"input_noise": {"log": [0.5, 2], "num": 3}, "ft_bias": [0.0, 1.0], "seed": [0, 1]},
}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    cache = tmp_path_factory.mktemp("sweep-cache")
    with LiveServer(
        env={
            "CSFILTER_WORKERS": "1",
            "CSFILTER_SMALL_WORKERS": "0",
            "CSFILTER_SWEEP_DIR": str(cache),
            "CSFILTER_MAX_SWEEP_CELLS": "200",
        }
    ) as s:
        s.cache = cache  # type: ignore[attr-defined]
        yield s


@pytest.fixture()
def client(server: LiveServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, headers=OWNER, timeout=60) as c:
        yield c


def run(client: httpx.Client, grid: dict[str, Any]) -> dict[str, Any]:
    r = client.post("/api/sweeps", json=grid)
    assert r.status_code == 202, r.text
    st = poll(client, r.headers["location"], {"done", "failed", "cancelled"}, timeout=120)[-1]
    assert st["status"] == "done", st
    return st


def test_a_rest_sweep_gives_the_table_of_the_same_sweep_run_here(client: httpx.Client, server: LiveServer) -> None:
    st = run(client, GRID)
    assert st["cells"] == {"total": 12, "done": 12, "cached": 0, "failed": 0} and st["progress"] == 1.0
    grid = S.parse_grid(GRID)
    local = S.run_cells(grid.cells)
    rows = S.table(grid, local.records)
    doc = client.get(f"/api/sweeps/{st['id']}/results").json()
    assert doc["complete"] and doc["columns"] == S.table_columns(grid)
    assert doc["rows"] == rows
    csv = client.get(f"/api/sweeps/{st['id']}/results", headers={"Accept": "text/csv"})
    assert csv.headers["content-type"].startswith("text/csv")
    assert csv.text == S.write_csv(rows, S.table_columns(grid))
    # the server's cell cache holds every cell; the same grid again computes nothing
    assert sorted(p.stem for p in (server.cache / "cells").glob("*.json")) == sorted(c.key for c in grid.cells)  # type: ignore[attr-defined]
    again = run(client, GRID)
    assert again["cells"]["cached"] == 12
    assert client.get(f"/api/sweeps/{again['id']}/results").json()["rows"] == rows
    listed = client.get("/api/sweeps").json()["sweeps"]
    assert [s["id"] for s in listed[:2]] == [again["id"], st["id"]]


MUJOCO = ["mujoco-palm", "mujoco-foot", "mujoco-soft-wall"]
PRESET_GRID = {
    "name": "worlds",
    "base": {"filters": ["nipf"], "models": ["rigid"], "trials": 1, "kalman": False, "params": {"particles": 50}},
    "grid": {"preset": MUJOCO},
}


@pytest.mark.browser
def test_a_sweep_over_the_mujoco_presets_runs_through_rest_and_the_sweep_page(
    client: httpx.Client, server: LiveServer, browser: Any
) -> None:
    """Each cell is its preset's MuJoCo world (the preset's own steps and time step, the base's
    particles), its table the one this process computes; the sweep page draws the preset as a
    category axis, each lane's value that of the table."""
    grid = S.parse_grid(PRESET_GRID)
    worlds = {c.coords["preset"]: c.config.params.world for c in grid.cells}
    assert worlds == {"mujoco-palm": "mujoco-arm", "mujoco-foot": "mujoco-foot", "mujoco-soft-wall": "mujoco-table"}
    assert [c.config.params.particles for c in grid.cells] == [50, 50, 50]
    st = run(client, PRESET_GRID)
    assert st["cells"] == {"total": 3, "done": 3, "cached": 0, "failed": 0}, st
    doc = client.get(f"/api/sweeps/{st['id']}/results").json()
    rows = S.table(grid, S.run_cells(grid.cells).records)
    assert doc["complete"] and doc["rows"] == rows
    assert [r["preset"] for r in rows if r["filter"] == "nipf"] == MUJOCO
    lanes = {(r["filter"], r["model"]) for r in rows}
    assert lanes == {("nipf", "rigid"), *((b, None) for b in ("position", "force", "cusum", "imm"))}
    # the sweep page, on the same sweep (its cells cached now)
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    errors: list[str] = []
    try:
        page = ctx.new_page()
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server.url + "/sweep")
        page.fill("#grid", json.dumps(PRESET_GRID))
        page.click("#run")
        page.wait_for_function("document.body.dataset.sweep === 'done'", timeout=120_000)
        assert page.input_value("#x") == "preset"
        page.select_option("#metric", "detection_delay")
        page.wait_for_function("document.querySelectorAll('#plots .main-svg').length >= 2", timeout=20_000)
        drawn = page.evaluate("""() => [...document.querySelectorAll('#plots > div')].map(d => ({
            id: d.id, x: d.data[0].x, y: d.data[0].y, type: d.layout.xaxis.type}))""")
    finally:
        ctx.close()
    assert not errors, errors
    nipf = next(d for d in drawn if d["id"] == "plot-nipf-rigid")
    assert nipf["type"] == "category" and nipf["x"] == MUJOCO
    want = [next(r["detection_delay_mean"] for r in rows if r["filter"] == "nipf" and r["preset"] == p) for p in MUJOCO]
    assert nipf["y"] == pytest.approx(want, rel=1e-12, nan_ok=True)  # drawn == the table (one seed)


@pytest.mark.parametrize(
    ("grid", "field", "text"),
    [
        ({"grid": {"stiffnes": [1]}}, "grid.stiffnes", "unknown field"),
        ({"grid": {"stiffness": [1e3, 1e9]}}, "grid.stiffness", "unstable"),
        ({"base": {"params": {"steps": 0}}, "grid": {"seed": [0]}}, "base.params.steps", "allowed range"),
        ({"grid": {"seed": {"lin": [0, 300], "num": 301}}}, "grid", "the limit is 200"),
        (
            {"base": {"params": {"particles": 100000, "steps": 100000}}, "grid": {"seed": [0]}},
            "params.particles",
            "work budget exceeded",
        ),
    ],
)
def test_invalid_grids_are_422_naming_the_field(
    client: httpx.Client, grid: dict[str, Any], field: str, text: str
) -> None:
    r = client.post("/api/sweeps", json=grid)
    assert r.status_code == 422, r.text
    assert any(d["field"] == field and text in d["msg"] for d in r.json()["detail"]), r.json()


def test_other_bad_requests(client: httpx.Client) -> None:
    assert client.post("/api/sweeps", content=b"x=1", headers={"content-type": "text/plain"}).status_code == 415
    r = client.post("/api/sweeps", content=b'{"grid": {"seed": [NaN]}}', headers={"content-type": "application/json"})
    assert r.status_code == 422 and "NaN" in r.text
    assert client.get("/api/sweeps/nope").status_code == 404
    assert client.get("/api/sweeps/nope/results").status_code == 404
    assert client.delete("/api/sweeps/nope").status_code == 404


def test_the_cross_site_checks_cover_the_sweeps_and_their_page(client: httpx.Client, server: LiveServer) -> None:
    # app.security sits in front of these routes too: a page of another origin cannot start or
    # cancel a sweep, a foreign Host (DNS rebinding) gets neither the API nor the page.
    before = client.get("/api/sweeps").json()["sweeps"]
    for origin in ("http://attacker.example", f"http://127.0.0.1:{server.port + 1}", "null"):
        r = client.post("/api/sweeps", json=GRID, headers={"Origin": origin})
        assert r.status_code == 403 and "--allowed-origin" in r.json()["detail"], (origin, r.text)
    assert client.delete("/api/sweeps/nope", headers={"Origin": "http://attacker.example"}).status_code == 403
    assert client.get("/api/sweeps").json()["sweeps"] == before  # nothing was started
    for path in ("/sweep", "/api/sweeps"):
        r = client.get(path, headers={"Host": "attacker.example"})
        assert r.status_code == 400 and "--allowed-host" in r.json()["detail"], path
    # text/csv passes the server-wide type check (the dashboard's log upload) but is not a grid
    r = client.post("/api/sweeps", content=b"a,b\n", headers={"content-type": "text/csv"})
    assert r.status_code == 415 and "application/json" in r.json()["detail"]
    # the page itself: served compressed, revalidated, its script named by its content hash
    page = client.get("/sweep", headers={"Accept-Encoding": "gzip"})
    assert page.status_code == 200 and page.headers["content-encoding"] == "gzip"
    assert page.headers["cache-control"] == "no-cache" and page.headers["etag"]
    script = re.search(r'src="(/static/sweep\.js\?v=[0-9a-f]+)"', page.text)
    assert script is not None, page.text[:500]
    js = client.get(script.group(1))
    assert js.status_code == 200 and "immutable" in js.headers["cache-control"] and "api/sweeps" in js.text
    assert client.get("/sweep", headers={"If-None-Match": page.headers["etag"]}).status_code == 304


@pytest.mark.timed
def test_a_running_sweep_is_cancelled(client: httpx.Client) -> None:
    t0 = time.perf_counter()
    assert (
        client.post("/api/runs", json={"filters": ["nipf"], "models": ["rigid"], "params": {"steps": 50}}).status_code
        == 200
    )
    small_s = time.perf_counter() - t0  # a round trip to a worker on this machine now: the baseline
    grid = {
        "base": {
            "filters": ["nipf"],
            "models": ["rigid"],
            "trials": 2,
            "kalman": False,
            "params": {"steps": 3000, "particles": 200},
        },
        "grid": {"seed": {"lin": [0, 39], "num": 40}},
    }  # ~40 × 0.1 s
    r = client.post("/api/sweeps", json=grid)
    assert r.status_code == 202, r.text
    url = r.headers["location"]
    deadline = time.monotonic() + 60
    while client.get(url).json()["cells"]["done"] < 2:
        assert time.monotonic() < deadline, "no cell finished"
        time.sleep(0.1)
    t0 = time.perf_counter()
    d = client.delete(url)
    took = time.perf_counter() - t0
    assert d.status_code == 200, d.text
    st = d.json()
    assert st["status"] == "cancelled" and 2 <= st["cells"]["done"] < 40, st
    # tolerance: the running cell stops at its next block; 5 s, or on a loaded machine no more than
    # ten round trips to a worker (the cancel reaches every cell, and the driver waits for them)
    assert took < max(5.0, 10 * small_s), f"cancel took {took:.2f} s (a small run: {small_s:.2f} s)"
    rows = client.get(url + "/results").json()
    # a row per cell and lane: NIPF/rigid and the four baseline detectors
    assert not rows["complete"] and len(rows["rows"]) == 5 * st["cells"]["done"]
    assert client.delete(url).status_code == 200  # idempotent
    # the cluster is free again: a small run is served at once
    assert (
        client.post("/api/runs", json={"filters": ["nipf"], "models": ["rigid"], "params": {"steps": 50}}).status_code
        == 200
    )


@pytest.mark.browser
def test_the_sweep_page_submits_a_grid_and_draws_the_table_as_heatmaps(server: LiveServer, browser: Any) -> None:
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    outside: list[str] = []
    errors: list[str] = []
    try:
        page = ctx.new_page()
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))

        def route(r: Any) -> None:
            if r.request.url.startswith(server.url):
                r.continue_()
            else:
                outside.append(r.request.url)
                r.abort()

        page.route("**/*", route)
        page.goto(server.url + "/sweep")
        grid = {**GRID, "grid": {"input_noise": [0.5, 1.0, 2.0], "ft_bias": [0.0, 1.0], "seed": [0, 1]}}
        page.fill("#grid", json.dumps(grid))
        page.click("#run")
        page.wait_for_function("document.body.dataset.sweep === 'done'", timeout=120_000)
        page.select_option("#metric", "rmse_pos_pre")
        page.wait_for_function("document.querySelectorAll('#plots .main-svg').length >= 2", timeout=20_000)
        drawn = page.evaluate("""() => [...document.querySelectorAll('#plots > div')].map(d => ({
            id: d.id, x: d.data[0].x, y: d.data[0].y, z: d.data[0].z, type: d.data[0].type}))""")
        sweep_id = page.evaluate("document.getElementById('json').getAttribute('href')").split("/")[3]
        assert "done: 12 of 12 cells" in page.inner_text("#status")
    finally:
        ctx.close()
    assert not outside and not errors, (outside, errors)
    with httpx.Client(base_url=server.url, headers=OWNER, timeout=60) as c:
        rows = c.get(f"/api/sweeps/{sweep_id}/results").json()["rows"]
    # a panel per lane of the table: the two filters, then the baseline detectors (by name, no model)
    baselines = ["plot-position-none", "plot-force-none", "plot-cusum-none", "plot-imm-none"]
    assert [d["id"] for d in drawn] == ["plot-nipf-rigid", "plot-fspf-rigid", *baselines]
    for d, f in zip(drawn[:2], ("nipf", "fspf"), strict=True):
        assert d["type"] == "heatmap" and d["x"] == ["0.5", "1", "2"] and d["y"] == ["0", "1"]
        for iy, b in enumerate((0.0, 1.0)):
            for ix, n in enumerate((0.5, 1.0, 2.0)):
                want = np.mean(
                    [
                        r["rmse_pos_pre_mean"]
                        for r in rows
                        if r["filter"] == f and r["input_noise"] == n and r["ft_bias"] == b
                    ]
                )
                assert d["z"][iy][ix] == pytest.approx(want, rel=1e-12), (f, n, b)  # drawn == sent (mean of 2 seeds)


@pytest.mark.browser
def test_the_sweep_page_keeps_its_sweeps_token_and_cancels_after_a_reload(server: LiveServer, browser: Any) -> None:
    """Cancelling needs the owner token POST answered: the page keeps it (local storage) and, after a
    reload that shows the same sweep again, its Cancel still works."""
    ctx = browser.new_context(viewport={"width": 1200, "height": 800})
    errors: list[str] = []
    try:
        page = ctx.new_page()
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(server.url + "/sweep")
        grid = {
            **GRID,
            "base": {**GRID["base"], "params": {"steps": 20_000}},
            "grid": {"seed": {"lin": [0, 29], "num": 30}},
        }
        page.fill("#grid", json.dumps(grid))
        page.click("#run")
        page.wait_for_function("!document.getElementById('cancel').disabled", timeout=30_000)
        sweep_id = page.evaluate("sessionStorage.getItem('csf-sweep-current')")
        tokens = page.evaluate("JSON.parse(localStorage.getItem('csf-sweep-tokens'))")
        assert sweep_id in tokens and len(tokens[sweep_id]) >= 32
        page.reload()
        page.wait_for_function(
            "!document.getElementById('cancel').disabled", timeout=30_000
        )  # the same sweep, shown again
        page.click("#cancel")
        page.wait_for_function("document.body.dataset.sweep === 'cancelled'", timeout=60_000)
        assert "cancelled" in page.inner_text("#status")
    finally:
        ctx.close()
    assert not errors, errors
    with httpx.Client(base_url=server.url, timeout=60) as c:  # without the token: refused, and nothing listed
        assert c.delete(f"/api/sweeps/{sweep_id}").status_code == 403
        assert c.get(f"/api/sweeps/{sweep_id}").json()["status"] == "cancelled"
