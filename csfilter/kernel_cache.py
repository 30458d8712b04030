"""Compiled kernels that never break an install: compiled once under an inter-process file lock,
loaded only from a cache whose every byte has been checked, and a status to show meanwhile.

Why not numba's own ``cache=True``. numba writes a function's index (``.nbi``) and data
(``.nbc``) files from whichever process compiles it, whenever it compiles it. Several processes
compiling the same kernels at once (a server and its workers, a CLI run, a test run) can leave an
index and data files from different writes, and numba then loads them into a segmentation fault
on every later start (numba issues #4807 and #10128). A crash cannot be caught in the process, so
a bad cache must be recognised before numba reads it. numba also keeps the files next to the
source (``__pycache__``) or in one folder for every checkout, so branches with different kernel
sources overwrite each other's entries.

How it works.

- Every kernel is declared with :func:`kernel` instead of ``numba.njit(cache=True)``. Its *group*
  is the module that declares it, or the package that declared itself one group
  (:func:`group_package`: modules that call and inline each other's kernels compile as one unit);
  a group is compiled, cached and checked as one unit.
- A group's files live in ``<root>/<name>-<key>/`` (``name``: the module's path below ``csfilter``,
  e.g. ``kalman`` or ``_kernels``). ``root`` is ``CSFILTER_CACHE_DIR``, else
  ``NUMBA_CACHE_DIR``, else the per-user cache folder (``platformdirs.user_cache_dir("csfilter")``,
  e.g. ``~/.cache/csfilter``). ``key`` hashes the csfilter, numba, llvmlite, numpy and Python
  versions, the CPU as numba targets it (triple, CPU name, features), the source files of the
  group (a package's: every module of it, those without kernels too: their constants and bundle
  layouts are compiled in) and of every group its kernels call, so other versions, other CPUs
  and other kernel sources never meet in one folder.
- One process at a time compiles a group, holding the file lock ``<folder>/.lock``
  (:mod:`filelock`): it re-checks the folder, empties it, runs the group's warm-up (small real
  calls that compile every signature the engine uses; numba saves them), then writes
  ``manifest.json`` — the key and the SHA-256 of every file — last, atomically. A process waiting
  for the lock shows the compiling process's progress (``progress.json``).
- Any other process reads the manifest and checks every file without taking the lock. numba then
  unpickles exactly the bytes that were checked (:class:`_CheckedFile`), so a file replaced in
  between is never read unchecked. A missing, truncated, garbled or foreign file fails the check
  and the group is rebuilt under the lock.
- No process writes a cache file without holding its group's lock: elsewhere a kernel that is not
  in the cache is compiled in memory and not saved. A folder that cannot be written (a read-only
  shared cache) still serves a valid cache, and otherwise the kernels are compiled in memory.
- Groups are ensured lazily, on the first call of one of their kernels from Python, so
  ``csfilter.run`` needs no set-up; :func:`ensure_compiled` ensures every group up front, with
  progress, for the commands and the server. A verified cache loads lazily too: a process loads
  only the kernels it calls.

One job: this file is the verified kernel cache (declaring a kernel, its group's key, the
checked files numba reads, compiling under the lock); it is long because each part guards the
same files. What the console shows meanwhile is :mod:`csfilter.kernel_progress`.
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import io
import json
import linecache
import os
import pickle
import re
import shutil
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .kernel_progress import ProgressLine, _stderr_is_tty  # ProgressLine re-exported: the commands use it from here

__all__ = [
    "KernelStatus",
    "ProgressLine",
    "cache_root",
    "clear",
    "ensure_compiled",
    "generated_kernel",
    "group_package",
    "groups",
    "kernel",
    "status",
]

# Bump when the layout of the folder or the manifest changes.

FORMAT = 1
MANIFEST = "manifest.json"
PROGRESS = "progress.json"
LOCK = ".lock"
_FOLDER_RE = re.compile(r"^[A-Za-z0-9_.]+-[0-9a-f]{16}$")

Progress = Callable[[int, int, str], None]
KernelStatus = dict[str, Any]  # {"state", "done", "total", "detail"}

_lock = threading.RLock()  # one thread of this process ensures groups at a time
_status_lock = threading.Lock()
_status: KernelStatus = {"state": "idle", "done": 0, "total": 0, "detail": ""}
_groups: dict[str, _Group] = {}
_packages: set[str] = set()  # packages whose modules' kernels form one group (group_package)
_common_key: dict[str, Any] | None = None
_compile_s = 0.0  # seconds this process spent compiling kernels


# --------------------------------------------------------------------------- declaring kernels
def kernel(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit(**options)`` with csfilter's checked, locked cache (never pass ``cache``).

    The kernel belongs to the group of the module that calls this. Use as ``@kernel(...)`` or
    ``kernel()(function)`` (to compile a function of another module in this group).
    """
    module = sys._getframe(1).f_globals["__name__"]
    return lambda fn: _declare(module, fn, options)


