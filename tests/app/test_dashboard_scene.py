"""Dashboard pieces without a server or browser: the scene geometry (app.scene), the page config
parsing and the live-session limits (app.live)."""

from __future__ import annotations

import numpy as np
import pytest

from app import scene
from app.live import DEFAULT_CONFIG, LiveSettings, dashboard_problems, parse_page_config
from csfilter.params import ConfigError, RunConfig
from csfilter.style import rgb

PAIRS = [("sir", "rigid"), ("nipf", "rigid"), ("nipf", "compliant"), ("fspf", "compliant")]


def test_lanes_are_separate_and_coloured_by_filter() -> None:
    lay = scene.layout(PAIRS, wall=0.05, x0=0.0)
    ys = [ln.y for ln in lay.lanes]
    assert [ln.pair for ln in lay.lanes] == PAIRS
    assert np.allclose(np.diff(ys), -scene.LANE_PITCH)  # one pitch apart, first lane on top
    assert abs(sum(ys)) < 1e-9  # centred on Y = 0
    # Lanes never overlap: a lane's band (± jitter) is narrower than the pitch.
    assert 2 * scene.LANE_JITTER < scene.LANE_PITCH
    assert [ln.rgb for ln in lay.lanes] == [rgb(f) for f, _ in PAIRS]
    assert lay.half_width >= max(abs(y) for y in ys) + scene.LANE_JITTER


def test_scene_x_is_millimetres_from_the_wall_and_the_track_holds_the_start() -> None:
    lay = scene.layout(PAIRS, wall=0.05, x0=0.0)
    assert lay.scene_x(0.05) == 0.0
    assert lay.scene_x(0.049) == pytest.approx(-1.0)  # 1 mm before the wall is one scene unit
    assert lay.x_min <= lay.scene_x(0.0) - 5.0  # the start position is on the track, with a margin
    zoom = scene.layout(PAIRS, wall=0.05, x0=0.0, view="wall")
    assert zoom.scene_x(0.049) == pytest.approx(-10.0)  # ×10: 0.1 mm per unit
    assert zoom.x_min / zoom.zoom == pytest.approx(-6.0)  # the last 6 mm


def test_cloud_arrays_follow_weights_and_contact() -> None:
    rng = np.random.default_rng(3)
    n = 60
    lay = scene.layout(PAIRS, wall=0.05, x0=0.0)
    lane = lay.lanes[1]
    x = 0.05 - np.abs(rng.normal(0.0, 1e-3, n))
    w = rng.random(n)
    w /= w.sum()
    contact = (0.05 - x) < 2e-4
    snap = np.stack([x, np.zeros(n), w, contact.astype(float)], axis=1)
    arr = scene.cloud_arrays(lay, lane, snap, pale=(255, 255, 255))
    pts, cols = arr["points"], arr["colors"]
    assert pts.shape == (n, 3) and pts.dtype == np.float32 and cols.shape == (n, 3) and cols.dtype == np.uint8
    # float32 positions: |X| < 10 mm, so rounding is below 1e-5 mm.
    np.testing.assert_allclose(pts[:, 0], (x - 0.05) * 1e3, atol=1e-5)
    assert np.all(np.abs(pts[:, 1] - lane.y) <= scene.LANE_JITTER + 1e-6)
    heaviest = int(np.argmax(w))
    assert pts[heaviest, 2] == pytest.approx(0.3 + scene.WEIGHT_HEIGHT)
    assert np.all(np.diff(pts[np.argsort(w), 2]) >= -1e-6)  # height grows with weight
    assert tuple(cols[heaviest]) == lane.rgb  # the heaviest particle has the filter's full colour
    assert len(arr["contact_points"]) == int(contact.sum())
    assert np.all(arr["contact_points"][:, 2] > pts[contact][:, 2])  # the marker sits above its particle
    xs = (x - 0.05) * 1e3
    mean = float(np.sum(w * xs))
    assert arr["mean"] == pytest.approx(mean, abs=1e-9)
    assert arr["std"] == pytest.approx(float(np.sqrt(np.sum(w * (xs - mean) ** 2))), abs=1e-9)


