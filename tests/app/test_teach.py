"""How it works, explained (app.live.teach and the stages app.live.store sends): the caption's
spread is read with a resolution (rounding noise is "unchanged"), the likelihood curve is the
weight stage's own factor, the resample summary counts the engine's copies, and the histogram's
axis covers where the weight is."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.live import teach
from app.live.config import parse_page_config
from app.live.store import LiveRun
from app.settings import LiveSettings
from csfilter.runner import run


def _run(rows: int, pair: tuple[str, str], **page: object) -> LiveRun:
    r = LiveRun(parse_page_config({"seed": 0, **page}, LiveSettings()))
    r.teach_pair = pair
    r.compute(rows)
    assert r.stages is not None
    return r


def _resample_rows(pair: tuple[str, str], **page: object) -> tuple[int, int]:
    """From the engine's own run of the page's config: the first row past the start whose step
    resampled, and the first row after it whose step did not (rows 1 … steps)."""
    res = run(parse_page_config({"seed": 0, **page}, LiveSettings())).trace("/".join(pair), "resampled") > 0.5
    yes = next(i + 1 for i in range(1, res.size) if res[i])
    no = next(i + 1 for i in range(yes, res.size) if not res[i])
    return yes, no


@pytest.mark.parametrize(
    ("before", "after", "word"),
    [
        (5.1e-14, 1.4e-14, "unchanged"),  # rounding noise of one point: not a narrowing
        (0.0, 9e-7, "unchanged"),  # below a nanometre
        (0.0, 1.1e-6, "spreads"),  # above it
        (0.150, 0.1529, "unchanged"),  # within 2 %
        (0.150, 0.1531, "spreads"),  # beyond 2 %
        (0.150, 0.1469, "narrows"),
        (0.150, 0.1471, "unchanged"),
    ],
)
def test_the_spread_changes_only_beyond_the_resolution(before: float, after: float, word: str) -> None:
    assert teach.spread_change(before, after) == word


def test_a_spread_below_the_resolution_reads_as_one_place() -> None:
    assert teach.spread_text(1.4e-14) == "below 1e-06 mm: every particle at one place"
    assert teach.spread_text(0.1529) == "0.15 mm"
    assert teach.spread_text(2.0e-6) == "2e-06 mm"


def test_at_the_wall_sirs_step_reads_unchanged_not_narrower() -> None:
    r = _run(163, ("sir", "rigid"), filters=["sir"], models=["rigid"])  # contact + 5: every particle on the wall
    st = r.stages
    assert st is not None
    assert all(s["std_mm"] < teach.RESOLUTION_MM for s in st["stages"])
    assert [s.get("change") for s in st["stages"]] == [None, "unchanged", "unchanged", "unchanged"]


def test_the_likelihood_curve_is_the_weight_stages_factor() -> None:
    r = _run(9, ("nipf", "rigid"), filters=["nipf"], models=["rigid"])
    st = r.stages
    assert st is not None
    lk = st["likelihood"]
    o, s = st["obs_mm"], r.cfg.params.obs_noise * 1e3
    x = np.asarray(lk["x_mm"])
    assert x[0] == pytest.approx(st["edges_mm"][0], abs=1e-5) and x[-1] == pytest.approx(st["edges_mm"][-1], abs=1e-5)
    ref = np.exp(-0.5 * ((x - o) / s) ** 2) / (s * math.sqrt(2 * math.pi))
    np.testing.assert_allclose(lk["y"], ref, rtol=1e-5, atol=1e-6)
    # the engine's weights: after weighting / before, per particle, is the likelihood at its
    # position (NIPF weights by the position measurement alone), up to the normalisation
    pred, wtd = r.stage_snaps[1], r.stage_snaps[2]
    ratio = wtd[:, 2] / pred[:, 2]
    lik = np.exp(-0.5 * ((pred[:, 0] * 1e3 - o) / s) ** 2)
    np.testing.assert_allclose(ratio / ratio.max(), lik / lik.max(), rtol=2e-3)


def test_the_resample_summary_counts_the_copies_the_engine_made() -> None:
    page: dict[str, object] = {"filters": ["nipf"], "models": ["rigid"]}
    yes, no = _resample_rows(("nipf", "rigid"), **page)  # the rows the engine did and did not resample at
    r = _run(yes, ("nipf", "rigid"), **page)
    st = r.stages
    assert st is not None and st["row"] == yes - 1 and st["resampled"]
    rs = st["resample"]
    pf = r.engine.filters[("nipf", "rigid")]
    after = pf.x[0]
    vals, counts = np.unique(after, return_counts=True)
    assert rs["survivors"] == vals.size == st["stages"][3]["distinct"]
    assert rs["copies_of_before"] and rs["copies_max"] == counts.max()
    assert rs["survivors"] + rs["dropped"] == st["stages"][2]["distinct"]
    assert [c["copies"] for c in rs["copied"]] == sorted(counts[counts > 1], reverse=True)[: len(rs["copied"])]
    # a step that does not resample says so
    r = _run(no, ("nipf", "rigid"), **page)
    assert r.stages is not None and r.stages["row"] == no - 1
    assert not r.stages["resampled"] and r.stages["resample"] is None


def test_the_axis_covers_the_weight_not_a_light_tail() -> None:
    x = np.concatenate([np.linspace(0.0, 0.1, 99), [5.0]])
    w = np.concatenate([np.ones(99), [1e-9]])
    e = teach.zoom_edges([(x, w)], [0.05], wall_mm=50.0, bins=48)
    assert e[0] < 0.0 and e[-1] < 0.2, (e[0], e[-1])  # the far, weightless particle is off the axis
    e = teach.zoom_edges([(x, w)], [0.05], wall_mm=0.3, bins=48)
    assert e[-1] > 0.3  # a near wall is shown
    one = teach.zoom_edges([(np.full(10, 50.0), np.ones(10))], [50.0], wall_mm=50.0, bins=48)
    assert one[-1] - one[0] == pytest.approx(0.2 * 1.16)  # one point: the minimum width, padded