def group_package(package: str) -> None:
    """Make the kernels of every module of ``package`` one group, named after the package: call it
    in the package's ``__init__`` before its modules are imported.

    For modules that call each other's kernels with constant arguments (numba compiles a
    specialisation per constant) and inline them, so that a group per module would compile those
    specialisations once in each; and so that the key covers the modules without kernels whose
    constants and bundle layouts the kernels compile in. Its warm-up is declared for ``package``.
    """
    _packages.add(package)


def _group_name(module: str) -> str:
    """The group of the kernels declared in ``module``: its package's if that is one group."""
    for package in _packages:
        if module.startswith(package + "."):
            return package
    return module


def _declare(module: str, fn: Callable[..., Any], options: dict[str, Any]) -> Any:
    if "cache" in options:
        raise TypeError("kernel() keeps its own cache; do not pass cache=")
    from numba import njit
    from numba.core.dispatcher import Dispatcher

    compiled = njit(**options)(fn)
    if not isinstance(compiled, Dispatcher):  # NUMBA_DISABLE_JIT=1: plain Python
        return compiled
    disp: Any = compiled
    name = _group_name(module)
    group = _groups.get(name)
    if group is None:
        group = _groups[name] = _Group(name)
    group.kernels.append(disp)
    disp._cache = _GuardedCache(disp.py_func, group)
    # Called by numba ahead of compiling for a new type signature from a Python call (not
    # for a call from another kernel): the place to make the group ready first.
    disp._compilation_chain_init_hook = _FirstCall(group, disp._compilation_chain_init_hook)
    return disp


_GENERATED: dict[str, str] = {}  # pseudo file name → the source generated under it
_GENERATED_PREFIX = "<csfilter-generated-"


def generated_kernel(source: str, name: str, namespace: dict[str, Any], **options: Any) -> Any:
    """The kernel defined as ``name`` by ``source`` (generated code, e.g. a dispatcher written
    from a registry), in the group of the calling module, with ``namespace`` as its globals.

    The source is registered with :mod:`linecache` under a pseudo file name, so numba's error
    messages and tracebacks show the generated lines, and it enters the group's key as a source
    file does: other generated code never loads this code's cache.
    """
    module = sys._getframe(1).f_globals["__name__"]
    filename = f"{_GENERATED_PREFIX}{module}.{name}>"
    _GENERATED[filename] = source
    linecache.cache[filename] = (len(source), None, source.splitlines(keepends=True), filename)
    scope = dict(namespace)
    exec(compile(source, filename, "exec"), scope)
    fn = scope[name]
    fn.__module__ = module
    return _declare(module, fn, options)


class _FirstCall:
    """Ensures a group before numba compiles (or loads) one of its kernels for a Python call."""

    def __init__(self, group: _Group, then: Callable[[], None]):
        self.group = group
        self.then = then

    def __call__(self) -> None:
        g = self.group
        if g.state not in ("ready", "memory") and g.compiler != threading.get_ident():
            progress = ProgressLine() if _stderr_is_tty() else None
            try:
                _ensure([g], progress)
            finally:
                if progress is not None:
                    progress.finish()
        self.then()


