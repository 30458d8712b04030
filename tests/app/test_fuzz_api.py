"""Property-based fuzzing of ``POST /api/runs`` against a real uvicorn server (hypothesis).

Whatever the body — arbitrary JSON values of any depth, unicode keys including lone surrogates
(sent as ``\\udXXX`` escapes, the only way JSON text can carry them), NaN and infinities, huge
integers, duplicate keys, configs that are almost right, bytes that are not JSON at all — and
whatever CSV log is uploaded (any line endings, quotes, empty or over-long cells, too few or too
many columns, non-UTF-8 bytes), the answer is never a 5xx: a 4xx is the documented JSON naming
what was wrong, and the server answers ``/api/schema`` on the same pooled connection afterwards.

Bounded: a fixed number of examples (JSON 220, CSV 120), each with a deadline; the server refuses
any run above 2e6 particle-steps, so an accidentally valid config computes in milliseconds.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from datetime import timedelta
from typing import Any

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from server_util import shared_server, wait_for_workers

from csfilter.params import _RUN_KEYS, FILTER_NAMES, MODEL_NAMES, PRESETS, SCHEMA, TRACE_LEVELS

pytestmark = pytest.mark.server

ENV = {
    "CSFILTER_WORKERS": "1",
    "CSFILTER_SMALL_WORKERS": "0",
    "CSFILTER_MAX_WORK": "2e6",
    "CSFILTER_MAX_UPLOAD_BYTES": "2M",
}  # as test_api_hardening.py: the two share one server
FUZZ = settings(
    deadline=timedelta(seconds=20),
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large],
)
JSON_EXAMPLES, CSV_EXAMPLES = 220, 120


@pytest.fixture(scope="module")
def client(request: pytest.FixtureRequest) -> Iterator[httpx.Client]:
    s = shared_server(request.config, ENV)
    with httpx.Client(base_url=s.url, timeout=60) as c:
        wait_for_workers(c)
        yield c
        print(f"\nfuzzed POST /api/runs, answers by status: {dict(sorted(STATUSES.items()))}")
        assert "Traceback" not in s.log(), s.log()[-5000:]


# --------------------------------------------------------------------------- strategies
any_char = st.characters(exclude_categories=())  # every code point, lone surrogates included
names = st.sampled_from([*_RUN_KEYS, *(s.name for s in SCHEMA), *FILTER_NAMES, *MODEL_NAMES, *PRESETS, *TRACE_LEVELS])
keys = names | st.text(any_char, max_size=12)
scalars = (
    st.none()
    | st.booleans()
    | st.floats()
    | names
    | st.text(any_char, max_size=20)
    | st.integers()
    | st.integers(min_value=-(10**400), max_value=10**400)
)
values = st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=5) | st.dictionaries(keys, inner, max_size=5), max_leaves=25
)
numbers = st.floats() | st.integers(min_value=-(10**12), max_value=10**12) | st.integers(0, 3)
near_valid = st.fixed_dictionaries(
    {},
    optional={
        "preset": st.sampled_from(list(PRESETS)) | values,
        "params": st.dictionaries(st.sampled_from([s.name for s in SCHEMA]) | keys, numbers | values, max_size=6)
        | values,
        "filters": st.lists(st.sampled_from(FILTER_NAMES) | values, max_size=3) | values,
        "models": st.lists(st.sampled_from(MODEL_NAMES), min_size=1, max_size=2) | values,
        "trials": st.integers(1, 3) | values,
        "seed": st.integers(0, 2**64) | values,
        "kalman": st.booleans() | values,
        "traces": st.sampled_from(TRACE_LEVELS) | values,
    },
)


def dumps(v: Any) -> str:
    """JSON text with NaN/Infinity literals and \\udXXX escapes for lone surrogates."""
    return json.dumps(v, ensure_ascii=True, allow_nan=True)


@st.composite
def with_duplicates(draw: st.DrawFn) -> str:
    pairs = draw(st.lists(st.tuples(names, values), min_size=1, max_size=6))
    pairs += draw(st.lists(st.sampled_from(pairs), max_size=3))
    return "{" + ",".join(f"{dumps(k)}:{dumps(v)}" for k, v in pairs) + "}"


@st.composite
def deeply_nested(draw: st.DrawFn) -> str:
    depth = draw(st.integers(1, 3000))
    inner = "[" * depth + draw(st.sampled_from(["", "1", "NaN", '"\\ud800"', "{}"])) + "]" * depth
    return '{"params": {"mass": ' + inner + "}}"


json_bodies = st.one_of(
    values.map(dumps),
    near_valid.map(dumps),
    with_duplicates(),
    deeply_nested(),
    st.binary(max_size=200).map(lambda b: b.decode("latin-1")),  # not JSON, not even text
    st.text(any_char, max_size=100).map(lambda t: dumps(t)[1:-1]),  # fragments of JSON text
)


STATUSES: Counter[int] = Counter()


def check_answer(client: httpx.Client, r: httpx.Response) -> None:
    STATUSES[r.status_code] += 1
    assert r.status_code < 500, (r.status_code, r.text[:2000])
    if r.status_code >= 400:
        assert r.headers["content-type"].startswith("application/json"), r.headers
        detail = r.json()["detail"]
        if r.status_code in (413, 422):
            assert isinstance(detail, list) and detail, detail
            assert all({"loc", "field", "msg"} <= set(d) and d["loc"][0] == "body" for d in detail), detail
            assert len(detail) <= 51
    else:
        assert r.status_code in (200, 202), r.status_code
    assert client.get("/api/schema").status_code == 200  # healthy, on the same pooled connection


@settings(FUZZ, max_examples=JSON_EXAMPLES)
@given(body=json_bodies)
def test_any_json_body_is_answered_without_a_5xx(client: httpx.Client, body: str) -> None:
    raw = body.encode("utf-8", "surrogatepass")  # a raw lone surrogate, where one got in, as invalid UTF-8
    check_answer(client, client.post("/api/runs", content=raw, headers={"content-type": "application/json"}))


# --------------------------------------------------------------------------- CSV uploads
cells = (
    st.floats(allow_nan=True).map(repr)
    | st.integers(-5, 5).map(str)
    | st.sampled_from(["", " ", "x", "1e999", "true", "0", "1", '"1"', '"', "#", "nan"])
    | st.text(any_char, max_size=8)
)
headers = st.sampled_from(
    [
        "time,position,force",
        "time,position,force,contact",
        "Time, Position ,FORCE",
        "position,time,force",
        "t,pos,f",
        "",
        "#comment",
    ]
) | st.text(any_char, max_size=20)


@st.composite
def csv_logs(draw: st.DrawFn) -> bytes:
    newline = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    width = draw(st.integers(1, 5))
    rows = draw(st.lists(st.lists(cells, min_size=width, max_size=width + draw(st.integers(0, 1))), max_size=12))
    if draw(st.booleans()):  # a well-formed start, so the loader gets past the header
        rows = [[f"{i * 0.002:.3f}", "0.0", "1.0"] for i in range(draw(st.integers(0, 5)))] + rows
    if draw(st.integers(0, 9)) == 0:
        rows.append(["0.1", "1" * draw(st.sampled_from([131_072, 131_073, 200_000])), "1"])
    text = newline.join([draw(headers), *(",".join(r) for r in rows)]) + draw(st.sampled_from(["", newline]))
    data = text.encode("utf-8", "surrogatepass")
    if draw(st.integers(0, 9)) == 0:
        data += draw(st.binary(min_size=1, max_size=20))  # bytes that may not be UTF-8
    return data


@settings(FUZZ, max_examples=CSV_EXAMPLES)
@given(log=csv_logs(), config=st.none() | near_valid.map(dumps) | values.map(dumps))
def test_any_csv_upload_is_answered_without_a_5xx(client: httpx.Client, log: bytes, config: str | None) -> None:
    data = {} if config is None else {"config": config.encode("utf-8", "surrogatepass")}
    r = client.post("/api/runs", files={"log": ("log.csv", log, "text/csv")}, data=data)  # type: ignore[arg-type]
    check_answer(client, r)
