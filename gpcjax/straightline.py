"""Straight-line Python from array code: one small array function, traced once, run on floats.

A function written for an array module ``xp`` (``fn(xp, *arrays)``, as :mod:`gpcjax.featuremath`
is) is called once with arrays of symbols in place of numbers; every elementwise operation on a
symbol records one line of Python on floats, while numpy itself does the indexing, stacking and
broadcasting of the symbol arrays at trace time. What is left is one function of plain float
arithmetic and :mod:`math` calls with no array in it: on a vector of a few dozen entries numpy's
per-call overhead (~1 µs for each of a hundred small operations) is most of the time, and the
straight-line code costs a few tens of nanoseconds per operation instead. Identical subexpressions
are computed once and lines no output needs are dropped, neither of which changes a value.

Supported: ``+ - * / **`` (``** 2`` as a product), unary minus, ``xp.cos / sin / exp / sqrt /
clip``, and numpy's structural functions (``stack``, ``column_stack``, ``concatenate``,
``asarray``, slicing, ``ravel``, broadcasting). An operation outside this set fails at trace
time, not with a wrong number. Each IEEE operation rounds as numpy's does on float64; only the
transcendental functions may differ from numpy's own in the last unit (``math`` and numpy use
different implementations). Imports nothing but numpy and the standard library.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from numbers import Real
from typing import Any

import numpy as np

__all__ = ["Compiled", "compile_function"]

_MATH = {"cos": math.cos, "sin": math.sin, "exp": math.exp, "sqrt": math.sqrt}


class _Tape:
    """The recorded lines, each ``(name, expression, operand names)``, deduplicated by expression."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str, tuple[str, ...]]] = []
        self.by_expr: dict[str, _Sym] = {}

    def emit(self, template: str, operands: Sequence[_Sym | float]) -> _Sym:
        names = [o.name if isinstance(o, _Sym) else repr(float(o)) for o in operands]
        expr = template.format(*names)
        if expr in self.by_expr:
            return self.by_expr[expr]
        sym = _Sym(self, f"_t{len(self.lines)}")
        self.lines.append((sym.name, expr, tuple(o.name for o in operands if isinstance(o, _Sym))))
        self.by_expr[expr] = sym
        return sym


def _number(v: Any) -> bool:
    return isinstance(v, Real) and not isinstance(v, bool)


class _Sym:
    """One float of the traced function: an input or the result of a recorded line."""

    __slots__ = ("tape", "name")

    def __init__(self, tape: _Tape, name: str):
        self.tape, self.name = tape, name

    def _binary(self, other: Any, template: str, swap: bool = False) -> Any:
        if not (isinstance(other, _Sym) or _number(other)):
            return NotImplemented  # an ndarray: numpy broadcasts and calls back element by element
        if _number(other) and other == 1 and (template == "{} * {}" or (template == "{} / {}" and not swap)):
            return self  # x * 1 and x / 1 are x exactly
        operands = (other, self) if swap else (self, other)
        return self.tape.emit(template, operands)

    def __neg__(self):
        return self.tape.emit("-{}", (self,))

    def __pow__(self, p):
        if p == 2:
            return self.tape.emit("{0} * {0}", (self,))
        if not _number(p):
            raise TypeError(f"straightline: only a number exponent is supported, got {type(p).__name__}")
        return self._binary(p, "{} ** {}")

    def __bool__(self):
        raise TypeError("straightline: a traced value has no truth value (branch on settings, not on data)")


for _name, _op in (("add", "+"), ("sub", "-"), ("mul", "*"), ("truediv", "/")):  # x op y and y op x
    setattr(_Sym, f"__{_name}__", lambda self, o, t=f"{{}} {_op} {{}}": self._binary(o, t))
    setattr(_Sym, f"__r{_name}__", lambda self, o, t=f"{{}} {_op} {{}}": self._binary(o, t, swap=True))


def _elementwise(fn: Callable[[Any], Any], a: Any) -> Any:
    if isinstance(a, np.ndarray):
        return np.frompyfunc(fn, 1, 1)(a) if a.ndim else fn(a.item())
    return fn(a)