# --------------------------------------------------------------------------- warm-ups
# What compiles each group: small real calls through the public code paths, so every type
# signature the engine uses is compiled and saved. Each is declared, with :func:`warmup`, by the
# module that owns the code path (the kernels' own module, or the one that drives them), so this
# module imports none of the engine.
WARMUPS: dict[str, Callable[[], None]] = {}


def warmup(group: str) -> Callable[[Callable[[], None]], Callable[[], None]]:
    """Declare the function that compiles every signature of the kernels of group ``group`` (a
    module, or a package made one group by :func:`group_package`).

    Every group needs one; it runs on the thread that holds the group's lock, so it must run
    serially (no pool thread would get the lock)."""

    def wrap(fn: Callable[[], None]) -> Callable[[], None]:
        WARMUPS[group] = fn
        return fn

    return wrap


# --------------------------------------------------------------------------- where, and the key
def cache_root() -> Path:
    """Where compiled kernels live: CSFILTER_CACHE_DIR, else NUMBA_CACHE_DIR, else the per-user
    cache folder."""
    for var in ("CSFILTER_CACHE_DIR", "NUMBA_CACHE_DIR"):
        value = os.environ.get(var, "").strip()
        if value:
            return Path(value).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("csfilter", appauthor=False))


def _common() -> dict[str, Any]:
    """What every group's key shares: versions and the CPU numba compiles for."""
    global _common_key
    if _common_key is None:
        import llvmlite
        import numba
        import numpy
        from numba.core.registry import cpu_target

        from ._version import __version__

        triple, cpu, features = cpu_target.target_context.codegen().magic_tuple()
        _common_key = {
            "format": FORMAT,
            "csfilter": __version__,
            "numba": numba.__version__,
            "llvmlite": llvmlite.__version__,
            "numpy": numpy.__version__,
            "python": f"{sys.implementation.name}-{sys.version_info[0]}.{sys.version_info[1]}{getattr(sys, 'abiflags', '')}",
            "target": triple,
            "cpu": cpu,
            "cpu_features": hashlib.sha256(str(features).encode()).hexdigest()[:16],
        }
    return _common_key


_KEY_WORDS = {
    "format": "cache format",
    "csfilter": "csfilter version",
    "numba": "numba version",
    "llvmlite": "llvmlite version",
    "numpy": "numpy version",
    "python": "Python",
    "target": "CPU",
    "cpu": "CPU",
    "cpu_features": "CPU",
    "group": "module",
    "sources": "kernel source",
    "calls": "kernel source",
}


def _source_name(path: str) -> str:
    """How a source file is named in a key: a generated one by its pseudo name, a file of the
    package by its path below the top package's folder (``_kernels/step.py``), any other by name."""
    if path in _GENERATED:
        return path
    top = Path(inspect.getfile(sys.modules[__name__.split(".")[0]])).parent
    p = Path(path)
    return p.relative_to(top).as_posix() if p.is_relative_to(top) else p.name


def _file_digest(path: str) -> str:
    if path in _GENERATED:
        return hashlib.sha256(_GENERATED[path].encode()).hexdigest()
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


