"""Lessons: short guided sequences of runs a lecturer steps through in Present mode.

A lesson is a JSON file of ``lessons/`` (documented in docs/lessons.md): a title, a summary and
steps. Each step is a dashboard config (the same ``{preset, params, filters, models, seed, wall}``
the page sends), a moment of the run (a row, or ``{"event": "contact", "offset": k}``: k rows
after the first row truly in contact), the chart to show, what to look at, a question for the
class, and *claims*: what the run shows at that moment, in numbers, each checked against the
engine by ``python -m app.lessons check`` and the tests (so a lesson cannot say what the run does
not show).

A claim compares one quantity of one filter/model pair (or of the truth) at the step's moment
(or its own ``at``) with a number (``value``) or with the same quantity of another pair times a
factor (``than``: ``{"pair", "times"}``). Quantities: see :data:`QUANTITIES`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from csfilter.params import ConfigError, RunConfig

from .live.config import parse_page_config
from .settings import LiveSettings

__all__ = [
    "LESSONS_DIR",
    "QUANTITIES",
    "Lesson",
    "LessonError",
    "Step",
    "check_step",
    "load_lesson",
    "load_lessons",
]

LESSONS_DIR = Path(__file__).resolve().parent.parent / "lessons"
CHARTS = ("conf", "track", "ess", "vel", "force", "map", "hist")  # the Present mode's charts (static/index.html)
OPS = {"<": lambda a, b: a < b, "<=": lambda a, b: a <= b, ">": lambda a, b: a > b, ">=": lambda a, b: a >= b}
# Each quantity: what it means (docs/lessons.md lists them) and whether it needs a pair.
QUANTITIES: dict[str, str] = {
    "ess": "effective sample size / N before resampling (0 … 1)",
    "unique": "lineages: starting particles that still have a descendant (a count; for SIR, distinct particles)",
    "spread_mm": "the cloud's weighted standard deviation of position, mm",
    "position_mm": "the estimated position (weighted mean), mm",
    "position_error_mm": "|estimated − true position|, mm",
    "confidence": "contact confidence: the weight of particles in contact (0 … 1)",
    "resamples": "how many steps resampled, from the start up to the moment",
    "wall_mm": "the wall posterior's median, mm (wall: estimated)",
    "wall_q05_mm": "the wall posterior's 5 % quantile, mm (wall: estimated)",
    "wall_q95_mm": "the wall posterior's 95 % quantile, mm (wall: estimated)",
    "wall_std_mm": "the wall posterior's standard deviation, mm (wall: estimated)",
    "wall_error_mm": "|wall posterior's median − true wall|, mm (wall: estimated)",
    "true_position_mm": "the true palm position, mm (no pair)",
    "true_contact": "1 if the true palm touches the wall, else 0 (no pair)",
}
TRUTH_ONLY = ("true_position_mm", "true_contact")
STEP_KEYS = ("title", "config", "at", "chart", "pair", "stage", "look", "question", "claims")
LESSON_KEYS = ("id", "title", "summary", "steps")


class LessonError(ValueError):
    """A lesson file that does not follow docs/lessons.md: every problem, each with its place."""

    def __init__(self, where: str, problems: list[str]):
        self.where, self.problems = where, problems
        super().__init__(f"{where}: " + "; ".join(problems))


@dataclass(frozen=True)
class Step:
    title: str
    config: dict[str, Any]
    at: int | dict[str, Any]
    chart: str
    look: str
    question: str
    claims: list[dict[str, Any]]
    pair: str | None = None
    stage: int | None = None
    run_config: RunConfig = field(repr=False, compare=False, default=None)  # type: ignore[assignment]

    def row(self) -> int:
        """The moment as a row of the run (1 … steps), resolved once (a contact moment simulates the truth)."""
        got = self.__dict__.get("_row")
        if got is None:
            got = resolve_moment(self.at, self.run_config)
            object.__setattr__(self, "_row", got)
        return int(got)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "title": self.title,
            "config": self.config,
            "at": self.at,
            "row": self.row(),
            "chart": self.chart,
            "look": self.look,
            "question": self.question,
            "claims": [{**c, "text": claim_text(c)} for c in self.claims],
        }
        if self.pair is not None:
            out["pair"] = self.pair
        if self.stage is not None:
            out["stage"] = self.stage
        return out


@dataclass(frozen=True)
class Lesson:
    id: str
    title: str
    summary: str
    steps: list[Step]

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "title": self.title, "summary": self.summary, "steps": [s.to_json() for s in self.steps]}


def _onset_row(cfg: RunConfig) -> int | None:
    from csfilter.scenario import simulate

    on = simulate(cfg.params, 1, cfg.seed).onset_row
    return None if on is None else max(1, int(on))


def resolve_moment(at: int | dict[str, Any], cfg: RunConfig) -> int:
    """The row ``at`` names in the run of ``cfg``; raises ValueError when the run has no such moment."""
    steps = cfg.params.steps
    if isinstance(at, int):
        row = at
    else:
        on = _onset_row(cfg)
        if on is None:
            raise ValueError("the run never touches the wall: it has no moment 'contact'")
        row = on + int(at.get("offset", 0))
    if not 1 <= row <= steps:
        raise ValueError(f"the moment is row {row}, outside the run's rows 1 … {steps}")
    return row


def _check_moment(at: Any, path: str, errs: list[str]) -> None:
    if isinstance(at, bool) or not isinstance(at, (int, dict)):
        errs.append(f'{path}: expected a row (an integer ≥ 1) or {{"event": "contact", "offset": k}}, got {at!r}')
    elif isinstance(at, int):
        if at < 1:
            errs.append(f"{path}: a row is ≥ 1, got {at}")
    else:
        extra = sorted(set(at) - {"event", "offset"})
        if extra or at.get("event") != "contact":
            errs.append(f'{path}: expected {{"event": "contact", "offset": k}}, got {json.dumps(at)}')
        off = at.get("offset", 0)
        if isinstance(off, bool) or not isinstance(off, int):
            errs.append(f"{path}.offset: expected an integer, got {off!r}")


def _check_claim(c: Any, path: str, pairs: list[str], errs: list[str]) -> None:
    if not isinstance(c, dict):
        errs.append(f"{path}: expected an object, got {type(c).__name__}")
        return
    extra = sorted(set(c) - {"quantity", "pair", "op", "value", "than", "at", "why"})
    if extra:
        errs.append(f"{path}: unknown key(s) {', '.join(extra)}; allowed: quantity, pair, op, value, than, at, why")
    q = c.get("quantity")
    if q not in QUANTITIES:
        errs.append(f"{path}.quantity: got {q!r}; allowed: {', '.join(QUANTITIES)}")
    if q not in TRUTH_ONLY and c.get("pair") not in pairs:
        errs.append(f"{path}.pair: got {c.get('pair')!r}; the step's config runs {', '.join(pairs)}")
    if c.get("op") not in OPS:
        errs.append(f"{path}.op: got {c.get('op')!r}; allowed: {', '.join(OPS)}")
    has_v, has_t = "value" in c, "than" in c
    if has_v == has_t:
        errs.append(f"{path}: give exactly one of value (a number) and than ({{pair, times}})")
    if has_v and (isinstance(c["value"], bool) or not isinstance(c["value"], (int, float))):
        errs.append(f"{path}.value: expected a number, got {c['value']!r}")
    if has_t:
        t = c["than"]
        if (
            not isinstance(t, dict)
            or t.get("pair") not in pairs
            or isinstance(t.get("times", 1), bool)
            or not isinstance(t.get("times", 1), (int, float))
        ):
            errs.append(f'{path}.than: expected {{"pair": one of {", ".join(pairs)}, "times": a number}}, got {t!r}')
    if "at" in c:
        _check_moment(c["at"], f"{path}.at", errs)


def _str(d: dict[str, Any], k: str, path: str, errs: list[str]) -> str:
    v = d.get(k)
    if not isinstance(v, str) or not v.strip():
        errs.append(f"{path}.{k}: expected a non-empty string, got {v!r}")
        return ""
    return v


def parse_lesson(data: Any, where: str, settings: LiveSettings | None = None) -> Lesson:
    """A :class:`Lesson` from the JSON ``data``; raises :class:`LessonError` with every problem."""
    s = settings or LiveSettings()
    errs: list[str] = []
    if not isinstance(data, dict):
        raise LessonError(where, [f"expected a JSON object, got {type(data).__name__}"])
    extra = sorted(set(data) - set(LESSON_KEYS))
    if extra:
        errs.append(f"unknown key(s) {', '.join(extra)}; allowed: {', '.join(LESSON_KEYS)}")
    lid = _str(data, "id", "lesson", errs)
    if lid and not all(ch.isalnum() or ch in "-_" for ch in lid):
        errs.append(f"lesson.id: letters, digits, - and _ only, got {lid!r}")
    title, summary = _str(data, "title", "lesson", errs), _str(data, "summary", "lesson", errs)
    raw = data.get("steps")
    if not isinstance(raw, list) or not raw:
        errs.append("lesson.steps: expected a non-empty list of steps")
        raw = []
    steps: list[Step] = []
    for i, st in enumerate(raw):
        p = f"steps[{i}]"
        if not isinstance(st, dict):
            errs.append(f"{p}: expected an object, got {type(st).__name__}")
            continue
        extra = sorted(set(st) - set(STEP_KEYS))
        if extra:
            errs.append(f"{p}: unknown key(s) {', '.join(extra)}; allowed: {', '.join(STEP_KEYS)}")
        texts = {k: _str(st, k, p, errs) for k in ("title", "look", "question")}
        conf = st.get("config", {})
        cfg: RunConfig | None = None
        try:
            cfg = parse_page_config(conf, s)
        except ConfigError as e:
            errs += [f"{p}.config.{path}: {msg}" for path, msg in e.errors]
        pairs = [f"{f}/{m}" for f in cfg.filters for m in cfg.models] if cfg is not None else []
        at = st.get("at")
        _check_moment(at, f"{p}.at", errs)
        chart = st.get("chart", "conf")
        if chart not in CHARTS:
            errs.append(f"{p}.chart: got {chart!r}; allowed: {', '.join(CHARTS)}")
        pair = st.get("pair")
        if pair is not None and pair not in pairs:
            errs.append(f"{p}.pair: got {pair!r}; the step's config runs {', '.join(pairs)}")
        stage = st.get("stage")
        if stage is not None and (isinstance(stage, bool) or stage not in (1, 2, 3)):
            errs.append(f"{p}.stage: 1 (predict), 2 (weight) or 3 (resample), got {stage!r}")
        claims = st.get("claims")
        if not isinstance(claims, list) or not claims:
            errs.append(f"{p}.claims: expected a non-empty list: every step says what the run shows, in numbers")
            claims = []
        for j, c in enumerate(claims):
            _check_claim(c, f"{p}.claims[{j}]", pairs, errs)
        if cfg is not None and not errs:
            assert isinstance(at, (int, dict))  # checked above
            step = Step(**texts, config=conf, at=at, chart=chart, claims=claims, pair=pair, stage=stage, run_config=cfg)
            try:
                step.row()
                for c in claims:
                    if "at" in c:
                        resolve_moment(c["at"], cfg)
            except ValueError as e:
                errs.append(f"{p}: {e}")
            steps.append(step)
    if errs:
        raise LessonError(where, errs)
    return Lesson(id=lid, title=title, summary=summary, steps=steps)


def load_lesson(path: Path, settings: LiveSettings | None = None) -> Lesson:
    where = path.name
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise LessonError(where, [f"cannot read: {e}"]) from None
    except json.JSONDecodeError as e:
        raise LessonError(where, [f"not JSON: {e.msg} at line {e.lineno}, column {e.colno}"]) from None
    lesson = parse_lesson(data, where, settings)
    if lesson.id != path.stem:
        raise LessonError(where, [f"lesson.id {lesson.id!r} must equal the file's name ({path.stem!r})"])
    return lesson


def load_lessons(folder: Path = LESSONS_DIR, settings: LiveSettings | None = None) -> dict[str, Lesson]:
    """Every lesson of ``folder`` by id, in the files' order; raises :class:`LessonError` for the first bad file."""
    return {les.id: les for les in (load_lesson(p, settings) for p in sorted(folder.glob("*.json")))}


