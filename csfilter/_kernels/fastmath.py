"""Fast, branch-free math for the kernels: a vectorisable ``exp``, bit casts, and the standard
normal's quantile and distribution function.

``exp`` of the weights is :func:`_exp`, a branch-free polynomial exp that the compiler
vectorises (within 1 ulp of the exact value on [−708.39, 709.43]; 0 below and for NaN). The
map's truncated-prior draws invert the normal distribution with :func:`_ndtri` (AS 241).
"""

from __future__ import annotations

import math

from numba import types
from numba.extending import intrinsic

from ..kernel_cache import kernel
from .layout import OPTS


# --------------------------------------------------------------------------- exp
@intrinsic
def _float_bits(typingctx, x):  # type: ignore[no-untyped-def]
    """The IEEE-754 bits of a float64 as an int64 (a bit cast, no conversion)."""

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], context.get_value_type(types.int64))

    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, x):  # type: ignore[no-untyped-def]
    """The float64 whose IEEE-754 bits are the int64 ``x`` (a bit cast, no conversion)."""

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], context.get_value_type(types.float64))

    return types.float64(types.int64), codegen


_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 to 32 bits: k·_LN2_HI is exact for |k| < 2^20
_LN2_LO = 1.90821492927058770002e-10
_ROUND = 6755399441055744.0  # 1.5·2^52: adding it rounds to an integer held in the low bits
_EXP_P = (
    1.66666666666666019037e-01,
    -2.77777777770155933842e-03,
    6.61375632143793436117e-05,
    -1.65339022054652515390e-06,
    4.13813679705723846039e-08,
)
_EXP_MIN = -708.3964185322641  # log of the smallest normal float64


@kernel(**OPTS)
def _exp(x):  # type: ignore[no-untyped-def]
    """exp(x) without a branch or a call, so that a loop of it vectorises.

    fdlibm's method: x = k·ln2 + r with k = round(x/ln2) (by the 1.5·2^52 trick, whose low bits
    then hold k) and |r| ≤ ln2/2 (ln 2 split in two so that k·ln2 is exact), exp(r) from the
    rational form 1 + r + r·c/(2 − c) with c = r − r²·P(r²) (P of degree 5, fdlibm's minimax
    coefficients), and 2^k put in the exponent bits. Within 1 ulp of the exact value for
    −708.39 ≤ x ≤ 709.43 (tests/engine/test_streams.py measures it against numpy.exp and an
    extended-precision reference). Below, where exp(x) is subnormal or zero, and for NaN: 0.
    Above 709.43 (2^k overflows): inf. The engine only takes exp of log-weights relative to
    their maximum, x ≤ 0.
    """
    t = x * _LOG2E + _ROUND
    k = t - _ROUND
    hi = x - k * _LN2_HI
    lo = k * _LN2_LO
    r = hi - lo
    rr = r * r
    c = r - rr * (_EXP_P[0] + rr * (_EXP_P[1] + rr * (_EXP_P[2] + rr * (_EXP_P[3] + rr * _EXP_P[4]))))
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    scale = _bits_float((_float_bits(t) - _float_bits(_ROUND) + 1023) << 52)  # type: ignore[call-arg, var-annotated]
    return y * scale if x >= _EXP_MIN else 0.0


@kernel(**OPTS)
def exp_array(x, out):  # type: ignore[no-untyped-def]
    """out[i] = _exp(x[i]) (for tests and the benchmark's floor)."""
    for i in range(x.shape[0]):
        out[i] = _exp(x[i])


# Wichura's algorithm AS 241 (PPND16): the standard normal quantile to about 1e-16.
_AS241_A = (
    3.387132872796366608,
    133.14166789178437745,
    1971.5909503065514427,
    13731.693765509461125,
    45921.953931549871457,
    67265.770927008700853,
    33430.575583588128105,
    2509.0809287301226727,
)
_AS241_B = (
    1.0,
    42.313330701600911252,
    687.1870074920579083,
    5394.1960214247511077,
    21213.794301586595867,
    39307.89580009271061,
    28729.085735721942674,
    5226.495278852545925,
)
_AS241_C = (
    1.42343711074968357734,
    4.6303378461565452959,
    5.7694972214606914055,
    3.64784832476320460504,
    1.27045825245236838258,
    0.24178072517745061177,
    0.0227238449892691845833,
    7.7454501427834140764e-4,
)
_AS241_D = (
    1.0,
    2.05319162663775882187,
    1.6763848301838038494,
    0.68976733498510000455,
    0.14810397642748007459,
    0.0151986665636164571966,
    5.475938084995344946e-4,
    1.05075007164441684324e-9,
)
_AS241_E = (
    6.6579046435011037772,
    5.4637849111641143699,
    1.7848265399172913358,
    0.29656057182850489123,
    0.026532189526576123093,
    0.0012426609473880784386,
    2.71155556874348757815e-5,
    2.01033439929228813265e-7,
)
_AS241_F = (
    1.0,
    0.59983220655588793769,
    0.13692988092273580531,
    0.0148753612908506148525,
    7.868691311456132591e-4,
    1.8463183175100546818e-5,
    1.4215117583164458887e-7,
    2.04426310338993978564e-15,
)


@kernel(**OPTS)
def _poly(c, x):  # type: ignore[no-untyped-def]
    """c[0] + c[1]·x + … + c[7]·x⁷ (Horner)."""
    r = c[7]
    for k in range(6, -1, -1):
        r = r * x + c[k]
    return r


@kernel(**OPTS)
def _ndtri(p):  # type: ignore[no-untyped-def]
    """Φ⁻¹(p), the standard normal quantile, 0 < p < 1 (AS 241)."""
    q = p - 0.5
    if abs(q) <= 0.425:
        r = 0.180625 - q * q
        return q * _poly(_AS241_A, r) / _poly(_AS241_B, r)
    r = p if q < 0.0 else 1.0 - p
    r = math.sqrt(-math.log(r))
    if r <= 5.0:
        r -= 1.6
        z = _poly(_AS241_C, r) / _poly(_AS241_D, r)
    else:
        r -= 5.0
        z = _poly(_AS241_E, r) / _poly(_AS241_F, r)
    return -z if q < 0.0 else z


@kernel(**OPTS)
def _ncdf(z):  # type: ignore[no-untyped-def]
    """Φ(z)."""
    return 0.5 * math.erfc(-z / math.sqrt(2.0))