def _unary(name: str) -> Callable[[Any], Any]:
    def apply(v: Any) -> Any:
        if isinstance(v, _Sym):
            return v.tape.emit(name + "({})", (v,))
        if _number(v):
            return _MATH[name](float(v))
        raise TypeError(f"straightline: {name} of {type(v).__name__} is not supported")

    return lambda a: _elementwise(apply, a)


def _clip_one(v: Any, lo: float, hi: float) -> Any:
    if isinstance(v, _Sym):  # NaN passes through, as numpy's clip
        return v.tape.emit("{1} if {0} < {1} else ({2} if {0} > {2} else {0})", (v, lo, hi))
    return min(max(v, lo), hi)


class _Namespace:
    """The ``xp`` a traced function sees: numpy's structure, symbolic elementwise functions."""

    stack = staticmethod(np.stack)
    column_stack = staticmethod(np.column_stack)
    concatenate = staticmethod(np.concatenate)
    asarray = staticmethod(np.asarray)
    cos = staticmethod(_unary("cos"))
    sin = staticmethod(_unary("sin"))
    exp = staticmethod(_unary("exp"))
    sqrt = staticmethod(_unary("sqrt"))

    @staticmethod
    def clip(a: Any, lo: float, hi: float) -> Any:
        if not (_number(lo) and _number(hi)):
            raise TypeError("straightline: clip bounds must be numbers")
        return _elementwise(lambda v: _clip_one(v, float(lo), float(hi)), a)

    def __getattr__(self, name: str) -> Any:
        raise AttributeError(f"straightline: xp.{name} is not supported in traced code")


class Compiled:
    """A traced function: call it with float arrays of the traced shapes (leading rows of a
    longer first axis are taken); returns a float64 vector. ``source`` is the generated code."""

    def __init__(self, source: str, fn: Callable[..., list[float]], shapes: tuple[tuple[int, ...], ...]):
        self.source, self._fn, self.shapes = source, fn, shapes
        self._rows = tuple(s[0] if s else 0 for s in shapes)

    def __call__(self, *arrays: Any) -> np.ndarray:
        flat = []
        for a, shape, rows in zip(arrays, self.shapes, self._rows, strict=True):
            if type(a) is not np.ndarray or a.dtype != np.float64:
                a = np.asarray(a, dtype=np.float64)
            if a.shape != shape:
                if a.shape[1:] != shape[1:] or a.shape[0] < rows:
                    raise ValueError(f"straightline: argument of shape {a.shape}, traced with {shape}")
                a = a[:rows]
            flat.append(a.ravel().tolist())
        return np.array(self._fn(*flat))


def compile_function(fn: Callable[..., Any], shapes: Sequence[tuple[int, ...]]) -> Compiled:
    """Trace ``fn(xp, *arrays)`` once at ``shapes`` and return it as straight-line Python."""
    tape = _Tape()
    args, params, unpack = [], [], []
    for i, shape in enumerate(shapes):
        names = [f"a{i}_{j}" for j in range(math.prod(shape))]
        params.append(f"a{i}")
        unpack.append(f"    {', '.join(names)}, = a{i}" if names else "")
        args.append(np.array([_Sym(tape, n) for n in names] or [], dtype=object).reshape(shape))
    out = np.asarray(fn(_Namespace(), *args), dtype=object).ravel()
    results = [v.item() if isinstance(v, np.ndarray) else v for v in out]
    for v in results:
        if not (isinstance(v, _Sym) or _number(v)):
            raise TypeError(f"straightline: an output of type {type(v).__name__}")
    needed = {v.name for v in results if isinstance(v, _Sym)}
    body = []
    for name, expr, deps in reversed(tape.lines):  # keep the lines an output depends on
        if name in needed:
            body.append(f"    {name} = {expr}")
            needed.update(deps)
    returned = ", ".join(v.name if isinstance(v, _Sym) else repr(float(v)) for v in results)
    source = "\n".join(
        [f"def traced({', '.join(params)}):", *[u for u in unpack if u], *reversed(body), f"    return [{returned}]"]
    )
    namespace: dict[str, Any] = {**_MATH, "inf": math.inf, "nan": math.nan}
    exec(compile(source, "<gpcjax.straightline>", "exec"), namespace)  # noqa: S102 - our own generated code
    return Compiled(source, namespace["traced"], tuple(tuple(s) for s in shapes))
