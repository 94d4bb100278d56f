"""Reward specs: the per-step reward ``r(s)`` as an expression over label sets, checked to stay negative.

A spec is only the per-step reward; goals, terminal steps and collisions are the trainer's business.
Two ways to write one:

- inline: ``-1 + 0.75*grass`` (label sets by name; a name that is not a Python identifier, such as
  ``sun-lit``, is written ``label("sun-lit")``);
- a TOML file::

      expression = "-1 + 0.75*grass - 0.25*sunny"
      description = "prefer grass, avoid glare"
      [fill]            # value used where a label is NaN (unlabelled); without it NaN is an error
      sunny = 0.0

Grammar (parsed with :mod:`ast`, never evaluated as Python): numbers, label names, ``+ - * /``, ``**``
with a non-negative integer constant exponent, unary ``-``/``+``, parentheses, and the functions
``min(a, b, ...)``, ``max(a, b, ...)``, ``clip(x, lo, hi)``, ``abs(x)``, ``label("name")``.

Safety check (the planner needs ``k(s) = -r(s) > 0``): every label value lies in [0, 1] (fill values
too), and the spec's range over that box is bounded by interval arithmetic. A spec whose upper bound
is >= 0 is refused. Interval arithmetic is exact when each label occurs once in the expression (e.g.
every linear spec written as a sum of terms) and conservative otherwise (``grass - grass`` is bounded
by [-1, 1]); to tell the two cases apart in the message we also evaluate the spec at every corner of
the box (up to 12 labels): a corner with ``r >= 0`` is a counterexample, shown with its label values.
Division by an expression whose interval contains 0 is refused.
"""

from __future__ import annotations

import ast
import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from labelers.errors import RewardSpecError

FUNCTIONS = ("min", "max", "clip", "abs", "label")
MAX_CORNER_LABELS = 12
_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}

Interval = tuple[float, float]


# ------------------------------------------------------------------------------------------ the AST


@dataclass(frozen=True)
class Num:
    value: float


@dataclass(frozen=True)
class Label:
    name: str


@dataclass(frozen=True)
class Neg:
    arg: Node


@dataclass(frozen=True)
class BinOp:
    op: str
    left: Node
    right: Node


@dataclass(frozen=True)
class Call:
    func: str
    args: tuple[Node, ...]


Node = Num | Label | Neg | BinOp | Call


def parse_expression(text: str, *, source: str | None = None) -> Node:
    """Parse ``text`` into the spec's own small AST; anything outside the grammar is an error."""
    if not text or not text.strip():
        raise RewardSpecError("empty expression", path=source, field="expression", hint="e.g. -1 + 0.75*grass")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as err:
        raise RewardSpecError(
            f"does not parse at column {err.offset}: {err.msg}",
            path=source,
            field="expression",
            hint="e.g. -1 + 0.75*grass",
        ) from err
    return _convert(tree.body, text, source)


def _convert(node: ast.AST, text: str, source: str | None) -> Node:
    def fail(problem: str) -> RewardSpecError:
        col = getattr(node, "col_offset", None)
        where = f" at column {col + 1}" if col is not None else ""
        return RewardSpecError(
            f"{problem}{where}",
            path=source,
            field="expression",
            hint='allowed: numbers, label names, + - * / **, min, max, clip, abs, label("name")',
        )

    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, int | float):
            raise fail(f"constant {node.value!r} is not a number")
        if not math.isfinite(float(node.value)):
            raise fail("constant is not finite")
        return Num(float(node.value))
    if isinstance(node, ast.Name):
        if node.id in FUNCTIONS:
            raise fail(f"{node.id!r} is a function; call it")
        return Label(node.id)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        arg = _convert(node.operand, text, source)
        return Neg(arg) if isinstance(node.op, ast.USub) else arg
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        op = _BINOPS[type(node.op)]
        left = _convert(node.left, text, source)
        right = _convert(node.right, text, source)
        if op == "**" and not (isinstance(right, Num) and right.value >= 0 and right.value == int(right.value)):
            raise fail("the exponent of ** must be a non-negative integer constant")
        return BinOp(op, left, right)
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
            raise fail(f"unknown function {ast.unparse(node.func)!r}")
        if node.keywords:
            raise fail("keyword arguments are not allowed")
        func = node.func.id
        if func == "label":
            if len(node.args) != 1 or not (
                isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
            ):
                raise fail('label() takes one quoted name, e.g. label("sun-lit")')
            return Label(node.args[0].value)
        args = tuple(_convert(a, text, source) for a in node.args)
        wanted = {"clip": (3, 3), "abs": (1, 1), "min": (2, 99), "max": (2, 99)}[func]
        if not wanted[0] <= len(args) <= wanted[1]:
            raise fail(f"{func}() takes {wanted[0]}{'' if wanted[0] == wanted[1] else '+'} arguments")
        return Call(func, args)
    raise fail(f"{type(node).__name__} is not allowed")