def test_zero_weights_do_not_break_the_drawing() -> None:
    lay = scene.layout(PAIRS[:1], wall=0.05, x0=0.0)
    snap = np.zeros((5, 4))
    snap[:, 0] = 0.04
    arr = scene.cloud_arrays(lay, lay.lanes[0], snap, pale=(0, 0, 0))
    assert np.all(np.isfinite(arr["points"])) and np.isfinite(arr["mean"]) and np.isfinite(arr["std"])


def test_shown_subset_is_capped_fixed_and_sorted() -> None:
    assert list(scene.subset(10)) == list(range(10))
    big = scene.subset(100_000, seed=5)
    assert len(big) == scene.MAX_SHOWN and np.all(np.diff(big) > 0)
    assert np.array_equal(big, scene.subset(100_000, seed=5))


@pytest.mark.parametrize("aspect", [0.9, 1.33, 1.78, 2.6])
@pytest.mark.parametrize("n_pairs", [1, 5, 10])
@pytest.mark.parametrize("view", ["approach", "wall", "top"])
def test_camera_frames_every_lane_label_and_tick(view: str, n_pairs: int, aspect: float) -> None:
    """Every corner of the drawn content projects inside the picture, for one to ten lanes and
    panel shapes from portrait to ultra-wide; and the framing is tight (not merely far away)."""
    pairs = [(f, m) for f in ("sir", "nipf", "nspf", "pjpf", "fspf") for m in ("rigid", "compliant")][:n_pairs]
    lay = scene.layout(pairs, wall=0.05, x0=0.0, view=view)
    pos, look, fov = scene.camera_pose(lay, view, aspect)
    lo, hi = scene.content_box(lay)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    ndc = scene.project(corners, np.array(pos), np.array(look), fov, aspect)
    assert np.all(np.isfinite(ndc)) and np.all(np.abs(ndc) <= 1.0), ndc
    assert np.max(np.abs(ndc)) > 0.8, "the content should fill most of the picture"


@pytest.mark.parametrize("view", ["approach", "wall", "top"])
def test_camera_looks_at_the_track_from_above(view: str) -> None:
    lay = scene.layout(PAIRS, wall=0.05, x0=0.0, view=view)
    pos, look, fov = scene.camera_pose(lay, view)
    assert lay.x_min <= look[0] <= 0.0 + 34.0
    assert pos[2] > 0 and pos[1] <= 0 and 0 < fov < np.pi / 2


def test_page_config_is_a_one_trial_run_config_the_cli_accepts() -> None:
    s = LiveSettings()
    cfg = parse_page_config({**DEFAULT_CONFIG, "params": {"stiffness": 2e4}}, s)
    assert cfg.trials == 1 and cfg.traces == "summary" and cfg.kalman
    assert RunConfig.from_dict(cfg.to_dict()) == cfg
    assert parse_page_config({"trials": 20}, s).trials == 20  # several trials: the 10–90 % band
    with pytest.raises(ConfigError) as e:
        parse_page_config({"trials": s.max_trials + 1}, s)
    assert e.value.errors[0][0] == "trials" and "at most" in e.value.errors[0][1]
    with pytest.raises(ConfigError) as e:
        parse_page_config({"nonsense": 1}, s)
    assert e.value.errors[0][0] == "nonsense"
    # A config file written by `csfilter run` loads: kalman and traces are the dashboard's own.
    assert parse_page_config({**cfg.to_dict(), "traces": "all", "kalman": False}, s) == cfg
    # … and its wall, known or estimated (then with the priors of its params)
    est = parse_page_config({**cfg.to_dict(), "wall": "estimated", "params": {"wall_prior": "uniform"}}, s)
    assert est.estimates_wall and est.params.wall_prior == "uniform" and RunConfig.from_dict(est.to_dict()) == est
    with pytest.raises(ConfigError) as e:
        parse_page_config({**cfg.to_dict(), "wall": "guessed"}, s)
    assert e.value.errors == [("wall", "got 'guessed'; allowed: known, estimated")]


