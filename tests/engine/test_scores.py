"""The scores (csfilter.scores): the compiled event matcher against the per-event metrics' own
matcher, the ROC at a lane's own threshold against the metrics the accumulator reports, the
reliability diagram and the Brier decomposition against hand-worked values and its identities,
and properties of the ROC over random traces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from csfilter.metrics import EventMatcher
from csfilter.params import RunConfig
from csfilter.runner import Stepper, pair_name
from csfilter.scores import (
    FALSE_ALARM_BUDGET,
    RELIABILITY_BINS,
    EventCounter,
    Scorer,
    brier_decomposition,
    confidence_grid,
    event_f1,
    operating_point,
)


def _reference(detected: np.ndarray, truth: np.ndarray, window: int, rows: np.ndarray) -> dict[str, np.ndarray]:
    """EventMatcher (the per-event metrics' matcher) on one threshold's detected state (T, S)."""
    trials = detected.shape[0]
    out = {}
    prev_t = np.concatenate([[False], truth[:-1]])
    prev_d = np.concatenate([np.zeros((trials, 1), bool), detected[:, :-1]], axis=1)
    for name, ev, cr in (
        ("touch", truth & ~prev_t, detected & ~prev_d),
        ("lift", ~truth & prev_t, ~detected & prev_d),
    ):
        m = EventMatcher(trials, window)
        m.add(rows[ev], [rows[c] for c in cr], [truth[c] for c in cr])
        out[name] = m
    return out


@st.composite
def _traces(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, int, list[int]]:
    s = draw(st.integers(2, 60))
    trials = draw(st.integers(1, 3))
    g = draw(st.integers(1, 4))
    truth = np.array(draw(st.lists(st.booleans(), min_size=s, max_size=s)))
    flips = draw(st.floats(0.05, 0.6))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    # detected states that follow the truth with random errors: both matches and false crossings
    noise = rng.random((trials, s, g)) < flips
    detected = truth[None, :, None] ^ noise
    window = draw(st.sampled_from([0, 1, 2, 5]))
    cuts = sorted(set(draw(st.lists(st.integers(1, s - 1), max_size=4))))
    return detected, truth, window, cuts


@settings(max_examples=300, deadline=None)
@given(_traces())
def test_the_compiled_matcher_counts_what_the_event_matcher_counts(case: tuple) -> None:
    detected, truth, window, cuts = case
    trials, s, g = detected.shape
    rows = np.arange(1, s + 1, dtype=np.int64)
    counter = EventCounter(trials, g, window)
    for a, b in zip([0, *cuts], [*cuts, s], strict=True):  # any split into blocks
        counter.update(rows[a:b], detected[:, a:b], truth[a:b])
    c = counter.counts()
    for j in range(g):
        ref = _reference(detected[:, :, j], truth, window, rows)
        for t, name in enumerate(("touch", "lift")):
            r = ref[name].result(1.0)
            matched = np.array([len(d) for d in ref[name].delays])
            assert counter.events[t] == int(r["events"][0])
            np.testing.assert_array_equal(c["matched"][:, j, t], matched)
            np.testing.assert_array_equal(c["crossings"][:, j, t], ref[name].crossings)
            np.testing.assert_array_equal(c["delay_rows"][:, j, t], [sum(d) for d in ref[name].delays])
            np.testing.assert_array_equal(c["false_out"][:, j, t], r["false_out"])
            np.testing.assert_array_equal(c["false_in"][:, j, t], r["false_in"])
    hits = c["row_hits"]
    np.testing.assert_array_equal(hits[..., 1], (detected & truth[None, :, None]).sum(axis=1))
    np.testing.assert_array_equal(hits[..., 0], (detected & ~truth[None, :, None]).sum(axis=1))


def test_event_f1_pools_both_types_and_counts_nothing_as_perfect() -> None:
    # one trial, window 1: a touch at row 3 (matched at row 4), a lift at row 7 (missed), a false
    # touch-down at row 9: 2·1 / (2 events + 3 crossings)
    truth = np.array([0, 0, 1, 1, 1, 1, 0, 0, 0, 0], bool)
    det = np.array([0, 0, 0, 1, 1, 1, 1, 1, 0, 1], bool)
    c = EventCounter(1, 2, 1, dt=0.5)
    c.update(np.arange(1, 11), np.stack([det, np.zeros(10, bool)], axis=-1)[None], truth)
    f1, false = event_f1(c)
    # crossings: rise at 4 (touch, matched), fall at 9 (lift, 2 rows late: unmatched, out of contact),
    # rise at 10 (false touch): 2·1/(2 + 3); the never-firing lane: 0 of 2 events
    assert f1[0] == pytest.approx(2 / 5) and f1[1] == 0.0
    # false alarms: the false touch-down at 10 (out of contact) = 1 in 10 rows of 0.5 s
    assert false[0] == pytest.approx(1 / 5.0) and false[1] == 0.0
    empty = EventCounter(1, 1, 1)
    empty.update(np.arange(1, 4), np.zeros((1, 3, 1), bool), np.zeros(3, bool))
    assert event_f1(empty)[0][0] == 1.0


# --------------------------------------------------------------------------- the ROC against the metrics
@pytest.fixture(scope="module")
def run_virtual() -> tuple[RunConfig, object]:
    cfg = RunConfig.from_dict(
        {"preset": "physical-like-bouncing", "trials": 3, "seed": 2, "filters": ["nipf", "sir"], "traces": "none"}
    )
    return cfg, Stepper(cfg).run()


ROC_VS_METRICS = {
    "touch_recall": "touch_recall",
    "lift_recall": "lift_recall",
    "touch_precision": "touch_precision",
    "lift_precision": "lift_precision",
    "touch_delay": "touch_delay_mean",
    "lift_delay": "lift_delay_mean",
    "false_touch_rate": "false_touch_rate",
    "false_lift_rate": "false_lift_rate",
}


def test_the_roc_at_each_lane_s_own_threshold_is_what_the_metrics_report(run_virtual: tuple) -> None:
    # every filter pair (at the detection threshold) and every baseline (at its tuned value): the
    # ROC's per-trial values equal the accumulator's per-event metrics; the bouncing world has
    # several touch-downs and lift-offs, so all of them are defined
    _cfg, res = run_virtual
    lanes = {pair_name(p): m for p, m in res.metrics.items()} | res.baseline_metrics
    assert set(lanes) == set(res.scores) and len(res.baseline_metrics) == 4
    for name, metrics in lanes.items():
        sc = res.scores[name]
        j = sc["roc"]["thresholds"].index(sc["threshold"]["used"])
        for roc_key, metric in ROC_VS_METRICS.items():
            mean = np.nanmean(metrics[metric]) if np.isfinite(metrics[metric]).any() else None
            got = sc["roc"][roc_key][j]
            if mean is None:
                assert got is None, (name, roc_key)
            else:
                assert got == pytest.approx(float(mean), rel=1e-12, abs=1e-15), (name, roc_key)
        assert sc["events"]["touch"] >= 2 and sc["events"]["lift"] >= 2


def test_the_pooled_brier_is_the_metrics_brier(run_virtual: tuple) -> None:
    _cfg, res = run_virtual
    lanes = {pair_name(p): m for p, m in res.metrics.items()} | res.baseline_metrics
    for name, metrics in lanes.items():
        b = res.scores[name]["brier"]
        assert b["brier"] == pytest.approx(float(np.mean(metrics["brier"])), rel=1e-12), name
        rel = res.scores[name]["reliability"]
        assert sum(rel["count"]) == res.trials * res.steps_done


def test_the_operating_point_meets_its_budget_and_is_the_best_that_does(run_virtual: tuple) -> None:
    _cfg, res = run_virtual
    for name, sc in res.scores.items():
        op, roc = sc["at_false_rate"], sc["roc"]
        ok = [
            j
            for j, (fr, rec) in enumerate(zip(roc["false_rate"], roc["recall"], strict=True))
            if fr is not None and fr <= FALSE_ALARM_BUDGET and rec is not None
        ]
        if not ok:
            assert op is None, name
            continue
        assert op["false_rate"] <= FALSE_ALARM_BUDGET
        assert op["recall"] == max(roc["recall"][j] for j in ok), name
        assert op["threshold"] == roc["thresholds"][op["index"]]
        assert len(op["per_trial_recall"]) == res.trials
        assert np.nanmean([x for x in op["per_trial_recall"] if x is not None]) == pytest.approx(op["recall"])


def test_scores_do_not_depend_on_how_the_run_is_split_into_blocks() -> None:
    cfg = RunConfig.from_dict(
        {"trials": 2, "seed": 4, "filters": ["nipf"], "models": ["rigid"], "params": {"steps": 120}}
    )
    whole = Stepper(cfg, traces="none").run().scores
    st1 = Stepper(cfg, traces="none")
    while not st1.done:
        st1.advance(7)
    assert st1.result().scores == whole


# --------------------------------------------------------------------------- Brier decomposition
def _sums(f: list[float], o: list[int]) -> np.ndarray:
    sc = Scorer(1, 1.0, 0, [0.5], 0)
    ff, oo = np.array([f]), np.array(o, bool)
    sc.update(np.arange(1, len(f) + 1), (ff >= 0.5)[:, :, None], oo, ff)
    assert sc._sums is not None
    return sc._sums


def test_brier_decomposition_by_hand() -> None:
    # forecasts identical within their bins: the Brier score is its binned score, worked by hand:
    # N = 5, ō = 0.6, UNC = 0.24; bins [0, .1): .05→0; [.1, .2): .15→1, .15→0; [.8, .9): .85→1;
    # [.9, 1]: .95→1. REL = (.05² + 2·.35² + .15² + .05²)/5 = 0.0545; RES = (.6² + 2·.1² + .4² + .4²)/5
    # = 0.14; BS = (.05² + .85² + .15² + .05² + .15²)/5 = 0.1545 = REL − RES + UNC.
    d = brier_decomposition(_sums([0.05, 0.15, 0.15, 0.95, 0.85], [0, 1, 0, 1, 1]))
    assert d["reliability"] == pytest.approx(0.0545, abs=1e-14)
    assert d["resolution"] == pytest.approx(0.14, abs=1e-14)
    assert d["uncertainty"] == pytest.approx(0.24, abs=1e-14)
    assert d["brier"] == pytest.approx(0.1545, abs=1e-14)
    assert d["binned"] == pytest.approx(0.1545, abs=1e-14)
    assert d["within_variance"] == pytest.approx(0.0, abs=1e-15)
    # within one bin: .11→0 and .19→1 (f̄ = .15, ō_k = .5): WBV = 2·.04²/2 = 0.0016,
    # WBC = 2·(−.04·−.5 + .04·.5)/2 = 0.04; BS = (.11² + .81²)/2 = 0.3341;
    # REL = (.15 − .5)² = 0.1225, RES = 0, UNC = .25: 0.1225 + 0.25 + 0.0016 − 0.04 = 0.3341
    d = brier_decomposition(_sums([0.11, 0.19], [0, 1]))
    assert d["within_variance"] == pytest.approx(0.0016, abs=1e-14)
    assert d["within_covariance"] == pytest.approx(0.04, abs=1e-14)
    assert d["brier"] == pytest.approx(0.3341, abs=1e-14)
    assert d["binned"] == pytest.approx(0.1225 + 0.25, abs=1e-14)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 1.0), st.booleans()), min_size=1, max_size=80))
def test_the_decomposition_sums_back_to_the_brier_score(pairs: list[tuple[float, bool]]) -> None:
    f = [p[0] for p in pairs]
    o = [int(p[1]) for p in pairs]
    sums = _sums(f, o)
    d = brier_decomposition(sums)
    fa, oa = np.array(f), np.array(o, float)
    assert d["brier"] == pytest.approx(float(np.mean((fa - oa) ** 2)), abs=1e-12)
    # the binned forecasts' Brier score is exactly REL − RES + UNC (to rounding) ...
    k = np.minimum((fa * RELIABILITY_BINS).astype(int), RELIABILITY_BINS - 1)
    fbar = np.array([fa[k == b].mean() if (k == b).any() else 0.0 for b in range(RELIABILITY_BINS)])
    assert d["binned"] == pytest.approx(float(np.mean((fbar[k] - oa) ** 2)), abs=1e-12)
    assert d["binned"] == pytest.approx(d["reliability"] - d["resolution"] + d["uncertainty"], abs=1e-12)
    # ... and the raw score adds the within-bin terms
    total = d["reliability"] - d["resolution"] + d["uncertainty"] + d["within_variance"] - d["within_covariance"]
    assert d["brier"] == pytest.approx(total, abs=1e-12)
    assert 0.0 <= d["uncertainty"] <= 0.25 and d["reliability"] >= 0 and d["resolution"] >= 0


# --------------------------------------------------------------------------- properties of the ROC
@settings(max_examples=150, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(10, 80),
    st.integers(1, 3),
    st.sampled_from([0, 2, 5]),
    st.floats(0.05, 0.95),
)
def test_the_roc_is_monotone_where_it_must_be_and_its_rates_are_in_range(
    seed: int, s: int, trials: int, window: int, threshold: float
) -> None:
    rng = np.random.default_rng(seed)
    truth = np.cumsum(rng.random(s) < 0.1) % 2 == 1
    conf = np.clip(truth[None, :] * 0.7 + rng.normal(0.15, 0.25, (trials, s)), 0.0, 1.0)
    grid = confidence_grid(threshold)
    assert threshold in grid and np.all(np.diff(grid) > 0)
    sc = Scorer(trials, 0.002, window, grid, int(np.flatnonzero(grid == threshold)[0]))
    sc.update(np.arange(1, s + 1), conf[:, :, None] >= grid, truth, conf)
    roc = sc.roc()
    # the state-level ROC falls as the threshold rises (a higher threshold detects a subset of rows)
    for k in ("row_tpr", "row_fpr"):
        v = roc[k]
        if np.isfinite(v).all():
            assert np.all(np.diff(v, axis=1) <= 1e-15), k
    for k in ("touch_recall", "lift_recall", "recall", "touch_precision", "lift_precision", "row_tpr", "row_fpr"):
        v = roc[k][np.isfinite(roc[k])]
        assert np.all((v >= 0) & (v <= 1)), k
    for k in ("false_touch_rate", "false_lift_rate", "false_rate"):
        v = roc[k][np.isfinite(roc[k])]
        assert np.all(v >= 0), k
        # at most one false alarm per row of the time it is counted over
        assert np.all(v <= 1 / 0.002 + 1e-9), k
    for k in ("touch_delay", "lift_delay"):
        v = roc[k][np.isfinite(roc[k])]
        assert np.all(np.abs(v) <= window * 0.002 + 1e-12), k
    op = operating_point(roc, grid)
    if op is not None:
        assert op["false_rate"] <= FALSE_ALARM_BUDGET and 0 <= op["recall"] <= 1
        assert math.isclose(op["threshold"], grid[op["index"]])
