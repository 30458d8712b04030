"""Compiled kernels that never break an install (csfilter.kernel_cache), tried with real processes.

Each test that starts processes gives them their own cache folder (CSFILTER_CACHE_DIR in a
tmp_path), either empty or holding copies of kernel groups from the test session's verified
cache; never the per-user one. To keep compiles short, the tests that only need *some* kernels
use the two smallest groups — the truth simulation (``csfilter.scenario``, 5 kernels) and the
Kalman filter (``csfilter.kalman``, 1 kernel), compiled lazily on first use, about 1–3 s — which
go through exactly the same lock, manifest and checks as the particle-filter group. The README
example loads the particle-filter group from such a copy; ``csfilter serve`` compiles it from an empty
cache (the package ``csfilter._kernels``, one group of 46 kernels, about 100–130 s here).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import kernel_child
import pytest
from conftest_web import ROOT, browser, free_port  # noqa: F401  (browser: a fixture)

from csfilter import kernel_cache

HERE = Path(__file__).resolve().parent
SMALL = ("csfilter.scenario", "csfilter.kalman")
TIMEOUT = 300  # s: a bound on any child (no test here compiles the particle filters: 197–276 s on this 2-core machine)


# --------------------------------------------------------------------------- helpers
def _group(module: str) -> Any:
    return next(g for g in kernel_cache.groups() if g.module == module)


def copy_groups(root: Path, modules: tuple[str, ...]) -> dict[str, Path]:
    """Copies of the session's verified group folders under ``root``: {module: folder}."""
    root.mkdir(parents=True, exist_ok=True)
    out = {}
    for m in modules:
        src = _group(m).folder
        assert (src / kernel_cache.MANIFEST).exists(), f"the session's cache lacks {m}"
        dst = root / src.name
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns(kernel_cache.LOCK, "*.tmp.*"))
        out[m] = dst
    return out


def env_for(root: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("CSFILTER_CACHE_DIR", "NUMBA_CACHE_DIR")}
    return {**env, "CSFILTER_CACHE_DIR": str(root), "PYTHONUNBUFFERED": "1", **extra}


def child(mode: str, root: Path, *barrier: Path, **extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(HERE / "kernel_child.py"), mode, *map(str, barrier)],
        env=env_for(root, **extra),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def finish(p: subprocess.Popen[str]) -> dict[str, Any]:
    out, err = p.communicate(timeout=TIMEOUT)
    assert p.returncode == 0, f"exit {p.returncode}\n{err[-3000:]}"
    doc: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    doc["stderr"] = err
    return doc


def verify_folder(folder: Path) -> dict[str, str]:
    """An independent check of a group folder: the manifest lists every cache file, with its
    SHA-256, and nothing else is left behind (no temporary or progress files)."""
    manifest = json.loads((folder / "manifest.json").read_text())
    files = manifest["files"]
    on_disk = {p.name for p in folder.iterdir()} - {"manifest.json", ".lock"}
    assert on_disk == set(files), f"files not in the manifest: {on_disk ^ set(files)}"
    assert all(n.endswith((".nbi", ".nbc")) for n in files)
    for name, digest in files.items():
        assert hashlib.sha256((folder / name).read_bytes()).hexdigest() == digest, name
    return dict(files)


@pytest.fixture(scope="module")
def reference() -> str:
    """The small workload's result in this process (kernels from the session's cache)."""
    return kernel_child.small()


# --------------------------------------------------------------------------- in-process checks
def test_every_kernel_of_the_engine_uses_the_checked_cache() -> None:
    from numba.core.dispatcher import Dispatcher

    import csfilter

    pkg = Path(csfilter.__file__).parent
    for f in sorted(pkg.rglob("*.py")):
        if f.name == "kernel_cache.py":
            continue
        text = f.read_text()
        # numba's own disk cache would write from any process, unlocked and unchecked
        assert "cache=True" not in text, f"{f.name} caches kernels outside kernel_cache"
    found = 0
    for name, mod in list(sys.modules.items()):
        if name == "csfilter" or name.startswith("csfilter."):
            for obj in vars(mod).values():
                if isinstance(obj, Dispatcher):
                    assert isinstance(obj._cache, kernel_cache._GuardedCache), f"{name}: {obj}"
                    found += 1
    assert found >= 30
    assert {g.module for g in kernel_cache.groups()} == {
        "csfilter._kernels",
        "csfilter.resampling",
        "csfilter.scenario",
        "csfilter.kalman",
        "csfilter.scores",
        "csfilter.baselines.base",
        "csfilter.baselines.cusum",
        "csfilter.baselines.imm",
        "csfilter.metrics.accumulate",
    }


