"""The numpy path's fused multiply-add (:func:`evaluator.fma.fma`) is C's ``fma()`` bit for bit,
on random and adversarial inputs (the seal's use of it: tests/evaluator/test_seal_edges.py)."""

from __future__ import annotations

import ctypes
import ctypes.util
from fractions import Fraction

import numpy as np

import pytest

from evaluator import kernels
from evaluator.fma import fma as fma_dispatch
from evaluator.fma import fma_emulated

_LIBM = ctypes.CDLL(ctypes.util.find_library("m"))
_LIBM.fma.restype = ctypes.c_double
_LIBM.fma.argtypes = [ctypes.c_double] * 3


def _c_fma(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """C ``fma()`` (glibc: the instruction or its exact software version) elementwise."""
    f = _LIBM.fma
    return np.array([f(x, y, z) for x, y, z in zip(a.tolist(), b.tolist(), c.tolist())], dtype=np.float64)


def _bits(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).view(np.int64)


def _adversarial(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triples where a wrong emulation shows: heavy cancellation (c ≈ −a·b to a few ulps), sums on
    or next to a rounding midpoint, the evaluator's metre-scale values (|values| < 10, products
    of coordinates and frame entries), signed zeros and the tiny/huge ranges of the fallback."""
    a = rng.uniform(-10, 10, n) * 10.0 ** rng.integers(-12, 1, n)
    b = rng.uniform(-1, 1, n) * 10.0 ** rng.integers(-12, 1, n)
    c = np.empty(n)
    k = n // 5
    c[:k] = -(a[:k] * b[:k])  # a·b + c is the product's rounding error
    c[k : 2 * k] = -(a[k : 2 * k] * b[k : 2 * k]) * (1 + rng.integers(-4, 5, k) * 2.0 ** -52)
    # midpoints: a = 1 + 2⁻²⁷·m, b = 1 + 2⁻²⁷·m' make a·b carry bits just past the 53rd
    m = rng.integers(1, 2 ** 20, k).astype(np.float64)
    a[2 * k : 3 * k] = 1 + m * 2.0 ** -27
    b[2 * k : 3 * k] = 1 - m * 2.0 ** -27
    c[2 * k : 3 * k] = rng.choice([-1.0, -0.5, 2.0 ** -53, -(2.0 ** -53), 1.0], k)
    c[3 * k :] = rng.uniform(-10, 10, n - 3 * k) * 10.0 ** rng.integers(-16, 1, n - 3 * k)
    return a, b, c


#: both forms: the numpy emulation (the numpy path's) and the compiled loop (when built)
IMPLS = {"emulated": fma_emulated}
if kernels.active() is not None:
    IMPLS["compiled"] = fma_dispatch


@pytest.fixture(params=sorted(IMPLS))
def fma(request):
    return IMPLS[request.param]


def test_fma_equals_c_fma_on_millions_of_inputs(fma):
    rng = np.random.default_rng(25)
    for _ in range(4):  # 4 × 250 000 random, then 4 × 250 000 adversarial
        n = 250_000
        a, b, c = rng.normal(size=n) * 3, rng.normal(size=n), rng.normal(size=n) * 10.0 ** rng.integers(-8, 2, n)
        np.testing.assert_array_equal(_bits(fma(a, b, c)), _bits(_c_fma(a, b, c)))
        a, b, c = _adversarial(rng, n)
        np.testing.assert_array_equal(_bits(fma(a, b, c)), _bits(_c_fma(a, b, c)))


def test_fma_special_and_out_of_range_inputs(fma):
    """Signed zeros, subnormal and huge operands (the exact-fraction fallback), infinities, NaN."""
    tiny, huge = 2.0 ** -1000, 2.0 ** 950
    a = np.array([0.0, -0.0, 1.5, tiny, tiny, 3 * tiny, huge, huge, np.inf, np.inf, np.nan, 1.0, 5e-324, -0.0])
    b = np.array([-1.0, 2.0, -0.0, tiny, 0.7, 2.0 ** 400, 2.0 ** 60, -(2.0 ** 70), 0.0, 1.0, 1.0, 1.0, 0.5, -0.0])
    c = np.array([-0.0, -0.0, -0.0, 5e-324, -tiny, 1e-200, 1.0, 1e300, 1.0, -np.inf, 0.0, -1.0, 0.0, 0.0])
    got, want = fma(a, b, c), _c_fma(a, b, c)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    ok = ~np.isnan(want)
    np.testing.assert_array_equal(_bits(got[ok]), _bits(want[ok]))


def test_fma_is_one_rounding_not_two(fma):
    """The emulation is the exact value rounded once (rational arithmetic), where the plain
    ``a·b + c`` rounds twice and differs."""
    rng = np.random.default_rng(7)
    a, b, c = _adversarial(rng, 2000)
    got = fma(a, b, c)
    exact = [float(Fraction(x) * Fraction(y) + Fraction(z)) for x, y, z in zip(a.tolist(), b.tolist(), c.tolist())]
    np.testing.assert_array_equal(_bits(got), _bits(np.array(exact)))
    assert (_bits(a * b + c) != _bits(got)).mean() > 0.2
