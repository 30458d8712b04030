"""Tests of ``csfilter bench``: the agreement check an implementation must pass before it is
timed, the memory claims, and a tiny plan through every stage of the run and its report. (The
engine's pinned outputs are in ``tests/engine/test_pinned_outputs.py``.)
"""

from __future__ import annotations

from typing import Any

import pytest

# The agreement check at small sizes: 150 particles, 300 steps, 48 seeds per implementation,
# a pool of 256 csfilter runs, and 99 csfilter pseudo-peers for each null distribution (so a
# correct implementation is refused by one of the four statistical tests with probability at
# most 4/100 for a random draw; the seeds are fixed, so the outcome is deterministic).
AGREE = {"steps": 300, "seeds": 48, "pool": 256, "null_reps": 99}


@pytest.fixture(scope="module")
def reference():  # type: ignore[no-untyped-def]
    from csfilter.bench import agreement, peers

    return agreement.Reference.build(peers.make_problem(steps=AGREE["steps"], particles=150), **AGREE)


def _impl(name: str):  # type: ignore[no-untyped-def]
    from csfilter.bench import peers

    return next(i for i in peers.IMPLEMENTATIONS if i.name == name)


@pytest.mark.parametrize(
    "name", ["csfilter, 1 call/step", "numpy reference", "FilterPy + numpy", "pfilter", "particles", "Stone Soup"]
)
def test_every_implementation_agrees_with_csfilter(reference, name: str) -> None:  # type: ignore[no-untyped-def]
    """Every test passes, and the resampler of every run was given exactly N particles."""
    from csfilter.bench import peers

    impl = _impl(name)
    why = peers.available(impl)
    if why is not None:
        pytest.skip(why)
    a = reference.check(impl)
    assert a.ok, a.describe()
    assert set(a.checks) == {"physics", "variance", "step variance", "resamplings", "particles seen"}
    assert a.sizes_seen == (150,) and a.resamplings is not None and a.resamplings > 0


def _broken(particles_divisor: int = 1, **changes: float):  # type: ignore[no-untyped-def]
    """The numpy reference with its parameters changed (or 1/divisor of the particles)."""
    import dataclasses

    from csfilter.bench import peers

    what = [f"{k}={v}" for k, v in changes.items()] + ([f"N/{particles_divisor}"] if particles_divisor > 1 else [])

    class Broken(peers.NumpyReference):
        name = "numpy reference with " + ", ".join(what)

        def __init__(self, problem: peers.Problem, seed: int, *, trials: int = 1):
            n = problem.params.particles // particles_divisor
            super().__init__(problem.with_particles(n), seed, trials=trials)
            self.p = dataclasses.replace(self.p, **changes)

    return Broken


@pytest.mark.parametrize(
    "changes",
    [{"mass": 2.1}, {"input_noise": 0.4}, {"wall": 0.0502}],
    ids=["mass+5%", "input-noise-20%", "wall+0.2mm"],
)
def test_the_agreement_check_refuses_a_wrong_filter(reference, changes: dict[str, float]) -> None:  # type: ignore[no-untyped-def]
    """A filter that is slightly wrong (5 % mass, 20 % input noise, 0.2 mm wall) gets no time."""
    a = reference.check(_broken(**changes))
    assert not a.ok, a.describe()


