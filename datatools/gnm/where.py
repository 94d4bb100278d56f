"""``--where``: a per-frame condition over a dataset's label and reward sets.

Grammar (parsed with :mod:`ast` into a small tree of our own, never evaluated as Python):

- references: ``grass`` or ``label.grass`` (the label set's ``value``), ``reward.grass`` (the reward set's
  ``reward``); names that are not identifiers are written ``label("sun-lit")`` / ``reward("sun-lit")``;
- numbers, ``+ - * /``, unary ``-``, ``abs(x)``, ``min(a, b, ...)``, ``max(a, b, ...)``;
- comparisons ``< <= > >= == !=`` (chains such as ``0.2 < grass < 0.8`` allowed);
- ``and``, ``or``, ``not`` and parentheses.

The whole expression must be a condition (a comparison or a boolean combination of them). A frame
where a referenced value is NaN (not labelled) never satisfies a comparison. Label and reward columns
are float32, so the arithmetic is float32 and constants are rounded to float32: ``grass >= 0.7`` keeps
a frame labelled 0.7.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from datatools.gnm.errors import WhereError

KINDS = {"label": "labels", "labels": "labels", "reward": "rewards", "rewards": "rewards"}
_HINT = 'e.g. "grass > 0.5" or "reward.grass > -0.5 and not sunny > 0.5"'
_ARITH = {ast.Add: np.add, ast.Sub: np.subtract, ast.Mult: np.multiply, ast.Div: np.divide}
_COMPARE = {
    ast.Lt: np.less,
    ast.LtE: np.less_equal,
    ast.Gt: np.greater,
    ast.GtE: np.greater_equal,
    ast.Eq: np.equal,
    ast.NotEq: np.not_equal,
}


@dataclass(frozen=True)
class Ref:
    """A label set's ``value`` (``kind="labels"``) or a reward set's ``reward`` (``kind="rewards"``)."""

    kind: str
    name: str


@dataclass(frozen=True)
class Where:
    """A parsed condition: ``refs`` it reads and the tree it evaluates."""

    text: str
    tree: ast.Expression
    refs: tuple[Ref, ...]

    def evaluate(self, values: Mapping[Ref, NDArray[np.floating]], num_frames: int) -> NDArray[np.bool_]:
        """The frames where the condition holds, given each reference's per-frame values."""
        with np.errstate(invalid="ignore", divide="ignore"):
            out = _eval(self.tree.body, values)
        return np.broadcast_to(np.asarray(out, dtype=bool), (num_frames,)).copy()

    def undefined(self, values: Mapping[Ref, NDArray[np.floating]], num_frames: int) -> NDArray[np.bool_]:
        """The frames where some referenced value is NaN (not labelled)."""
        out = np.zeros(num_frames, bool)
        for ref in self.refs:
            out |= ~np.isfinite(np.asarray(values[ref], dtype=np.float64))
        return out


def _fail(node: ast.AST | None, problem: str) -> WhereError:
    col = getattr(node, "col_offset", None)
    where = f" at column {col + 1}" if col is not None else ""
    return WhereError(f"{problem}{where}", field="--where", hint=_HINT)


def parse_where(text: str) -> Where:
    """Parse and check ``text``; every problem is a :class:`WhereError` naming the column."""
    if not text or not text.strip():
        raise WhereError("empty expression", field="--where", hint=_HINT)
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as err:
        raise WhereError(f"does not parse at column {err.offset}: {err.msg}", field="--where", hint=_HINT) from err
    refs: list[Ref] = []
    if _check(tree.body, refs) != "bool":
        raise _fail(tree.body, "is a number, not a condition")
    return Where(text.strip(), tree, tuple(dict.fromkeys(refs)))


def _ref_of(node: ast.AST) -> Ref | None:
    if isinstance(node, ast.Name):
        return Ref("labels", node.id)
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in KINDS:
        return Ref(KINDS[node.value.id], node.attr)
    if (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id in KINDS
        and len(node.args) == 1
        and not node.keywords
        and isinstance(node.args[0], ast.Constant)
        and isinstance(node.args[0].value, str)
    ):
        return Ref(KINDS[node.func.id], node.args[0].value)
    return None


