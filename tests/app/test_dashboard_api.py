"""Live dashboard, API level: a real uvicorn on 127.0.0.1, the page's WebSocket protocol spoken by a
test client. A session starts, streams steps, applies a parameter change from t = 0 with the same
seed, rejects an invalid one with a clear message, exports what `csfilter run` and POST /api/runs
accept, and is cleaned up when its tab goes away.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from conftest_web import Server, live_server, wait_for  # noqa: F401  (fixture)

from app.live import decode_message
from csfilter.params import RunConfig
from csfilter.runner import run as run_config

pytestmark = pytest.mark.server

# The page's numbers are rounded for the wire: confidence to 4 decimals, positions (mm) to 5.
CONF_TOL = 0.5e-4 + 1e-12
POS_TOL_MM = 0.5e-5 + 1e-9


class Page:
    """The page's side of /api/live/ws, with timeouts so a broken server fails instead of hanging."""

    def __init__(self, server: Server, session: str | None = None, control: str | None = None):
        from websockets.sync.client import connect

        query = (f"?session={session}" if session else "") + (f"&control={control}" if control else "")
        url = server.url.replace("http", "ws") + "/api/live/ws" + query
        self.ws = connect(url, open_timeout=10, max_size=64 << 20)
        self.log: list[dict[str, Any]] = []
        self.hello = self.wait("hello")
        self.sid: str = self.hello["session"]
        self.control: str = self.hello["control_token"]
        self.owner = {"X-Owner-Token": self.control}  # the session's routes need its control token
        self.run = self.wait("run")

    def send(self, **msg: Any) -> None:
        self.ws.send(json.dumps(msg))

    def recv(self, timeout: float = 10.0) -> dict[str, Any]:
        m: dict[str, Any] = decode_message(self.ws.recv(timeout=timeout))
        self.log.append(m)
        return m

    def wait(self, kind: str, timeout: float = 15.0, **match: Any) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            m = self.recv(max(0.01, deadline - time.monotonic()))
            if m["type"] == kind and all(m.get(k) == v for k, v in match.items()):
                return m
            if m["type"] == "fatal":
                raise AssertionError(m["message"])

    def collect(self, gen: int, until_row: int, timeout: float = 20.0) -> dict[str, Any]:
        """Concatenate the ``steps`` of run ``gen`` until ``until_row`` steps are in."""
        data: dict[str, Any] = {"time": [], "conf": {}, "x": {}, "true_x": [], "starts": [], "same": set()}
        deadline = time.monotonic() + timeout
        n = 0
        while n < until_row:
            m = self.recv(max(0.01, deadline - time.monotonic()))
            if m["type"] != "steps" or m["gen"] != gen:
                continue
            assert m["start"] == n, "steps must arrive in order, without gaps"
            data["starts"].append(m["start"])
            data["time"] += m.get("time", [])
            data["same"].update(m.get("same", []))
            if "*common" not in m.get("same", []):
                data["true_x"] += m["true_x"]
            for k in ("conf", "x"):
                for name, v in m[k].items():
                    data[k].setdefault(name, []).extend(v)
            n += len(m["time"]) if "time" in m else m["count"]
        return data

    def close(self) -> None:
        self.ws.close()


@pytest.fixture
def page(live_server: Server) -> Iterator[Page]:
    p = Page(live_server)
    yield p
    p.close()


def _conf(result: Any, name: str) -> np.ndarray:
    return np.asarray(result.trace(name, "confidence"))


