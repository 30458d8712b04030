"""A :class:`RunConfig` field is one declaration: a field declared here, in a config class made in
the test (``run_field`` in the class body, as ``csfilter/runconfig.py`` declares its own), is
validated by ``from_dict``, written by ``to_dict``, in the REST request schema the app serves
(``/openapi.json``) and refused there with its path, and in the dashboard's control list (the
``run`` list of ``/api/schema``, from which ``static/controls.js`` builds the controls it has no
control of its own for, featured ones among the main controls). Nothing else is edited.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
import threading
from collections.abc import Iterator

import httpx
import pytest
from conftest_web import free_port, wait_for

from csfilter import runconfig
from csfilter.params import ConfigError
from csfilter.runconfig import RunConfig, run_field

PLAIN = RunConfig  # the class as csfilter declares it (the fixture rebinds the name RunConfig everywhere)


@dataclasses.dataclass(frozen=True)
class WarmedConfig(RunConfig):
    warmup: int = run_field(
        0, "steps simulated before the filters start (a toy field of this test)", "int", lo=0, hi=50, featured=True
    )


@pytest.fixture
def declared(monkeypatch: pytest.MonkeyPatch) -> Iterator[type[RunConfig]]:
    """Every module's ``RunConfig`` is the class with the extra field, as if it were declared in
    csfilter/runconfig.py (undone after the test)."""
    for module in list(sys.modules.values()):
        if module is not None and vars(module).get("RunConfig") is PLAIN:
            monkeypatch.setattr(module, "RunConfig", WarmedConfig)
    assert runconfig.RunConfig is WarmedConfig
    yield WarmedConfig


def test_the_declared_field_is_validated_and_written(declared: type[RunConfig]) -> None:
    cfg = declared.from_dict({"warmup": 7, "trials": 2})
    assert cfg.warmup == 7 and cfg.trials == 2
    assert cfg.to_dict()["warmup"] == 7
    assert declared.from_dict(cfg.to_dict()) == cfg
    assert declared.from_dict({}).warmup == 0
    with pytest.raises(ConfigError) as e:
        declared.from_dict({"warmup": 51})
    assert e.value.errors == [("warmup", "got 51; expected a whole number in [0, 50]")]
    with pytest.raises(ConfigError) as e:
        declared.from_dict({"warmup": "3"})
    assert [p for p, _ in e.value.errors] == ["warmup"]
    # the class without it still refuses it, naming it as unknown
    with pytest.raises(ConfigError) as e:
        PLAIN.from_dict({"warmup": 1})
    assert e.value.errors[0][0] == "warmup" and "unknown field" in e.value.errors[0][1]


@contextlib.contextmanager
def _client() -> Iterator[httpx.Client]:
    """A server of an app made now (from the config class as it is now), on 127.0.0.1, in this process."""
    import uvicorn

    from app.main import create_app

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="test-run-field", daemon=True)
    thread.start()
    try:
        wait_for(lambda: server.started or not thread.is_alive(), timeout=60, what="the server to start")
        assert thread.is_alive(), "the server stopped at its start"
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30) as client:
            wait_for(lambda: client.get("/api/schema").status_code == 200, timeout=120, what="the app to be ready")
            yield client
    finally:
        server.should_exit = True
        thread.join(timeout=20)


@pytest.mark.server
def test_the_declared_field_is_in_the_served_rest_schema_and_the_dashboards_controls(
    declared: type[RunConfig], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(os.environ, "CSFILTER_WORKERS", "1")
    with _client() as client:
        doc = client.get("/openapi.json").json()
        body = doc["paths"]["/api/runs"]["post"]["requestBody"]["content"]["application/json"]["schema"]
        warmup = body["properties"]["warmup"]
        assert (warmup["type"], warmup["minimum"], warmup["maximum"], warmup["default"]) == ("integer", 0, 50, 0)
        assert "toy field of this test" in warmup["description"]
        assert set(body["properties"]) == set(declared().to_dict())

        refused = client.post("/api/runs", json={"warmup": 99})
        assert refused.status_code == 422, refused.text
        assert any("warmup" in str(err.get("loc", err.get("path", ""))) for err in refused.json()["detail"]), (
            refused.json()
        )

        schema = client.get("/api/schema").json()
        run = {f["name"]: f for f in schema["run"]}
        assert run["warmup"]["control"] == "number" and run["warmup"]["featured"] is True
        assert (run["warmup"]["lo"], run["warmup"]["hi"], run["warmup"]["default"]) == (0, 50, 0)
        # the page's own controls (filters, seed, …) are not built twice; the featured parameters
        # come from their declarations too
        assert run["filters"]["control"] == "page" and run["kalman"]["control"] == "none"
        featured = [s["name"] for s in schema["params"] if s["featured"]]
        assert "particles" in featured and "mass" not in featured

    # the app made without the field serves the schema without it
    monkeypatch.undo()
    with _client() as client:
        schema = client.get("/api/schema").json()
        assert "warmup" not in {f["name"] for f in schema["run"]}
        doc = client.get("/openapi.json").json()
        body = doc["paths"]["/api/runs"]["post"]["requestBody"]["content"]["application/json"]["schema"]
        assert "warmup" not in body["properties"]