def test_the_agreement_check_refuses_a_cheaper_filter(reference) -> None:  # type: ignore[no-untyped-def]
    """Cheaper filters whose traces look plausible are refused, each by the test made for it:
    10× fewer particles (the resampler is given 15, and the estimates vary ~10× more from seed to
    seed), no resampling (none counted), a 20 % wider likelihood (weights degenerate more slowly:
    fewer resamplings). The statistic's standard error is csfilter's, so a noisier filter does not
    widen its own tolerance."""
    from csfilter.bench import peers

    p = reference.problem.params
    honest = reference.check(peers.NumpyReference)
    assert honest.ok, honest.describe()

    few = reference.check(_broken(particles_divisor=10))
    assert not few.ok and not few.checks["particles seen"] and not few.checks["variance"], few.describe()
    assert few.sizes_seen == (15,)

    none = reference.check(_broken(ess_threshold=0.0))
    assert not none.ok and not none.checks["resamplings"], none.describe()
    assert none.resamplings == 0.0 and none.sizes_seen == ()

    wide = reference.check(_broken(obs_noise=1.2 * p.obs_noise))
    assert not wide.ok and not wide.checks["resamplings"], wide.describe()
    assert wide.resamplings is not None and wide.resamplings < honest.resamplings  # type: ignore[operator]


def test_the_agreement_check_refuses_a_third_of_the_particles_behind_a_faked_tally(reference) -> None:  # type: ignore[no-untyped-def]
    """A peer that runs N/3 particles and reports every resampling as given N (its tally faked):
    the tally passes, so the statistics must see it: the Monte-Carlo spread over seeds of the
    estimates and of their steps is ~3× csfilter's, beyond every pseudo-peer of both variance
    tests' nulls."""
    n = reference.problem.params.particles
    base = _broken(particles_divisor=3)

    class Faked(base):  # type: ignore[valid-type, misc]
        name = "numpy reference with N/3, its tally faked"

        def run(self, steps: int):  # type: ignore[no-untyped-def]
            out = super().run(steps)
            self.events = [(k, n) for k, _ in self.events]
            return out

    faked = reference.check(Faked)
    assert faked.sizes_seen == (n,) and faked.checks["particles seen"]  # the fake fools the tally
    assert not faked.ok and not faked.checks["variance"] and not faked.checks["step variance"], faked.describe()


def test_the_agreement_check_over_other_seed_sets_refuses_the_cheats_not_the_honest(reference) -> None:  # type: ignore[no-untyped-def]
    """The power and the false refusals beyond one fixed set of seeds: over 4 more disjoint sets of
    48 seeds, N/3 behind a faked tally and the input noise 20 % low are refused in every set, the
    honest numpy reference in at most one (each of the four statistical tests refuses an honest
    peer with probability 1/100; measured over 20 sets: none; the module csfilter.bench.agreement
    gives the figures)."""
    n = reference.problem.params.particles
    base = _broken(particles_divisor=3)

    class Faked(base):  # type: ignore[valid-type, misc]
        name = "numpy reference with N/3, its tally faked"

        def run(self, steps: int):  # type: ignore[no-untyped-def]
            out = super().run(steps)
            self.events = [(k, n) for k, _ in self.events]
            return out

    from csfilter.bench import peers

    sets = [1000 + AGREE["seeds"] * j for j in range(4)]
    honest = [reference.check(peers.NumpyReference, first_seed=s) for s in sets]
    assert sum(not a.ok for a in honest) <= 1, [a.describe() for a in honest if not a.ok]
    for cheat in (Faked, _broken(input_noise=0.4)):
        for s in sets:
            a = reference.check(cheat, first_seed=s)
            assert not a.ok, a.describe()


def test_a_peer_resampler_is_counted_by_the_bench_not_by_the_peer() -> None:
    """The tally wraps the library's resampler: FilterPy's events are the calls of its own
    ``systematic_resample``, and a run's events match the steps where ESS < N/2 in its weights."""
    from csfilter.bench import peers

    impl = _impl("FilterPy + numpy")
    if peers.available(impl) is not None:
        pytest.skip("FilterPy not installed")
    obj = impl(peers.make_problem(steps=200, particles=150), 0)
    obj.run(200)
    assert obj.events and all(n == 150 for _, n in obj.events)
    steps = [k for k, _ in obj.events]
    assert steps == sorted(set(steps)) and steps[0] < 20  # at most once a step; early, when the prior is wide


