"""REST batch runs against a real uvicorn server on 127.0.0.1, over HTTP with httpx.

One server for the module (2 worker processes, a small upload limit so the oversized-upload case
is cheap). Covers: a small run answered at once; a large run followed to its result; cancelling;
a CSV log upload; identical results through REST, the CLI and the library; every kind of bad
input; the server surviving them with earlier results intact; concurrent clients while a long job
runs and the dashboard's websocket (or, without it, plain requests) must stay responsive; and the
offline OpenAPI docs.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from server_util import OWNER, LiveServer, poll, wait_for_workers

import csfilter
from csfilter import RunConfig, simulate

pytestmark = pytest.mark.server

UPLOAD_LIMIT = 256 * 1024
ENV = {"CSFILTER_WORKERS": "2", "CSFILTER_MAX_UPLOAD_BYTES": str(UPLOAD_LIMIT), "CSFILTER_MAX_WORK": "2e9"}
EXE = shutil.which("csfilter", path=str(Path(sys.executable).parent)) or "csfilter"
# Results fetched by earlier tests: id -> exact bytes; the last test checks none was lost.
KEPT: dict[str, bytes] = {}


@pytest.fixture(scope="module")
def server() -> Iterator[LiveServer]:
    with LiveServer(env=ENV) as s:
        with httpx.Client(base_url=s.url, headers=OWNER, timeout=60) as c:
            wait_for_workers(c)
        yield s


@pytest.fixture()
def client(server: LiveServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, headers=OWNER, timeout=60) as c:
        yield c


def strip(doc: dict[str, Any]) -> dict[str, Any]:
    """A result without its wall-clock time, the one field that differs between runs."""
    return {k: v for k, v in doc.items() if k != "elapsed_s"}


def library(config: dict[str, Any]) -> dict[str, Any]:
    """The same run through the library, through JSON as the server sends it."""
    return json.loads(json.dumps(csfilter.run(RunConfig.from_dict(config)).to_json(), allow_nan=False))


def log_csv(contact: bool, steps: int = 400, seed: int = 3) -> tuple[str, Any]:
    """A recorded-log stand-in: a simulated trajectory written as CSV (time, position, force[, contact])."""
    p = csfilter.Params(steps=steps)
    tr = simulate(p, trials=1, seed=seed)
    assert tr.true_contact is not None
    buf = io.StringIO()
    buf.write("time,position,force" + (",contact" if contact else "") + "\n")
    for i in range(steps + 1):
        row = f"{float(tr.time[i])!r},{float(tr.obs[0, i])!r},{float(tr.reading[0, i])!r}"
        buf.write(row + (f",{int(tr.true_contact[i])}" if contact else "") + "\n")
    return buf.getvalue(), tr


# --------------------------------------------------------------------------- happy paths
SMALL = {
    "filters": ["nipf", "sir"],
    "models": ["rigid", "compliant"],
    "trials": 3,
    "seed": 11,
    "params": {"steps": 300},
    "traces": "summary",
}


@pytest.mark.timed
def test_small_run_answers_at_once_with_the_same_result_as_the_library(client: httpx.Client) -> None:
    t0 = time.perf_counter()
    r = client.post("/api/runs", json=SMALL)
    latency = time.perf_counter() - t0
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/json")
    run_id = r.headers["x-run-id"]
    assert r.headers["location"] == f"/api/runs/{run_id}"
    doc = r.json()
    assert set(doc["metrics"]) == {
        "nipf/rigid",
        "nipf/compliant",
        "sir/rigid",
        "sir/compliant",
        "kalman",
        *("position", "force", "cusum", "imm"),  # the baseline detectors
    }
    assert strip(doc) == strip(library(SMALL))
    # the same bytes again from the result URL, and a done status
    again = client.get(f"/api/runs/{run_id}/result")
    assert again.status_code == 200 and again.content == r.content
    st = client.get(f"/api/runs/{run_id}").json()
    assert st["status"] == "done" and st["progress"] == 1.0 and st["config"] == doc["config"]
    KEPT[run_id] = r.content
    # tolerance: a 3e5 particle-step run computes in ~15 ms; 2 s leaves room for a loaded CI machine
    assert latency < 2.0, f"small run took {latency:.3f} s"


def test_a_run_answers_with_its_map_warnings_and_the_wall_motion_choice(client: httpx.Client) -> None:
    """A wall prior that ends 1 mm short of the wall: the API's result warns that the posterior
    piles up at its edge; with wall_motion auto it also holds both evidences and the choice. The
    same document as the library's."""
    cfg = {
        "filters": ["nipf"],
        "models": ["rigid"],
        "trials": 2,
        "seed": 4,
        "wall": "estimated",
        "kalman": False,
        "baselines": [],
        "traces": "none",
        "params": {
            "steps": 300,
            "wall_prior": "uniform",
            "wall_prior_lo": 0.03,
            "wall_prior_hi": 0.049,
            "wall_motion": "auto",
        },
    }
    r = client.post("/api/runs", json=cfg)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["warnings"] and doc["warnings"][0].startswith("nipf/rigid: the wall's posterior at the end")
    m = doc["wall_motion"]["nipf/rigid"]
    assert len(m["evidence_static"]) == len(m["evidence_moving"]) == len(m["chosen"]) == 2
    assert doc["map_prior"] == {"wall": "uniform over [30, 49] mm"}
    assert strip(doc) == strip(library(cfg))