# ------------------------------------------------------------------ claims against the engine
def quantity(result: Any, name: str, pair: str | None, row: int) -> float:
    """Quantity ``name`` of ``pair`` at ``row`` (1 … steps) of a :class:`csfilter.runner.RunResult`."""
    i = row - 1
    truth = result.traces["truth"]
    if name == "true_position_mm":
        return float(truth["true_x"][row]) * 1e3
    if name == "true_contact":
        return float(bool(truth["true_contact"][row]))
    assert pair is not None

    def tr(f: str) -> Any:
        return result.trace(pair, f)

    if name == "ess":
        return float(tr("ess")[i]) / float(result.config.params.particles)
    if name == "unique":
        return float(tr("unique")[i])
    if name == "spread_mm":
        return float(tr("std_x")[i]) * 1e3
    if name == "position_mm":
        return float(tr("mean_x")[i]) * 1e3
    if name == "position_error_mm":
        return abs(float(tr("mean_x")[i]) - float(truth["true_x"][row])) * 1e3
    if name == "confidence":
        return float(tr("confidence")[i])
    if name == "resamples":
        return float(np.sum(tr("resampled")[:row] > 0.5))
    if name == "wall_error_mm":
        return abs(float(tr("wall_q50")[i]) - float(result.config.params.wall)) * 1e3
    key = {"wall_mm": "wall_q50", "wall_q05_mm": "wall_q05", "wall_q95_mm": "wall_q95", "wall_std_mm": "wall_std"}[name]
    return float(tr(key)[i]) * 1e3


