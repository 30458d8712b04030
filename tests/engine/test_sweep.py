"""The engine side of sweeps (csfilter.sweep), in this process: grid expansion, cell keys, the
cache, the tidy table (CSV, Parquet) and the figures, each checked against an independent
reference — the library's own run of each cell's config, numpy's ranges, the table itself."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import csfilter
from csfilter import sweep as S
from csfilter.metrics import METRICS, summarize
from csfilter.params import ConfigError, RunConfig

BASE = {
    "preset": "physical-like",
    "filters": ["nipf", "sir"],
    "models": ["rigid"],
    "trials": 3,
    "kalman": True,
    "params": {"steps": 120, "particles": 40},
}
GRID = {
    "name": "t",
    "base": BASE,
    "grid": {"input_noise": {"log": [0.25, 4], "num": 3}, "ft_bias": [0, 1.5], "seed": [0, 1]},
}


def library_record(cfg: RunConfig) -> dict[str, Any]:
    """The reference: csfilter.run of the config, through JSON as a record is stored."""
    return json.loads(json.dumps(csfilter.run(cfg.replace(traces="none")).to_json(), allow_nan=False))


def strip(rec: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in rec.items() if k not in ("elapsed_s", "cell_s")}


def test_grid_expands_ranges_and_lists_in_order_last_axis_fastest() -> None:
    g = S.parse_grid(GRID)
    assert [a.name for a in g.axes] == ["input_noise", "ft_bias", "seed"]
    assert g.axes[0].values == (0.25, 1.0, 4.0)
    wide = S.parse_grid({"grid": {"input_noise": {"log": [0.25, 4], "num": 5}, "ft_bias": {"lin": [0, 1], "num": 4}}})
    assert wide.axes[0].values == (0.25, 0.5, 1.0, 2.0, 4.0)  # numpy's geomspace gives 1.9999999999999996
    np.testing.assert_allclose(wide.axes[1].values, np.linspace(0, 1, 4), rtol=1e-12)
    assert g.axes[1].values == (0.0, 1.5) and g.axes[2].values == (0, 1)
    assert len(g.cells) == 12
    assert [(c.coords["input_noise"], c.coords["ft_bias"], c.coords["seed"]) for c in g.cells[:3]] == [
        (0.25, 0.0, 0),
        (0.25, 0.0, 1),
        (0.25, 1.5, 0),
    ]
    for c in g.cells:  # each cell is the base with its coordinates set, traces off
        want = RunConfig.from_dict(
            {
                **BASE,
                "seed": c.coords["seed"],
                "traces": "none",
                "params": {**BASE["params"], "input_noise": c.coords["input_noise"], "ft_bias": c.coords["ft_bias"]},
            }
        )
        assert c.config == want and c.key == S.cell_key(want)
    assert g.work == 12 * 40 * 120 * 3 * 2


def test_filters_models_trials_and_whole_number_fields_as_axes() -> None:
    g = S.parse_grid(
        {
            "base": {"params": {"steps": 10}},
            "grid": {
                "filters": ["nipf", ["sir", "fspf"]],
                "models": ["rigid"],
                "trials": [1, 2],
                "particles": {"log": [10, 1000], "num": 3},
            },
        }
    )
    assert g.axes[0].values == (("nipf",), ("sir", "fspf"))
    assert g.axes[3].values == (10, 100, 1000) and all(isinstance(v, int) for v in g.axes[3].values)
    c = g.cells[-1]
    assert c.config.filters == ("sir", "fspf") and c.config.trials == 2 and c.config.params.particles == 1000
    with pytest.raises(ConfigError) as e:  # rounding must not silently merge values
        S.parse_grid({"grid": {"particles": {"lin": [10, 11], "num": 5}}})
    assert any(p.startswith("grid.particles[") and "twice" in m for p, m in e.value.errors)


def test_cell_key_is_the_full_config_and_nothing_else() -> None:
    a = RunConfig.from_dict({"params": {"stiffness": 2e4}, "seed": 3, "traces": "none"})
    same = RunConfig.from_dict({"seed": 3, "traces": "none", "params": {"stiffness": 20000}})
    assert S.cell_key(a) == S.cell_key(same)
    keys = {
        S.cell_key(a.replace(**ch))
        for ch in (
            {"seed": 4},
            {"trials": 2},
            {"params": {"stiffness": 2.0001e4}},
            {"params": {"mass": 2.5}},
            {"filters": ["nipf"]},
        )
    }
    assert len(keys) == 5 and S.cell_key(a) not in keys


@pytest.mark.parametrize(
    ("doc", "path", "text"),
    [
        ({"grid": {"stiffnes": [1]}}, "grid.stiffnes", "unknown field"),
        ({"grid": {"stiffness": {"log": [0, 10], "num": 3}}}, "grid.stiffness.log", "both ends > 0"),
        ({"grid": {"stiffness": {"lin": [1, 2]}}}, "grid.stiffness.num", "whole number"),
        ({"grid": {"stiffness": {"lin": [1, 2], "num": 2, "step": 1}}}, "grid.stiffness", "a range is"),
        ({"grid": {"stiffness": []}}, "grid.stiffness", "non-empty list"),
        ({"grid": {"stiffness": [1e4, "stiff"]}}, "grid.stiffness[1]", "finite number"),
        ({"grid": {"filters": ["nipf", "ekf"]}}, "grid.filters[1]", "'ekf'"),
        ({"grid": {"seed": [1, 1]}}, "grid.seed[1]", "twice"),
        ({"grid": {"stiffness": [1e3, 1e9]}}, "grid.stiffness", "in the cell stiffness=1e+09"),
        ({"base": {"params": {"mass": -1}}, "grid": {"seed": [0]}}, "base.params.mass", "allowed range"),
        ({"base": [], "grid": {"seed": [0]}}, "base", "expected an object"),
        ({"grid": {}}, "grid", "non-empty object"),
        ({"grid": {"seed": [0]}, "cells": 3}, "cells", "unknown field"),
        ({"grid": {"seed": {"lin": [0, 999], "num": 1000}, "trials": [1, 2]}}, "grid", "the limit is 1000"),
    ],
)
def test_bad_grids_name_the_field_and_what_is_allowed(doc: dict[str, Any], path: str, text: str) -> None:
    with pytest.raises(ConfigError) as e:
        S.parse_grid(doc, max_cells=1000)
    assert any(p == path and text in m for p, m in e.value.errors), e.value.errors


class Counting:
    """The local executor, counting what it runs."""

    def __init__(self) -> None:
        self.ran: list[str] = []

    def __call__(self, cells: Sequence[S.Cell]) -> Iterator[tuple[S.Cell, dict[str, Any] | BaseException]]:
        for c in cells:
            self.ran.append(c.key)
        yield from S.run_locally(cells)


def test_records_are_the_library_runs_and_the_cache_makes_reruns_free(tmp_path: Path) -> None:
    g = S.parse_grid(GRID)
    cache = S.CellCache(tmp_path)
    first = Counting()
    out = S.run_cells(g.cells, execute=first, cache=cache)
    assert out.complete and out.computed == 12 and out.cached == 0 and len(first.ran) == 12
    for c, rec in zip(g.cells, out.records, strict=True):
        assert rec is not None and rec["key"] == c.key
        assert strip(rec) == strip(library_record(c.config)) | {"key": c.key, "particle_steps": c.work}
    assert sorted(cache.keys()) == sorted(c.key for c in g.cells)
    assert not list(cache.dir.glob("*.tmp")) and not list(cache.dir.glob(".*"))
    again = Counting()
    out2 = S.run_cells(g.cells, execute=again, cache=cache)
    assert again.ran == [] and out2.cached == 12 and out2.records == out.records
    # an entry that is not a whole record of its cell (a crash mid-write elsewhere, a hand edit) is recomputed
    cache.path(g.cells[0].key).write_text('{"key": "')
    cache.path(g.cells[1].key).write_text(json.dumps({**out.records[1], "config": g.cells[2].config.to_dict()}))
    third = Counting()
    out3 = S.run_cells(g.cells, execute=third, cache=cache)
    assert sorted(third.ran) == sorted([g.cells[0].key, g.cells[1].key]) and out3.records[0] == {
        **out.records[0],
        "elapsed_s": out3.records[0]["elapsed_s"],
        "cell_s": out3.records[0]["cell_s"],
    }


def test_result_from_record_round_trips_every_value(tmp_path: Path) -> None:
    cfg = RunConfig.from_dict({**BASE, "traces": "none", "seed": 5})
    rec = S.run_cell(cfg)
    back = S.result_from_record(rec).to_json()
    assert {k: back[k] for k in back} == {k: rec[k] for k in back}


def test_result_from_record_keeps_the_wall_motion_and_the_warnings() -> None:
    # a moving-map run (wall_motion auto) whose narrow prior the posterior piles against: the record
    # holds the evidences and choice and a warning, and the result rebuilt from it holds them too
    params = {**BASE["params"], "steps": 300, "wall_motion": "auto", "wall_prior": "uniform"}
    params |= {"wall_prior_lo": 0.021, "wall_prior_hi": 0.03}  # the true wall is at 0.02 m
    cfg = RunConfig.from_dict({**BASE, "traces": "none", "wall": "estimated", "params": params})
    rec = S.run_cell(cfg)
    assert rec["wall_motion"] and rec["warnings"]
    back = S.result_from_record(rec).to_json()
    assert set(back) == set(rec) - {"key", "particle_steps", "cell_s"}
    assert back["wall_motion"] == rec["wall_motion"] and back["warnings"] == rec["warnings"]


def test_tidy_table_csv_and_parquet_hold_the_summaries_of_each_cell(tmp_path: Path) -> None:
    g = S.parse_grid(GRID)
    out = S.run_cells(g.cells)
    rows = S.table(g, out.records)
    cols = S.table_columns(g)
    assert len(rows) == 12 * (3 + 4)  # two filters, the Kalman filter and the four baseline detectors per cell
    assert cols[:7] == ["cell", "input_noise", "ft_bias", "filter", "model", "trials", "seed"]
    ref = library_record(g.cells[7].config)
    for pair in ("nipf/rigid", "sir/rigid"):
        row = next(r for r in rows if r["cell"] == 7 and f"{r['filter']}/{r['model']}" == pair)
        for metric in METRICS:
            arr = np.array([math.nan if v is None else v for v in ref["per_trial"][pair][metric]])
            want = summarize(arr)
            assert {s: row[f"{metric}_{s}"] for s in S.STATS} == want, (pair, metric)
    cusum = next(r for r in rows if r["cell"] == 7 and r["filter"] == "cusum")  # a baseline's row, by its name
    assert cusum["model"] is None
    for metric in ("touch_recall", "brier", "state_accuracy"):
        arr = np.array([math.nan if v is None else v for v in ref["per_trial"]["cusum"][metric]])
        assert {s: cusum[f"{metric}_{s}"] for s in S.STATS} == summarize(arr), metric
    kal = next(r for r in rows if r["cell"] == 7 and r["filter"] == "kalman")
    assert kal["model"] is None and kal["detection_delay_mean"] is None and kal["rmse_pos_pre_mean"] is not None
    text = S.write_csv(rows, cols, tmp_path / "t.csv")
    back = list(csv.DictReader(io.StringIO(text)))
    assert (tmp_path / "t.csv").read_text() == text and len(back) == len(rows)
    for r, b in zip(rows, back, strict=True):
        for c in cols:
            v = r[c]
            assert b[c] == ("" if v is None else repr(v) if isinstance(v, float) else str(v)), c
            if isinstance(v, float):
                assert float(b[c]) == v  # floats are exact in the CSV
    pq = pytest.importorskip("pyarrow.parquet")
    assert S.write_parquet(rows, cols, tmp_path / "t.parquet")
    table = pq.read_table(tmp_path / "t.parquet").to_pylist()
    assert [list(t) for t in table] == [cols] * len(rows)
    assert table == [{c: r[c] for c in cols} for r in rows]


def test_figures_draw_the_table_means_averaged_over_seeds() -> None:
    g = S.parse_grid(GRID)
    rows = S.table(g, S.run_cells(g.cells).records)
    figs = dict(S.figures(g, rows, metrics=["post_confidence", "rmse_pos_pre"]))
    assert set(figs) == {"heatmap_post_confidence", "heatmap_rmse_pos_pre"}
    heat = figs["heatmap_rmse_pos_pre"]
    traces = [t for t in heat.data if t.type == "heatmap"]
    # NIPF, SIR, Kalman (RMSE is a Kalman metric too) and the baselines that track (position, IMM)
    assert len(traces) == 5
    nipf = traces[0]
    for iy, yv in enumerate(g.axes[1].values):
        for ix, xv in enumerate(g.axes[0].values):
            vals = [
                r["rmse_pos_pre_mean"]
                for r in rows
                if r["filter"] == "nipf"
                and g.cells[r["cell"]].coords["input_noise"] == xv
                and g.cells[r["cell"]].coords["ft_bias"] == yv
            ]
            assert len(vals) == 2 and nipf.z[iy][ix] == pytest.approx(np.mean(vals), rel=1e-12)
    # no Kalman confidence; the two filters and the four baseline detectors
    assert len([t for t in figs["heatmap_post_confidence"].data if t.type == "heatmap"]) == 6
    line = dict(S.figures(g, rows, metrics=["post_confidence"], x="input_noise", y=None))
    assert set(line) == {"lines_post_confidence"}
    names = [t.name for t in line["lines_post_confidence"].data]
    # the baselines by their short labels, the dashboard's legend's (csfilter.style.LABELS)
    lanes = ["NIPF (rigid)", "SIR (rigid)", "position thr.", "force thr.", "CUSUM", "IMM"]
    assert names == [f"{f}, ft_bias={b:g}" for b in (0, 1.5) for f in lanes]
    with pytest.raises(ConfigError):
        S.figures(g, rows, x="seed")


def test_a_field_of_names_is_drawn_as_lines_over_its_values() -> None:
    # a sweep over presets (the MuJoCo worlds beside the closed form): csfilter sweep's own figures
    # draw lines over the presets as categories, each point the table's mean (over seeds)
    doc = {
        "name": "presets",
        "base": {**BASE, "trials": 2, "kalman": False, "baselines": ["position"]},
        "grid": {"preset": ["virtual", "mujoco-palm"], "seed": [0, 1]},
    }
    g = S.parse_grid(doc)
    rows = S.table(g, S.run_cells(g.cells).records)
    line = dict(S.figures(g, rows, metrics=["state_accuracy"]))["lines_state_accuracy"]
    assert line.layout.xaxis.type == "category"
    for trace, f in zip(line.data, ["nipf", "sir", "position"], strict=True):
        assert list(trace.x) == ["virtual", "mujoco-palm"]
        for preset, y in zip(trace.x, trace.y, strict=True):
            want = [
                r["state_accuracy_mean"]
                for r in rows
                if r["filter"] == f and g.cells[r["cell"]].coords["preset"] == preset
            ]
            assert len(want) == 2 and y == pytest.approx(np.mean(want), rel=1e-12)
    with pytest.raises(ConfigError, match="numeric"):  # a heatmap needs two numeric fields
        S.figures(
            S.parse_grid({**doc, "grid": {**doc["grid"], "input_noise": [0.5, 1]}}), rows, x="preset", y="input_noise"
        )


def test_an_estimated_wall_puts_the_map_metrics_in_the_table() -> None:
    # a grid whose base estimates the wall: every row holds the map metrics of the library's own
    # estimated-wall run of its cell, and a figure draws them; a known-wall grid has no such columns.
    from csfilter.metrics import MAP_METRICS

    doc = {
        "name": "map",
        "base": {**BASE, "kalman": False, "wall": "estimated", "params": {**BASE["params"], "wall_prior_std": 0.004}},
        "grid": {"input_noise": [0.5, 2.0], "wall_prior_mean": [0.05, 0.056]},
    }
    g = S.parse_grid(doc)
    assert all(c.config.estimates_wall for c in g.cells)
    assert S.table_metrics(g) == (*METRICS, *MAP_METRICS)
    assert S.table_metrics(S.parse_grid(GRID)) == tuple(METRICS)
    rows = S.table(g, S.run_cells(g.cells).records)
    assert set(S.table_columns(g)) == set(rows[0])
    ref = library_record(g.cells[3].config)
    for r in (r for r in rows if r["cell"] == 3 and r["model"] is not None):  # the filters (detectors map nothing)
        per = ref["per_trial"][f"{r['filter']}/{r['model']}"]
        for m in ("wall_estimate", "wall_error", "wall_cover90"):
            want = summarize(np.array([math.nan if v is None else v for v in per[m]]))
            assert {s: r[f"{m}_{s}"] for s in S.STATS} == want, m
    figs = dict(S.figures(g, rows, metrics=["wall_error"]))
    heat = [t for t in figs["heatmap_wall_error"].data if t.type == "heatmap"]
    assert len(heat) == 2  # NIPF, SIR
    for iy, yv in enumerate(g.axes[1].values):
        for ix, xv in enumerate(g.axes[0].values):
            want = next(
                r["wall_error_mean"]
                for r in rows
                if r["filter"] == "nipf" and g.cells[r["cell"]].coords == {"input_noise": xv, "wall_prior_mean": yv}
            )
            assert heat[0].z[iy][ix] == want
    with pytest.raises(ConfigError, match="unknown metric 'wall_error'"):
        S.figures(S.parse_grid(GRID), rows, metrics=["wall_error"])


def test_a_cell_that_keeps_its_traces_gives_the_runs_own_arrays_and_is_not_cached(tmp_path: Path) -> None:
    cfg = RunConfig.from_dict({**BASE, "traces": "summary", "seed": 2, "wall": "estimated"})
    cells = S.cells_from_configs([cfg], keep_traces=True, count_distinct=True)
    assert cells[0].keep_traces and cells[0].config == cfg
    cache = S.CellCache(tmp_path)
    out = S.run_cells(cells, cache=cache)
    assert cache.keys() == []  # arrays, not JSON: never written to the cache
    back = S.result_from_record(out.records[0])  # type: ignore[arg-type]
    ref = csfilter.run(cfg)
    assert back.traces.keys() == ref.traces.keys() and back.traces["fields"] == ref.traces["fields"]
    for part in ("single", "stats"):
        for name, a in ref.traces[part].items():
            np.testing.assert_array_equal(back.traces[part][name], a, err_msg=f"{part} {name}")
    np.testing.assert_array_equal(
        back.trace("nipf/rigid", "wall_mean", "mean"), ref.trace("nipf/rigid", "wall_mean", "mean")
    )
    assert {k: v for k, v in back.to_json().items() if k != "elapsed_s"} == {
        k: v for k, v in ref.to_json().items() if k != "elapsed_s"
    }
    # SIR's diversity at the onset, recorded with the cell, is the reproduction's own count
    from csfilter.paper.experiments import run_experiment

    exp = run_experiment("x", cfg)
    rec = out.records[0]
    assert rec is not None
    for pair, d in rec["distinct_at_onset"].items():
        assert d["distinct"] == exp.per_trial[pair]["distinct_at_onset"].tolist()
        assert d["lineages"] == exp.per_trial[pair]["lineages_at_onset"].tolist()