# --------------------------------------------------------------------------- a group
@dataclass(eq=False)
class _Group:
    """The kernels of one module, their folder and what this process knows about it."""

    module: str
    kernels: list[Any] = field(default_factory=list)
    # idle | compiling | ready (verified cache) | memory (compiled without a cache) | failed
    state: str = "idle"
    files: dict[str, str] = field(default_factory=dict)  # the verified manifest: name → SHA-256
    writer: int | None = None  # the thread that holds the lock and compiles: it may write files
    compiler: int | None = None  # the thread running the warm-up (with or without a cache)
    compiled: set[int] = field(default_factory=set)  # kernels compiled (or saved) by the writer
    reason: str = ""  # why the cache was (re)built, or why it is not used
    _key: dict[str, Any] | None = None
    _folder: Path | None = None
    on_kernel: Callable[[], None] | None = None

    @property
    def name(self) -> str:
        """The folder's name before the key: the module's path below the top package."""
        return self.module.split(".", 1)[-1]

    def dependencies(self) -> list[_Group]:
        """Groups whose kernels this group's kernels call (their code is linked into ours)."""
        deps: list[_Group] = []
        for disp in self.kernels:
            fn = disp.py_func
            for name in fn.__code__.co_names:
                other = _group_of(fn.__globals__.get(name))
                if other is not None and other is not self and other not in deps:
                    deps.append(other)
        return deps

    def sources(self) -> list[str]:
        """The files whose text the group's compiled code depends on: the module (a package: every
        module in its folder), and the file of every function it compiles (another module's
        function compiled into this group, generated code)."""
        main = inspect.getfile(sys.modules[self.module])
        files = {main}
        if self.module in _packages:
            files.update(str(p) for p in Path(main).parent.glob("*.py"))
        files.update(inspect.getfile(d.py_func) for d in self.kernels)
        return sorted(files)

    def key(self) -> dict[str, Any]:
        if self._key is None:
            sources = {_source_name(f): _file_digest(f) for f in self.sources()}
            deps = {d.module: d.digest() for d in self.dependencies()}
            self._key = {**_common(), "group": self.module, "sources": sources, "calls": deps}
        return self._key

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.key(), sort_keys=True).encode()).hexdigest()[:16]

    @property
    def folder(self) -> Path:
        if self._folder is None:
            self._folder = cache_root() / f"{self.name}-{self.digest()}"
        return self._folder

    def writing_here(self) -> bool:
        return self.writer is not None and self.writer == threading.get_ident()

    # -- checking
    def verify(self) -> bool:
        """Check the manifest and every file it lists; on success remember the checksums."""
        try:
            raw = (self.folder / MANIFEST).read_bytes()
        except FileNotFoundError:
            self.reason = "no compiled kernels yet"
            return False
        except OSError as e:
            self.reason = f"the manifest cannot be read ({e})"
            return False
        try:
            doc = json.loads(raw)
            files = doc["files"]
            key = doc["key"]
            if not isinstance(files, dict) or not isinstance(key, dict):
                raise TypeError("wrong types")
        except (ValueError, KeyError, TypeError):
            self.reason = "the manifest is unreadable (truncated or overwritten)"
            return False
        if key != self.key():
            diff = sorted({_KEY_WORDS.get(k, k) for k in set(key) | set(self.key()) if key.get(k) != self.key().get(k)})
            self.reason = f"the cache was made for another {' and '.join(diff)}"
            return False
        for name, digest in files.items():
            try:
                blob = (self.folder / name).read_bytes()
            except OSError:
                self.reason = f"{name} is missing"
                return False
            if hashlib.sha256(blob).hexdigest() != digest:
                self.reason = f"{name} does not match its checksum (truncated or overwritten)"
                return False
        self.files = dict(files)
        self.state = "ready"
        return True

    def checked(self, path: str) -> bytes | None:
        """The bytes of a cache file if numba may read them: written by this thread under the
        lock, or matching the verified manifest. None: treat as absent."""
        try:
            with open(path, "rb") as f:
                blob = f.read()
        except OSError:
            return None
        if self.writing_here():
            return blob
        if self.state != "ready":
            return None
        expected = self.files.get(os.path.basename(path))
        if expected is None or hashlib.sha256(blob).hexdigest() != expected:
            return None  # changed since it was verified: compile in memory instead
        return blob

    def may_load(self) -> bool:
        if self.writing_here() or self.state == "ready":
            return True
        if self.state == "idle" and self.writer is None:
            return self.verify()  # a kernel called from another group's kernel: check, never wait
        return False

    # -- compiling
    def wipe(self) -> None:
        for p in self.folder.iterdir():
            if p.name == LOCK:
                continue
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()

    def write_manifest(self, seconds: float) -> None:
        files = {}
        for p in sorted(self.folder.iterdir()):
            if p.suffix in (".nbi", ".nbc") and ".tmp." not in p.name:
                files[p.name] = _file_digest(str(p))
        doc = {
            "key": self.key(),
            "files": files,
            "kernels": len(self.kernels),
            "compile_s": round(seconds, 2),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "pid": os.getpid(),
        }
        _write_atomic(self.folder / MANIFEST, json.dumps(doc, indent=1, sort_keys=True).encode())
        self.files = files

    def kernel_done(self, cache: _GuardedCache) -> None:
        if self.compiler == threading.get_ident() and id(cache) not in self.compiled:
            self.compiled.add(id(cache))
            if self.on_kernel is not None:
                self.on_kernel()


