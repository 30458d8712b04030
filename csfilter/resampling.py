"""Resampling schemes as pure functions, and the effective sample size.

Every scheme is written as *copy counts* from pre-drawn uniforms: ``counts[i]`` is how many
copies particle i gets, ``sum(counts) == N``. The filter engine applies counts in place (a
particle that survives keeps its slot, extra copies fill the slots of the dead ones), which needs
no second set of particle arrays; :func:`resample` turns counts into sorted ancestor indices.

Schemes (all unbiased: E[counts] = N·w):
- ``systematic``: one uniform U, positions (i + U)/N.
- ``stratified``: one uniform per stratum, positions (i + U_i)/N.
- ``multinomial``: N i.i.d. draws (sorted uniforms).
- ``residual``: floor(N·w) deterministic copies, then R = N − Σfloor(N·w) multinomial draws from
  the residuals N·w − floor(N·w). (FilterPy and pfilter draw the remainder from the wrong
  weights, which biases them; see ``tests/engine/test_resampling.py``.)

Each scheme is one registered function, ``counts(w, unif, counts)``: the built-ins are compiled
kernels declared with :func:`scheme`, and the filter kernels' dispatcher ``_counts`` is generated
from the registry once they are declared (a branch per compiled scheme). A scheme registered
later (a plug-in, a test: :func:`register`) may be any Python function — a compiled kernel or
not — and the compiled filters call it through numba's object mode, a few microseconds per
resampling. The tested function is always the one the filters use.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._types import Names
from .kernel_cache import generated_kernel, kernel, warmup

__all__ = [
    "REGISTRY",
    "SCHEMES",
    "SCHEME_NAMES",
    "Scheme",
    "ess",
    "get_scheme",
    "one",
    "per_particle",
    "register",
    "resample",
    "resample_counts",
    "scheme",
    "uniforms_needed",
]


@dataclass(frozen=True)
class Scheme:
    """One resampling scheme: its name (what ``params`` offers), the code the compiled
    dispatcher :func:`_counts` knows it by (its place in the registry), how many uniforms a
    resampling of n particles consumes, and its function ``counts(w, unif, counts)``, which
    fills ``counts`` (N,) int32, zeroed, for normalised weights ``w`` (N,) from ``unif`` (int32:
    the filters keep one such array per set of trials run side by side, half an int64's memory)."""

    name: str
    code: int
    uniforms: Callable[[int], int]
    counts: Callable[..., None]
    description: str = ""


def one(n: int) -> int:
    """A scheme that consumes one uniform per resampling."""
    return 1


def per_particle(n: int) -> int:
    """A scheme that consumes one uniform per particle."""
    return n


REGISTRY: dict[str, Scheme] = {}
SCHEMES = SCHEME_NAMES = Names(REGISTRY)
"""Every registered scheme's name, in the order of their codes (a live view)."""


def register(name: str, counts: Callable[..., None], uniforms: Callable[[int], int], description: str = "") -> Scheme:
    """Register ``counts(w, unif, counts)`` as the scheme ``name`` consuming ``uniforms(n)``
    uniforms; it gets the next code. Registering the same function again is a no-op; another
    function under a taken name is refused."""
    have = REGISTRY.get(name)
    if have is not None:
        if have.counts is counts and have.uniforms is uniforms:
            return have
        raise ValueError(f"a different resampling scheme is already registered as {name!r}")
    s = Scheme(name, len(REGISTRY), uniforms, counts, description or (counts.__doc__ or "").strip())
    REGISTRY[name] = s
    return s


def scheme(name: str, uniforms: Callable[[int], int]) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """Decorator form of :func:`register` (over a ``@kernel()``: a compiled built-in)."""

    def wrap(fn: Callable[..., None]) -> Callable[..., None]:
        register(name, fn, uniforms)
        return fn

    return wrap


def get_scheme(name: str) -> Scheme:
    """The registered scheme called ``name`` (ValueError naming the allowed ones otherwise)."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown resampling scheme {name!r}; allowed: {', '.join(SCHEMES)}") from None


def uniforms_needed(name: str, n: int) -> int:
    """How many U(0,1) draws one resampling of ``n`` particles consumes."""
    return get_scheme(name).uniforms(n)


@kernel()
def _walk(
    w: NDArray[np.float64], pos: NDArray[np.float64], npos: int, shift: float, scale: float, counts: NDArray[np.int32]
) -> None:
    """Add one count per sorted position ``(j + shift + pos[j])·scale`` (``pos`` of length 1 is
    broadcast: ``pos[0]`` for every j) to the particle whose cumulative-weight interval contains
    it (the last positive-weight particle takes any rounding excess)."""
    last = w.shape[0] - 1
    while last > 0 and w[last] <= 0.0:
        last -= 1  # rounding excess goes to the last particle with positive weight
    i = 0
    c = w[0]
    one = pos.shape[0] == 1
    for j in range(npos):
        p = ((j * shift) + (pos[0] if one else pos[j])) * scale
        while p >= c and i < last:
            i += 1
            c += w[i]
        counts[i] += 1


@kernel(inline="always")
def _below(c: float, n: int, unif: NDArray[np.float64], one: bool, scale: float) -> int:
    """How many of the positions p_j = (j + U_j)·scale (j = 0 … n−1; U_j = unif[0] for every j
    if ``one``) lie below ``c``: the first j with p_j ≥ c (n if none). The positions do not
    decrease with j (the exact values increase and rounding keeps their order), so this is what
    :func:`_walk` counts, found from a guess (c·n − U) checked against the positions computed as
    :func:`_walk` computes them: the guess is right but for rounding (systematic), or one too
    high half the time (stratified: one step without a branch), and the loops rarely turn."""
    g = c * n - (unif[0] if one else 0.0)
    if not g >= 0.0:
        g = 0.0
    elif g > n:
        g = n
    j = min(int(g) + 1, n)
    if not one:
        j -= np.int64((j > 0) & (((j - 1) + unif[max(j - 1, 0)]) * scale >= c))
    while j < n and (j + (unif[0] if one else unif[j])) * scale < c:
        j += 1
    while j > 0 and ((j - 1) + (unif[0] if one else unif[j - 1])) * scale >= c:
        j -= 1
    return j


@kernel(inline="always")
def _strata(w: NDArray[np.float64], unif: NDArray[np.float64], one: bool, counts: NDArray[np.int32]) -> None:
    """:func:`_walk` over the positions (j + U_j)/N (systematic, stratified), the same counts to
    the bit, in one pass without a branch per position: particle i < last takes the positions in
    [c_{i−1}, c_i) of its cumulative weight c_i (summed in particle order, as the walk sums it;
    c_{−1} = −∞), the last positive-weight particle every position from c_{last−1} on."""
    n = w.shape[0]
    last = n - 1
    while last > 0 and w[last] <= 0.0:
        last -= 1
    scale = 1.0 / n
    below = 0
    c = 0.0
    for i in range(last):
        c = w[0] if i == 0 else c + w[i]
        b = _below(c, n, unif, one, scale)
        counts[i] = b - below
        below = b
    counts[last] = n - below


@scheme("systematic", one)
@kernel()
def _systematic(w: NDArray[np.float64], unif: NDArray[np.float64], counts: NDArray[np.int32]) -> None:
    """One uniform U for every stratum: positions (j + U)/N."""
    _strata(w, unif, True, counts)


@scheme("stratified", per_particle)
@kernel()
def _stratified(w: NDArray[np.float64], unif: NDArray[np.float64], counts: NDArray[np.int32]) -> None:
    """One uniform per stratum: positions (j + U_j)/N."""
    _strata(w, unif, False, counts)


@scheme("multinomial", per_particle)
@kernel()
def _multinomial(w: NDArray[np.float64], unif: NDArray[np.float64], counts: NDArray[np.int32]) -> None:
    """N i.i.d. positions: the uniforms, sorted in place."""
    unif.sort()
    _walk(w, unif, w.shape[0], 0.0, 1.0, counts)


@scheme("residual", per_particle)
@kernel()
def _residual(w: NDArray[np.float64], unif: NDArray[np.float64], counts: NDArray[np.int32]) -> None:
    """floor(N·w) copies, then the R left multinomially from the residuals (the first R
    uniforms, sorted in place)."""
    n = w.shape[0]
    r_total = 0
    for i in range(n):
        k = int(np.floor(n * w[i]))
        counts[i] = k
        r_total += k
    rest = n - r_total
    if rest > 0:
        res = np.empty(n)
        tot = 0.0
        for i in range(n):
            res[i] = n * w[i] - counts[i]
            tot += res[i]
        head = unif[:rest]
        head.sort()
        _walk(res, head, rest, 0.0, tot, counts)


def _python_counts(w: NDArray[np.float64], unif: NDArray[np.float64], code: int, counts: NDArray[np.int32]) -> None:
    """A scheme the compiled dispatcher does not know, called from it in object mode."""
    list(REGISTRY.values())[code].counts(w, unif, counts)


def _counts_source(compiled: list[Scheme]) -> str:
    """The dispatcher's source: a branch per compiled scheme, object mode for any other."""
    lines = [
        "def _counts(w, unif, code, counts):",
        '    """counts (N,) ← the copy counts of the scheme of registry code ``code`` for normalised',
        "    weights w (N,) from the uniforms unif (generated by csfilter.resampling._counts_source).",
        '    """',
        "    for i in range(w.shape[0]):",
        "        counts[i] = 0",
    ]
    for i, s in enumerate(compiled):
        lines += [
            f"    {'if' if i == 0 else 'elif'} code == {s.code}:  # {s.name}",
            f"        _scheme_{s.code}(w, unif, counts)",
        ]
    lines += ["    else:", "        with objmode():", "            _python_counts(w, unif, code, counts)"]
    return "\n".join(lines) + "\n"


def _compiled_schemes() -> list[Scheme]:
    """The schemes whose function is a compiled kernel (the dispatcher's branches)."""
    from numba.core.dispatcher import Dispatcher

    return [s for s in REGISTRY.values() if isinstance(s.counts, Dispatcher)]


def _compiled_dispatcher() -> object:
    from numba import objmode

    compiled = _compiled_schemes()
    names = {f"_scheme_{s.code}": s.counts for s in compiled}
    return generated_kernel(
        _counts_source(compiled),
        "_counts",
        {**globals(), **names, "objmode": objmode, "_python_counts": _python_counts},
        _nrt=True,  # the schemes may allocate: never inherit a caller's _nrt=False
    )


_counts: Any = _compiled_dispatcher()
"""Fill ``counts`` (N,) for normalised weights ``w`` (N,) from the uniforms ``unif`` with the
scheme of registry code ``code``; the filter kernels call this one compiled dispatcher.
Multinomial and residual sort (part of) ``unif`` in place."""


def _normalise(weights: ArrayLike) -> NDArray[np.float64]:
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or w.size == 0:
        raise ValueError(f"weights must be a non-empty 1-D array, got shape {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be finite and non-negative")
    s = w.sum()
    if s <= 0:
        raise ValueError("weights sum to zero: nothing to resample from")
    return np.asarray(w / s, np.float64)


def resample_counts(weights: ArrayLike, rng: np.random.Generator, scheme: str = "systematic") -> NDArray[np.int64]:
    """Copy counts (N,) int64 summing to N, with E[counts] = N·w for every scheme.

    weights : (N,) non-negative, not necessarily normalised.
    """
    s = get_scheme(scheme)
    w = _normalise(weights)
    n = w.size
    unif = rng.random(s.uniforms(n))
    counts = np.empty(n, np.int32)
    _counts(w, unif, s.code, counts)
    return counts.astype(np.int64)


def resample(weights: ArrayLike, rng: np.random.Generator, scheme: str = "systematic") -> NDArray[np.int64]:
    """Ancestor indices (N,) int64, sorted, each in [0, N)."""
    counts = resample_counts(weights, rng, scheme)
    return np.repeat(np.arange(counts.size), counts)


def ess(log_weights: ArrayLike) -> float:
    """Effective sample size (Σw)²/Σw² of (unnormalised) log-weights; 0 if all are -inf/NaN."""
    lw = np.asarray(log_weights, dtype=np.float64)
    top = np.max(lw)
    if not np.isfinite(top):
        return 0.0
    w = np.exp(lw - top)
    return float(w.sum() ** 2 / np.sum(w * w))


@warmup(__name__)
def _warm() -> None:
    for s in _compiled_schemes():
        resample_counts(np.full(8, 0.125), np.random.default_rng(0), s.name)