def test_large_run_reports_increasing_progress_then_its_result(client: httpx.Client) -> None:
    cfg = {
        "filters": ["nipf", "pjpf"],
        "models": ["rigid", "compliant"],
        "trials": 40,
        "seed": 5,
        "params": {"steps": 2500},
        "traces": "summary",
    }  # 6e7 particle-steps, ~3 s on one core
    r = client.post("/api/runs", json=cfg)
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["status"] in ("queued", "running") and r.headers["location"] == f"/api/runs/{body['id']}"
    seen = poll(client, r.headers["location"], {"done", "failed", "cancelled"})
    assert seen[-1]["status"] == "done", seen[-1]
    running = [s for s in seen if s["status"] == "running" and s["progress"] > 0]
    fractions = [s["progress"] for s in running]
    assert len(set(fractions)) >= 3, f"too few progress reports: {fractions}"
    assert fractions == sorted(fractions) and 0 < fractions[0] < fractions[-1] <= 1
    assert all(s["eta_s"] is not None and s["eta_s"] >= 0 for s in running)
    res = client.get(f"{r.headers['location']}/result")
    assert res.status_code == 200
    doc = res.json()
    assert doc["scenario"]["steps"] == 2500 and doc["scenario"]["trials"] == 40
    assert len(doc["per_trial"]["pjpf/compliant"]["brier"]) == 40
    KEPT[body["id"]] = res.content
    # CSV through Accept and through ?format=csv: the same table, one row per step
    csv1 = client.get(f"{r.headers['location']}/result", headers={"Accept": "text/csv"})
    csv2 = client.get(f"{r.headers['location']}/result", params={"format": "csv"})
    assert csv1.headers["content-type"].startswith("text/csv") and csv1.text == csv2.text
    lines = csv1.text.splitlines()
    assert lines[0].split(",")[0] == "time" and "pjpf/compliant:confidence" in lines[0].split(",")
    assert len(lines) == 1 + 2500


