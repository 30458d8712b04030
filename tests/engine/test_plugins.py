"""One plug point per concept: a filter variant and a resampling scheme, each added in the test
itself (one declaration, one registered function) and run through :func:`csfilter.run`.

- The toy variant, a *projected NIPF* (NIPF's noisy input plus PJPF's constraint weight), is a
  combination none of the five declares, registered after the kernels were built: it runs on the
  compiled step's general loop. In free motion the constraint factor is 1 and the model is
  linear-Gaussian, so its posterior must converge to the Kalman filter's, the reference.
- The general loop and a declared variant's generated specialisation compute the same numbers:
  a toy with NIPF's flags that is specialised for nothing, given NIPF's streams, reproduces
  NIPF bit for bit.
- The toy scheme is systematic resampling written in NumPy, a plain Python function that the
  compiled filters call through object mode. It must reproduce the compiled ``systematic`` run
  bit for bit, through ``run``: the same seed, the same resampling uniforms, the same copies.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

import csfilter
from csfilter import Params, ParticleFilter, RunConfig, resampling, simulate, variants
from csfilter._kernels.layout import OUT_FIELDS
from csfilter._kernels.step import move_dispatch_source
from csfilter.params import ConfigError
from csfilter.variants import VARIANTS, Variant

TOY = Variant(
    "toypjnipf",
    "PJ-NIPF",
    "Toy: NIPF's noisy input with PJPF's weight on the distance to the contact constraint.",
    input_noise=True,
    projection=True,
)


@pytest.fixture
def toy_variant(monkeypatch: pytest.MonkeyPatch) -> Iterator[Variant]:
    monkeypatch.setitem(VARIANTS, TOY.name, TOY)  # removed again after the test
    yield TOY


def _np_systematic(w: np.ndarray, unif: np.ndarray, counts: np.ndarray) -> None:
    """Systematic resampling in NumPy: positions (j + U)/N, each counted for the particle whose
    cumulative-weight interval holds it (the rounding excess to the last positive weight)."""
    n = w.shape[0]
    last = int(np.flatnonzero(w > 0.0)[-1])
    positions = (np.arange(n) * 1.0 + unif[0]) * (1.0 / n)
    owner = np.minimum(np.searchsorted(np.cumsum(w), positions, side="right"), last)
    counts[:] = np.bincount(owner, minlength=n)


@pytest.fixture
def toy_scheme(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    registry = dict(resampling.REGISTRY)
    resampling.register("toy-systematic", _np_systematic, resampling.one)
    yield "toy-systematic"
    resampling.REGISTRY.clear()
    resampling.REGISTRY.update(registry)


def test_a_toy_variant_runs_through_run_and_matches_the_kalman_filter_in_free_motion(toy_variant: Variant) -> None:
    cfg = RunConfig.from_dict(
        {
            "filters": [toy_variant.name],
            "models": ["rigid"],
            "trials": 3,
            "seed": 4,
            "traces": "all",
            "params": {"wall": 10.0, "steps": 300, "particles": 4000},
        }
    )
    result = csfilter.run(cfg)
    name = f"{toy_variant.name}/rigid"
    assert (toy_variant.name, "rigid") in result.metrics
    every = result.traces["every"]
    pf, kf = every[name], every["kalman"]
    fields = OUT_FIELDS
    assert not pf[:, :, fields.index("confidence")].any()  # free motion: the constraint factor is 1
    z = (pf[:, :, fields.index("mean_x")] - kf[:, :, 0]) / kf[:, :, 2]
    # the bound of tests/test_filters.py's NIPF-vs-Kalman test, at the same N
    assert float(np.sqrt(np.mean(z * z))) <= 0.1
    ratio = pf[:, 50:, fields.index("std_x")] / kf[:, 50:, 2]
    assert 0.85 < float(np.median(ratio)) < 1.15


def test_the_general_loop_reproduces_a_generated_specialisation_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    nipf = VARIANTS["nipf"]
    plain = Variant("toyplain", "plain", "NIPF's flags, specialised for nothing", input_noise=True, specialised=())
    monkeypatch.setitem(VARIANTS, plain.name, plain)
    assert "toyplain" not in move_dispatch_source(VARIANTS.values()) and nipf.specialised
    p = Params.from_dict({"steps": 400, "particles": 700, "wall": 0.05})
    for model in ("rigid", "compliant"):
        traj = simulate(p, trials=2, seed=3)
        outs = []
        for name in ("nipf", "toyplain"):
            pf = ParticleFilter(name, model, p, seed=3, trial_ids=2)
            if name == "toyplain":  # NIPF's own streams, so that only the loop differs
                ref = ParticleFilter("nipf", model, p, seed=3, trial_ids=2)
                pf.streams, pf._prior_rng = ref.streams, ref._prior_rng
            pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
            outs.append(pf.step(traj.reading[:, :-1], traj.obs[:, 1:])[0])
        assert outs[0][:, :, OUT_FIELDS.index("confidence")].any()  # the wall is reached
        assert np.array_equal(outs[0], outs[1], equal_nan=True), model


@pytest.mark.parametrize("bias", ["known", "normal"])
def test_the_general_loop_reproduces_the_gibbs_loops_with_the_bias_known_or_estimated(
    monkeypatch: pytest.MonkeyPatch, bias: str
) -> None:
    """The gibbs move's specialised loops skip the bias row when the bias is known
    (Method.mapped_bias); the general loop always reads it (0 where known): the same bits."""
    plain = Variant("toyplain", "plain", "NIPF's flags, specialised for nothing", input_noise=True, specialised=())
    monkeypatch.setitem(VARIANTS, plain.name, plain)
    p = Params.from_dict(
        {"steps": 300, "particles": 1500, "wall_prior_mean": 0.053, "wall_prior_std": 0.005, "ft_bias_prior": bias}
    )
    traj = simulate(p, trials=2, seed=3)
    outs = []
    for name in ("nipf", "toyplain"):
        pf = ParticleFilter(name, "rigid", p, seed=3, trial_ids=2, estimate_map=True)
        assert pf.tracks_wall_stats and pf._method.mapped_bias == (bias != "known")
        if name == "toyplain":  # NIPF's own streams, so that only the loop differs
            ref = ParticleFilter("nipf", "rigid", p, seed=3, trial_ids=2, estimate_map=True)
            pf.streams, pf._prior_rng, pf._map_rng = ref.streams, ref._prior_rng, ref._map_rng
        pf.initialize(traj.obs[:, 0], traj.reading[:, 0])
        outs.append((pf.step(traj.reading[:, :-1], traj.obs[:, 1:])[0], pf.map_state.stats.copy()))
    assert outs[0][0][:, :, OUT_FIELDS.index("confidence")].any()  # the wall is reached
    assert np.array_equal(outs[0][0], outs[1][0], equal_nan=True)
    assert np.array_equal(outs[0][1], outs[1][1], equal_nan=True)


def test_a_variant_with_an_earlier_ones_flags_adds_no_branch_and_new_flags_add_theirs(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the generated source is part of the kernel cache's key: the same source, no recompile
    before = move_dispatch_source(VARIANTS.values())
    twin = Variant("toytwin", "twin", "NIPF's flags under another name", input_noise=True)
    monkeypatch.setitem(VARIANTS, twin.name, twin)
    assert move_dispatch_source(VARIANTS.values()) == before
    new = Variant("toynew", "new", "flags no declared variant has", input_noise=True, projection=True)
    monkeypatch.setitem(VARIANTS, new.name, new)
    after = move_dispatch_source(VARIANTS.values())
    added = [ln.strip() for ln in after.splitlines() if ln not in before.splitlines()]
    # its two models in its two wall modes, a branch each (projection: no wall-statistics loop)
    assert sum(ln.endswith(", wall known") or ln.endswith(", wall estimated") for ln in added) == 4, added
    assert all("toynew" in ln for ln in added if ln.startswith("if ") and "#" in ln), added


def test_a_toy_scheme_runs_through_run_and_reproduces_the_compiled_one(toy_scheme: str) -> None:
    def result(scheme: str) -> csfilter.RunResult:
        return csfilter.run(
            RunConfig.from_dict(
                {
                    "filters": ["nipf", "fspf"],
                    "trials": 2,
                    "seed": 9,
                    "traces": "all",
                    "params": {"resampling": scheme, "steps": 600, "particles": 300},
                }
            )
        )

    compiled, toy = result("systematic"), result(toy_scheme)
    assert toy.config.params.resampling == toy_scheme
    for name, trace in compiled.traces["every"].items():
        resampled = trace[..., OUT_FIELDS.index("resampled")] if "/" in name else None
        assert resampled is None or resampled.sum() > 20  # the scheme is really exercised
        assert np.array_equal(trace, toy.traces["every"][name], equal_nan=True), name


def test_names_that_are_not_registered_are_refused_with_the_registered_ones_listed(toy_variant: Variant) -> None:
    with pytest.raises(ConfigError) as e:
        RunConfig.from_dict({"filters": ["nope"], "params": {"resampling": "nope"}})
    text = str(e.value)
    assert "toypjnipf" in text and "residual" in text


def test_a_variant_declaration_that_the_step_cannot_run_is_refused() -> None:
    with pytest.raises(ValueError, match="input_noise and force_state"):
        Variant("bad", "bad", "", input_noise=True, force_state=True)
    with pytest.raises(ValueError, match="state_noise"):
        Variant("bad", "bad", "", input_noise=True, state_noise=True)
    with pytest.raises(ValueError, match="already registered"):
        variants.register(Variant("nipf", "NIPF", "another"))
