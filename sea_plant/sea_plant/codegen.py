"""Straight-line code generation for the fast paths (plain Python; numpy for the batch backend).

The model (:mod:`sea_plant.model`) and the control laws (:mod:`sea_controller.backstepping`,
:mod:`sea_controller.adaptive`) are written once as ordinary Python on scalars: loops over the
joints, lists for vectors and matrices, ``+ - * /`` and the functions :func:`cos`,
:func:`sin`, :func:`tanh`, :func:`exp`, :func:`sign` of this module. Running that code a
single time on :class:`Sym` placeholders records every arithmetic operation on a tape;
:func:`compile_tape` turns the tape into one Python function of straight-line code, compiled
with ``exec``. The loops, list indexing and function calls of the source vanish, constants are
folded, repeated subexpressions are computed once, unused results are dropped and a dead
value's name is reused, so a call costs only its float arithmetic: no per-operation numpy
dispatch on 2x2 matrices. The source of every generated function is kept as ``f.source``.

The generated code uses nothing but arithmetic operators and the five functions above, so the
same function runs on floats (``"math"`` backend, one arm) or on numpy arrays holding one value
per batch member (``"numpy"`` backend, M arms at once).

Folding ``0 * x`` to ``0`` and ``x - x`` to ``0`` is exact for finite ``x``; for a NaN or
infinite input the generated code may give 0 where the numpy reference gives NaN, which only
matters once a run has already diverged.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence

import numpy as np

#: Binary operators the tape records, with their float implementation for constant folding.
_BINARY = {"+": operator.add, "-": operator.sub, "*": operator.mul, "/": operator.truediv}
_COMMUTATIVE = ("+", "*")


def _float_sign(v: float) -> float:
    """``np.sign`` for a float: -1, 0 or 1."""
    return float((v > 0.0) - (v < 0.0))


#: Unary functions of the generated code, per backend.
BACKENDS: dict[str, dict[str, Callable]] = {
    "math": {
        "cos": math.cos,
        "sin": math.sin,
        "tanh": math.tanh,
        "exp": math.exp,
        "sign": _float_sign,
    },
    "numpy": {"cos": np.cos, "sin": np.sin, "tanh": np.tanh, "exp": np.exp, "sign": np.sign},
}


class Tape:
    """The record of a traced computation: inputs, operations and constants, in creation order.

    Node ``i`` is ``("in", group, position)``, ``("neg", a)``, ``(fname, a)`` for a unary
    function or ``(op, a, b)`` for a binary operator; operands are node indices (int) or float
    constants (stored as ``("c", value)``). Creating a node that already exists returns the
    existing one (hash-consing), which is what shares common subexpressions.
    """

    def __init__(self) -> None:
        self.nodes: list[tuple] = []
        self._memo: dict[tuple, int] = {}

    def _node(self, *node) -> Sym:
        index = self._memo.get(node)
        if index is None:
            index = len(self.nodes)
            self.nodes.append(node)
            self._memo[node] = index
        return Sym(self, index)

    def inputs(self, group: str, size: int) -> list[Sym]:
        """``size`` placeholders for the argument ``group`` of the generated function."""
        return [self._node("in", group, k) for k in range(size)]

    def scalar_input(self, group: str) -> Sym:
        """One placeholder for a scalar argument ``group`` of the generated function."""
        return self._node("in", group, None)

    def binary(self, op: str, a: Sym | float, b: Sym | float) -> Sym | float:
        """``a op b`` with constant folding and the identities of ``+ - * /``."""
        ca, cb = not isinstance(a, Sym), not isinstance(b, Sym)
        if ca and cb:
            return _BINARY[op](float(a), float(b))
        if op == "+":
            if ca and a == 0.0:
                return b
            if cb and b == 0.0:
                return a
        elif op == "-":
            if cb and b == 0.0:
                return a
            if ca and a == 0.0:
                return -b
            if a is b or (not ca and not cb and a.index == b.index):
                return 0.0
        elif op == "*":
            if (ca and a == 0.0) or (cb and b == 0.0):
                return 0.0
            if ca and a == 1.0:
                return b
            if cb and b == 1.0:
                return a
        elif op == "/":
            if cb and b == 1.0:
                return a
            if ca and a == 0.0:
                return 0.0
        # Move a negation into a constant or the operator: exact in IEEE arithmetic.
        na, nb = self._negated(a), self._negated(b)
        if op in ("*", "/") and (na is not None or nb is not None):
            if ca:
                return self.binary(op, -float(a), nb)
            if cb:
                return self.binary(op, na, -float(b))
        if op == "+" and nb is not None:
            return self.binary("-", a, nb)
        if op == "+" and na is not None:
            return self.binary("-", b, na)
        if op == "-" and nb is not None:
            return self.binary("+", a, nb)
        ka, kb = _operand(a), _operand(b)
        if op in _COMMUTATIVE and repr(kb) < repr(ka):  # a + b and b + a are one node
            ka, kb = kb, ka
        return self._node(op, ka, kb)

    def _negated(self, v) -> Sym | None:
        """``y`` if ``v`` is the node ``-y``, else None."""
        if isinstance(v, Sym):
            node = self.nodes[v.index]
            if node[0] == "neg":
                return Sym(self, node[1])
        return None

    def unary(self, fname: str, a: Sym) -> Sym:
        """``fname(a)`` for ``"neg"`` or a function of :data:`BACKENDS`."""
        return self._node(fname, a.index)


def _operand(v: Sym | float):
    return v.index if isinstance(v, Sym) else ("c", float(v))


class Sym:
    """A traced scalar: the result of a recorded operation (see :class:`Tape`).

    Arithmetic with floats and other ``Sym`` of the same tape records new nodes. A ``Sym`` has
    no value, hence no truth value: the traced code must not branch on data.
    """

    __slots__ = ("index", "tape")

    def __init__(self, tape: Tape, index: int) -> None:
        self.tape = tape
        self.index = index

    def _bin(self, op: str, a, b):
        if not all(isinstance(v, (Sym, float, int)) for v in (a, b)):
            return NotImplemented
        return self.tape.binary(op, a, b)

    def __add__(self, other):
        return self._bin("+", self, other)

    def __radd__(self, other):
        return self._bin("+", other, self)

    def __sub__(self, other):
        return self._bin("-", self, other)

    def __rsub__(self, other):
        return self._bin("-", other, self)

    def __mul__(self, other):
        return self._bin("*", self, other)

    def __rmul__(self, other):
        return self._bin("*", other, self)

    def __truediv__(self, other):
        return self._bin("/", self, other)

    def __rtruediv__(self, other):
        return self._bin("/", other, self)

    def __neg__(self):
        return self.tape.unary("neg", self)

    def __bool__(self):
        raise TypeError("a traced value has no truth value: the traced code must not branch on it")

    def cos(self):
        """Record ``cos`` of this value."""
        return self.tape.unary("cos", self)

    def sin(self):
        """Record ``sin`` of this value."""
        return self.tape.unary("sin", self)

    def tanh(self):
        """Record ``tanh`` of this value."""
        return self.tape.unary("tanh", self)

    def exp(self):
        """Record ``exp`` of this value."""
        return self.tape.unary("exp", self)

    def sign(self):
        """Record ``sign`` of this value."""
        return self.tape.unary("sign", self)


def _unary(name: str) -> Callable:
    fn, array_fn = BACKENDS["math"][name], BACKENDS["numpy"][name]

    def apply(v):
        if type(v) is float or type(v) is int:
            return fn(v)
        if isinstance(v, (np.ndarray, np.generic)):
            return array_fn(v)
        return getattr(v, name)()

    apply.__name__ = name
    apply.__doc__ = (
        f"``{name}`` of a float (``math``), of a numpy array or scalar (numpy), of a traced "
        f":class:`Sym` (recorded) or of any object with a ``{name}()`` method (e.g. a Taylor "
        "series)."
    )
    return apply


cos = _unary("cos")
sin = _unary("sin")
tanh = _unary("tanh")
exp = _unary("exp")
sign = _unary("sign")


class Vector:
    """A list of traced scalars with elementwise ``+``, ``-`` and scaling by a scalar.

    Enough vector arithmetic to trace :func:`sea_plant.integrator.rk4_step` itself.
    """

    __slots__ = ("items",)

    def __init__(self, items: Sequence) -> None:
        self.items = list(items)

    def __add__(self, other: Vector) -> Vector:
        return Vector([a + b for a, b in zip(self.items, other.items, strict=True)])

    def __sub__(self, other: Vector) -> Vector:
        return Vector([a - b for a, b in zip(self.items, other.items, strict=True)])

    def __rmul__(self, scale) -> Vector:
        return Vector([scale * a for a in self.items])

    __mul__ = __rmul__


def _text(operand, names: dict[int, str]) -> str:
    if isinstance(operand, tuple):
        value = operand[1]
        if not math.isfinite(value):
            raise ValueError(f"non-finite constant {value!r} in traced code")
        return f"({value!r})" if math.copysign(1.0, value) < 0 else repr(value)
    return names[operand]


def compile_tape(
    name: str,
    tape: Tape,
    groups: dict[str, int | None],
    outputs: Sequence[Sym | float],
    backend: str = "math",
    defaults: tuple = (),
) -> Callable:
    """Compile the operations ``outputs`` depend on into a Python function.

    Parameters
    ----------
    name : str
        Name of the generated function (shown in tracebacks).
    tape : Tape
        The tape the outputs were traced on.
    groups : dict
        Arguments of the generated function in order: name -> number of placeholders
        (:meth:`Tape.inputs`; the argument is a sequence unpacked into them) or ``None`` for a
        scalar argument (:meth:`Tape.scalar_input`).
    outputs : sequence of Sym or float
        What the function returns, as a tuple in this order.
    backend : str
        ``"math"`` (arguments are floats) or ``"numpy"`` (arguments hold arrays, one value per
        batch member).
    defaults : tuple
        Default values of the last arguments (e.g. constants bound once).

    Returns
    -------
    callable
        ``f(*groups) -> tuple``, with its source text as ``f.source``.
    """
    live: set[int] = set()
    stack = [o.index for o in outputs if isinstance(o, Sym)]
    while stack:
        i = stack.pop()
        if i in live:
            continue
        live.add(i)
        node = tape.nodes[i]
        if node[0] != "in":
            stack.extend(a for a in node[1:] if isinstance(a, int))
    order = sorted(i for i in live if tape.nodes[i][0] != "in")
    last_use = {i: math.inf for i in live}
    for i in order:
        for a in tape.nodes[i][1:]:
            if isinstance(a, int):
                last_use[a] = i
    for o in outputs:
        if isinstance(o, Sym):
            last_use[o.index] = math.inf
    # Names are registers: a value's name is reused once the value is dead, so that (numpy
    # backend) its array is freed and its memory, still in cache, serves the next result.
    names: dict[int, str] = {}
    free: list[str] = []
    for i in live - set(order):
        node = tape.nodes[i]
        names[i] = node[1] if node[2] is None else f"{node[1]}{node[2]}"
    count = 0
    for i in order:
        for a in dict.fromkeys(a for a in tape.nodes[i][1:] if isinstance(a, int)):
            if last_use[a] == i and tape.nodes[a][0] != "in":
                free.append(names[a])
        if free:
            names[i] = free.pop()
        else:
            names[i] = f"v{count}"
            count += 1
    lines = [f"def {name}({', '.join(groups)}):"]
    for group, size in groups.items():
        if size:
            targets = [
                f"{group}{k}" if tape._memo.get(("in", group, k)) in live else "_"
                for k in range(size)
            ]
            lines.append(f"    {', '.join(targets)}{',' if size == 1 else ''} = {group}")
    for i in order:
        node = tape.nodes[i]
        op = node[0]
        if op in _BINARY:
            expr = f"{_text(node[1], names)} {op} {_text(node[2], names)}"
        elif op == "neg":
            expr = f"-{_text(node[1], names)}"
        else:
            expr = f"{op}({_text(node[1], names)})"
        lines.append(f"    {names[i]} = {expr}")
    returned = [names[o.index] if isinstance(o, Sym) else _text(("c", o), names) for o in outputs]
    lines.append(f"    return ({', '.join(returned)}{',' if len(returned) == 1 else ''})")
    source = "\n".join(lines) + "\n"
    code = compile(source, f"<generated {name}>", "exec")

    def load(backend: str) -> Callable:
        namespace = dict(BACKENDS[backend])
        exec(code, namespace)  # noqa: S102 - code generated here, from the tape
        function = namespace[name]
        function.__defaults__ = defaults or None
        return function

    fn = load(backend)
    if backend == "math":
        fn = _total(fn, lambda: load("numpy"))
    fn.source = source
    return fn


def _total(fn: Callable, fallback: Callable[[], Callable]) -> Callable:
    """``fn``, evaluated with numpy's functions where ``math`` raises.

    ``math.cos(inf)`` raises and ``1.0 / 0.0`` raises where numpy returns NaN or inf: after a
    run has diverged, the call is repeated on numpy scalars, so the result is what the numpy
    reference gives (NaN, inf) instead of an exception. Costs nothing until then.
    """
    safe: list[Callable] = []

    def total(*args):
        try:
            return fn(*args)
        except (ValueError, OverflowError, ZeroDivisionError):
            if not safe:
                safe.append(fallback())
            with np.errstate(all="ignore"):
                return safe[0](*args)

    total.__name__ = fn.__name__
    return total


def arguments(lead: tuple[int, ...], *arrays: np.ndarray) -> list:
    """Each array's components along its last axis, broadcast to the leading shape ``lead``.

    Floats for ``lead = ()`` (the ``math`` backend), else contiguous arrays of shape ``lead``
    (the ``numpy`` backend).
    """
    if not lead:
        return [a.tolist() for a in arrays]
    out = []
    for a in arrays:
        if a.shape[:-1] != lead:
            a = np.broadcast_to(a, lead + a.shape[-1:])
        out.append(list(np.ascontiguousarray(a.T if a.ndim == 2 else np.moveaxis(a, -1, 0))))
    return out


def stack(values: Sequence, lead: tuple[int, ...]) -> np.ndarray:
    """Inverse of :func:`arguments`: shape ``lead + (len(values),)``; constants are broadcast."""
    if not lead:
        return np.array(values, dtype=float)
    if not all(isinstance(v, np.ndarray) and v.shape == lead for v in values):
        values = [np.broadcast_to(v, lead) for v in values]
    out = np.array(values)  # (k, ...): its moved-axis view has the components contiguous
    return out.T if out.ndim == 2 else np.moveaxis(out, 0, -1)


def stack_matrix(rows: Sequence[Sequence], lead: tuple[int, ...]) -> np.ndarray:
    """Nested lists of components -> array of shape ``lead + (rows, columns)``."""
    return np.stack([stack(row, lead) for row in rows], axis=-2)
