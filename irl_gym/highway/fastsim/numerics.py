"""Scalar float arithmetic that reproduces highway-env's numpy calls bit for bit, and the check that it does.

highway-env computes its vehicle models with numpy on scalars (``np.clip``, ``np.arcsin``, ``np.dot`` of two
2-vectors, ``np.linalg.norm``, ``np.power``). The fast simulation does the same arithmetic on Python floats with
:mod:`math`. IEEE-754 makes ``+ - * /`` and ``sqrt`` exact-rounded everywhere, but the transcendental functions
are not: numpy dispatches to its own SIMD implementations on some CPUs (AVX-512 SVML), which may differ from
libm in the last ulp, and a BLAS ``ddot`` may fuse multiply-adds. :func:`check_numerics` therefore compares,
on this machine and this numpy, every substitution the fast simulation makes on random inputs in the ranges
it meets (headings, steering and slip angles, IDM speed ratios and exponents, positions), and
:func:`scalar_ops` gives the fast simulation, per operation, the :mod:`math` version where it agrees to the bit
and highway-env's own numpy call on the scalar where it does not (e.g. ``tan``, ``arctan``, ``arcsin``,
``power``, ``dot`` and ``norm`` on an AVX-512 machine): exact everywhere, fast where the machine allows.
"""

from __future__ import annotations

import functools
import math
import types

import numpy as np

TWO_PI = 2 * np.pi
"""``2 * np.pi`` as highway-env's ``wrap_to_pi`` computes it (a Python float with the same bits)."""
PI = float(np.pi)