def test_session_starts_and_streams_steps_matching_the_batch_run(page: Page, live_server: Server) -> None:
    run = page.run
    assert run["steps"] == 500 and run["target"] == 0
    assert [p["name"] for p in run["pairs"]] == ["sir/rigid", "nipf/rigid", "nspf/rigid", "pjpf/rigid", "fspf/rigid"]
    assert all(p["description"] for p in run["pairs"])
    # at 1× a frame carries at most a quarter second of steps (125), however late the frame is on a
    # loaded machine: the 500 steps come in at least four messages
    page.send(type="speed", value=1.0)
    page.send(type="play")
    data = page.collect(run["gen"], 500)
    # several messages, each what came due since the last: at speed 5 (2500 steps/s) the session keeps
    # up and sends a chunk per tick, ~150–250 steps once warm (a fresh server's first chunks were
    # smaller only while its kernels loaded; the baselines' tuning at the session's start loads them now)
    assert len(data["starts"]) >= 3, "playback must stream the run in several messages, not at once"
    t = np.asarray(data["time"])
    assert np.allclose(np.diff(t), run["dt"], rtol=1e-9)
    # The stream is the engine's run: same config and seed as `csfilter run` gives the same numbers.
    ref = run_config(RunConfig.from_dict(run["config"]))
    for name in data["conf"]:
        np.testing.assert_allclose(data["conf"][name], _conf(ref, name), rtol=0, atol=CONF_TOL)
        np.testing.assert_allclose(
            data["x"][name], np.asarray(ref.trace(name, "mean_x")) * 1e3, rtol=0, atol=POS_TOL_MM
        )
    done = page.wait("state", done=True)
    assert done["row"] == 500 and not done["playing"]
    sess = live_server.manager.get(page.sid)
    assert sess is not None and sess.describe()["row"] == 500


@pytest.mark.timed
def test_parameter_change_restarts_from_zero_with_the_same_seed(page: Page) -> None:
    page.send(type="config", config={"filters": ["nipf", "nspf"], "models": ["rigid", "compliant"]})
    r1 = page.wait("run")
    t0 = time.perf_counter()
    page.send(type="step", n=300)
    a = page.collect(r1["gen"], 300)
    base = time.perf_counter() - t0  # the same 300 steps on this machine now: the baseline
    page.wait("state", row=300)
    # Change K: the run is recomputed from t = 0 up to the playhead (300) at once.
    t0 = time.perf_counter()
    page.send(
        type="config",
        config={"filters": ["nipf", "nspf"], "models": ["rigid", "compliant"], "params": {"stiffness": 3e4}},
    )
    r2 = page.wait("run")
    assert r2["gen"] > r1["gen"] and r2["target"] == 300 and r2["config"]["params"]["stiffness"] == 3e4
    b = page.collect(r2["gen"], 300)
    latency = time.perf_counter() - t0
    # The same seed: K only enters the compliant model, so rigid filters are bit-identical —
    # and so not sent again: the server names them in "same" and the page keeps its traces.
    for f in ("nipf", "nspf"):
        assert f"{f}/rigid" in b["same"] and f"{f}/rigid" not in b["conf"]
        assert f"{f}/compliant" not in b["same"]
    ref = run_config(RunConfig.from_dict({**r2["config"], "params": {**r2["config"]["params"], "steps": 300}}))
    for f in ("nipf", "nspf"):
        np.testing.assert_allclose(a["conf"][f"{f}/rigid"], _conf(ref, f"{f}/rigid"), rtol=0, atol=CONF_TOL)
        np.testing.assert_allclose(b["conf"][f"{f}/compliant"], _conf(ref, f"{f}/compliant"), rtol=0, atol=CONF_TOL)
    assert "*common" in b["same"] and b["true_x"] == [], "K changes no truth: it is not sent again"
    assert any(a["conf"][f"{f}/compliant"] != b["conf"][f"{f}/compliant"] for f in ("nipf", "nspf"))
    # "Within a fraction of a second" for the default size: 1.5 s on a quiet machine; on a loaded one
    # no more than three times the baseline (the change also builds the engine) plus half a second.
    assert latency < max(1.5, 3 * base + 0.5), f"parameter change took {latency:.3f} s to reach the page ({base:.3f})"


def _bconf(page: Page, gen: int, until_row: int, timeout: float = 30.0) -> tuple[dict[str, list[Any]], set[str]]:
    """The baselines' confidence lanes of run ``gen`` (``bconf`` of its steps) up to ``until_row``,
    and the names the server found unchanged (``same``)."""
    lanes: dict[str, list[Any]] = {}
    same: set[str] = set()
    deadline = time.monotonic() + timeout
    n = 0
    while n < until_row:
        m = page.recv(max(0.01, deadline - time.monotonic()))
        if m["type"] != "steps" or m["gen"] != gen:
            continue
        assert m["start"] == n
        same.update(m.get("same", []))
        for name, v in m["bconf"].items():
            lanes.setdefault(name, []).extend(v)
        n = m["start"] + m["count"]
    return lanes, same


