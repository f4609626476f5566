"""``exp`` and ``sin`` written out as arithmetic, for the compiled loops (``wvc_sim.kernel``).

The laws and the tick call ``math.exp`` (the regulator gains, Eqs. 25-26) and ``math.sin`` (the operator's
sinusoid, §5.2). Compiled as they are, each is a call into libm: a call clobbers every vector register, and a
loop over lanes with a call in it does not vectorise (numba's pip build has no vector math library). The kernel
binds this module in their place (``compiler.loops``), so both become straight-line arithmetic that the compiler
inlines and vectorises across the lanes of a block (``kernel.run_lanes``); the one-lane loops call them instead
(``CALLED``). The oracle tests hold the compiled loops to the plain-Python tick stepped with this module to 1e-12,
and with ``math`` to 1e-10 (``pipeline.bound_tick``, ``tests/test_kernel.py``, ``docs/performance.md``).

Both follow fdlibm's algorithms (Sun Microsystems, 1993; the coefficients are fdlibm's) without its branches:
    exp(x) = 2^k exp(r),  x = k ln2 + r, |r| <= ln2/2, exp(r) = 1 + 2r/(2 - R(r)) with fdlibm's rational R;
    sin(x) = +-sin(r) or +-cos(r),  x = q pi/2 + r, |r| <= pi/4 (Cody-Waite reduction with pi/2 in three parts),
measured against ``math`` (``tests/test_vecmath.py``): exp within 1 ulp; sin within 2^-53 absolute (half an ulp
of 1) and 2 ulp where |sin x| >= 1e-8, for |x| < 2^20 pi/2 (where q pi/2's first two parts are exact; the
sinusoid's argument omega t stays far below it).
"""

from __future__ import annotations

import struct
from math import inf, sqrt  # the laws' other ``math`` names, so that this module can stand in for it
from types import ModuleType

from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

ROUND = 6755399441055744.0
"""1.5 * 2^52: (y + ROUND) - ROUND is y rounded to the nearest integer (|y| < 2^51), in two additions."""
LN2_HI, LN2_LO, INV_LN2 = 6.93147180369123816490e-01, 1.90821492927058770002e-10, 1.44269504088896338700e00
P1, P2, P3 = 1.66666666666666019037e-01, -2.77777777770155933842e-03, 6.61375632143793436117e-05
P4, P5 = -1.65339022054652515390e-06, 4.13813679705723846039e-08
PIO2_1, PIO2_2, PIO2_3 = 1.57079632673412561417e00, 6.07710050630396597660e-11, 2.02226624871116645580e-21
TWO_OPI = 6.36619772367581382433e-01
S1, S2, S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
S4, S5, S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
C1, C2, C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
C4, C5, C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
TWO_M1000 = 9.332636185032189e-302
"""2^-1000."""

_OPTS = {"error_model": "numpy", "inline": "always"}


@intrinsic
def _from_bits(typingctx, i):
    """The float64 whose bits are the int64 i."""

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@intrinsic
def _to_bits(typingctx, x):
    """The int64 whose bits are the float64 x."""

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


def _from_bits_plain(i: int) -> float:
    """``_from_bits`` in plain Python (``compiler.plain_loops``)."""
    return struct.unpack("<d", struct.pack("<q", i))[0]


def _to_bits_plain(x: float) -> int:
    """``_to_bits`` in plain Python (``compiler.plain_loops``)."""
    return struct.unpack("<q", struct.pack("<d", x))[0]


PLAIN_INTRINSICS = {_from_bits: _from_bits_plain, _to_bits: _to_bits_plain}
"""The intrinsics' plain-Python twins, bit for bit (an intrinsic has no Python of its own)."""

ROUND_BITS = 0x4338000000000000
"""The bits of ``ROUND``. For |n| < 2^51, ROUND + n lies in [2^52, 2^53), where the spacing is 1, so its bits are
``ROUND_BITS + n``: the rounded integer read from the bits, without a float-to-integer conversion. (AVX2 has no
vector conversion of float64 to int64, AVX-512 has: with ``np.int64(k)`` LLVM leaves the batch's loop scalar on an
AVX2 CPU and vectorises it only for AVX-512; docs/performance.md.)"""


@njit(**_OPTS)
def _integer(t):
    """The integer n of t = ROUND + n (``ROUND_BITS``)."""
    return _to_bits(t) - ROUND_BITS


@njit(**_OPTS)
def exp(x):
    """e^x within 1 ulp (0 below -745.13, inf above 709.78, NaN for NaN)."""
    x = min(max(x, -745.2), 709.8)  # NaN stays NaN (min and max return their first argument on NaN)
    t = x * INV_LN2 + ROUND
    k = t - ROUND
    hi = x - k * LN2_HI
    lo = k * LN2_LO
    r = hi - lo
    rr = r * r
    c = r - rr * (P1 + rr * (P2 + rr * (P3 + rr * (P4 + rr * P5))))
    y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi)
    n = _integer(t)  # k as an integer. 2^n = 2^(n + m) 2^-m, both normal: m = 1000 for a subnormal
    # result, -1 for n = 1024
    m = 1000 if n < -1021 else (-1 if n > 1023 else 0)
    return y * _from_bits((n + m + 1023) << 52) * (TWO_M1000 if m > 0 else (2.0 if m < 0 else 1.0))


@njit(**_OPTS)
def sin(x):
    """sin x to 2^-53 absolute for |x| < 2^20 pi/2 (module doc)."""
    t = x * TWO_OPI + ROUND
    q = t - ROUND
    r = ((x - q * PIO2_1) - q * PIO2_2) - q * PIO2_3
    z = r * r
    s = r + z * r * (S1 + z * (S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + z * z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * (C5 + z * C6))))))
    n = _integer(t) & 3  # q mod 4
    v = c if n & 1 else s
    return -v if n & 2 else v


CALLED = ModuleType(f"{__name__}.called")
"""This module's ``exp`` and ``sin`` compiled as functions that a loop calls instead of inlining, with ``inf`` and
``sqrt``: the one-lane loops' ``math`` (``compiler.loops``). They give the same doubles; inlined, they would make
the one-lane loops longer to compile (numba copies their IR into every call site: docs/performance.md), and a
loop over one lane gains nothing from it."""
CALLED.exp, CALLED.sin = (njit(error_model="numpy")(f.py_func) for f in (exp, sin))
CALLED.inf, CALLED.sqrt = inf, sqrt