def test_cache_folder_is_per_user_and_keyed_by_versions_cpu_and_kernel_source(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import llvmlite
    import numba
    import platformdirs

    monkeypatch.delenv("CSFILTER_CACHE_DIR", raising=False)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert kernel_cache.cache_root() == Path(platformdirs.user_cache_dir("csfilter", appauthor=False))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "n"))
    assert kernel_cache.cache_root() == tmp_path / "n"
    monkeypatch.setenv("CSFILTER_CACHE_DIR", str(tmp_path / "c"))
    assert kernel_cache.cache_root() == tmp_path / "c"  # CSFILTER_CACHE_DIR first

    from numba.core.registry import cpu_target

    g = _group("csfilter._kernels")
    key = g.key()
    triple, cpu, _ = cpu_target.target_context.codegen().magic_tuple()
    import csfilter

    assert (key["csfilter"], key["numba"], key["llvmlite"]) == (
        csfilter.__version__,
        numba.__version__,
        llvmlite.__version__,
    )
    assert (key["target"], key["cpu"]) == (triple, cpu)
    pkg = Path(csfilter.__file__).parent
    # every module of the package (layout, which declares no kernels, too: its constants and
    # bundle layouts are compiled in), the source of every function it compiles and of the code
    # it generates from the variant declarations (so a changed declaration never loads another's
    # cache); the groups it calls by digest
    from csfilter import _kernels
    from csfilter._kernels.drivers import entry_source
    from csfilter._kernels.step import move_dispatch_source
    from csfilter.variants import VARIANTS

    generated = {
        "<csfilter-generated-csfilter._kernels.step._move_variant>": move_dispatch_source(VARIANTS.values()),
        "<csfilter-generated-csfilter._kernels.drivers._pf_entry>": entry_source(),
    }
    files = ("_kernels/__init__.py", *(f"_kernels/{m}.py" for m in _kernels.__all__), "dynamics.py")
    assert "layout" in _kernels.__all__ and len(files) == 12  # wallstats joined (the Gibbs move), then wallthreads
    assert key["sources"] == {
        **{n: hashlib.sha256((pkg / n).read_bytes()).hexdigest() for n in files},
        **{n: hashlib.sha256(text.encode()).hexdigest() for n, text in generated.items()},
    }
    assert key["calls"] == {"csfilter.resampling": _group("csfilter.resampling").digest()}
    assert re.fullmatch(r"_kernels-[0-9a-f]{16}", g.folder.name)