def test_the_baselines_stream_beside_the_filters_with_their_metrics_and_scores(page: Page) -> None:
    run = page.run
    names = [b["name"] for b in run["baselines"]]
    assert names == run["config"]["baselines"] == ["position", "force", "cusum", "imm"]
    assert [b["binary"] for b in run["baselines"]] == [True, True, True, False]
    page.send(type="end")
    lanes, _ = _bconf(page, run["gen"], 500)
    metrics = page.wait("metrics", row=500)
    ref = run_config(RunConfig.from_dict(run["config"]))
    doc = json.loads(json.dumps(ref.to_json(), allow_nan=False))  # as REST and csfilter run give it
    # Each lane as sent is the engine's trial 0, rounded as the filters' confidence is (4 decimals).
    for name in names:
        np.testing.assert_allclose(
            np.asarray(lanes[name], float), np.round(_conf(ref, name), 4), rtol=0, atol=1e-12, err_msg=name
        )
    # The metrics table has a row per baseline: the result's metrics (those the page shows).
    for name in names:
        assert metrics["table"][name] and all(v == doc["metrics"][name][k] for k, v in metrics["table"][name].items())
    # Every lane's scores so far, at the end the result's: the ROC over the grid, the operating
    # point, the reliability diagram and the Brier decomposition.
    assert set(metrics["scores"]) == set(doc["scores"]) == {*(p["name"] for p in run["pairs"]), *names}
    for lane, s in doc["scores"].items():
        sent = metrics["scores"][lane]
        assert sent["roc"] == {k: s["roc"][k] for k in ("thresholds", "recall", "false_rate")}, lane
        assert sent["reliability"] == s["reliability"] and sent["brier"] == s["brier"], lane
        op = s["at_false_rate"]
        assert sent["at_false_rate"] == (None if op is None else {k: op[k] for k in sent["at_false_rate"]}), lane
        assert sent["threshold"] == s["threshold"] and sent["events"] == s["events"], lane
    # A change that no baseline reads (K enters only the compliant model) does not resend their lanes.
    page.send(type="config", config={**run["config"], "params": {**run["config"]["params"], "stiffness": 3e4}})
    r2 = page.wait("run")
    again, same = _bconf(page, r2["gen"], 500)
    assert set(names) <= same and not again, (same, list(again))


def test_a_config_chooses_the_baselines_the_session_runs(page: Page) -> None:
    """A loaded config file (or ``csfilter run``'s) may name the detectors and give their settings:
    the session runs those, and only their lanes are sent."""
    cfg = {**page.run["config"], "baselines": ["imm", "position"], "baseline_params": {"position": {"distance": 0.002}}}
    page.send(type="config", config=cfg)
    run = page.wait("run")
    assert run["config"]["baselines"] == ["imm", "position"] and [b["name"] for b in run["baselines"]] == [
        "imm",
        "position",
    ]
    page.send(type="step", n=50)
    lanes, _ = _bconf(page, run["gen"], 50)
    assert sorted(lanes) == ["imm", "position"]
    page.send(type="config", config={**cfg, "baselines": []})
    run = page.wait("run")
    assert run["baselines"] == []


def test_invalid_values_are_rejected_with_a_clear_message_and_change_nothing(page: Page, live_server: Server) -> None:
    before = httpx.get(f"{live_server.url}/api/live/sessions/{page.sid}/config", headers=page.owner).json()
    cases = [
        ({"params": {"stiffness": 1e7}}, "params.stiffness", "unstable"),
        ({"params": {"damping": 5000.0}}, "params.damping", "unstable"),
        ({"params": {"obs_noise": -1.0}}, "params.obs_noise", "allowed range"),
        ({"params": {"particles": 10_000_000}}, "params.particles", "live dashboard"),
        ({"filters": []}, "filters", "non-empty"),
        ({"params": {"nonsense": 1}}, "params.nonsense", "unknown parameter"),
    ]
    page_keys = ("preset", "params", "filters", "models", "seed", "trials")
    for bad, path, words in cases:
        # What a page sends: its whole config, with one bad field.
        cfg = {k: before[k] for k in page_keys}
        cfg = {
            **cfg,
            **{k: v for k, v in bad.items() if k != "params"},
            "params": {**cfg["params"], **bad.get("params", {})},
        }
        page.send(type="config", config=cfg)
        m = page.wait("invalid")
        assert m["applied"] is False, "nothing else changed, so nothing is applied"
        msgs = {e["path"]: e["message"] for e in m["errors"]}
        assert path in msgs and words in msgs[path], (cfg, msgs)
    page.send(type="speed", value=-3)
    assert page.wait("invalid")["errors"][0]["path"] == "speed"
    after = httpx.get(f"{live_server.url}/api/live/sessions/{page.sid}/config", headers=page.owner).json()
    assert after == before