def _group_of(obj: Any) -> _Group | None:
    cache = getattr(obj, "_cache", None)
    return cache.group if isinstance(cache, _GuardedCache) else None


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f"{path.name}.tmp.{uuid.uuid4().hex[:12]}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


# --------------------------------------------------------------------------- numba's side
def _numba_cache_classes() -> tuple[Any, Any]:
    from numba.core.caching import IndexDataCacheFile, _Cache

    return _Cache, IndexDataCacheFile


_CacheBase, _IndexDataCacheFile = _numba_cache_classes()


class _CheckedFile(_IndexDataCacheFile):  # type: ignore[misc, valid-type]
    """numba's index/data file pair, reading only bytes the group has checked.

    The index format is numba's: a pickled numba version, then the pickled (source stamp, {key:
    data file name}). numba writes both files atomically (a temporary file, then a rename).
    """

    def __init__(self, group: _Group, cache_path: str, filename_base: str, source_stamp: str):
        super().__init__(cache_path, filename_base, source_stamp)
        self._group = group

    def _load_index(self) -> dict[Any, str]:
        blob = self._group.checked(self._index_path)
        if blob is None:
            return {}
        f = io.BytesIO(blob)
        if pickle.load(f) != self._version:
            return {}
        stamp, overloads = pickle.loads(f.read())
        return overloads if stamp == self._source_stamp else {}

    def _load_data(self, name: str) -> Any:
        blob = self._group.checked(self._data_path(name))
        if blob is None:
            raise OSError(f"{name} is not in the verified cache")  # numba: not cached
        return pickle.loads(blob)


class _GuardedCache(_CacheBase):  # type: ignore[misc, valid-type]
    """The cache numba asks for a kernel's compiled code: loads only checked bytes, saves only
    while this thread holds the group's lock."""

    def __init__(self, py_func: Any, group: _Group):
        self._py_func = py_func
        self.group = group
        self._name = repr(py_func)
        self._file: _CheckedFile | None = None
        qualname = getattr(py_func, "__qualname__", py_func.__name__)
        modname = os.path.splitext(os.path.basename(inspect.getfile(py_func)))[0]
        base = f"{modname}.{qualname}-{py_func.__code__.co_firstlineno}"
        self._filename_base = (
            (base + f".py{sys.version_info[0]}{sys.version_info[1]}{getattr(sys, 'abiflags', '')}")
            .replace("<", "")
            .replace(">", "")
        )

    def __repr__(self) -> str:
        return f"<csfilter kernel cache {self._name} in {self.group.module}>"

    @property
    def cache_path(self) -> str:
        return str(self.group.folder)

    def _cache_file(self) -> _CheckedFile:
        if self._file is None:
            self._file = _CheckedFile(self.group, str(self.group.folder), self._filename_base, self.group.digest())
        return self._file

    def enable(self) -> None:
        pass

    def disable(self) -> None:
        pass

    def flush(self) -> None:
        pass

    def load_overload(self, sig: Any, target_context: Any) -> Any:
        if not self.group.may_load():
            return None
        from numba.core import compiler

        target_context.refresh()
        data = self._cache_file().load(self._index_key(sig, target_context.codegen()))
        if data is None:
            return None
        cres = compiler.CompileResult._rebuild(target_context, *data)  # type: ignore[no-untyped-call]
        self.group.kernel_done(self)
        return cres

    def save_overload(self, sig: Any, cres: Any) -> None:
        if not self.group.writing_here():
            self.group.kernel_done(self)
            return  # only the process holding the lock writes; here it stays in memory
        if any(not x.can_cache for x in cres.lifted) or cres.library.has_dynamic_globals:
            return
        try:
            self._cache_file().save(self._index_key(sig, cres.codegen), cres._reduce())
        except OSError as e:  # disk full, folder removed meanwhile: keep it in memory, cache the rest
            self.group.reason = f"a cache file could not be written ({e.strerror or e})"
        self.group.kernel_done(self)

    def _index_key(self, sig: Any, codegen: Any) -> tuple[Any, ...]:
        """As numba keys its index: signature, target (triple, CPU, features), and hashes of the
        bytecode and closure variables."""
        from numba.core.serialize import dumps

        codebytes = self._py_func.__code__.co_code
        closure = self._py_func.__closure__
        cvarbytes = dumps(tuple(c.cell_contents for c in closure)) if closure is not None else b""  # type: ignore[no-untyped-call]
        return (
            sig,
            codegen.magic_tuple(),
            (hashlib.sha256(codebytes).hexdigest(), hashlib.sha256(cvarbytes).hexdigest()),
        )