@pytest.mark.timed
def test_cancel_stops_running_and_queued_jobs_promptly(client: httpx.Client) -> None:
    long_cfg = {"trials": 20, "params": {"steps": 50_000}, "traces": "none"}  # 1.5e9: a minute if not cancelled
    ids = []
    for seed in (1, 2, 3):  # two workers: two run, the third waits
        r = client.post("/api/runs", json={**long_cfg, "seed": seed})
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
    for run_id in ids[:2]:
        seen = poll(client, f"/api/runs/{run_id}", {"running"}, timeout=30)
        assert seen[-1]["status"] == "running"
    st = client.get(f"/api/runs/{ids[2]}").json()
    assert st["status"] == "queued" and st["queue_position"] == 0
    # every general worker is busy, yet a small run is answered at once by the small-run lane
    t0 = time.perf_counter()
    assert client.post("/api/runs", json=SMALL).status_code == 200
    small_s = time.perf_counter() - t0
    assert small_s < 2.0  # tolerance: ~50 ms idle; 2 s on a loaded machine
    d = client.delete(f"/api/runs/{ids[2]}")
    assert d.status_code == 200 and d.json()["status"] == "cancelled" and "queued" in d.json()["reason"]
    # wait until the running ones have made progress, then cancel and time it
    for run_id in ids[:2]:
        deadline = time.monotonic() + 30
        while client.get(f"/api/runs/{run_id}").json()["progress"] == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
    for run_id in ids[:2]:
        t0 = time.perf_counter()
        d = client.delete(f"/api/runs/{run_id}")
        took = time.perf_counter() - t0
        assert d.status_code == 200, d.text
        st = d.json()
        assert st["status"] == "cancelled" and st["reason"].startswith("cancelled at step"), st
        # ~0.1 s idle: the engine looks at the flag every 50 ms. Relative to this machine now: no more
        # than 1 s plus three small runs' round trips (a cancel, like a run, waits on a worker)
        assert took < 1.0 + 3 * small_s, f"cancel took {took:.3f} s (a small run: {small_s:.3f} s)"
        assert client.get(f"/api/runs/{run_id}/result").status_code == 409
        assert client.delete(f"/api/runs/{run_id}").status_code == 200  # idempotent
    # both workers are free again: a new run is served at once
    info = client.get("/api/runs").json()
    assert info["running"] == 0 and info["queued"] == 0
    assert client.post("/api/runs", json=SMALL).status_code == 200


