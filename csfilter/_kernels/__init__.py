"""Compiled inner loops: the particle-filter step over a block of steps and a batch of trials.

This is the only implementation of the filter step. It calls the same elementwise dynamics
formulas as :mod:`csfilter.dynamics` (compiled here with numba) and the same resampling core
as :mod:`csfilter.resampling`. One job per module:

- :mod:`.layout`: what the kernels and the engine agree on — the named bundles the step passes
  (StepParams, Particles, MapState, MapPrior, Method, Streams, Steps, Scratch), the output and
  map layouts, CHUNK and BLOCK, the kernels' options; no kernels;
- :mod:`.fastmath`: the vectorisable ``exp``, bit casts, the normal's quantile and CDF;
- :mod:`.step`: the particles' step, chunk by chunk and block by block: draw, move and weigh
  (``_move`` and its dispatcher generated from the variant declarations);
- :mod:`.fold`: the weighted sums of a step, folded block → chunk → trial;
- :mod:`.wallmap`: the wall map's posterior and its move after each resampling;
- :mod:`.wallstats`: the rigid wall's sufficient statistics per particle and the exact (Gibbs)
  move of a touched particle's wall they allow (``map_touched_move`` "gibbs");
- :mod:`.wallthreads`: those statistics' pass and that move over blocks of particles on numba's
  threads (the same bits);
- :mod:`.drivers`: the step loop over blocks of steps and trials, read as its stages
  (``pf_block``), and its working arrays;
- :mod:`.philox`: the counter-based random numbers (Philox4x32-10, Box–Muller), inlined;
- :mod:`.pool`: where the work runs (the thread pool, numba's threads, the choice between them).

Results depend on the seed only: never on how the steps are split into calls, the chunk size, how the
trials are batched, or how many threads run them.

The modules are one kernel group (:func:`csfilter.kernel_cache.group_package`): they call each
other's kernels with constant arguments and inline them, and :mod:`.layout`'s constants are
compiled in, so they are compiled, keyed and cached as one unit, with one warm-up
(:mod:`csfilter.filters`).
"""

from ..kernel_cache import group_package

group_package(__name__)

from . import drivers, fastmath, fold, layout, philox, pool, step, wallmap, wallstats, wallthreads  # noqa: E402

__all__ = ["drivers", "fastmath", "fold", "layout", "philox", "pool", "step", "wallmap", "wallstats", "wallthreads"]