def test_dashboard_limits_say_what_to_use_instead() -> None:
    s = LiveSettings(max_particles=1000, max_particle_states=2000, max_steps=600)
    cfg = RunConfig.from_dict(
        {"params": {"particles": 600, "steps": 700}, "filters": ["sir", "nipf"], "models": ["rigid", "compliant"]}
    )
    problems = dict(dashboard_problems(cfg, s))
    assert (
        "2000" in problems["params.particles"]
        and "at most 500 each for 4 filter/model pairs" in problems["params.particles"]
    )
    assert "csfilter run" in problems["params.steps"]
    assert dashboard_problems(RunConfig.from_dict({"filters": ["sir"], "models": ["rigid"]}), s) == []


def test_live_settings_from_the_environment() -> None:
    s = LiveSettings.from_env({"CSFILTER_LIVE_MAX_SESSIONS": "3", "CSFILTER_LIVE_GRACE_S": "2.5"})
    assert s.max_sessions == 3 and s.grace_s == 2.5 and s.max_steps == LiveSettings().max_steps
    with pytest.raises(ValueError, match="CSFILTER_LIVE_MAX_STEPS"):
        LiveSettings.from_env({"CSFILTER_LIVE_MAX_STEPS": "lots"})
    with pytest.raises(ValueError, match="CSFILTER_LIVE_FPS"):
        LiveSettings.from_env({"CSFILTER_LIVE_FPS": "0"})


# ---------------------------------------------------------------------- the steps wire format, the map
def test_a_binary_steps_frame_decodes_to_what_was_encoded() -> None:
    from app.live import decode_message, encode_steps

    rng = np.random.default_rng(1)
    conf = rng.random(7)
    conf[3] = np.nan
    arrays = [("time", "", np.arange(7) * 0.002), ("conf", "nipf/rigid", conf), ("x_lo", "nipf/rigid", rng.random(7))]
    frame = encode_steps({"type": "steps", "gen": 4, "start": 10, "count": 7, "same": ["sir/rigid"]}, arrays)
    n = int.from_bytes(frame[:4], "little")
    assert (4 + n) % 8 == 0, "the arrays start at a multiple of 8 bytes (Float64Array views in the page)"
    assert len(frame) == 4 + n + 8 * 7 * len(arrays)
    m = decode_message(frame)
    assert (m["type"], m["gen"], m["start"], m["count"], m["same"]) == ("steps", 4, 10, 7, ["sir/rigid"])
    assert m["time"] == (np.arange(7) * 0.002).tolist()
    assert m["conf"]["nipf/rigid"][3] is None and m["conf"]["nipf/rigid"][:3] == conf[:3].tolist()
    assert m["band"]["nipf/rigid"]["x_lo"] == arrays[2][2].tolist()
    assert decode_message('{"type": "state"}') == {"type": "state"}


def test_the_wall_posterior_is_a_weighted_histogram_with_weighted_quantiles() -> None:
    from app.live import WALL_BINS, wall_posterior

    rng = np.random.default_rng(2)
    walls = 0.05 + 1e-3 * rng.standard_normal(400)
    w = rng.random(400)
    post = wall_posterior(walls, w)
    assert len(post["edges"]) == WALL_BINS + 1 and post["edges"][0] == walls.min() and post["edges"][-1] == walls.max()
    assert post["share"].sum() == pytest.approx(1.0)
    wn = w / w.sum()
    np.testing.assert_allclose(post["share"], np.histogram(walls, post["edges"], weights=wn)[0])
    assert post["mean"] == pytest.approx(float((wn * walls).sum()))
    order = np.argsort(walls)
    cdf = np.cumsum(wn[order])
    for q, key in ((0.05, "q05"), (0.95, "q95")):  # the smallest wall whose cumulative weight reaches q
        assert post[key] == walls[order][np.argmax(cdf >= q)]
    same = wall_posterior(np.full(5, 0.04), np.ones(5))
    assert same["share"].tolist() == [1.0] and same["q05"] == same["q95"] == 0.04
    given = wall_posterior(walls, w, {"q05": 0.049, "q95": 0.051})
    assert (given["q05"], given["q95"]) == (0.049, 0.051)