# --------------------------------------------------------------------------- ensuring groups
def groups() -> list[Any]:
    """Every kernel group of the engine. Importing a module declares its group; the package
    ``csfilter`` imports its modules only when first used, so the modules that declare kernels are
    imported here first: all of them are here by the time this returns."""
    from . import _kernels, filters, kalman, resampling, scenario  # noqa: F401  (each declares its group or its warm-up)
    from .metrics import accumulate  # noqa: F401

    return list(_groups.values())


def _order(requested: list[_Group]) -> list[_Group]:
    """The groups and the groups they call, callees first."""
    out: list[_Group] = []

    def visit(g: _Group, path: tuple[_Group, ...]) -> None:
        if g in out or g in path:
            return
        for d in g.dependencies():
            visit(d, (*path, g))
        out.append(g)

    for g in requested:
        visit(g, ())
    return out


def _set_status(state: str, done: int, total: int, detail: str) -> None:
    global _status
    with _status_lock:
        _status = {"state": state, "done": done, "total": total, "detail": detail}


def status() -> KernelStatus:
    """What this process knows about its kernels, for a server to show while it starts:
    ``{"state": "idle" | "compiling" | "ready" | "failed", "done": k, "total": n, "detail": text}``.
    ``done``/``total`` count kernels; while another process compiles, its progress."""
    with _status_lock:
        return dict(_status)


COMPILING = "compiling the filter kernels (first start)"


def ensure_compiled(progress: Progress | None = None) -> None:
    """Make every kernel group ready: load a verified cache, or compile it (holding the group's
    file lock) and cache it. Idempotent in a process; safe from any number of processes at once.

    ``progress(done, total, detail)`` is called while kernels compile or while this process waits
    for another that compiles them (never for a verified cache). Raises what compilation raised.
    """
    gs = groups()
    if _status["state"] == "ready" and all(g.state in ("ready", "memory") for g in gs):
        return
    _ensure(gs, progress)


def _ensure(requested: list[_Group], progress: Progress | None) -> None:
    global _compile_s
    with _lock:
        todo = [g for g in _order(requested) if g.state not in ("ready", "memory")]
        todo = [g for g in todo if not g.verify()]
        total = sum(len(g.kernels) for g in todo)
        before = 0
        t0 = time.monotonic()
        try:
            for g in todo:
                _ensure_group(g, before, total, progress)
                before += len(g.kernels)
        except BaseException as e:
            _set_status("failed", before, total, f"compiling the kernels of {g.module} failed: {type(e).__name__}: {e}")
            raise
        if todo:
            _compile_s += time.monotonic() - t0
        everything = list(_groups.values())
        n = sum(len(g.kernels) for g in everything)
        memory = [g for g in everything if g.state == "memory"]
        if any(g.state not in ("ready", "memory") for g in everything):
            ready = sum(len(g.kernels) for g in everything if g.state in ("ready", "memory"))
            _set_status("idle", ready, n, f"{ready} of {n} kernels ready (the others load when first used)")
        elif memory:
            _set_status("ready", n, n, f"compiled in memory, not cached: {memory[0].reason}")
        elif _compile_s:
            _set_status("ready", n, n, f"compiled in {_compile_s:.1f} s, cached in {cache_root()}")
        else:
            _set_status("ready", n, n, f"loaded from the verified cache in {cache_root()}")
        if todo and progress is not None:
            progress(total, total, "ready")


