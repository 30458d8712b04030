"""``GET /api/lessons`` and ``GET /api/lessons/{id}``: the lessons of ``lessons/`` (app.lessons,
docs/lessons.md) for the dashboard's Present mode, each answer checked against its response model.

A lesson file is read again when it changes (a teacher may add one while the server runs); a file
that does not follow docs/lessons.md is listed under ``invalid`` with every problem, not served.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel, ConfigDict, Field

from .. import lessons as L

__all__ = ["router"]

router = APIRouter(tags=["lessons"])
_FORBID = ConfigDict(extra="forbid")


class Claim(BaseModel):
    model_config = _FORBID
    quantity: str
    pair: str | None = None
    op: Literal["<", "<=", ">", ">="]
    value: float | None = None
    than: dict[str, Any] | None = None
    at: int | dict[str, Any] | None = None
    why: str | None = None
    text: str = Field(description="the claim in words")


class StepOut(BaseModel):
    model_config = _FORBID
    title: str
    config: dict[str, Any] = Field(description="the dashboard config the step runs (as the page sends it)")
    at: int | dict[str, Any] = Field(description='a row, or {"event": "contact", "offset": k}')
    row: int = Field(ge=1, description="the moment as a row of the run")
    chart: Literal[L.CHARTS]  # type: ignore[valid-type]
    pair: str | None = None
    stage: int | None = Field(default=None, ge=1, le=3)
    look: str
    question: str
    claims: list[Claim]


class LessonOut(BaseModel):
    model_config = _FORBID
    id: str
    title: str
    summary: str
    steps: list[StepOut]


class LessonBrief(BaseModel):
    model_config = _FORBID
    id: str
    title: str
    summary: str
    steps: int


class Invalid(BaseModel):
    model_config = _FORBID
    file: str
    problems: list[str]


class LessonList(BaseModel):
    model_config = _FORBID
    lessons: list[LessonBrief]
    invalid: list[Invalid]


_lock = threading.Lock()
_cache: dict[Path, tuple[float, L.Lesson | L.LessonError]] = {}


def _load_all() -> tuple[dict[str, L.Lesson], list[L.LessonError]]:
    good: dict[str, L.Lesson] = {}
    bad: list[L.LessonError] = []
    with _lock:
        files = sorted(L.LESSONS_DIR.glob("*.json"))
        for p in set(_cache) - set(files):
            del _cache[p]
        for p in files:
            mtime = p.stat().st_mtime
            hit = _cache.get(p)
            if hit is None or hit[0] != mtime:
                try:
                    item: L.Lesson | L.LessonError = L.load_lesson(p)
                except L.LessonError as e:
                    item = e
                _cache[p] = hit = (mtime, item)
            if isinstance(hit[1], L.LessonError):
                bad.append(hit[1])
            else:
                good[hit[1].id] = hit[1]
    return good, bad


def lesson(lesson_id: str) -> L.Lesson | None:
    """The lesson ``lesson_id`` as the server serves it (None if there is none)."""
    return _load_all()[0].get(lesson_id)


@router.get("/lessons", response_model=LessonList, summary="The lessons a lecturer can step through")
def list_lessons() -> dict[str, Any]:
    good, bad = _load_all()
    return {
        "lessons": [{"id": x.id, "title": x.title, "summary": x.summary, "steps": len(x.steps)} for x in good.values()],
        "invalid": [{"file": e.where, "problems": e.problems} for e in bad],
    }


@router.get("/lessons/{lesson_id}", response_model=LessonOut, summary="One lesson, its moments resolved to rows")
def get_lesson(lesson_id: str) -> dict[str, Any]:
    x = lesson(lesson_id)
    if x is None:
        raise HTTPException(404, f"no lesson {lesson_id!r}; GET /api/lessons lists them")
    return x.to_json()