def claim_text(c: dict[str, Any]) -> str:
    """The claim in words, as the page shows it."""
    who = "" if c["quantity"] in TRUTH_ONLY else f"{c['pair']}: "
    rhs = f"{c['value']:g}" if "value" in c else f"{c['than'].get('times', 1):g} × {c['than']['pair']}'s"
    at = "" if "at" not in c else f" (at {json.dumps(c['at'])})"
    return f"{who}{c['quantity']} {c['op']} {rhs}{at}"


def check_step(step: Step, result: Any | None = None) -> list[dict[str, Any]]:
    """Every claim of ``step`` measured on the engine's run of its config (``result``: that run,
    or None to run it): ``{claim, measured, against, ok}`` each."""
    if result is None:
        from csfilter.runner import run

        result = run(step.run_config)
    out = []
    for c in step.claims:
        row = resolve_moment(c["at"], step.run_config) if "at" in c else step.row()
        got = quantity(result, c["quantity"], c.get("pair"), row)
        if "value" in c:
            ref = float(c["value"])
        else:
            ref = float(c["than"].get("times", 1)) * quantity(result, c["quantity"], c["than"]["pair"], row)
        ok = math.isfinite(got) and math.isfinite(ref) and OPS[c["op"]](got, ref)
        out.append({"claim": claim_text(c), "row": row, "measured": got, "against": ref, "ok": bool(ok)})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m app.lessons", description="Check lessons: load each file and measure every claim."
    )
    ap.add_argument("files", nargs="*", type=Path, help="lesson files (default: every lesson of lessons/)")
    a = ap.parse_args(argv)
    files = a.files or sorted(LESSONS_DIR.glob("*.json"))
    bad = 0
    for f in files:
        try:
            les = load_lesson(f)
        except LessonError as e:
            print(f"{e.where}: invalid", *(f"  - {p}" for p in e.problems), sep="\n")
            bad += 1
            continue
        print(f"{les.id}: {les.title}")
        for k, st in enumerate(les.steps):
            for r in check_step(st):
                bad += not r["ok"]
                mark = "ok " if r["ok"] else "NO "
                print(f"  step {k + 1} row {r['row']}: {mark} {r['claim']} (measured {r['measured']:.6g})")
    print("all claims hold" if bad == 0 else f"{bad} problem(s)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