def labels_of(node: Node) -> list[str]:
    out: list[str] = []

    def walk(n: Node) -> None:
        if isinstance(n, Label):
            if n.name not in out:
                out.append(n.name)
        elif isinstance(n, Neg):
            walk(n.arg)
        elif isinstance(n, BinOp):
            walk(n.left)
            walk(n.right)
        elif isinstance(n, Call):
            for a in n.args:
                walk(a)

    walk(node)
    return out


# ---------------------------------------------------------------------------------------- evaluation


def evaluate(node: Node, values: Mapping[str, NDArray[np.floating] | float]) -> NDArray[np.float64]:
    """The expression on arrays (or scalars) of label values, in float64."""
    if isinstance(node, Num):
        return np.asarray(node.value, np.float64)
    if isinstance(node, Label):
        return np.asarray(values[node.name], np.float64)
    if isinstance(node, Neg):
        return -evaluate(node.arg, values)
    if isinstance(node, BinOp):
        a, b = evaluate(node.left, values), evaluate(node.right, values)
        if node.op == "+":
            return a + b
        if node.op == "-":
            return a - b
        if node.op == "*":
            return a * b
        if node.op == "/":
            with np.errstate(divide="ignore", invalid="ignore"):
                return a / b
        return a ** int(b)
    args = [evaluate(a, values) for a in node.args]
    if node.func == "min":
        return np.minimum.reduce(np.broadcast_arrays(*args))
    if node.func == "max":
        return np.maximum.reduce(np.broadcast_arrays(*args))
    if node.func == "clip":
        return np.minimum(np.maximum(args[0], args[1]), args[2])
    return np.abs(args[0])


def interval(node: Node, box: Mapping[str, Interval]) -> Interval:
    """Bounds of the expression when each label ranges over ``box[name]`` (interval arithmetic)."""
    if isinstance(node, Num):
        return (node.value, node.value)
    if isinstance(node, Label):
        return box[node.name]
    if isinstance(node, Neg):
        lo, hi = interval(node.arg, box)
        return (-hi, -lo)
    if isinstance(node, BinOp):
        a, b = interval(node.left, box), interval(node.right, box)
        if node.op == "+":
            return (a[0] + b[0], a[1] + b[1])
        if node.op == "-":
            return (a[0] - b[1], a[1] - b[0])
        if node.op == "*":
            p = [a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]]
            return (min(p), max(p))
        if node.op == "/":
            if b[0] <= 0 <= b[1]:
                raise RewardSpecError(
                    f"divides by an expression that can be 0 (its range is [{b[0]:g}, {b[1]:g}])",
                    field="expression",
                    hint="divide only by expressions that stay away from 0",
                )
            q = [a[0] / b[0], a[0] / b[1], a[1] / b[0], a[1] / b[1]]
            return (min(q), max(q))
        n = int(b[0])
        cands = [a[0] ** n, a[1] ** n]
        lo = 0.0 if (n % 2 == 0 and n > 0 and a[0] <= 0 <= a[1]) else min(cands)
        return (lo, max(cands))
    args = [interval(a, box) for a in node.args]
    if node.func == "min":
        return (min(a[0] for a in args), min(a[1] for a in args))
    if node.func == "max":
        return (max(a[0] for a in args), max(a[1] for a in args))
    if node.func == "clip":
        x, low, high = args
        inner = (max(x[0], low[0]), max(x[1], low[1]))
        return (min(inner[0], high[0]), min(inner[1], high[1]))
    lo, hi = args[0]
    if lo >= 0:
        return (lo, hi)
    if hi <= 0:
        return (-hi, -lo)
    return (0.0, max(-lo, hi))


# ------------------------------------------------------------------------------------------ the spec