@pytest.mark.parametrize("n", [150, 10_000])
def test_filterpy_in_place_reproduces_the_book_form(n: int) -> None:
    """The timed FilterPy peer (arrays allocated once, updated in place) is the book's filter:
    the same resamplings (steps and sizes) and traces equal to rounding in the final sums, over
    300 steps and three seeds."""
    import numpy as np

    from csfilter.bench import peers

    if peers.available(peers.FilterPy) is not None:
        pytest.skip("FilterPy not installed")
    pr = peers.make_problem(steps=300, particles=n)
    for seed in range(3):
        book, fast = peers.FilterPyBook(pr, seed), peers.FilterPy(pr, seed)
        a, b = book.run(300), fast.run(300)
        assert fast.events == book.events and len(book.events) >= 3
        assert np.abs(a[:, 0] - b[:, 0]).max() <= 1e-15  # m; a position near 0.05 m has ulps of 7e-18
        assert np.abs(a[:, 1] - b[:, 1]).max() <= 1e-15


def test_a_batch_without_history_uses_memory_independent_of_steps() -> None:
    """tracemalloc peak of a NIPF run with traces='none': the same for 200 and 2000 steps (to
    2 %, allocator noise), and about 10× for 10× the particles (8–12×: fixed costs)."""
    from csfilter.bench import session_peak

    session_peak(1000, 5)  # compile outside the measurement
    short, arrays = session_peak(20_000, 200)
    long, _ = session_peak(20_000, 2000)
    assert abs(long - short) <= 0.02 * short
    assert short <= 2.0 * arrays
    big, _ = session_peak(200_000, 200)
    assert 8.0 <= big / short <= 12.0


_TINY = {
    "steps": {150: 100, 2000: 20},
    "repeats": {150: 2, 2000: 1},
    "budget_s": 0.5,
    "max_run_s": 2.0,
    "agree_steps": 100,
    "agree_seeds": 4,
    "agree_pool": 16,
    "agree_null": 9,
    "batch_trials": 4,
    "batch_particles": 200,
    "batch_steps": 20,
    "batch_repeats": 1,
    "recompute_steps": 100,
    "recompute_repeats": 2,
    "memory_particles": 20_000,
    "memory_steps": 5,
    "map_sizes": (150,),
    "copy_mb": 8,
    "linearity": False,
    "approximate": True,
}