def clip(x: float, lo: float, hi: float) -> float:
    """``np.clip`` of a scalar: ``min(max(x, lo), hi)``, NaN passed through (numpy's ``minimum``/``maximum``)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


def wrap_to_pi(x: float) -> float:
    """``highway_env.utils.wrap_to_pi`` on a float: ``((x + pi) % (2 pi)) - pi`` [rad]."""
    return ((x + PI) % TWO_PI) - PI


def not_zero(x: float, eps: float = 1e-2) -> float:
    """``highway_env.utils.not_zero``: ``x``, or ``±eps`` where ``|x| <= eps``."""
    if abs(x) > eps:
        return x
    if x >= 0:
        return eps
    return -eps


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Bitwise equality of two float64 arrays (NaNs of the same payload count as equal)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    return a.shape == b.shape and bool(np.array_equal(a.view(np.int64), b.view(np.int64)))


def _unary_cases(rng: np.random.Generator, n: int) -> list[tuple[str, object, object, np.ndarray]]:
    """(name, numpy function, math function, inputs) for the unary substitutions."""
    angles = np.concatenate([rng.uniform(-0.6, 0.6, n), rng.normal(0.0, 1e-3, n), rng.uniform(-3.5, 3.5, n)])
    slips = np.concatenate([rng.uniform(-1.0, 1.0, n), rng.normal(0.0, 1e-2, n)])
    return [
        ("sin", np.sin, math.sin, angles), ("cos", np.cos, math.cos, angles), ("tan", np.tan, math.tan, angles),
        ("arctan", np.arctan, math.atan, np.concatenate([angles, rng.uniform(-4.0, 4.0, n)])),
        ("arcsin", np.arcsin, math.asin, slips), ("sqrt", np.sqrt, math.sqrt, rng.uniform(0.0, 1e4, n)),
    ]


def _mismatches(n: int = 3000, seed: int = 0) -> list[str]:
    """Names of the substitutions whose bits differ from numpy's on ``n``-sized random samples (array and scalar
    calls: numpy may take another loop for one element)."""
    rng = np.random.default_rng(seed)
    bad = []
    for name, npf, mf, xs in _unary_cases(rng, n):
        ref = [mf(x) for x in xs.tolist()]
        scalar = [float(npf(x)) for x in xs[: n // 3].tolist()]
        if not (_same(npf(xs), ref) and _same(scalar, ref[: n // 3])):
            bad.append(name)
    base, expo = rng.uniform(0.0, 1.6, n), np.concatenate([rng.uniform(3.0, 5.0, n - 2), [4.0, 3.5]])
    if not _same(np.power(base, expo), [x ** y for x, y in zip(base.tolist(), expo.tolist())]) or not _same(
            [float(np.power(x, y)) for x, y in zip(base[:300].tolist(), expo[:300].tolist())],
            [x ** y for x, y in zip(base[:300].tolist(), expo[:300].tolist())]):
        bad.append("power")
    sq = rng.normal(0.0, 50.0, n)
    if not _same([float(np.power(x, 2)) for x in sq[:1000].tolist()], [x * x for x in sq[:1000].tolist()]):
        bad.append("power2")
    a, b = rng.normal(0.0, 30.0, (n // 3, 2)), rng.normal(0.0, 1.0, (n // 3, 2))
    dots = [float(np.dot(u, v)) for u, v in zip(a, b)]
    if not _same(dots, [u0 * v0 + u1 * v1 for (u0, u1), (v0, v1) in zip(a.tolist(), b.tolist())]):
        bad.append("dot")
    if not _same([float(np.linalg.norm(u)) for u in a], [math.sqrt(u0 * u0 + u1 * u1) for u0, u1 in a.tolist()]):
        bad.append("norm")
    xs = rng.uniform(-10.0, 10.0, n)
    if not _same(((xs + np.pi) % (2 * np.pi)) - np.pi, [wrap_to_pi(x) for x in xs.tolist()]):
        bad.append("wrap_to_pi")
    return bad


@functools.lru_cache(maxsize=1)
def check_numerics() -> tuple[str, ...]:
    """The float substitutions that do NOT reproduce numpy's bits here (empty: the fast simulation is exact).

    Runs once per process (about 0.1 s) and is cached.
    """
    return tuple(_mismatches())


def _np_dot2(ax: float, ay: float, bx: float, by: float) -> float:
    return float(np.dot(np.array([ax, ay]), np.array([bx, by])))


def _np_norm2(x: float, y: float) -> float:
    return float(np.linalg.norm(np.array([x, y])))


def _np_wrap_to_pi(x: float) -> float:
    return float(((x + np.pi) % (2 * np.pi)) - np.pi)


@functools.lru_cache(maxsize=1)
def scalar_ops() -> types.SimpleNamespace:
    """The scalar operations of the fast simulation, each the :mod:`math` / plain-float version where
    :func:`check_numerics` finds it reproduces numpy's bits here, else the numpy call highway-env makes:
    ``sin, cos, tan, atan, asin, sqrt, power(x, y), square(x)`` (``np.power(x, 2)``), ``dot2(ax, ay, bx, by)``
    (``np.dot`` of two 2-vectors), ``norm2(x, y)`` (``np.linalg.norm`` of a 2-vector) and ``wrap_to_pi``.
    ``fallbacks`` names the operations that use numpy.

    Example:
        >>> ops = scalar_ops()
        >>> ops.dot2(1.0, 2.0, 3.0, 4.0), ops.norm2(3.0, 4.0)
        (11.0, 5.0)
    """
    bad = set(check_numerics())
    pick = lambda name, fast, exact: exact if name in bad else fast  # noqa: E731
    return types.SimpleNamespace(
        sin=pick("sin", math.sin, lambda x: float(np.sin(x))),
        cos=pick("cos", math.cos, lambda x: float(np.cos(x))),
        tan=pick("tan", math.tan, lambda x: float(np.tan(x))),
        atan=pick("arctan", math.atan, lambda x: float(np.arctan(x))),
        asin=pick("arcsin", math.asin, lambda x: float(np.arcsin(x))),
        sqrt=pick("sqrt", math.sqrt, lambda x: float(np.sqrt(x))),
        power=pick("power", lambda x, y: x ** y, lambda x, y: float(np.power(x, y))),
        square=pick("power2", lambda x: x * x, lambda x: float(np.power(x, 2))),
        dot2=pick("dot", lambda ax, ay, bx, by: ax * bx + ay * by, _np_dot2),
        norm2=pick("norm", lambda x, y: math.sqrt(x * x + y * y), _np_norm2),
        wrap_to_pi=pick("wrap_to_pi", wrap_to_pi, _np_wrap_to_pi),
        fallbacks=tuple(sorted(bad)),
    )
