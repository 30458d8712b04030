"""Lessons (app.lessons, lessons/*.json, docs/lessons.md): every shipped lesson loads, every claim
it makes holds on the engine's own run of its step's config, a claim the run contradicts is
reported, a malformed lesson is refused with the problem and its place, and the API serves them."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
from fastapi import HTTPException

from app import lessons as L
from app.api import lessons as api
from csfilter.runner import run

LESSONS = L.load_lessons()


def test_at_least_six_lessons_ship_each_with_steps_and_questions() -> None:
    assert len(LESSONS) >= 6, sorted(LESSONS)
    for les in LESSONS.values():
        assert les.steps
        for st in les.steps:
            assert st.question.strip().endswith("?"), (les.id, st.title)
            assert st.claims


@pytest.mark.parametrize("lesson_id", sorted(LESSONS))
def test_every_claim_holds_on_the_engines_run_of_the_steps_config(lesson_id: str) -> None:
    for k, st in enumerate(LESSONS[lesson_id].steps):
        result = run(st.run_config)  # the engine itself, the config the dashboard runs for this step
        assert result.config == st.run_config
        for r in L.check_step(st, result):
            assert r["ok"], (
                f"{lesson_id} step {k + 1} (row {r['row']}): {r['claim']}: measured {r['measured']!r} against {r['against']!r}"
            )


def test_a_claim_the_run_contradicts_is_reported() -> None:
    st = LESSONS["biased-sensor"].steps[2]
    result = run(st.run_config)
    flipped = {"<": ">=", "<=": ">", ">": "<=", ">=": "<"}
    bad = dataclasses.replace(st, claims=[{**c, "op": flipped[c["op"]]} for c in st.claims])
    got = L.check_step(bad, result)
    assert [r["ok"] for r in got] == [False] * len(st.claims)
    # the measured numbers are the engine's: the mapped wall is over 5 mm off with a 1 N bias
    assert got[0]["measured"] == pytest.approx(
        abs(result.trace("nipf/rigid", "wall_q50")[got[0]["row"] - 1] - 0.05) * 1e3
    )


def test_a_moment_at_contact_is_the_first_row_truly_in_contact() -> None:
    st = LESSONS["sir-collapse"].steps[1]  # at contact + 5
    contact = run(st.run_config).traces["truth"]["true_contact"]
    first = next(i for i, c in enumerate(contact) if c)
    assert st.row() == first + 5


def _base() -> dict[str, Any]:
    return json.loads((L.LESSONS_DIR / "state-noise.json").read_text(encoding="utf-8"))


@pytest.mark.parametrize(
    ("change", "says"),
    [
        (lambda d: d["steps"][0].update(colour="red"), "steps[0]: unknown key(s) colour"),
        (
            lambda d: d["steps"][0]["claims"][0].update(quantity="speed"),
            "steps[0].claims[0].quantity: got 'speed'; allowed: ess,",
        ),
        (
            lambda d: d["steps"][0]["claims"][0].update(pair="fspf/rigid"),
            "steps[0].claims[0].pair: got 'fspf/rigid'; the step's config runs sir/rigid, nspf/rigid",
        ),
        (lambda d: d["steps"][0].update(at=900), "steps[0]: the moment is row 900, outside the run's rows 1 … 500"),
        (
            lambda d: d["steps"][0].update(at={"event": "lift-off"}),
            'steps[0].at: expected {"event": "contact", "offset": k}',
        ),
        (lambda d: d["steps"][0]["config"].update(params={"particles": -3}), "steps[0].config.params.particles"),
        (lambda d: d["steps"][0].update(chart="pie"), "steps[0].chart: got 'pie'; allowed: conf,"),
        (lambda d: d["steps"][0].update(claims=[]), "steps[0].claims: expected a non-empty list"),
        (lambda d: d["steps"][0]["claims"][0].pop("than"), "steps[0].claims[0]: give exactly one of value"),
        (lambda d: d.pop("title"), "lesson.title: expected a non-empty string"),
        (lambda d: d["steps"][1]["config"].update(params={"wall": 2.0}), "steps[1]: the run never touches the wall"),
    ],
)
def test_a_malformed_lesson_is_refused_with_the_problem_and_its_place(change: Any, says: str) -> None:
    d = _base()
    change(d)
    with pytest.raises(L.LessonError) as e:
        L.parse_lesson(d, "state-noise.json")
    assert any(says in p for p in e.value.problems), e.value.problems
    assert str(e.value).startswith("state-noise.json: ")


def test_a_file_is_named_by_its_id_and_must_be_json(tmp_path: Path) -> None:
    p = tmp_path / "other.json"
    p.write_text(json.dumps(_base()), encoding="utf-8")
    with pytest.raises(L.LessonError, match="must equal the file's name"):
        L.load_lesson(p)
    p.write_text("{ not json", encoding="utf-8")
    with pytest.raises(L.LessonError, match=r"not JSON: .* line 1"):
        L.load_lesson(p)


def test_the_api_serves_the_lessons_with_their_rows_and_lists_a_broken_file(tmp_path: Path, monkeypatch: Any) -> None:
    # the routes' own functions, their answers checked by the routes' response models (the HTTP
    # path itself is the browser test's: the page fetches them)
    body = api.LessonList.model_validate(api.list_lessons()).model_dump()
    assert [x["id"] for x in body["lessons"]] == sorted(LESSONS) and body["invalid"] == []
    one = api.LessonOut.model_validate(api.get_lesson("state-noise")).model_dump()
    assert [s["row"] for s in one["steps"]] == [s.row() for s in LESSONS["state-noise"].steps]
    assert one["steps"][1]["claims"][0]["text"] == "nspf/rigid: confidence < 0.5"
    with pytest.raises(HTTPException) as e:
        api.get_lesson("nosuch")
    assert e.value.status_code == 404
    # a teacher's new file is read while the server runs; a broken one is listed with its problems
    for f in L.LESSONS_DIR.glob("*.json"):
        (tmp_path / f.name).write_text(f.read_text(encoding="utf-8"), encoding="utf-8")
    bad = copy.deepcopy(_base())
    bad["id"] = "broken"
    bad["steps"][0]["chart"] = "pie"
    (tmp_path / "broken.json").write_text(json.dumps(bad), encoding="utf-8")
    monkeypatch.setattr(L, "LESSONS_DIR", tmp_path)
    body = api.list_lessons()
    assert [x["file"] for x in body["invalid"]] == ["broken.json"]
    assert "steps[0].chart: got 'pie'" in body["invalid"][0]["problems"][0]
    assert len(body["lessons"]) == len(LESSONS)


def test_the_checker_command_passes_on_the_shipped_lessons(capsys: Any) -> None:
    assert L.main([]) == 0
    assert "all claims hold" in capsys.readouterr().out


def test_the_guide_lists_every_quantity_and_every_shipped_lesson() -> None:
    doc = (L.LESSONS_DIR.parent / "docs" / "lessons.md").read_text(encoding="utf-8")
    for q in L.QUANTITIES:
        assert f"| `{q}` |" in doc, q
    for lid in LESSONS:
        assert f"| `{lid}` |" in doc, lid