def test_bench_runs_end_to_end_prints_the_targets_and_writes_json_and_the_readme(  # type: ignore[no-untyped-def]
    tmp_path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """A tiny plan through every stage of ``csfilter bench --quick``: the header (date, machine,
    affinity, load) first, every target line marked approximate with its figure and its distance
    to the compute floor, the JSON file, and the README section replaced between its markers."""
    import json

    from csfilter import bench
    from csfilter.bench import report as R
    from csfilter.cli import main

    monkeypatch.setattr(bench, "QUICK", bench.Plan(**_TINY))  # type: ignore[arg-type]
    monkeypatch.setattr(R, "TARGET_SPEEDUP", {150: 20.0, 2000: 4.0})
    out = tmp_path / "bench.json"
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\nbefore\n{R.README_BEGIN}\nold figures\n{R.README_END}\nafter\n")
    assert main(["bench", "--quick", "--budget", "0.5", "--json", str(out), "--write-readme", str(readme)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    head = "\n".join(lines[:5])
    assert "csfilter bench --quick (APPROXIMATE" in head and "UTC" in head and "affinity [" in head
    assert "load average" in head
    doc = json.loads(out.read_text())
    assert doc["plan"]["budget_s"] == 0.5 and "Up to 0.5 s per implementation and size" in text
    names = {r["implementation"] for r in doc["timings"]}
    assert {"csfilter", "numpy reference"} <= names
    assert all(r["steps"] == {"150": 100, "2000": 20}[str(r["particles"])] for r in doc["timings"])
    assert all(r["us_per_step"] > 0 and r["repeats"] >= 1 for r in doc["timings"])
    keys = [t["key"] for t in doc["targets"]]
    assert keys[:6] == ["speedup_150", "speedup_2000", "batch", "recompute", "memory", "map_150"]
    for tg in doc["targets"]:
        assert tg["approximate"] is True and tg["met"] in (True, False)
        line = next(x for x in lines if tg["target"] in x and x.lstrip().startswith("["))
        assert ("[met" in line) == tg["met"] and "(approximate)" in line and tg["figure"] in line
        if tg["met"] is False:
            assert tg["limit"] and f"limited by {tg['limit']}" in text
    assert any("the 1-core floor" in t["floor"] for t in doc["targets"])
    # the map's cost in stages: they add up to what the map costs in all, each printed where it is judged
    (row,) = doc["map_cost"]
    stages = row["stages"]
    assert [s["stage"] for s in stages] == ["posterior", "liu_west", "exact"]
    extra_ns = (row["estimated_us_per_step"] - row["known_us_per_step"]) * 1e3 / row["particles"]
    assert sum(s["ns_per_particle_step"] for s in stages) == pytest.approx(extra_ns, rel=1e-9, abs=1e-9)
    assert row["known_ns_per_particle_step"] == pytest.approx(row["known_us_per_step"] * 1e3 / row["particles"])
    if not next(t for t in doc["targets"] if t["key"] == "map_150")["met"]:
        map_line = next(x for x in lines if "limited by the map's own work" in x)
        assert all(f"{s['what']} {s['ns_per_particle_step']:+.1f} ns" in map_line for s in stages)
    assert "Compute floor (measured, CPU time;" in text and "the engine's Philox" in text
    bd = doc["bound"]
    assert bd["floor_clock"].startswith("CPU time") and 0 < bd["floor_cpu_share"] <= 1.05
    floor = min(bd["normal_draw_ns_numba"], bd["normal_draw_ns_engine"]) + bd["exp_ns"]
    assert bd["compute_floor_ns_per_particle_step"] == pytest.approx(floor)
    # the CPU the run received and whether the machine was loaded, in the JSON and the terminal
    m = doc["machine"]
    assert (
        m["cpu_seconds"] > 0
        and m["wall_seconds"] > 0
        and m["cpu_share"] == pytest.approx(m["cpu_seconds"] / (m["wall_seconds"] * m["cores"]))
    )
    assert m["loaded"] == (m["loadavg_start"][0] > 0.5 * len(m["affinity"]))
    assert ("LOADED MACHINE: " in text) == m["loaded"] and "% of" in text and "at end; this process received" in text
    assert doc["memory"]["ratio"] >= doc["memory"]["tracemalloc_ratio"] > 1
    md = readme.read_text()
    assert md.startswith("# x\n\nbefore\n") and md.endswith(f"{R.README_END}\nafter\n") and "old figures" not in md
    section = md.split(R.README_BEGIN)[1].split(R.README_END)[0]
    assert "Approximate" in section and doc["machine"]["date"] in section
    assert all(t["target"] in section for t in doc["targets"])
    assert "Agreement first (4 seeds × 100 steps each" in section and "numpy reference agrees" in section
    assert f"a normal draw {min(bd['normal_draw_ns_numba'], bd['normal_draw_ns_engine']):.2f} ns" in section


def test_write_readme_needs_the_markers_before_it_runs(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A README without the markers is refused at once (exit 2), not after the run."""
    from csfilter.cli import main

    readme = tmp_path / "README.md"
    readme.write_text("# no markers\n")
    assert main(["bench", "--quick", "--write-readme", str(readme)]) == 2
    assert readme.read_text() == "# no markers\n"


def test_without_peers_the_bench_says_so_first_and_compares_with_the_numpy_reference(  # type: ignore[no-untyped-def]
    monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    """No peer library importable: the first line says so, no peer is run, and the speed-up
    targets name the numpy reference, measured in the same run."""
    from csfilter import bench
    from csfilter.bench import peers
    from csfilter.bench import report as R

    real = peers.available
    monkeypatch.setattr(
        peers, "available", lambda impl: f"{impl.library} not importable (test)" if impl.library else real(impl)
    )
    monkeypatch.setattr(R, "TARGET_SPEEDUP", {150: 20.0, 2000: 4.0})
    rep = bench.run_bench(plan=bench.Plan(**{**_TINY, "map_sizes": ()}))  # type: ignore[arg-type]
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("NO PEER LIBRARY INSTALLED: comparing against the numpy reference only")
    assert {r["implementation"] for r in rep.timings} == {"csfilter", "csfilter, 1 call/step", "numpy reference"}
    for n in (150, 2000):
        tg = next(t for t in rep.targets if t["key"] == f"speedup_{n}")
        ref = next(r for r in rep.timings if r["implementation"] == "numpy reference" and r["particles"] == n)
        assert "numpy reference (no peer installed)" in tg["target"]
        key = "csfilter_cpu_speedup" if tg["clock"] == "CPU" else "csfilter_speedup"
        assert tg["clock"] == ("CPU" if R.loaded(rep) else "wall")
        assert tg["value"] == pytest.approx(ref[key])


def test_runs_beyond_max_run_are_not_timed_but_the_fastest_peer_always_is(capsys) -> None:  # type: ignore[no-untyped-def]
    """With a limit no run can meet, csfilter and the one peer predicted fastest are still timed
    at every size (so every speed-up target has a figure); every other implementation is listed
    as not timed, with its predicted time."""
    from csfilter import bench
    from csfilter.bench import peers
    from csfilter.bench import report as R

    rep = bench.run_bench(plan=bench.Plan(**{**_TINY, "max_run_s": 1e-9, "map_sizes": ()}))  # type: ignore[arg-type]
    out = capsys.readouterr().out
    have_peers = any(peers.available(c) is None for c in peers.PEERS)
    peer_names = {c.name for c in peers.PEERS} if have_peers else {"numpy reference"}
    for n in _TINY["steps"]:  # type: ignore[attr-defined]
        timed = {r["implementation"] for r in rep.timings if r["particles"] == n}
        assert "csfilter" in timed and len(timed & peer_names) == 1 and len(timed) == 2, timed
        skipped = {s["implementation"] for s in rep.skipped if s["particles"] == str(n)}
        assert skipped == {c.name for c in peers.IMPLEMENTATIONS if peers.available(c) is None} - timed
        assert (
            f"not timed: numpy reference at {R.n_label(n)} particles (one run of" in out or "numpy reference" in timed
        )
    assert all(t["met"] is not None for t in rep.targets if t["key"].startswith("speedup_"))


def test_a_run_is_provisional_when_the_machine_was_loaded_as_it_started() -> None:
    from types import SimpleNamespace

    from csfilter.bench.report import loaded

    def machine(start: list[float], end: list[float]) -> Any:
        return SimpleNamespace(machine={"loadavg_start": start, "loadavg_end": end, "affinity": [0, 1]})

    assert not loaded(machine([0.75, 0.9, 1.8], [1.9, 1.7, 1.8]))  # the end is the benchmark's own load
    assert loaded(machine([1.2, 0.9, 0.8], [0.5, 0.5, 0.5]))
    assert not loaded(machine([], []))


@pytest.mark.parametrize("flag", ["--max-run", "--budget"])
@pytest.mark.parametrize("value", ["0", "-3", "nan", "inf"])
def test_time_limits_must_be_positive_finite_seconds(flag: str, value: str, capsys) -> None:  # type: ignore[no-untyped-def]
    """A limit that is not a positive, finite number of seconds is refused before any run, naming
    the flag, the value and what is allowed."""
    from csfilter.cli import main

    assert main(["bench", "--quick", flag, value]) == 2
    err = capsys.readouterr().err
    assert flag in err and value in err.lower() and "positive, finite number of seconds" in err
    assert "Timing full runs" not in err
