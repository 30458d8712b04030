"""Tests of ``csfilter reproduce``: a reduced reproduction, its output folder, and the claim checks.

One reduced run (8 trials, no PNGs) through the real CLI is shared by the tests (module fixture,
~10 s on 2 cores). The central claims asserted here are the ones whose effect is large compared
with the spread over 8 trials; each tolerance says why it is honest.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from html.parser import HTMLParser
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from needs import missing

from csfilter import RunConfig, run
from csfilter.cli import main as cli_main
from csfilter.paper.claims import CLAIMS, MAP_CLAIMS, Check, Claim
from csfilter.paper.experiments import MAP_SPECS, Experiment
from csfilter.paper.verdicts import evaluate_claim, map_verdict

TRIALS = 8
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("reproduction")
    code = cli_main(
        ["reproduce", "--quick", "--trials", str(TRIALS), "--seed", "0", "--no-png", "--quiet", "--out", str(d)]
    )
    assert code == 0
    return d


def _load(out: Path, name: str) -> Any:
    return json.loads((out / name).read_text())


def _per_trial(out: Path, exp: str, pair: str, metric: str) -> np.ndarray:
    doc = _load(out, f"results/{exp}.json")
    v = doc["per_trial"].get(pair, {}).get(metric)
    if v is None:
        v = doc["derived_per_trial"][pair][metric]
    return np.array([np.nan if x is None else x for x in v], float)


# --------------------------------------------------------------------------- central claims
def test_sir_drifts_under_biased_sensor_while_nspf_tracks(out: Path) -> None:
    # SIR has no process noise: a +1 N bias on a 2 kg palm integrates to ½(b/m)t² ≈ 25 mm by the
    # onset unless the observations pull it back, which its collapsed cloud cannot. NSPF's state
    # noise (0.1 mm, 10 mm/s per step) lets the 0.5 mm observations correct it every step, so its
    # error stays below σ_o. A factor 5 between them is far below the physical gap (≈ 30) yet far
    # above what 8 trials of 0.5 mm noise could produce by chance.
    for model in ("rigid", "compliant"):
        sir = _per_trial(out, "physical_like", f"sir/{model}", "rmse_pos_pre")
        nspf = _per_trial(out, "physical_like", f"nspf/{model}", "rmse_pos_pre")
        assert sir.mean() > 5 * nspf.mean()
        assert np.all(sir > 2e-3)  # every trial diverges: > 4 σ_o
        assert np.all(nspf < 5e-4)  # every trial tracks: < σ_o


def test_nipf_needs_input_noise_wider_than_the_bias(out: Path) -> None:
    # NIPF absorbs a constant F/T bias b only through its input noise σ_ε: with σ_ε = 0.25 N ≪ b = 1 N
    # it drifts like SIR (ratio < 2), with σ_ε = 4 N ≫ b it tracks (SIR's error ≥ 3× NIPF's).
    # The thresholds are the claim's own (diverge_factor = 3) and "no better than twice".
    sweep = _load(out, "results/sweep_input_noise.json")
    values = sweep["values"]

    def mean(i: int, pair: str) -> float:
        return float(np.mean([x for x in sweep["runs"][i]["per_trial"][pair]["rmse_pos_pre"]]))

    lo, hi = values.index(0.25), values.index(4.0)
    assert mean(lo, "sir/rigid") < 2 * mean(lo, "nipf/rigid")
    assert mean(hi, "sir/rigid") > 3 * mean(hi, "nipf/rigid")


def test_rigid_nipf_keeps_confidence_that_rigid_nspf_loses(out: Path) -> None:
    # In the rigid model NSPF's state noise pushes particles into the wall, and the LCP throws
    # them back by noise/h (≈ 0.05 m/s), so most of its weight leaves the wall each step; NIPF's
    # particles obey the constraint and stay on it. A paired margin of 0.3 in mean post-contact
    # confidence (the claim's "significantly better" is 0.2) in every one of the 8 trials.
    for exp in ("virtual", "physical_like"):
        nipf = _per_trial(out, exp, "nipf/rigid", "post_confidence")
        nspf = _per_trial(out, exp, "nspf/rigid", "post_confidence")
        assert np.all(nipf - nspf > 0.3)


def test_virtual_filters_all_track(out: Path) -> None:
    # With zero-mean noise every filter's pre-contact error stays below the observation noise σ_o.
    doc = _load(out, "results/virtual.json")
    sigma_o = doc["config"]["params"]["obs_noise"]
    detectors = doc["baselines"]["names"]  # not filters: a smoothed position lags the palm
    for pair, m in doc["metrics"].items():
        if pair not in detectors:
            assert m["rmse_pos_pre"]["p90"] < sigma_o, pair


def test_sir_alarms_early_under_bias(out: Path) -> None:
    # SIR's estimate runs ≈ 8 mm ahead at ≈ 0.3 m/s, so it reaches the wall ≳ 20 ms early in every trial.
    for model in ("rigid", "compliant"):
        fa = _per_trial(out, "physical_like", f"sir/{model}", "false_alarm")
        lead = _per_trial(out, "physical_like", f"sir/{model}", "false_alarm_lead")
        assert np.all(fa == 1) and np.all(lead >= 0.02)


def test_numbers_are_reproducible_from_the_written_config(out: Path) -> None:
    # The config written next to the results reruns to bit-identical per-trial metrics (the foot's
    # "after" target run too: its soft prior, replicas, contact reading and auto twin are in its config).
    for exp in ("virtual", "physical_like", "map_virtual", "targets_mujoco_foot_after"):
        cfg = RunConfig.from_dict(_load(out, f"configs/{exp}.json")).replace(traces="none")
        res = run(cfg)
        saved = _load(out, f"results/{exp}.json")["per_trial"]
        for (f, m), metrics in res.metrics.items():
            for name, values in metrics.items():
                expect = [np.nan if x is None else x for x in saved[f"{f}/{m}"][name]]
                np.testing.assert_array_equal(values, np.array(expect, float), err_msg=f"{exp} {f}/{m} {name}")


def test_sweeps_grid_readings_and_maps_on_a_dask_cluster_give_the_same_claims(out: Path, tmp_path: Path) -> None:
    # reproduce --scheduler: every run of the sweeps, the σ_ε × bias grid (with SIR's particle
    # counts at the onset), the PJPF readings and the mapping experiments (with their traces) is a
    # task on an embedded cluster of two worker processes; claims.json, every per-trial result and
    # the mapping figures drawn from the traces equal the local run's, times aside.
    from distributed import get_task_stream

    from app.jobs.cluster import start
    from csfilter.paper.experiments import GRID, SWEEPS

    cluster = start(None, workers=2, dashboard=None)
    try:
        with get_task_stream(client=cluster.client) as stream:
            code = cli_main(
                [
                    "reproduce",
                    "--quick",
                    "--trials",
                    str(TRIALS),
                    "--seed",
                    "0",
                    "--no-png",
                    "--quiet",
                    "--out",
                    str(tmp_path),
                    "--scheduler",
                    cluster.scheduler_address,
                ]
            )
        cells = [t["key"] for t in stream.data if str(t["key"]).startswith("csfilter-cell-")]
    finally:
        cluster.close()
    assert code == 0
    xs, ys = GRID.values(True)
    # + the two PJPF readings, the mapping experiments, the scenarios only the yardstick runs and its targets
    from csfilter.paper.yardstick import presets

    extra = [p for p in presets() if p not in ("virtual", "physical-like")]
    targets = 2 * len(presets())  # issue 22.6's targets: each scenario before and after
    assert (
        len(cells) == sum(len(s.values) for s in SWEEPS) + len(xs) * len(ys) + 2 + len(MAP_SPECS) + len(extra) + targets
    )
    assert _timeless(_load(tmp_path, "claims.json")) == _timeless(_load(out, "claims.json"))
    names = sorted(str(p.relative_to(out)) for p in (out / "results").glob("*.json"))
    assert names and names == sorted(str(p.relative_to(tmp_path)) for p in (tmp_path / "results").glob("*.json"))
    for name in names:
        assert _timeless(_load(tmp_path, name)) == _timeless(_load(out, name)), name
    maps = sorted(p.name for p in out.glob("fig_map*.html"))
    assert len(maps) == 2 * len(MAP_SPECS) + 1
    for name in maps:  # the same figures, but for the random id Plotly gives each page's <div>
        assert _unid((tmp_path / name).read_text()) == _unid((out / name).read_text()), name


def _unid(html: str) -> str:
    return re.sub(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}", "ID", html)


# sha256 (first 16 hex digits) of this module's claims.json (8 trials, seed 0) without its times and
# version, as canonical JSON. Moving code must not change it: the reproduction's numbers are
# pinned like the engine's outputs (tests/engine/test_pinned_outputs.py). A change that is meant
# to change the results re-pins it and says why.
# Re-pinned in the merge of the Philox streams (issue 24) with the sensor model, the moving map and
# the map replicas (issue 22): the streams changed every number (on their own branch
# cb4abe9d52258a15 → 2125859fb9921f19; without the yardstick a470c15d493e8ac9 → 1b06d0ecb65199cd,
# after the engine-agreement test compared the new engine with the former one), and the new fields
# joined the yardstick section's echoed MuJoCo configs at their defaults (on their own branches no
# number moved by them: claims.json diffed key by key against main's).
# Re-pinned when the mujoco-foot preset came to read its load cell as the contact force it measures
# (ft_model contact, issue 22.6): 0037120b37f38e6b → 8a71296080d62040, only the yardstick's
# mujoco-foot scenario and its echoed config changed (without the yardstick: 1b06d0ecb65199cd both).
# Re-pinned when the yardstick section gained issue 22.6's targets (each scenario before and after the
# new options, csfilter.paper.targets): 8a71296080d62040 → 0e6a770732be7d4e; without the yardstick
# 1b06d0ecb65199cd both (the section only adds).
# Re-pinned for issue 22.2's new map fields (wall_walk_sizes, wall_jump, wall_jump_std), which join the
# yardstick's echoed MuJoCo configs at their defaults: 0037120b37f38e6b → 32a6fd33f0c68cbe; no number
# moved (claims.json of a CLI reproduction diffed key by key against main's: those 9 fields added).
# Merged (yard2 + map3): the targets' "after" runs with auto now choose among five candidates, and
# the new map fields echo: → 0f51896c08f2a78b.
# Re-pinned when map_touched_move joined the params (issue 22.4): claims.json diffed key by key against
# main's (0037120b37f38e6b → 7c5e11edb0d936c7): the only change is the new key, at its default
# "liu-west", in the yardstick section's three echoed MuJoCo configs; every number and every result's
# per-trial figures are the same.
# Merged (+ calib3: the new key map_touched_move echoes; the per-phase jump on its own sub-counter): → 4031c14544ace3e9.
# Re-pinned when map_touched_move's default became "gibbs" (issue 22.4: one filter of 150 particles
# calibrated for the rigid SIR/NIPF/FSPF): this branch's claims with the former default liu-west
# 4031c14544ace3e9 → 2980c063a6a801f9 (claims.json diffed key by key: 182 values, all in the map
# summary, M1/M3's figures and the yardstick; the echoed configs' map_touched_move liu-west → gibbs;
# the rigid SIR/NIPF/FSPF rows' walls, and the yardstick's map targets through them: virtual
# "before" best 90 % coverage 1.0 → 0.75 of 8 trials, its wall target met → missed; every verdict of
# the paper's claims and M1-M5 the same).
CLAIMS_DIGEST = "2980c063a6a801f9"


def test_claims_json_is_pinned(out: Path) -> None:
    doc = _timeless(_load(out, "claims.json"))
    doc.pop("csfilter_version")
    digest = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]
    assert digest == CLAIMS_DIGEST


def _timeless(doc: Any) -> Any:
    """``doc`` without its wall and engine times (the only values that differ between two runs)."""
    if isinstance(doc, dict):
        return {k: _timeless(v) for k, v in doc.items() if k not in ("wall_time_s", "engine_time_s", "elapsed_s")}
    if isinstance(doc, list):
        return [_timeless(v) for v in doc]
    return doc


# --------------------------------------------------------------------------- mapping
def test_the_naive_filter_collapses_and_every_verdict_follows_from_the_written_metrics(out: Path) -> None:
    # The naive filter only copies walls: after the contact its walls are a handful of copies (its
    # posterior std is 0 in most trials), so its interval misses the truth in nearly every trial —
    # an effect far larger than the spread of 8 trials.
    doc = _load(out, "claims.json")
    claims = {c["id"]: c for c in doc["map_claims"]}
    assert list(claims) == [c.id for c in MAP_CLAIMS]
    assert claims["M2"]["holds"], claims["M2"]["failed_checks"]
    rows = doc["map_summary"]["rows"]
    assert {r["experiment"] for r in rows} == {s.name for s in MAP_SPECS}
    for r in rows:
        per = _load(out, f"results/{r['experiment']}.json")["per_trial"][r["pair"]]
        arrays = {k: np.array([np.nan if x is None else x for x in v], float) for k, v in per.items()}
        assert r["verdict"] == map_verdict(arrays), r
        assert r["wall_cover90"] == pytest.approx(np.nanmean(arrays["wall_cover90"]))
    assert doc["map_summary"]["sentences"] and all(" — " in x for x in doc["map_summary"]["sentences"])
    text = (out / "claims.md").read_text(encoding="utf-8")
    assert "## Mapping: the wall estimated (not in the paper)" in text and text.count("#### M") == len(MAP_CLAIMS)


def test_the_map_figure_draws_the_computed_posterior() -> None:
    # drawn == sent: every panel's bands and median are the result's own per-step quantiles (mm),
    # the horizontal line is the true wall.
    from csfilter.paper.experiments import map_config
    from csfilter.paper.figures import map_figure

    spec = MAP_SPECS[0]
    cfg = map_config(spec, 2, 0).replace(filters=["nipf", "fspf"], params={"steps": 200})
    res = run(cfg)
    fig = map_figure(res, "t")
    panels = [(f, m) for f in ("nipf", "fspf") for m in ("rigid", "compliant")]
    medians = [t for t in fig.data if t.name == "median (trial 0)"]
    assert len(medians) == len(panels)
    for (f, m), trace in zip(panels, medians, strict=True):
        np.testing.assert_array_equal(trace.y, res.trace(f"{f}/{m}", "wall_q50") * 1e3)
    lows = [t for t in fig.data if t.name == "90 % interval (trial 0)"]
    np.testing.assert_array_equal(lows[0].y, res.trace("nipf/rigid", "wall_q05") * 1e3)
    walls = [s for s in fig.layout.shapes if s.y0 == s.y1]
    assert walls and all(s.y0 == pytest.approx(cfg.params.wall * 1e3) for s in walls)


# --------------------------------------------------------------------------- the output folder
class _Tags(HTMLParser):
    LOADING: ClassVar[dict[str, str]] = {
        "script": "src",
        "link": "href",
        "img": "src",
        "iframe": "src",
        "source": "src",
        "video": "src",
        "audio": "src",
        "embed": "src",
        "object": "data",
        "frame": "src",
    }

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.loads: list[str] = []
        self.links: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        a = dict(attrs)
        key = self.LOADING.get(tag)
        if key and a.get(key):
            self.loads.append(str(a[key]))
        if tag == "a" and a.get("href"):
            self.links.append(str(a["href"]))


_EXTERNAL = re.compile(r"^\s*(https?:|ftp:|//)", re.I)


def _parse(path: Path) -> _Tags:
    p = _Tags()
    p.feed(path.read_text(encoding="utf-8"))
    p.close()
    return p


def test_every_figure_is_offline_html(out: Path) -> None:
    # "No external address" is tested as: no element that loads a resource (script src, link href,
    # img/iframe/source/embed src, object data) points outside the folder, and no CSS url(http…).
    # plotly.min.js itself contains URL strings in its code; those are not loads and are not checked.
    figs = _load(out, "claims.json")["figures"]
    assert {f["paper_figure"] for f in figs} >= {f"Fig. {i}" for i in range(3, 9)}
    assert (out / "plotly.min.js").stat().st_size > 1_000_000
    for f in figs:
        path = out / f["file"]
        text = path.read_text(encoding="utf-8")
        tags = _parse(path)
        assert text.lstrip().lower().startswith("<html") or text.lstrip().lower().startswith("<!doctype html")
        assert "html" in tags.tags and "body" in tags.tags
        assert "Plotly.newPlot" in text and "plotly-graph-div" in text
        assert tags.loads, f["file"]
        for src in tags.loads:
            assert not _EXTERNAL.match(src), (f["file"], src)
            assert (out / src).exists(), (f["file"], src)
        assert not re.search(r"url\(\s*['\"]?(https?:)?//", text), f["file"]


def test_index_links_every_figure_and_shows_the_claims(out: Path) -> None:
    index = out / "index.html"
    tags = _parse(index)
    text = index.read_text(encoding="utf-8")
    for src in tags.loads:
        assert not _EXTERNAL.match(src), src
    local = [h for h in tags.links if not _EXTERNAL.match(h)]
    assert all((out / h).exists() for h in local), local
    for f in _load(out, "claims.json")["figures"]:
        assert f["file"] in tags.links
    for name in ("claims.md", "claims.json", "config.json"):
        assert name in tags.links
    for c in CLAIMS:
        assert f"<td>{c.id}</td>" in text


def test_claims_json_has_the_documented_fields(out: Path) -> None:
    doc = _load(out, "claims.json")
    assert doc["trials"] == TRIALS and doc["seed"] == 0
    assert doc["wall_time_s"] > 0
    assert [c["id"] for c in doc["claims"]] == [c.id for c in CLAIMS]
    for c in doc["claims"]:
        for key in ("id", "figure", "statement", "reading", "metrics", "checks", "values", "holds", "verdict"):
            assert key in c, key
        assert isinstance(c["holds"], bool)
        assert c["verdict"] in ("holds", "holds (marginal)", "does not hold")
        assert c["holds"] == all(ch["passed"] for ch in c["checks"])
        for ch in c["checks"]:
            for key in ("description", "metric", "op", "threshold", "value", "ci95", "passed", "robust", "n"):
                assert key in ch, key
        for per in c["values"].values():
            for stats in per.values():
                for s in stats.values():
                    assert set(s) >= {"mean", "p10", "p90", "n"}
    for sw in doc["sweeps"]:
        for held in sw["holds"].values():
            assert len(held) == len(sw["values"])
    cfg = _load(out, "config.json")
    for name, d in cfg["experiments"].items():
        assert RunConfig.from_dict(d).trials == TRIALS, name
    assert (out / "claims.md").read_text(encoding="utf-8").count("### C") == len(CLAIMS)


# --------------------------------------------------------------------------- the check machinery
def _fake(per_trial: dict[str, dict[str, np.ndarray]], name: str = "virtual") -> Experiment:
    cfg = RunConfig.from_dict({"trials": 2})
    return Experiment(name, cfg, None, per_trial, None, 0.0)  # type: ignore[arg-type]


def test_checks_judge_point_estimate_and_interval() -> None:
    rng = np.random.default_rng(1)
    big = 1.0 + 0.05 * rng.standard_normal(40)
    noisy = 0.8 + 0.5 * rng.standard_normal(40)  # σ/√n ≈ 0.08: a wide interval
    exp = _fake({"a/rigid": {"m": big}, "b/rigid": {"m": big - 0.5}, "c/rigid": {"m": noisy}})
    claim = Claim(
        "C99",
        "test",
        "s",
        "r",
        ("m",),
        ("a/rigid",),
        ("virtual",),
        (
            Check("mean", "m", "a/rigid", ">=", 0.9),
            Check("diff", "m", "a/rigid", ">=", 0.4, b="b/rigid"),
            Check("ratio", "m", "a/rigid", "<=", 1.5, b="b/rigid"),
        ),
    )
    r = evaluate_claim(claim, {"virtual": exp})
    assert [c["passed"] for c in r["checks"]] == [True, True, False]  # ratio ≈ 2 > 1.5
    assert r["checks"][1]["value"] == pytest.approx(0.5)  # paired: exactly the shift
    assert r["checks"][1]["ci95"][0] == pytest.approx(0.5) and r["checks"][1]["robust"]
    assert r["verdict"] == "does not hold"
    # a threshold just below the sample mean: the point estimate passes, the interval straddles it
    thr = float(noisy.mean()) - 1e-9
    marginal = Claim("C98", "test", "s", "r", ("m",), (), ("virtual",), (Check("mean", "m", "c/rigid", ">=", thr),))
    m = evaluate_claim(marginal, {"virtual": exp})
    lo, hi = m["checks"][0]["ci95"]
    assert lo < thr < hi
    assert m["checks"][0]["passed"] and not m["checks"][0]["robust"]
    assert m["verdict"] == "holds (marginal)"


# --------------------------------------------------------------------------- in a real browser
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


@pytest.mark.browser
def test_pages_render_offline_in_chromium(out: Path) -> None:
    # Every request the pages make must stay inside the output folder (file://) — the real test of
    # "opens offline" — and each figure must draw its plot (plotly's .main-svg) with no page error.
    # Screenshots go to test-artifacts/ for a person to look at.
    from shutil import which

    try:
        import playwright.sync_api as sync_api
    except ImportError:
        missing("python playwright is not installed (pip install -e '.[test]')")
    chromium = which("chromium") or which("chromium-browser")
    if chromium is None:
        missing("no Chromium on PATH (apt-get install chromium)")
    ARTIFACTS.mkdir(exist_ok=True)
    figs = [f["file"] for f in _load(out, "claims.json")["figures"]]
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1200, "height": 800})
            requests: list[str] = []
            errors: list[str] = []
            page.on("request", lambda r: requests.append(r.url))
            page.on("pageerror", lambda e: errors.append(str(e)))
            for name in ["index.html", *figs]:
                page.goto((out / name).as_uri())
                if name != "index.html":
                    page.wait_for_selector(".plotly .main-svg", timeout=15_000)
                    # a legend (line figures) or colour bars (the heatmap grid) says what is drawn
                    assert page.locator(".plotly .legend, .plotly .colorbar").count() >= 1, name
                page.screenshot(
                    path=str(ARTIFACTS / f"reproduce_{Path(name).stem}.png"), full_page=name == "index.html"
                )
            assert not errors, errors
            outside = [u for u in requests if not u.startswith(("file://", "data:", "blob:", "about:"))]
            assert not outside, outside
        finally:
            browser.close()


def test_png_rendering_uses_a_local_browser(tmp_path: Path) -> None:
    # kaleido ≥ 1 drives the installed Chromium (never a downloaded one); without either, the
    # reproduction skips PNGs with a message instead of failing.
    import importlib.util

    import plotly.graph_objects as go

    from csfilter.paper.figures import find_browser, write_pngs

    fig = go.Figure(go.Scatter(x=[0, 1], y=[0, 1]))
    path = tmp_path / "f.png"
    note = write_pngs([fig], [path])
    if importlib.util.find_spec("kaleido") is None or find_browser() is None:
        assert note is not None and "skipped" in note
        return
    assert note is None
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------- claims as regions
def test_every_physical_claim_has_a_region_whose_default_cell_is_the_single_point_verdict(out: Path) -> None:
    # The grid's default cell is the physical-like experiment itself (same params, trials, seed and
    # bootstrap), so it must give exactly the verdict of the single-point claim; the fraction
    # must be the share of ✔/~ cells drawn from the verdict matrix.
    doc = _load(out, "claims.json")
    reg = doc["regions"]
    xs, ys = reg["grid"]["x_values"], reg["grid"]["y_values"]
    x0, y0 = reg["grid"]["default"]
    assert (x0, y0) == (0.5, 1.0) and x0 in xs and y0 in ys
    physical = [c for c in CLAIMS if "physical-like" in c.experiments]
    assert {r["claim"] for r in reg["claims"]} == {c.id for c in physical}
    by_id = {c["id"]: c for c in doc["claims"]}
    for r in reg["claims"]:
        assert len(r["verdicts"]) == len(ys) and all(len(row) == len(xs) for row in r["verdicts"])
        cells = [v for row in r["verdicts"] for v in row]
        assert r["fraction"] == pytest.approx(sum(v.startswith("holds") for v in cells) / len(cells))
        if r["window"] in (None, 0.01):
            assert r["verdicts"][ys.index(y0)][xs.index(x0)] == by_id[r["claim"]]["verdict"], r["claim"]
    for c in physical:
        summary = by_id[c.id]["region"]
        assert summary["verdict_at_default"] == by_id[c.id]["verdict"]
        assert 0 <= summary["cells_holding"] <= summary["cells"] == len(xs) * len(ys)
    # the window claims are judged at every window of the grid; a wider window can only make
    # C05 hold in fewer cells: an alarm more than W early is also more than any W' < W early, and
    # C05's other check (the first crossing's lead) does not depend on the window
    grid_windows = _load(out, "config.json")["grid"]["windows"]
    c05 = sorted((r["window"], r["fraction"]) for r in reg["claims"] if r["claim"] == "C05")
    assert [w for w, _ in c05] == sorted(grid_windows) and len(c05) >= 3
    assert all(a >= b for (_, a), (_, b) in itertools.pairwise(c05))
    md = (out / "claims.md").read_text(encoding="utf-8")
    for c in physical:
        assert f"**{c.id}**" in md or f"**{c.id}, window" in md
        assert f"holds in {by_id[c.id]['region']['cells_holding']} of {len(xs) * len(ys)} cells" in md


def test_windowed_false_alarm_equals_the_engine_at_any_window(out: Path) -> None:
    # derive_window recomputes the window-dependent metrics from the first-onset ones; at a run's
    # own event window it must give the engine's false_alarm exactly, at 10 ms (the default) and 20 ms.
    from csfilter.paper.experiments import derive_window

    for window in (0.010, 0.020):
        cfg = RunConfig.from_dict(
            {"preset": "physical-like", "trials": 4, "seed": 2, "traces": "none", "params": {"event_window": window}}
        )
        res = run(cfg)
        early_somewhere = 0
        for metrics in res.metrics.values():
            d = {k: np.asarray(v, float) for k, v in metrics.items()}
            got = derive_window(d, window, cfg.params.dt)
            np.testing.assert_array_equal(got["false_alarm"], d["false_alarm"])
            early_somewhere += int(np.sum(d["false_alarm_any"] > d["false_alarm"]))
        assert early_somewhere > 0  # some alarms fall inside the window: the two definitions differ


def test_sir_collapse_without_bias_is_reported_as_measured(out: Path) -> None:
    doc = _load(out, "claims.json")
    (finding,) = doc["findings"]
    assert finding["id"] == "S1"
    virtual = _per_trial(out, "virtual", "sir/rigid", "distinct_at_onset")
    row = next(r for r in finding["rows"] if r["case"].startswith("virtual") and r["pair"] == "sir/rigid")
    assert row["distinct_at_onset"]["mean"] == pytest.approx(virtual.mean())
    assert row["min"] == virtual.min() and row["max"] == virtual.max()
    assert any("set to 0" in r["case"] for r in finding["rows"])
    # the verdict follows the numbers it reports
    unbiased = [r for r in finding["rows"] if "physical-like (" not in r["case"]]
    few = finding["few_threshold"]
    assert finding["collapsed_without_bias"] == all(r["distinct_at_onset"]["mean"] <= few for r in unbiased)
    assert finding["statement"] in (out / "claims.md").read_text(encoding="utf-8")


def test_pjpf_distance_readings_side_by_side(out: Path) -> None:
    doc = _load(out, "claims.json")
    pj = doc["pjpf_distance"]
    for preset, slug in (("virtual", "virtual"), ("physical-like", "physical_like")):
        spring = _per_trial(out, slug, "pjpf/compliant", "post_confidence")
        assert pj["table"][preset]["spring"]["post_confidence"]["mean"] == pytest.approx(spring.mean())
        gap_doc = _load(out, f"results/pjpf_gap_{slug}.json")
        assert gap_doc["config"]["params"]["pjpf_distance"] == "gap"
        gap = np.array(gap_doc["per_trial"]["pjpf/compliant"]["post_confidence"], float)
        assert pj["table"][preset]["gap"]["post_confidence"]["mean"] == pytest.approx(gap.mean())
        # the gap reading penalises particles resting in the compliant wall's penetration, so it
        # holds less weight in contact in every trial (paired: same streams, same sensor data)
        assert np.all(gap < spring)
        # before contact the two readings are the same filter
        pre_s = _per_trial(out, slug, "pjpf/compliant", "rmse_vel_pre")
        assert np.array(gap_doc["per_trial"]["pjpf/compliant"]["rmse_vel_pre"], float) == pytest.approx(pre_s, rel=0.05)
    assert set(pj["C10"]) == {"spring", "gap"}


def test_truths_and_bouncing_comparison_are_reported(out: Path) -> None:
    doc = _load(out, "claims.json")
    t = doc["truth"]
    assert t["physical-like"]["contact_fraction_after_onset"] == 1.0
    assert t["physical-like"]["impact_speed"] == pytest.approx(0.045, abs=5e-4)
    assert t["physical-like-bouncing"]["contact_fraction_after_onset"] < 0.8
    assert set(doc["bouncing"]["verdicts"]) == {"C02", "C03", "C04", "C05", "C11", "C12", "C13", "C15"}
    ev = doc["event_metrics"]["physical-like-bouncing"]["nspf/rigid"]
    assert ev["lift_recall"]["n"] == TRIALS  # the bouncing truth has lift-offs to score


@pytest.mark.browser
def test_region_map_draws_the_verdicts_it_reports(out: Path) -> None:
    # drawn == sent: each heatmap panel's cells, read back from the rendered plot in Chromium, are
    # the verdicts in claims.json, in order, and every panel rings the preset's default point.
    from shutil import which

    from csfilter.paper.figures import VERDICT_LEVEL

    try:
        import playwright.sync_api as sync_api
    except ImportError:
        missing("python playwright is not installed (pip install -e '.[test]')")
    chromium = which("chromium") or which("chromium-browser")
    if chromium is None:
        missing("no Chromium on PATH (apt-get install chromium)")
    doc = _load(out, "claims.json")
    reg = doc["regions"]
    x0, y0 = reg["grid"]["default"]
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto((out / reg["grid"]["figure"]).as_uri())
            page.wait_for_selector(".plotly .main-svg", timeout=15_000)
            # _fullData: the traces as plotly.js decoded and drew them (typed arrays turned into rows)
            data = page.evaluate("""() => document.querySelector('.plotly-graph-div')._fullData.map(
                t => ({type: t.type, x: Array.from(t.x), y: Array.from(t.y),
                       z: t.z ? Array.from(t.z, row => Array.from(row)) : null}))""")
            titles = page.evaluate(
                "() => document.querySelector('.plotly-graph-div').layout.annotations.map(a => a.text)"
            )
            drawn_cells = page.locator(".plotly .heatmaplayer image, .plotly .hm image").count()
        finally:
            browser.close()
    heat = [t for t in data if t["type"] == "heatmap"]
    rings = [t for t in data if t["type"] == "scatter"]
    assert len(heat) == len(rings) == len(reg["claims"]) and drawn_cells == len(heat)
    for trace, ring, r, title in zip(heat, rings, reg["claims"], titles, strict=False):
        assert trace["x"] == [f"{v:g}" for v in reg["grid"]["x_values"]]
        assert trace["y"] == [f"{v:g}" for v in reg["grid"]["y_values"]]
        assert trace["z"] == [[VERDICT_LEVEL[v] for v in row] for row in r["verdicts"]]
        assert ring["x"] == [f"{x0:g}"] and ring["y"] == [f"{y0:g}"]
        k = sum(v.startswith("holds") for row in r["verdicts"] for v in row)
        assert title.startswith(r["claim"]) and f"holds in {k}/" in title


# --------------------------------------------------------------------------- filters against baselines
# The digest above without the "filters against baselines" section: the section only adds to
# claims.json, every claim of the paper and of the mapping stays as it was before it existed.
# Re-pinned with map_touched_move's default "gibbs" (the mapping's rigid SIR/NIPF/FSPF figures move):
# 1b06d0ecb65199cd → d60c5c3fbf99a04f.
CLAIMS_DIGEST_WITHOUT_YARDSTICK = "d60c5c3fbf99a04f"


def test_the_yardstick_only_adds_its_own_section(out: Path) -> None:
    doc = _timeless(_load(out, "claims.json"))
    doc.pop("csfilter_version")
    assert "yardstick" in doc
    doc.pop("yardstick")
    digest = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]
    assert digest == CLAIMS_DIGEST_WITHOUT_YARDSTICK


def test_one_table_per_registered_scenario_with_every_lane(out: Path) -> None:
    from csfilter.baselines import BASELINES
    from csfilter.paper.claims import ALL_PAIRS, YARDSTICK
    from csfilter.paper.experiments import YARDSTICK_PRESETS
    from csfilter.params import PRESETS

    y = _load(out, "claims.json")["yardstick"]
    assert [s["preset"] for s in y["scenarios"]] == [p for p in YARDSTICK_PRESETS if p in PRESETS]
    assert {"virtual", "physical-like"} <= {s["preset"] for s in y["scenarios"]}
    assert y["sheet"] == {k: {"value": v, "meaning": m} for k, (v, m) in YARDSTICK.items()}
    for sc in y["scenarios"]:
        assert [r["lane"] for r in sc["lanes"]] == [*ALL_PAIRS, *BASELINES]
        assert all(("vs_best" in r) == (r["kind"] == "filter") for r in sc["lanes"])
        assert sc["trials"] == TRIALS and sc["tuning_data"]["data"] == "simulated"
    md = (out / "claims.md").read_text()
    page = (out / "index.html").read_text()
    assert "## Filters against baselines" in md and "<h2>Filters against baselines</h2>" in page
    for sc in y["scenarios"]:
        assert f"### {sc['preset']}" in md and f"<h3>{sc['preset']}</h3>" in page


def test_every_verdict_follows_from_the_per_trial_results_written_beside_it(out: Path) -> None:
    # Recomputed from results/<preset>.json (what the run wrote), independently of the section: the
    # best baseline is the best mean, each filter's difference is the mean of its paired per-trial
    # differences to it, and the verdict is the side of 0 its stated interval lies on.
    y = _load(out, "claims.json")["yardstick"]
    for sc in y["scenarios"]:
        res = _load(out, sc["results"])
        names = res["baselines"]["names"]

        def per_trial(lane: str, score: str, res: dict[str, Any] = res) -> np.ndarray:
            if score == "brier":
                return np.array([np.nan if v is None else v for v in res["per_trial"][lane]["brier"]], float)
            op = res["scores"][lane]["at_false_rate"]
            if op is None:
                return np.zeros(res["scenario"]["trials"])
            return np.array([np.nan if v is None else v for v in op["per_trial_recall"]], float)

        for score, sign in (("recall_at_budget", 1.0), ("brier", -1.0)):
            means = {n: np.nanmean(per_trial(n, score)) for n in names}
            best = (max if sign > 0 else min)(names, key=lambda n: means[n])
            assert sc["best_baseline"][score] == best
            for r in sc["lanes"]:
                want = np.nanmean(per_trial(r["lane"], score))
                assert r[score]["mean"] == pytest.approx(want, abs=1e-12)
                if r["kind"] != "filter":
                    continue
                vs = r["vs_best"][score]
                d = sign * (per_trial(r["lane"], score) - per_trial(best, score))
                assert vs["baseline"] == best and vs["difference"] == pytest.approx(np.nanmean(d), abs=1e-12)
                lo, hi = vs["ci95"]
                assert lo <= vs["difference"] <= hi
                assert vs["verdict"] == (
                    "better" if lo > 0 else "worse" if hi < 0 else "equal within Monte-Carlo error"
                )


def test_the_summary_counts_the_table() -> None:
    # the sentence per scenario counts the verdicts of its table (a synthetic table)
    from csfilter.paper.yardstick import summary_lines

    def lane(name: str, kind: str, verdict: str | None) -> dict[str, Any]:
        row: dict[str, Any] = {"lane": name, "kind": kind, "recall_at_budget": {"mean": 0.5}, "brier": {"mean": 0.1}}
        if verdict:
            row["vs_best"] = {s: {"verdict": verdict} for s in ("recall_at_budget", "brier")}
        return row

    doc = {
        "scenarios": [
            {
                "preset": "virtual",
                "trials": 3,
                "best_baseline": {"recall_at_budget": "position", "brier": "position"},
                "lanes": [
                    lane("a/rigid", "filter", "better"),
                    lane("b/rigid", "filter", "worse"),
                    lane("c/rigid", "filter", "worse"),
                    lane("d/rigid", "filter", "equal within Monte-Carlo error"),
                    lane("position", "baseline", None),
                ],
            }
        ]
    }
    (line,) = summary_lines(doc)
    assert "best baseline position (0.5); filters better 1, equal 1, worse 2" in line


# --------------------------------------------------------------------------- issue 22.6's targets
def test_the_targets_runs_carry_the_options_each_row_says() -> None:
    # before: the former options everywhere; after: the sensor's own model and the new options a
    # researcher would choose for the scenario (a reference written out here, not read from the code)
    from csfilter.metrics import map_truth
    from csfilter.paper.targets import REPLICAS, target_configs

    want = {
        "virtual": {},
        "physical-like": {"ft_bias_prior": "normal"},
        "mujoco-palm": {"ft_bias_prior": "normal"},
        "mujoco-foot": {"ft_model": "contact", "wall_motion": "auto"},
        "mujoco-soft-wall": {"stiffness_prior": "uniform", "damping_prior": "uniform"},
    }
    former = {"ft_model": "applied", "wall_motion": "static", "ft_bias_prior": "known", "map_replicas": 1}
    for preset, extra in want.items():
        cfgs = target_configs(preset, 3, 0)
        before, after = cfgs["before"].params, cfgs["after"].params
        assert cfgs["before"].estimates_wall and cfgs["after"].estimates_wall
        assert {k: getattr(before, k) for k in former} == former and before.wall_prior == "normal"
        assert before.stiffness_prior == before.damping_prior == "known"
        assert after.wall_prior == "soft-uniform" and after.map_replicas == REPLICAS
        assert {k: getattr(after, k) for k in extra} == extra
        assert {k: getattr(after, k) for k in former if k not in extra and k != "map_replicas"} == {
            k: v for k, v in former.items() if k not in extra and k != "map_replicas"
        }
        # the soft prior's flat core holds the true wall; the former guess is 3 mm beyond it
        truth = map_truth(after, (True, False, False), True)["wall"]
        assert truth is not None and after.wall_prior_lo < truth < after.wall_prior_hi
        assert before.wall_prior_mean == pytest.approx(truth + 0.003)


def test_every_target_verdict_follows_from_the_results_written_beside_it(out: Path) -> None:
    # Recomputed from results/targets_*.json and the comparison's own results, independently of the
    # section: the best filter per target, its figures, met and the margin.
    from csfilter.paper.targets import QUICK_TRIALS, TARGETS

    y = _load(out, "claims.json")["yardstick"]
    assert [t["preset"] for t in y["targets"]] == [s["preset"] for s in y["scenarios"]]
    thr = {k: v for k, (v, _) in TARGETS.items()}
    for sc, tg in zip(y["scenarios"], y["targets"], strict=True):
        assert [r["row"].split(":")[0] for r in tg["rows"]] == ["wall known", "before", "after"]
        assert tg["target_trials"] == min(TRIALS, QUICK_TRIALS)  # the test runs --quick
        known = _load(out, sc["results"])
        best = sc["best_baseline"]["recall_at_budget"]
        base = _recall(known, best)
        for row in tg["rows"]:
            res = known if row["map"] is None else _load(out, row["results"])
            n = res["scenario"]["trials"]
            lanes = [k for k in res["per_trial"] if "/" in k]
            # touch-down: the best share of trials whose first crossing is within ±10 ms
            near = {k: np.nanmean(_arr(res["derived_per_trial"][k]["near_onset"])) for k in lanes}
            t = row["touchdown"]
            assert t["near_onset"] == pytest.approx(max(near.values()), abs=1e-12)
            assert t["met"] == (t["near_onset"] >= thr["touch_fraction"])
            # recall: the best filter's mean against the best baseline's on the same trials
            rec = {k: _recall(res, k) for k in lanes}
            r = row["recall"]
            top = max(float(np.nanmean(v)) for v in rec.values())
            assert r["recall"] == pytest.approx(top, abs=1e-12) and r["baseline"] == best
            assert r["margin"] == pytest.approx(top - np.nanmean(base[:n]), abs=1e-12)
            assert r["met"] == (r["margin"] >= 0)
            if row["map"] is None:
                continue
            # the map: the filter within 1 mm with the best coverage, else the nearest wall
            err = {k: np.nanmean(_arr(res["per_trial"][k]["wall_error"])) for k in lanes}
            cov = {k: np.nanmean(_arr(res["per_trial"][k]["wall_cover90"])) for k in lanes}
            m = row["map"]
            close = [k for k in lanes if err[k] <= thr["wall_error"]]
            if close:
                assert m["best"] in close and cov[m["best"]] == max(cov[k] for k in close)
            else:
                assert err[m["best"]] == min(err.values())
            assert m["wall_error"] == pytest.approx(err[m["best"]]) and m["wall_cover90"] == pytest.approx(
                cov[m["best"]]
            )
            assert m["met"] == (err[m["best"]] <= thr["wall_error"] and cov[m["best"]] >= thr["wall_cover90"])
    md = (out / "claims.md").read_text()
    assert "### Issue 22.6's targets, before and after the new options" in md
    assert md.count("| mujoco-foot | ") == 3 and ("**met**" in md or "**missed**" in md)


def _arr(values: list[float | None]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], float)


def _recall(res: dict[str, Any], lane: str) -> np.ndarray:
    op = res["scores"][lane]["at_false_rate"]
    return np.zeros(res["scenario"]["trials"]) if op is None else _arr(op["per_trial_recall"])