@dataclass(frozen=True)
class RewardSpec:
    """A per-step reward ``r(s)`` over label sets, with explicit NaN fills. Build with :func:`parse_spec`."""

    expression: str
    fill: dict[str, float] = field(default_factory=dict)
    """Label name -> value used where that label is NaN; a label without a fill must have no NaN."""
    description: str = ""
    source: str = "inline"
    """``inline`` or the TOML file it was read from."""

    @property
    def tree(self) -> Node:
        return parse_expression(self.expression, source=None if self.source == "inline" else self.source)

    @property
    def labels(self) -> list[str]:
        return labels_of(self.tree)

    def bounds(self) -> Interval:
        """Interval-arithmetic bounds of r(s) with every label (and fill) in [0, 1]."""
        return interval(self.tree, {name: (0.0, 1.0) for name in self.labels})

    def check(self) -> Interval:
        """Refuse a spec whose step reward can reach >= 0; returns its bounds."""
        where = None if self.source == "inline" else self.source
        for name, value in self.fill.items():
            if name not in self.labels:
                raise RewardSpecError(
                    f"fill for {name!r}, which the expression does not use", path=where, field=f"fill.{name}"
                )
            if not (isinstance(value, int | float) and 0 <= value <= 1):
                raise RewardSpecError(
                    f"fill value {value!r} is not a number in [0, 1]", path=where, field=f"fill.{name}"
                )
        lo, hi = self.bounds()
        if hi >= 0:
            witness = self.counterexample()
            if witness is not None:
                at = ", ".join(f"{k}={v:g}" for k, v in witness[0].items()) or "every frame"
                problem = f"step reward reaches {witness[1]:g} >= 0 at {at}"
            else:
                problem = (
                    f"cannot show the step reward stays < 0: its interval-arithmetic bound over labels in [0, 1] is "
                    f"{hi:g} (conservative where a label occurs more than once)"
                )
            raise RewardSpecError(
                problem,
                path=where,
                field="expression",
                hint="the planner needs k(s) = -r(s) > 0 on every step; e.g. -1 + 0.75*grass",
            )
        if not math.isfinite(lo):
            raise RewardSpecError("step reward is unbounded below", path=where, field="expression")
        return (lo, hi)

    def counterexample(self) -> tuple[dict[str, float], float] | None:
        """A corner of [0, 1]^labels where r >= 0, if one exists (None with more than 12 labels)."""
        names = self.labels
        if len(names) > MAX_CORNER_LABELS:
            return None
        tree = self.tree
        best: tuple[dict[str, float], float] | None = None
        for corner in itertools.product((0.0, 1.0), repeat=len(names)):
            values = dict(zip(names, corner, strict=True))
            r = float(evaluate(tree, values))
            if r >= 0 and (best is None or r > best[1]):
                best = (values, r)
        return best

    def to_json(self) -> dict[str, Any]:
        return {
            "expression": self.expression,
            "fill": dict(self.fill),
            "description": self.description,
            "source": self.source,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RewardSpec:
        return cls(
            expression=str(data["expression"]),
            fill={str(k): float(v) for k, v in dict(data.get("fill") or {}).items()},
            description=str(data.get("description", "")),
            source=str(data.get("source", "inline")),
        )


def parse_spec(spec: str | Path, fill: Mapping[str, float] | None = None) -> RewardSpec:
    """A spec from an inline expression or a TOML file path; ``fill`` adds (and overrides) NaN fills.

    The spec is parsed and checked (:meth:`RewardSpec.check`) before it is returned.
    """
    text = str(spec)
    path = Path(text)
    if text.endswith(".toml") or (path.is_file() and not any(c in text for c in "+*()")):
        result = _read_toml(path)
    else:
        result = RewardSpec(expression=text.strip())
    result.tree  # noqa: B018 - parse now, so errors surface before any work
    if fill:
        result = RewardSpec(result.expression, {**result.fill, **dict(fill)}, result.description, result.source)
    result.check()
    return result


def _read_toml(path: Path) -> RewardSpec:
    if not path.is_file():
        raise RewardSpecError("no such spec file", path=path, hint="give a TOML file or an inline expression")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise RewardSpecError(f"invalid TOML ({err})", path=path) from err
    except UnicodeDecodeError as err:
        raise RewardSpecError("not a text file", path=path) from err
    unknown = sorted(set(data) - {"expression", "fill", "description"})
    if unknown:
        raise RewardSpecError(
            f"unknown key {unknown[0]!r}", path=path, field=unknown[0], hint="keys: expression, fill, description"
        )
    if not isinstance(data.get("expression"), str):
        raise RewardSpecError(
            "missing or not a string", path=path, field="expression", hint='expression = "-1 + 0.75*grass"'
        )
    fill = data.get("fill", {})
    if not isinstance(fill, dict):
        raise RewardSpecError("must be a table of label = value", path=path, field="fill", hint="[fill]\ngrass = 0.0")
    for k, v in fill.items():
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise RewardSpecError(f"{v!r} is not a number", path=path, field=f"fill.{k}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise RewardSpecError("must be a string", path=path, field="description")
    return RewardSpec(
        expression=data["expression"],
        fill={str(k): float(v) for k, v in fill.items()},
        description=description,
        source=str(path),
    )


def parse_fill_options(items: list[str] | None) -> dict[str, float]:
    """``--fill grass=0 --fill sunny=0.5`` -> {"grass": 0.0, "sunny": 0.5}."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not name or not math.isfinite(number):
            raise RewardSpecError(f"--fill {item!r} is not NAME=VALUE", field="fill", hint="e.g. --fill grass=0")
        out[name.strip()] = number
    return out