def _check(node: ast.AST, refs: list[Ref]) -> str:
    """'num' or 'bool' for a node of the grammar; a WhereError otherwise."""
    ref = _ref_of(node)
    if ref is not None:
        if ref.name in KINDS or ref.name in ("abs", "min", "max"):
            raise _fail(node, f"{ref.name!r} is not a set name")
        refs.append(ref)
        return "num"
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, int | float) or not math.isfinite(node.value):
            raise _fail(node, f"constant {node.value!r} is not a finite number")
        return "num"
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        if _check(node.operand, refs) != "num":
            raise _fail(node, "a sign applies to numbers")
        return "num"
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
        if _check(node.operand, refs) != "bool":
            raise _fail(node, "'not' applies to conditions")
        return "bool"
    if isinstance(node, ast.BinOp) and type(node.op) in _ARITH:
        if _check(node.left, refs) != "num" or _check(node.right, refs) != "num":
            raise _fail(node, "arithmetic applies to numbers")
        return "num"
    if isinstance(node, ast.Compare) and all(type(op) in _COMPARE for op in node.ops):
        for side in (node.left, *node.comparators):
            if _check(side, refs) != "num":
                raise _fail(side, "comparisons compare numbers")
        return "bool"
    if isinstance(node, ast.BoolOp):
        for value in node.values:
            if _check(value, refs) != "bool":
                raise _fail(value, "'and'/'or' combine conditions")
        return "bool"
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("abs", "min", "max"):
        wanted = 1 if node.func.id == "abs" else 2
        if node.keywords or len(node.args) < wanted or (node.func.id == "abs" and len(node.args) != 1):
            raise _fail(node, f"{node.func.id}() takes {'one argument' if wanted == 1 else 'two or more'}")
        for arg in node.args:
            if _check(arg, refs) != "num":
                raise _fail(arg, f"{node.func.id}() takes numbers")
        return "num"
    if isinstance(node, ast.Attribute):
        raise _fail(node, "only label.NAME and reward.NAME are allowed")
    if isinstance(node, ast.BinOp):
        raise _fail(node, f"operator {type(node.op).__name__} is not allowed (use + - * /)")
    if isinstance(node, ast.Call):
        raise _fail(node, f"unknown function {ast.unparse(node.func)!r} (allowed: abs, min, max, label, reward)")
    raise _fail(node, f"{type(node).__name__} is not allowed")


def _eval(node: ast.AST, values: Mapping[Ref, NDArray[np.floating]]) -> NDArray | np.float32 | np.bool_:
    ref = _ref_of(node)
    if ref is not None:
        return np.asarray(values[ref], dtype=np.float32)
    if isinstance(node, ast.Constant) and isinstance(node.value, int | float):
        return np.float32(node.value)
    if isinstance(node, ast.UnaryOp):
        arg = _eval(node.operand, values)
        if isinstance(node.op, ast.Not):
            return np.logical_not(arg)
        return np.negative(arg) if isinstance(node.op, ast.USub) else arg
    if isinstance(node, ast.BinOp):
        return _ARITH[type(node.op)](_eval(node.left, values), _eval(node.right, values))
    if isinstance(node, ast.Compare):
        result: NDArray | np.bool_ = np.True_
        left = _eval(node.left, values)
        for op, comparator in zip(node.ops, node.comparators, strict=True):
            right = _eval(comparator, values)
            result = np.logical_and(result, _COMPARE[type(op)](left, right))
            left = right
        return result
    if isinstance(node, ast.BoolOp):
        combine = np.logical_and if isinstance(node.op, ast.And) else np.logical_or
        parts = [_eval(v, values) for v in node.values]
        out = parts[0]
        for part in parts[1:]:
            out = combine(out, part)
        return out
    if isinstance(node, ast.Call):
        args = [_eval(a, values) for a in node.args]
        if node.func.id == "abs":  # type: ignore[attr-defined]
            return np.abs(args[0])
        reduce = np.minimum if node.func.id == "min" else np.maximum  # type: ignore[attr-defined]
        out = args[0]
        for arg in args[1:]:
            out = reduce(out, arg)
        return out
    raise AssertionError(f"unchecked node {type(node).__name__}")