def test_uploaded_log_gives_estimates_and_truth_metrics_only_where_known(client: httpx.Client, tmp_path: Path) -> None:
    text, tr = log_csv(contact=True)
    config = {"filters": ["nipf", "fspf"], "models": ["rigid"], "seed": 2}
    r = client.post("/api/runs", files={"log": ("robot.csv", text, "text/csv")}, data={"config": json.dumps(config)})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["scenario"] == {
        **doc["scenario"],
        "source": "log: robot.csv",
        "steps": 400,
        "trials": 1,
        "has_truth": False,
        "has_contact": True,
    }
    est = doc["traces"]["single"]["nipf/rigid"]["mean_x"]
    assert len(est) == 400 and all(v is not None for v in est)
    # tolerance: a filter tracking 0.5 mm position noise stays within 5 mm of the true position
    assert np.max(np.abs(np.array(est) - tr.true_x[1:])) < 5e-3
    m = doc["metrics"]["nipf/rigid"]
    assert doc["config"]["wall"] == "estimated"  # no wall given with the log: it is estimated, as by the CLI
    # … and the log still sets the echoed time step and length (the prior comes from its positions)
    echoed = doc["config"]["params"]
    assert echoed["steps"] == 400 and echoed["dt"] == pytest.approx(float(np.diff(tr.time).mean()), rel=1e-9)
    assert (
        echoed["wall_prior"] == "soft-uniform"
        and echoed["wall_prior_lo"] < float(np.min(tr.obs)) < float(np.max(tr.obs)) < echoed["wall_prior_hi"]
    )
    assert doc["map_prior"]["wall"].startswith("soft-uniform: flat over [")  # the prior, in words
    assert m["detection_delay"]["mean"] is not None  # needs only the contact column
    assert m["rmse_pos_pre"]["mean"] is None and m["rmse_pos_pre"]["n"] == 0  # needs the true position
    KEPT[r.headers["x-run-id"]] = r.content
    # without a contact column, contact metrics are null too
    plain, _ = log_csv(contact=False)
    r2 = client.post("/api/runs", files={"log": ("plain.csv", plain, "text/csv")})
    assert r2.status_code == 200, r2.text
    m2 = r2.json()["metrics"]["nipf/rigid"]
    assert m2["detection_delay"]["mean"] is None and m2["brier"]["mean"] is None
    assert m2["rmse_obs"]["mean"] is not None
    # the CLI on the same file gives the same result
    (tmp_path / "robot.csv").write_text(text)
    (tmp_path / "cfg.json").write_text(json.dumps(config))
    proc = subprocess.run(
        [EXE, "run", "cfg.json", "--log", "robot.csv", "--out", "out.json", "-q"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert strip(json.loads((tmp_path / "out.json").read_text())) == strip(doc)


def test_rest_cli_and_library_give_identical_results(client: httpx.Client, tmp_path: Path) -> None:
    # large enough to be queued (202) and run in several blocks; every field but elapsed_s must match
    config = {
        "preset": "physical-like",
        "filters": ["sir", "fspf"],
        "models": ["rigid", "compliant"],
        "trials": 12,
        "seed": 42,
        "params": {"steps": 1500, "input_noise": 0.8},
        "traces": "all",
    }
    r = client.post("/api/runs", json=config)
    assert r.status_code == 202, r.text
    assert poll(client, r.headers["location"], {"done", "failed"})[-1]["status"] == "done"
    rest = client.get(r.headers["location"] + "/result").json()
    rest_csv = client.get(r.headers["location"] + "/result", params={"format": "csv"}).text
    (tmp_path / "cfg.json").write_text(json.dumps(config))
    proc = subprocess.run(
        [EXE, "run", "cfg.json", "--out", "cli.json", "--csv", "cli.csv", "-q"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    cli = json.loads((tmp_path / "cli.json").read_text())
    assert strip(rest) == strip(cli)
    assert rest_csv == (tmp_path / "cli.csv").read_text()
    assert strip(rest) == strip(library(config))


# --------------------------------------------------------------------------- bad input
def _nan_body(literal: str) -> dict[str, Any]:
    return {"content": '{"params": {"force": ' + literal + "}}", "headers": {"content-type": "application/json"}}


BAD_JSON: list[tuple[str, dict[str, Any], int, str, str]] = [
    # (case, request kwargs, status, field named, text in the message)
    ("wrong type", {"json": {"params": {"mass": "heavy"}}}, 422, "params.mass", "expected a number"),
    ("wrong type (trials)", {"json": {"trials": 2.5}}, 422, "trials", "whole number"),
    ("missing object", {"json": {"params": None}}, 422, "params", "expected an object"),
    ("empty filter list", {"json": {"filters": []}}, 422, "filters", "non-empty list"),
    ("NaN", _nan_body("NaN"), 422, "params.force", "NaN is not allowed"),
    ("Infinity", _nan_body("Infinity"), 422, "params.force", "Infinity is not allowed"),
    ("-Infinity", _nan_body("-Infinity"), 422, "params.force", "-Infinity is not allowed"),
    ("overflow to infinity", _nan_body("1e999"), 422, "params.force", "must be finite"),
    ("negative noise", {"json": {"params": {"obs_noise": -0.001}}}, 422, "params.obs_noise", "allowed range"),
    (
        "negative state noise",
        {"json": {"params": {"state_noise_vel": -1}}},
        422,
        "params.state_noise_vel",
        "allowed range",
    ),
    ("unknown filter", {"json": {"filters": ["nipf", "ukf"]}}, 422, "filters[1]", "unknown name 'ukf'"),
    ("unknown field", {"json": {"particles": 100}}, 422, "particles", "unknown field"),
    ("unknown parameter", {"json": {"params": {"masss": 1.0}}}, 422, "params.masss", "unknown parameter"),
    (
        "duplicate key",
        {"content": '{"seed": 1, "seed": 2}', "headers": {"content-type": "application/json"}},
        422,
        "seed",
        "duplicate key",
    ),
    ("unstable compliant model", {"json": {"params": {"stiffness": 1e9}}}, 422, "params.stiffness", "unstable"),
    (
        "invalid JSON",
        {"content": '{"seed": 1,,}', "headers": {"content-type": "application/json"}},
        422,
        "",
        "invalid JSON at line 1",
    ),
    ("not an object", {"json": [1, 2]}, 422, "", "expected a JSON object"),
    (
        "over the work budget",
        {"json": {"params": {"particles": 100_000, "steps": 100_000}}},
        422,
        "params.particles",
        "limit per request is 2e+09",
    ),
    (
        "too many particles at once",
        {"json": {"params": {"particles": 1_000_000, "steps": 1}}},
        422,
        "params.particles",
        "limit is 4e+06",
    ),
    (
        "result too large",
        {"json": {"trials": 2000, "params": {"steps": 1000, "particles": 1}, "traces": "all"}},
        422,
        "traces",
        "use traces 'summary' or 'none'",
    ),
    (
        "oversized JSON body",
        {"content": '{"seed": 1}' + " " * (1 << 20), "headers": {"content-type": "application/json"}},
        413,
        "",
        "limit for a JSON body is 1048576 bytes",
    ),
]


@pytest.mark.parametrize(("case", "kwargs", "status", "field", "text"), BAD_JSON, ids=[c[0] for c in BAD_JSON])
def test_bad_json_body_is_rejected_naming_the_field(
    client: httpx.Client, case: str, kwargs: dict[str, Any], status: int, field: str, text: str
) -> None:
    r = client.post("/api/runs", **kwargs)
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    hits = [d for d in detail if d["field"] == field and text in d["msg"]]
    assert hits, f"{case}: no error for {field!r} containing {text!r}: {detail}"
    assert hits[0]["loc"][0] == "body"
    if status == 413 or hits[0].get("type") == "limit":  # limit errors give the limit and the value sent
        assert hits[0]["value"] > hits[0]["limit"] > 0


def test_over_budget_message_gives_the_limit_and_the_value(client: httpx.Client) -> None:
    r = client.post("/api/runs", json={"trials": 10, "params": {"particles": 200_000, "steps": 100_000}})
    assert r.status_code == 422
    d = next(d for d in r.json()["detail"] if "work budget" in d["msg"])
    assert d["limit"] == 2e9 and d["value"] == 200_000 * 100_000 * 10 * 10
    assert "2e+12" in d["msg"] and "2e+09" in d["msg"]


BAD_LOGS: list[tuple[str, str, dict[str, str], int, int | None, str]] = [
    # (case, csv text, extra form fields, status, line named, text in the message)
    (
        "malformed number",
        "time,position,force\n0,0,1\n0.002,0.0,1\n0.004,abc,1\n0.006,0,1\n",
        {},
        422,
        4,
        "column 'position': 'abc' is not a number",
    ),
    ("short line", "time,position,force\n0,0,1\n0.002,0.0\n", {}, 422, 3, "expected 3 values, found 2"),
    ("time going back", "time,position,force\n0,0,1\n0.002,0,1\n0.001,0,1\n", {}, 422, 4, "does not increase"),
    ("bad header", "t,pos,f\n0,0,1\n", {}, 422, 1, "unknown column"),
    ("bad contact flag", "time,position,force,contact\n0,0,1,0\n0.002,0,1,maybe\n", {}, 422, 3, "contact flag"),
    ("NaN cell", "time,position,force\n0,0,1\n0.002,nan,1\n", {}, 422, 3, "not a finite number"),
]


@pytest.mark.parametrize(("case", "text", "form", "status", "line", "msg"), BAD_LOGS, ids=[c[0] for c in BAD_LOGS])
def test_malformed_log_is_rejected_naming_the_line(
    client: httpx.Client, case: str, text: str, form: dict[str, str], status: int, line: int | None, msg: str
) -> None:
    r = client.post("/api/runs", files={"log": ("bad.csv", text, "text/csv")}, data=form)
    assert r.status_code == status, r.text
    d = r.json()["detail"][0]
    assert d["field"] == "log" and d["line"] == line and msg in d["msg"] and f"line {line}" in d["msg"], d


def test_bad_uploads(client: httpx.Client) -> None:
    good, _ = log_csv(contact=False, steps=50)
    # too large: the limit and the size sent
    big = good + "".join(f"{1 + i * 0.002!r},0.0,1.0\n" for i in range(UPLOAD_LIMIT // 16))
    r = client.post("/api/runs", files={"log": ("big.csv", big, "text/csv")})
    assert r.status_code == 413, r.text[:300]
    d = r.json()["detail"][0]
    assert d["limit"] == UPLOAD_LIMIT and d["value"] > UPLOAD_LIMIT and str(UPLOAD_LIMIT) in d["msg"]
    # no log field
    r = client.post("/api/runs", files={"data": ("x.csv", good, "text/csv")})
    assert r.status_code == 422 and {d["field"] for d in r.json()["detail"]} == {"data"}
    r = client.post("/api/runs", data={"config": "{}"}, files={"unused": ("", b"")})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "unused"
    r = client.post("/api/runs", files={"config": (None, "{}")})  # multipart without the log
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "log"
    assert "missing" in r.json()["detail"][0]["msg"]
    r = client.post(
        "/api/runs",
        data={"config": "{}"},
        files={"log": ("x.csv", good, "text/csv"), "other": ("y.csv", good, "text/csv")},
    )
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "other"
    # config errors inside the form name their path under config
    r = client.post(
        "/api/runs",
        files={"log": ("x.csv", good, "text/csv")},
        data={"config": '{"filters": ["nope"], "params": {"obs_noise": NaN}}'},
    )
    assert r.status_code == 422
    assert {d["field"] for d in r.json()["detail"]} == {"config.params.obs_noise"}
    r = client.post("/api/runs", files={"log": ("x.csv", good, "text/csv")}, data={"config": '{"filters": ["nope"]}'})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "config.filters[0]"
    r = client.post("/api/runs", files={"log": ("x.csv", good, "text/csv")}, data={"config": '{"trials": 4}'})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "config.trials"
    # not UTF-8
    r = client.post("/api/runs", files={"log": ("x.csv", b"time,position,force\n\xff\xfe\n", "text/csv")})
    assert r.status_code == 422 and "not UTF-8" in r.json()["detail"][0]["msg"]
    # neither JSON nor multipart
    r = client.post("/api/runs", content=b"seed=1", headers={"content-type": "text/plain"})
    assert r.status_code == 415 and "application/json" in r.json()["detail"]


def test_bad_requests_to_the_other_routes(client: httpx.Client) -> None:
    assert client.get("/api/runs/nope").status_code == 404
    assert client.get("/api/runs/nope/result").status_code == 404
    assert client.delete("/api/runs/nope").status_code == 404
    run_id = client.post("/api/runs", json={**SMALL, "traces": "none"}).headers["x-run-id"]
    assert client.get(f"/api/runs/{run_id}/result", params={"format": "xml"}).status_code == 422
    r = client.get(f"/api/runs/{run_id}/result", headers={"Accept": "text/csv"})
    assert r.status_code == 406 and "no traces" in r.json()["detail"]
    assert client.get(f"/api/runs/{run_id}/result", headers={"Accept": "image/png"}).status_code == 406
    assert client.delete(f"/api/runs/{run_id}").status_code == 409  # done: nothing to cancel
    assert client.get("/api/runs", params={"limit": 0}).status_code == 422


def test_server_still_answers_and_kept_every_earlier_result(client: httpx.Client) -> None:
    if not KEPT:  # run alone: make one to check
        r = client.post("/api/runs", json=SMALL)
        KEPT[r.headers["x-run-id"]] = r.content
    assert client.get("/api/schema").status_code == 200
    listed = {s["id"]: s["status"] for s in client.get("/api/runs", params={"limit": 1000}).json()["runs"]}
    for run_id, content in KEPT.items():
        assert listed[run_id] == "done"
        r = client.get(f"/api/runs/{run_id}/result")
        assert r.status_code == 200 and r.content == content


# --------------------------------------------------------------------------- concurrency
class DashboardStream:
    """The dashboard's live websocket, playing, read by a thread — if the app has one.

    ``messages`` counts what the server streamed; ``ping()`` times a websocket ping/pong (answered
    by the server's event loop, so it measures that loop's responsiveness)."""

    def __init__(self, url: str):
        self.messages = 0
        self.ws: Any = None
        try:
            from websockets.sync.client import connect

            self.ws = connect(url.replace("http://", "ws://") + "/api/live/ws", open_timeout=5)
            self.ws.send(json.dumps({"type": "play"}))
        except Exception:
            self.ws = None
            return
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        with contextlib.suppress(Exception):
            for _ in self.ws:
                self.messages += 1

    def ping(self) -> float:
        t0 = time.perf_counter()
        assert self.ws.ping().wait(5), "no pong within 5 s"
        return time.perf_counter() - t0

    def close(self) -> None:
        if self.ws is not None:
            self.ws.close()
            self.reader.join(5)


@pytest.mark.timed
def test_concurrent_clients_all_get_the_right_results_while_the_server_stays_responsive(server: LiveServer) -> None:
    long_cfg = {"trials": 100, "params": {"steps": 20_000}, "filters": ["nipf"], "traces": "none", "seed": 9}
    configs = [
        {"filters": ["nipf", "fspf"], "models": ["rigid"], "trials": 2, "seed": s, "params": {"steps": 200}}
        for s in range(8)
    ]
    expected = {s: strip(library(c)) for s, c in enumerate(configs)}
    results: dict[int, dict[str, Any]] = {}
    errors: list[str] = []
    with httpx.Client(base_url=server.url, headers=OWNER, timeout=60) as c:
        base = []  # /api/schema on this machine now, before the work starts: the baseline
        for _ in range(20):
            t0 = time.perf_counter()
            assert c.get("/api/schema").status_code == 200
            base.append(time.perf_counter() - t0)
            time.sleep(0.02)
        long_id = c.post("/api/runs", json=long_cfg).json()["id"]
        poll(c, f"/api/runs/{long_id}", {"running"}, timeout=30)

    def client_thread(seeds: list[int]) -> None:
        with httpx.Client(base_url=server.url, headers=OWNER, timeout=60) as c:
            for s in seeds:
                try:
                    # even seeds: answered at once; odd: forced through the queue and polled
                    r = c.post("/api/runs", json=configs[s], params={"background": s % 2 == 1})
                    if r.status_code == 202:
                        poll(c, r.headers["location"], {"done", "failed", "cancelled"})
                        r = c.get(r.headers["location"] + "/result")
                    assert r.status_code == 200, r.text
                    results[s] = strip(r.json())
                except Exception as e:
                    errors.append(f"seed {s}: {e!r}")

    dash = DashboardStream(server.url)  # without a dashboard websocket, HTTP latency alone is checked
    pings: list[float] = []
    latencies: list[float] = []
    threads = [threading.Thread(target=client_thread, args=([i, i + 4],)) for i in range(4)]
    try:
        for t in threads:
            t.start()
        with httpx.Client(base_url=server.url, headers=OWNER, timeout=60) as c:
            while any(t.is_alive() for t in threads) or len(latencies) < 20:
                t0 = time.perf_counter()
                assert c.get("/api/schema").status_code == 200
                latencies.append(time.perf_counter() - t0)
                if dash.ws is not None:
                    pings.append(dash.ping())
                time.sleep(0.02)
            status = c.get(f"/api/runs/{long_id}").json()["status"]
            c.delete(f"/api/runs/{long_id}")
    finally:
        for t in threads:
            t.join(120)
        streamed = dash.messages
        dash.close()
    assert not errors, errors
    assert results == expected
    assert status == "running"  # the long job really was running throughout
    # tolerance: /api/schema takes ~2 ms idle. With both workers busy the server still gets its share
    # of the cores, so its median may at most triple (plus 20 ms) against the baseline taken before
    # the work, and its worst case stay under 2 s: a computation on the event loop (a numba block
    # in-process holds it 50–500 ms each) fails both
    b = statistics.median(base)
    print(f"\n/api/schema p50 {b * 1e3:.1f} ms idle, {statistics.median(latencies) * 1e3:.1f} ms under the load")
    assert statistics.median(latencies) < 3 * b + 0.02 and max(latencies) < 2.0, (b, latencies)
    if dash.ws is not None:
        assert streamed >= 5, f"the dashboard streamed only {streamed} messages"
        assert statistics.median(pings) < 3 * b + 0.1 and max(pings) < 2.0, (b, pings)


# --------------------------------------------------------------------------- docs
def test_openapi_docs_have_a_worked_example_for_each_endpoint(client: httpx.Client) -> None:
    page = client.get("/docs")
    assert page.status_code == 200 and "/docs/assets/swagger-ui-bundle.js" in page.text
    assert "cdn" not in page.text.lower() and "https://" not in page.text  # works offline
    for asset in ("swagger-ui-bundle.js", "swagger-ui.css"):
        assert client.get(f"/docs/assets/{asset}").status_code == 200
    spec = client.get("/openapi.json").json()
    ops = {(path, m): op for path, item in spec["paths"].items() for m, op in item.items() if "runs" in path}
    assert set(ops) == {
        ("/api/runs", "post"),
        ("/api/runs", "get"),
        ("/api/runs/{run_id}", "get"),
        ("/api/runs/{run_id}", "delete"),
        ("/api/runs/{run_id}/result", "get"),
        ("/api/runs/{run_id}/result", "delete"),
    }
    post = ops[("/api/runs", "post")]["requestBody"]["content"]
    assert {"small", "large"} <= set(post["application/json"]["examples"])
    assert "log upload" in post["multipart/form-data"]["examples"]
    params = post["application/json"]["schema"]["properties"]["params"]["properties"]
    assert params["obs_noise"]["minimum"] > 0 and params["mass"]["default"] == csfilter.Params().mass
    for key, op in ops.items():
        ok = op["responses"]["200"]["content"]
        assert any("example" in c or "examples" in c for c in ok.values()), key
    # the worked examples are valid: each JSON example is accepted by the server as it stands
    small = post["application/json"]["examples"]["small"]["value"]
    assert client.post("/api/runs", json=small).status_code == 200


def test_the_served_request_schema_agrees_with_the_parameter_schema(client: httpx.Client) -> None:
    # one schema: every field, type, range, choice and default of the POST body in the OpenAPI
    # document the server serves is the engine's (csfilter.params), and the engine's validator
    # accepts each range's ends and refuses one step beyond them.
    from csfilter.params import RUN_FIELDS, SCHEMA, ConfigError

    spec = client.get("/openapi.json").json()
    body = spec["paths"]["/api/runs"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    assert body["additionalProperties"] is False and list(body["properties"]) == [f.name for f in RUN_FIELDS]
    defaults = RunConfig.from_dict({}).to_dict()
    for f in RUN_FIELDS:
        got = body["properties"][f.name]
        if f.kind == "params":
            continue
        if f.kind == "knobs":  # baseline name → its knobs, each a number in the knob's range
            from csfilter.baselines import BASELINES

            assert got["additionalProperties"] is False and list(got["properties"]) == list(f.choices)
            assert got["default"] == defaults[f.name] == {}
            for name, sub in got["properties"].items():
                assert sub["additionalProperties"] is False
                for k in BASELINES[name].knobs:
                    assert (sub["properties"][k.name]["minimum"], sub["properties"][k.name]["maximum"]) == (k.lo, k.hi)
                    assert RunConfig.from_dict({f.name: {name: {k.name: k.hi}}}).given(name) == {k.name: k.hi}
                    with pytest.raises(ConfigError):
                        RunConfig.from_dict({f.name: {name: {k.name: k.hi + abs(k.hi) + 1}}})
            continue
        want: dict[str, Any] = {
            "choice": {"type": "string", "enum": list(f.choices)},
            "names": {
                "type": "array",
                "items": {"type": "string", "enum": list(f.choices)},
                "minItems": 0 if f.empty else 1,
            },
            "int": {"type": "integer", "minimum": f.lo, "maximum": f.hi},
            "bool": {"type": "boolean"},
        }[f.kind]
        assert {k: got.get(k) for k in want} == want, f.name
        assert got["default"] == defaults[f.name] == (list(f.default) if f.kind == "names" else f.default), f.name
        if f.kind == "int":
            assert f.lo is not None and f.hi is not None
            assert RunConfig.from_dict({f.name: f.hi}).to_dict()[f.name] == f.hi
            for bad in (f.lo - 1, f.hi + 1):
                with pytest.raises(ConfigError):
                    RunConfig.from_dict({f.name: bad})
    assert body["properties"]["seed"]["maximum"] == 2**63 - 1  # the validator's bound, shown to clients too
    params = body["properties"]["params"]
    assert params["additionalProperties"] is False and list(params["properties"]) == [s.name for s in SCHEMA]
    for s in SCHEMA:
        got = params["properties"][s.name]
        assert got["default"] == s.default == defaults["params"][s.name], s.name
        if s.kind == "choice":
            assert (got["type"], got["enum"]) == ("string", list(s.choices)), s.name
        else:
            assert (got["type"], got["minimum"], got["maximum"]) == (
                "integer" if s.kind == "int" else "number",
                s.lo,
                s.hi,
            ), s.name
