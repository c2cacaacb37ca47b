"""Correctly rounded float64 fused multiply-add for numpy arrays (numpy has no ``fma``).

``fma(a, b, c)`` is ``a·b + c`` rounded once to float64, bit for bit C's ``fma()`` on any CPU.
It is the numpy path's form of the FMA chains that PROTOCOL.md names (§4.5 step 2 and the
rules of "Machine independence"); the compiled kernels call C ``fma()`` instead.

Method (Boldo & Melquiond, "Emulation of FMA and correctly rounded sums: proved algorithms
using rounding to odd", IEEE TC 2008): the product exactly as ``uh + ul`` (Dekker's two-product
with Veltkamp's split), ``th + tl = c + uh`` exactly (Knuth's two-sum), ``v = ul + tl`` rounded
to odd, and the result ``th + v`` rounded to nearest — correct whenever nothing overflows and
the product's error term is representable. Inputs outside that range (a product or an operand
below 2⁻⁹⁰⁰ or above 2⁹⁰⁰ in magnitude, which the evaluator's metre-scale coordinates never reach)
are computed exactly with :class:`fractions.Fraction` instead; non-finite inputs give what IEEE
``fma`` gives for them.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

_SPLIT = 134217729.0  # 2**27 + 1 (Veltkamp)
_TINY = 2.0 ** -900
_HUGE = 2.0 ** 900


def _split(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = _SPLIT * a
    hi = t - (t - a)
    return hi, a - hi


def _two_sum(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _fma_fraction(a: float, b: float, c: float) -> float:
    """fma of one finite triple with non-zero ``a``, ``b`` by exact rational arithmetic."""
    exact = Fraction(a) * Fraction(b) + Fraction(c)
    if exact == 0:
        return 0.0  # an exact zero sum of non-zero terms is +0 when rounding to nearest
    try:
        return float(exact)  # int / int true division: rounded once (nearest, ties to even)
    except OverflowError:
        return float("inf") if exact > 0 else float("-inf")


def fma(a, b, c) -> np.ndarray:
    """``a·b + c`` rounded once to float64, elementwise (numpy broadcasting). Returns float64.

    With the compiled kernels active, one call of their C ``fma()`` loop (same bits, cheaper);
    otherwise :func:`fma_emulated`."""
    from . import kernels

    kernel = kernels.active()
    if kernel is None:
        return fma_emulated(a, b, c)
    a, b, c = np.broadcast_arrays(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64),
                                  np.asarray(c, dtype=np.float64))
    out = np.empty(a.shape)
    cc = np.ascontiguousarray
    kernel.fma_arrays(cc(a).reshape(-1), cc(b).reshape(-1), cc(c).reshape(-1), out.reshape(-1))
    return out


def fma_emulated(a, b, c) -> np.ndarray:
    """:func:`fma` in numpy alone (the error-free transformation of the module docstring)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    a, b, c = np.broadcast_arrays(a, b, c)
    with np.errstate(all="ignore"):
        uh = a * b
        ah, al = _split(a)
        bh, bl = _split(b)
        ul = ((ah * bh - uh) + ah * bl + al * bh) + al * bl  # uh + ul == a·b exactly
        th, tl = _two_sum(c, uh)
        v, err = _two_sum(ul, tl)
        # round v to odd: an inexact v with an even significand moves one ulp towards the exact sum
        bump = (err != 0) & ((v.view(np.int64) & 1) == 0)
        if bump.any():
            v = np.where(bump, np.nextafter(v, np.where(err > 0, np.inf, -np.inf)), v)
        out = th + v
        # outside the range where the transformation is exact (see the module docstring): a
        # non-finite input or overflow shows in ``out``; a zero result may need the sign of an
        # exact zero; a tiny product (or zero factor) or a tiny non-zero ``c`` leaves the range
        ac = np.abs(c)
        odd = ~np.isfinite(out) | (out == 0) | (np.abs(uh) < _TINY) | ((ac < _TINY) & (c != 0)) | (ac > _HUGE) | \
            (np.abs(a) > _HUGE) | (np.abs(b) > _HUGE)
    if odd.any():
        out = np.array(out, copy=True)
        idx = np.flatnonzero(odd)
        fa, fb, fc = a.ravel()[idx], b.ravel()[idx], c.ravel()[idx]
        flat = out.reshape(-1)
        for k, x, y, z in zip(idx.tolist(), fa.tolist(), fb.tolist(), fc.tolist()):
            if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
                with np.errstate(all="ignore"):
                    flat[k] = np.float64(x) * np.float64(y) + np.float64(z)  # IEEE specials: as fma
            elif x == 0 or y == 0:
                with np.errstate(all="ignore"):
                    flat[k] = np.float64(x) * np.float64(y) + np.float64(z)  # exact product: one rounding
            else:
                flat[k] = _fma_fraction(x, y, z)
    return out


def matmul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A @ B`` of small matrices as the reference machine's BLAS product rounds it, on any host:
    each entry the FMA chain over ``k`` in order, ``fma(a_i,n−1·b_n−1,j, … fma(a_i1·b_1j, a_i0·b_0j))``,
    one rounding per step, in the operands' common dtype (float32: each step rounded to float32,
    as ``fmaf``). For the 4×4 and 3×3 products of the pose files (PROTOCOL §2.1, §2.2)."""
    A = np.asarray(A)
    B = np.asarray(B)
    dt = np.result_type(A.dtype, B.dtype, np.float32)
    A, B = A.astype(dt), B.astype(dt)
    if dt == np.float32:
        from .exact import fma_f32

        acc = np.multiply.outer(A[:, 0], B[0]).astype(np.float32)  # float32 products, rounded once
        for k in range(1, A.shape[1]):
            acc = fma_f32(A[:, k][:, None].astype(np.float64), B[k][None, :], acc)
        return acc
    acc = np.multiply.outer(A[:, 0], B[0])
    for k in range(1, A.shape[1]):
        acc = fma(A[:, k][:, None], B[k][None, :], acc)
    return acc
