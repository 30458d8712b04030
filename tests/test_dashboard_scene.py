"""Dashboard pieces without a server or browser: the scene geometry (app.scene), the page config
parsing and the live-session limits (app.sessions)."""

from __future__ import annotations

import numpy as np
import pytest

from app import scene
from app.sessions import DEFAULT_CONFIG, LiveSettings, dashboard_problems, parse_page_config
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
    cfg = RunConfig.from_dict({"params": {"particles": 600, "steps": 700}, "filters": ["sir", "nipf"], "models": ["rigid", "compliant"]})
    problems = dict(dashboard_problems(cfg, s))
    assert "2000" in problems["params.particles"] and "at most 500 each for 4 filter/model pairs" in problems["params.particles"]
    assert "csfilter run" in problems["params.steps"]
    assert dashboard_problems(RunConfig.from_dict({"filters": ["sir"], "models": ["rigid"]}), s) == []


def test_live_settings_from_the_environment() -> None:
    s = LiveSettings.from_env({"CSFILTER_LIVE_MAX_SESSIONS": "3", "CSFILTER_LIVE_GRACE_S": "2.5"})
    assert s.max_sessions == 3 and s.grace_s == 2.5 and s.max_steps == LiveSettings().max_steps
    with pytest.raises(ValueError, match="CSFILTER_LIVE_MAX_STEPS"):
        LiveSettings.from_env({"CSFILTER_LIVE_MAX_STEPS": "lots"})
    with pytest.raises(ValueError, match="CSFILTER_LIVE_FPS"):
        LiveSettings.from_env({"CSFILTER_LIVE_FPS": "0"})