def test_clear_removes_only_compiled_kernel_folders(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("CSFILTER_CACHE_DIR", str(tmp_path))
    ours = [tmp_path / "_kernels-0123456789abcdef", tmp_path / "kalman-fedcba9876543210"]
    for d in ours:
        d.mkdir()
        (d / "manifest.json").write_text("{}")
    other = tmp_path / "notes-0123456789abcdef"  # the right name but not a kernel folder
    other.mkdir()
    (tmp_path / "readme.txt").write_text("keep")
    assert sorted(kernel_cache.clear()) == sorted(ours)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes-0123456789abcdef", "readme.txt"]


# --------------------------------------------------------------------------- concurrency
@pytest.mark.slow
def test_four_processes_started_at_once_on_an_empty_cache_compile_once_and_agree(
    tmp_path: Path, reference: str
) -> None:
    for rnd in range(5):
        root = tmp_path / f"round{rnd}"
        root.mkdir()
        go = tmp_path / f"go{rnd}"
        ready = [tmp_path / f"ready{rnd}-{i}" for i in range(4)]
        procs = [child("small", root, r, go) for r in ready]
        deadline = time.monotonic() + TIMEOUT
        while not all(r.exists() for r in ready):  # every child has imported everything
            assert time.monotonic() < deadline and all(p.poll() is None for p in procs), "a child did not start"
            time.sleep(0.01)
        go.touch()  # all four reach the kernels now
        docs = [finish(p) for p in procs]
        assert [d["hash"] for d in docs] == [reference] * 4, f"round {rnd}"
        for m in SMALL:
            compiled = [d for d in docs if m in d["compiled"]]
            assert len(compiled) == 1, f"round {rnd}: {m} compiled by {len(compiled)} processes"
        # lazily: the particle-filter kernels were never needed, so never compiled or loaded
        assert all(d["groups"]["csfilter._kernels"] == "idle" for d in docs)
        folders = sorted(p for p in root.iterdir())
        assert [f.name.split("-")[0] for f in folders] == ["kalman", "scenario"]
        for f in folders:
            verify_folder(f)


# --------------------------------------------------------------------------- bad caches
def _largest(folder: Path, suffix: str) -> Path:
    return max(folder.glob(f"*{suffix}"), key=lambda p: p.stat().st_size)


def _truncate(folder: Path) -> str:
    f = _largest(folder, ".nbc")
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    return "does not match its checksum"


def _random_bytes(folder: Path) -> str:
    f = _largest(folder, ".nbi")
    f.write_bytes(random.Random(1).randbytes(f.stat().st_size))
    return "does not match its checksum"


def _missing_file(folder: Path) -> str:
    _largest(folder, ".nbc").unlink()
    return "is missing"


def _manifest_field(path: tuple[str, ...], value: Any) -> Any:
    def damage(folder: Path) -> str:
        doc = json.loads((folder / "manifest.json").read_text())
        d = doc
        for k in path[:-1]:
            d = d[k]
        d[path[-1]] = value
        (folder / "manifest.json").write_text(json.dumps(doc))
        return f"made for another {kernel_cache._KEY_WORDS[path[1]]}"

    return damage


def _garbled_manifest(folder: Path) -> str:
    m = folder / "manifest.json"
    m.write_bytes(m.read_bytes()[:40])
    return "manifest is unreadable"


BAD = {
    "truncated": _truncate,
    "random-bytes": _random_bytes,
    "missing": _missing_file,
    "other-numba": _manifest_field(("key", "numba"), "0.58.1"),
    "other-csfilter": _manifest_field(("key", "csfilter"), "0.0.9"),
    "other-cpu": _manifest_field(("key", "cpu"), "generic"),
    "other-kernel-source": _manifest_field(("key", "sources"), {"scenario.py": "0" * 64}),
    "garbled-manifest": _garbled_manifest,
}


@pytest.mark.slow
@pytest.mark.parametrize("damage", list(BAD), ids=list(BAD))
def test_a_bad_cache_is_rebuilt_before_numba_reads_it(damage: str, tmp_path: Path, reference: str) -> None:
    folders = copy_groups(tmp_path, SMALL)
    good = verify_folder(folders["csfilter.scenario"])
    reason = BAD[damage](folders["csfilter.scenario"])
    doc = finish(child("small", tmp_path))
    assert doc["hash"] == reference
    assert doc["compiled"] == ["csfilter.scenario"], doc  # rebuilt; the Kalman group loaded as it was
    assert reason in doc["reasons"]["csfilter.scenario"]
    rebuilt = verify_folder(folders["csfilter.scenario"])
    assert set(rebuilt) == set(good)
    again = finish(child("small", tmp_path))  # the next start loads the rebuilt cache
    assert again["hash"] == reference and again["compiled"] == [] and again["compiled_s"] == 0


def test_an_unwritable_cache_folder_compiles_in_memory(tmp_path: Path, reference: str) -> None:
    root = tmp_path / "not-a-folder"
    root.write_text("a file where the cache folder should be")
    doc = finish(child("small", root))
    assert doc["hash"] == reference
    assert doc["groups"]["csfilter.scenario"] == doc["groups"]["csfilter.kalman"] == "memory"
    assert root.read_text() == "a file where the cache folder should be"


def test_a_warm_start_compiles_nothing_on_any_path(tmp_path: Path) -> None:
    """After ensure_compiled, every path the engine runs kernels on loads them from the cache:
    the warm-ups compile every type signature the engine uses."""
    copy_groups(tmp_path, tuple(g.module for g in kernel_cache.groups()))  # every group the session made ready
    doc = finish(child("faces", tmp_path))
    assert doc["late"] == [], f"compiled after ensure_compiled: {doc['late']}"
    assert doc["compiled_s"] == 0 and doc["status"]["state"] == "ready"
    assert "loaded from the verified cache" in doc["status"]["detail"]
    # and the same results as this process
    assert doc["hash"] == kernel_child.faces()[0]


# --------------------------------------------------------------------------- the faces
def _csfilter_exe() -> str:
    exe = Path(sys.executable).with_name("csfilter")
    return str(exe) if exe.exists() else shutil.which("csfilter") or "csfilter"


def test_cli_prints_one_progress_line_while_compiling_and_none_with_quiet(tmp_path: Path) -> None:
    argv = [_csfilter_exe(), "run", "--filters", "nipf", "--models", "rigid", "--steps", "40", "--out", "-"]
    outs = []
    for quiet in (False, True):
        root = tmp_path / f"q{int(quiet)}"
        copy_groups(
            root, ("csfilter._kernels", "csfilter.resampling", "csfilter.scenario")
        )  # the Kalman group to compile
        res = subprocess.run(
            argv + (["--quiet"] if quiet else []), env=env_for(root), capture_output=True, text=True, timeout=TIMEOUT
        )
        assert res.returncode == 0, res.stderr
        outs.append(json.loads(res.stdout)["per_trial"])
        if quiet:
            assert res.stderr == ""
        else:
            lines = res.stderr.splitlines()
            assert len(lines) == 1 and re.fullmatch(
                r"csfilter: compiling the filter kernels .* done in \d+ s", lines[0]
            ), res.stderr
        verify_folder(next(root.glob("kalman-*")))
    assert outs[0] == outs[1]
    warm = subprocess.run(argv, env=env_for(tmp_path / "q0"), capture_output=True, text=True, timeout=TIMEOUT)
    assert warm.returncode == 0 and warm.stderr == "", warm.stderr  # a verified cache: silent


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a running process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _readme_python() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"From Python[^\n]*\n+```python\n(.*?)```", text, re.S)
    assert m, "the README's Python example"
    return m.group(1)