def _report(progress: Progress | None, done: int, total: int, detail: str) -> None:
    _set_status("compiling", done, total, detail)
    if progress is not None:
        progress(done, total, detail)


def _ensure_group(g: _Group, before: int, total: int, progress: Progress | None) -> None:
    """Verify, else take the group's lock (waiting for another process that holds it) and
    compile. Called with ``_lock`` held."""
    from filelock import FileLock, Timeout

    why = g.reason
    try:
        g.folder.mkdir(parents=True, exist_ok=True)
        lock = FileLock(str(g.folder / LOCK))
        try:
            lock.acquire(timeout=0)
        except Timeout:
            _wait(g, lock, before, total, progress)
    except OSError as e:  # the folder cannot be written: compile in memory, save nothing
        g.reason = f"the cache folder {g.folder} cannot be written ({e.strerror or e})"
        _compile(g, before, total, progress, cached=False)
        return
    try:
        if g.verify():  # another process compiled it while we waited
            return
        g.reason = why
        g.wipe()
        _compile(g, before, total, progress, cached=True)
    finally:
        lock.release()


def _wait(g: _Group, lock: Any, before: int, total: int, progress: Progress | None) -> None:
    """Wait for the lock another process holds, relaying that process's progress."""
    from filelock import Timeout

    while True:
        done, pid = 0, None
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            doc = json.loads((g.folder / PROGRESS).read_bytes())
            done, pid = max(0, min(int(doc["done"]), len(g.kernels))), int(doc["pid"])
        who = f"process {pid}" if pid else "another process"
        _report(
            progress,
            before + done,
            total,
            f"{COMPILING}: {before + done} of {total} (by csfilter {who}; waiting for it)",
        )
        try:
            lock.acquire(timeout=0.5)
            return
        except Timeout:
            continue


def _compile(g: _Group, before: int, total: int, progress: Progress | None, *, cached: bool) -> None:
    """Run the group's warm-up in this thread: numba compiles every kernel it reaches and, if
    ``cached`` (the lock is held), saves it; then write the manifest."""
    warm = WARMUPS.get(g.module)
    if warm is None:
        raise RuntimeError(f"no warm-up for the kernels of {g.module}: declare one with csfilter.kernel_cache.warmup")
    t0 = time.monotonic()
    last = [0.0]

    def tick() -> None:
        done = before + min(len(g.compiled), len(g.kernels))
        _report(progress, done, total, f"{COMPILING}: {done} of {total}")
        now = time.monotonic()
        if cached and (now - last[0] > 0.2 or len(g.compiled) >= len(g.kernels)):
            last[0] = now
            with contextlib.suppress(OSError):
                _write_atomic(
                    g.folder / PROGRESS,
                    json.dumps({"pid": os.getpid(), "done": len(g.compiled), "total": len(g.kernels)}).encode(),
                )

    g.compiled = set()
    g.on_kernel = tick
    g.compiler = threading.get_ident()
    g.writer = g.compiler if cached else None
    g.state = "compiling" if cached else "memory"
    try:
        tick()
        warm()
        if cached:
            try:
                g.write_manifest(time.monotonic() - t0)
            except OSError as e:  # the folder was removed or filled up: the kernels stay in memory
                g.reason = f"the cache could not be completed ({e.strerror or e})"
                g.state = "memory"
                return
            with contextlib.suppress(OSError):
                (g.folder / PROGRESS).unlink()
            g.state = "ready"
    except BaseException:
        if cached:
            g.state = "failed"
        raise
    finally:
        g.writer = None
        g.compiler = None
        g.on_kernel = None


def clear() -> list[Path]:
    """Delete every compiled-kernel folder under :func:`cache_root` (any version); the next start
    compiles again. Processes running meanwhile keep working (they compile what they still need
    in memory). Returns the folders removed."""
    root = cache_root()
    removed = []
    if root.is_dir():
        for p in sorted(root.iterdir()):
            if p.is_dir() and _FOLDER_RE.match(p.name) and ((p / MANIFEST).exists() or (p / LOCK).exists()):
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
    return removed