def test_a_refused_field_blocks_only_itself(page: Page, live_server: Server) -> None:
    """An unstable K with other changes in the same message: the others are applied, K keeps its
    old value and is reported; what the server runs is what the answer says it runs."""
    page.send(type="config", config={"models": ["rigid", "compliant"], "params": {"stiffness": 5e6}})
    m = page.wait("invalid")
    assert [e["path"] for e in m["errors"]] == ["params.stiffness"] and m["applied"] is True
    run = page.wait("run")
    assert run["config"]["models"] == ["rigid", "compliant"] and run["config"]["params"]["stiffness"] == 1e4
    page.send(
        type="config",
        config={"filters": ["nipf", "fspf"], "models": ["rigid"], "params": {"stiffness": 5e6, "input_noise": 2.0}},
    )
    m = page.wait("invalid")
    assert [e["path"] for e in m["errors"]] == ["params.stiffness"] and m["applied"] is True
    run = page.wait("run")
    cfg = httpx.get(f"{live_server.url}/api/live/sessions/{page.sid}/config", headers=page.owner).json()
    assert cfg == run["config"] == m["config"]
    assert cfg["filters"] == ["nipf", "fspf"] and cfg["models"] == ["rigid"]
    assert cfg["params"]["input_noise"] == 2.0 and cfg["params"]["stiffness"] == 1e4


def test_exports_are_accepted_by_the_cli_and_the_rest_api(page: Page, live_server: Server, tmp_path: Any) -> None:
    from csfilter.cli import main as cli_main

    page.send(
        type="config",
        config={"filters": ["sir", "fspf"], "models": ["compliant"], "seed": 7, "params": {"ft_bias": 0.5}},
    )
    page.wait("run")
    base = f"{live_server.url}/api/live/sessions/{page.sid}"
    cfg = httpx.get(f"{base}/config", headers=page.owner).json()
    assert cfg["seed"] == 7 and cfg["params"]["ft_bias"] == 0.5 and cfg["filters"] == ["sir", "fspf"]
    assert RunConfig.from_dict(cfg).to_dict() == cfg
    path = tmp_path / "config.json"
    path.write_text(json.dumps(cfg))
    out = tmp_path / "result.json"
    assert cli_main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    cli_result = json.loads(out.read_text())
    rest = httpx.post(f"{live_server.url}/api/runs", json=cfg, timeout=60)
    assert rest.status_code in (200, 202), rest.text
    if rest.status_code == 202:  # accepted, but the worker was busy (or still starting): poll, as a client does
        link = live_server.url + rest.json()["links"]["result"]
        rest = wait_for(
            lambda: (r := httpx.get(link, timeout=30)).status_code == 200 and r,
            timeout=60,
            every=0.2,
            what="the REST run's result",
        )
    exported = httpx.get(f"{base}/result.json", params={"token": page.control}, timeout=60)  # as the page's link
    assert exported.status_code == 200 and "attachment" in exported.headers["content-disposition"]
    doc = exported.json()
    assert doc["config"] == cfg
    # Same config, same seed: the dashboard export, the CLI and REST give the same numbers.
    for other in (cli_result, rest.json()):
        assert other["traces"]["single"] == doc["traces"]["single"]
    csv = httpx.get(f"{base}/result.csv", headers=page.owner, timeout=60)
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    header = csv.text.splitlines()[0].split(",")
    assert "sir/compliant:confidence" in header and len(csv.text.splitlines()) == 1 + cfg["params"]["steps"]