def test_the_scene_draws_a_lanes_wall_posterior_at_its_bins_and_its_band_at_its_quantiles() -> None:
    from app.live import wall_posterior

    lay = scene.layout(PAIRS, wall=0.05, x0=0.0, mapped=True)
    lane = lay.lanes[1]
    walls = np.concatenate([np.full(30, 0.048), np.full(10, 0.052), [0.09]])  # 40 mm beyond the wall: off the track
    post = wall_posterior(walls, np.ones(len(walls)))
    m = scene.map_arrays(lay, lane, post)
    edges = post["edges"]
    centres = (0.5 * (edges[:-1] + edges[1:]) - 0.05) * 1e3
    assert m["positions"].shape == (scene.MAP_BINS, 3) and m["positions"].dtype == np.float32
    k = len(centres)
    np.testing.assert_allclose(m["positions"][:k, 0], np.clip(centres, lay.x_min, scene.MAP_X_MAX), atol=1e-5)
    assert np.all(m["positions"][:, 1] == lane.y)
    share = post["share"]
    assert m["weights"][np.argmax(share)] == 1.0 and m["opacities"][np.argmax(share)] == pytest.approx(0.95)
    assert np.all(np.diff(m["opacities"][:k][np.argsort(share)]) >= 0), "the heavier, the more opaque"
    visible = m["scales"][:k, 0] > 0
    assert np.array_equal(visible, (share > 0) & (centres <= scene.MAP_X_MAX)), "no wall for empty or off-track bins"
    assert m["band_lo"] == pytest.approx((post["q05"] - 0.05) * 1e3) and m["band_hi"] == pytest.approx(
        (post["q95"] - 0.05) * 1e3
    )


def test_a_log_upload_takes_the_cli_wall_defaults() -> None:
    from app.live import log_page_config
    from csfilter.params import Params
    from csfilter.scenario import log_config, log_wall_defaults, simulate

    traj = simulate(Params(steps=200), trials=1, seed=3)
    s = LiveSettings()
    page = parse_page_config(DEFAULT_CONFIG, s)
    cfg, note = log_page_config(page, traj)
    data, want_note = log_wall_defaults({k: v for k, v in DEFAULT_CONFIG.items()}, traj)
    want = log_config(RunConfig.from_dict(data), traj)
    assert cfg.estimates_wall and note == want_note and cfg.params == want.params and cfg.trials == 1
    # a wall the user set is kept known; a wall prior the user set is kept
    cfg2, note2 = log_page_config(page.replace(params={"wall": 0.0497}), traj)
    assert not cfg2.estimates_wall and cfg2.params.wall == 0.0497 and note2 is None
    own = page.replace(wall="estimated", params={"wall_prior_std": 0.002})
    cfg3, _ = log_page_config(own, traj)
    assert cfg3.estimates_wall and cfg3.params.wall_prior == "normal" and cfg3.params.wall_prior_std == 0.002


# ---------------------------------------------------------------------- the session's command table
def test_every_command_the_page_or_server_sends_has_a_handler() -> None:
    """The page's commands (every ``send({type: …})`` in the modules of static/) and the server's own
    (``_INTERNAL``: posted by the websocket route, viser and the log upload) each have exactly one
    handler in the session's table, and the table holds nothing else."""
    import re
    from pathlib import Path

    from app.api.live import _INTERNAL
    from app.live import LiveSession

    js = "\n".join(p.read_text(encoding="utf-8") for p in (Path(__file__).resolve().parents[2] / "static").glob("*.js"))
    page = set(re.findall(r'send\(\{ *type: "(\w+)"', js))
    page |= set(re.findall(r'send\(\{ *type: \w+(?:\.\w+)* \? "(\w+)" : "(\w+)"', js)[0])  # play / pause
    assert {"config", "play", "pause", "seek", "teach"} <= page  # the scan finds the page's commands
    assert set(LiveSession._HANDLERS) == page | _INTERNAL
    assert all(h.__name__ == f"_on_{k}" for k, h in LiveSession._HANDLERS.items())