@pytest.mark.slow
def test_readme_python_example_in_two_processes_started_together_on_a_broken_cache(tmp_path: Path) -> None:
    """The case that used to brick an install: a damaged cache and two processes at once.

    The damaged group is the truth simulation's (``csfilter.scenario``, which the example's run
    loads first): the lock, the checks and the rebuild are the same code for every group, and a
    damaged particle-filter group would add a full compile (200-300 s here) to every CI run; the
    session start compiles that group from an empty cache once per run."""
    code = _readme_python()
    folders = copy_groups(tmp_path, ("csfilter._kernels", "csfilter.resampling", *SMALL))
    _truncate(folders["csfilter.scenario"])  # the truth simulation's compiled data, cut in half
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code],
            env=env_for(tmp_path),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=tmp_path,
        )
        for _ in range(2)
    ]
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=TIMEOUT)
        assert p.returncode == 0, err[-3000:]
        outs.append(out)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(code, "README.md", "exec"), {})
    assert outs == [buf.getvalue()] * 2 and "mean" in outs[0]
    for f in folders.values():  # the damaged group rebuilt, the others as they were
        verify_folder(f)


@pytest.mark.slow
@pytest.mark.server
@pytest.mark.browser
def test_serve_opens_its_port_at_once_and_answers_503_until_the_kernels_are_ready(tmp_path: Path, browser: Any) -> None:
    """A first start, from a cache that lacks every group but the particle filters' (copied from
    the session's: compiling that one again cost 200-300 s of every CI run on this 2-core machine,
    and the session start has just compiled it from an empty cache through the same code). The
    test holds the lock of the first group the server must compile, as another process compiling
    it would, so that the compiling phase lasts while the port, the 503s and the page's progress
    are checked; then it lets go, and the server compiles the rest itself and becomes ready."""
    from filelock import FileLock

    copy_groups(tmp_path, ("csfilter._kernels",))
    todo = [g for g in kernel_cache._order(kernel_cache.groups()) if g.module != "csfilter._kernels"]
    n_kernels = sum(len(g.kernels) for g in todo)
    (tmp_path / todo[0].folder.name).mkdir()
    held = FileLock(str(tmp_path / todo[0].folder.name / kernel_cache.LOCK))
    held.acquire(timeout=0)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [_csfilter_exe(), "serve", "--port", str(port)],
        env=env_for(tmp_path, CSFILTER_WORKERS="1"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        while True:
            assert proc.poll() is None, proc.communicate()[1]
            try:
                first = httpx.get(url + "/api/startup", timeout=1).json()
                break
            except httpx.TransportError:
                time.sleep(0.02)
        port_s, cpu_s = time.monotonic() - t0, _cpu_seconds(proc.pid)
        # It answers long before the kernels are compiled (15–40 s here), within 2 s of the server's
        # own work. Its own CPU time, not the wall clock: on the shared 2-core machine the wall time
        # to the port varies 0.6–3 s with the other processes' load (csfilter startup prints it).
        assert first["phase"] in ("starting", "kernels") and not first["ready"], first
        assert cpu_s < 2.0, f"the port answered after {cpu_s:.2f} s of CPU ({port_s:.2f} s wall)"
        while httpx.get(url + "/api/startup").json()["kernels"]["state"] != "compiling":  # the app takes over
            assert time.monotonic() - t0 < TIMEOUT
            time.sleep(0.05)
        r = httpx.get(url + "/api/runs")
        assert r.status_code == 503 and int(r.headers["Retry-After"]) >= 1
        assert "compiling the filter kernels (first start)" in r.json()["detail"], r.json()
        assert httpx.post(url + "/api/runs", json={"trials": 1}).status_code == 503
        assert "csfilter is starting" in httpx.get(url + "/").text

        ctx = browser.new_context()
        page = ctx.new_page()
        page.route("**/*", lambda r: r.continue_() if r.request.url.startswith(url) else r.abort())
        page.goto(url + "/")
        page.wait_for_function("/of \\d+/.test(document.getElementById('message').textContent)", timeout=60_000)
        shown = page.evaluate(
            "[document.getElementById('message').textContent, document.getElementById('bar').value, "
            "document.getElementById('bar').max]"
        )
        m = re.fullmatch(r"compiling the filter kernels \(first start\): (\d+) of (\d+)", shown[0])
        assert m and int(m.group(1)) == shown[1] and int(m.group(2)) == shown[2] == n_kernels, shown
        held.release()  # the "other process" is done: the server compiles the groups itself

        statuses = []
        while True:  # every answer until ready is a 503; then the runs API works
            r = httpx.get(url + "/api/runs")
            statuses.append(r.status_code)
            if r.status_code != 503:
                break
            assert time.monotonic() - t0 < TIMEOUT
            time.sleep(0.5)
        assert r.status_code == 200 and set(statuses[:-1]) <= {503}
        assert httpx.get(url + "/api/startup").json()["ready"]
        # the starting page reloads into the dashboard
        page.wait_for_function("window.csf && window.csf.run", timeout=60_000)
        ctx.close()
    finally:
        held.release()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    lines = out.splitlines()
    assert any(f"dashboard at {url}/" in ln for ln in lines), out
    progress = [ln for ln in err.splitlines() if "compiling the filter kernels (first start):" in ln]
    # the first line: nothing compiled yet, waiting for the lock's holder, and where to watch
    first_line = f": 0 of {n_kernels} (by csfilter another process; waiting for it) (progress at {url}/)"
    assert progress and first_line in progress[0], err
    assert "Traceback" not in err, err
    for f in tmp_path.iterdir():
        verify_folder(f)