def test_reconnect_resumes_the_session_with_its_data(live_server: Server) -> None:
    a = Page(live_server)
    a.send(type="step", n=120)
    a.wait("state", row=120)
    sid, control = a.sid, a.control
    a.close()
    stranger = Page(live_server, session=sid)  # its id is not enough to take it
    assert stranger.sid != sid and stranger.hello["reason"] == "denied"
    stranger.close()
    b = Page(live_server, session=sid, control=control)
    try:
        assert b.sid == sid and b.hello["resumed"]
        data = b.collect(b.run["gen"], 120)
        assert len(data["time"]) == 120
        # A second tab asking for a session another tab holds gets its own.
        c = Page(live_server, session=sid, control=control)
        assert c.sid != sid
        c.close()
    finally:
        b.close()


def test_closed_tabs_are_cleaned_up_and_sessions_are_capped(live_server: Server) -> None:
    m = live_server.manager
    wait_for(lambda: not m.sessions, timeout=10, what="earlier sessions to be reaped")
    pages = [Page(live_server) for _ in range(m.settings.max_sessions)]
    assert len(m.sessions) == m.settings.max_sessions
    from websockets.sync.client import connect

    with connect(live_server.url.replace("http", "ws") + "/api/live/ws", open_timeout=10) as ws:
        msg = json.loads(ws.recv(timeout=10))
    assert msg["type"] == "busy" and "CSFILTER_LIVE_MAX_SESSIONS" in msg["message"] and msg["retry_s"] > 0
    listed = httpx.get(f"{live_server.url}/api/live/sessions").json()
    assert listed["count"] == m.settings.max_sessions and listed["limit"] == m.settings.max_sessions
    for p in pages:
        p.close()
    # grace_s = 1 s in the test server; the reaper runs every 0.2 s.
    wait_for(lambda: not m.sessions, timeout=10, what="closed tabs' sessions to be dropped")
    assert (
        httpx.get(f"{live_server.url}/api/live/sessions/{pages[0].sid}/config", headers=pages[0].owner).status_code
        == 404
    )


def test_idle_sessions_are_dropped(live_server: Server) -> None:
    p = Page(live_server)
    sess = live_server.manager.get(p.sid)
    assert sess is not None
    sess.last_seen -= live_server.manager.settings.idle_s + 1  # as if silent for longer than idle_s
    m = p.wait("fatal", timeout=10)
    assert "idle" in m["message"]
    wait_for(lambda: p.sid not in live_server.manager.sessions, timeout=5, what="the idle session to go")
    p.close()


@pytest.mark.timed
def test_playback_speed_is_respected(page: Page) -> None:
    page.send(type="speed", value=0.05)
    page.wait("state", speed=0.05)
    page.send(type="play")
    t0 = time.monotonic()
    time.sleep(1.0)
    page.send(type="pause")
    st = page.wait("state", playing=False)
    elapsed = time.monotonic() - t0
    # 0.05× real time at dt = 2 ms is 25 steps per second: an upper bound (a slow machine only
    # lags) with one frame of slack.
    assert 1 <= st["row"] <= 25 * elapsed + 2


def test_memory_stays_bounded_over_many_changes(page: Page, live_server: Server) -> None:
    import gc
    import tracemalloc

    sess = live_server.manager.get(page.sid)
    assert sess is not None
    cfg: dict[str, Any] = {"filters": ["nipf"], "models": ["rigid", "compliant"], "params": {"particles": 20_000}}

    def change(seed: int) -> None:
        page.send(type="config", config={**cfg, "seed": seed})
        page.wait("run", timeout=30)
        page.wait("state", timeout=30)

    tracemalloc.start()
    try:
        for seed in range(5):
            change(seed)
        gc.collect()
        before = tracemalloc.get_traced_memory()[0]
        for seed in range(5, 30):
            change(seed)
        gc.collect()
        after = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    # One run of this size holds ~2 MB of particle state (2 pairs × 20 000 × 6 arrays × 8 B);
    # keeping the 25 superseded runs would add ~50 MB. Allow 6 MB of unrelated churn (other
    # threads of the server allocate meanwhile).
    assert after - before < 6 << 20, f"memory grew by {(after - before) / 2**20:.1f} MiB over 25 changes"
    assert sess.describe()["bytes"] < 4 << 20
