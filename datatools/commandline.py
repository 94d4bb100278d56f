"""The pieces every package's command registration is built from.

- :class:`CommandGroup`: the subparsers action of ``revind`` and of its command groups. A command is
  registered with its name, its help and a ``configure(parser)`` function that adds its arguments; the
  function runs only when that command is chosen, so ``revind --help`` imports nothing a command needs.
- :func:`add_config_flags` / :func:`config_from_args`: a config dataclass as flags, one per field, named
  after the field, with the field's docstring as help and the default shown.
- Argument types: :func:`lat_lon`, :func:`size_wh`, :func:`name_list`, :func:`name_value`, :func:`int_triple`.

Each package has a ``cli`` module with ``register(commands: CommandGroup)``; the ``revind`` entry point
(:mod:`revind.cli`) calls them in order, ``datatools`` then ``labelers`` then ``planner``.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import re
import textwrap
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, TypeVar

Configure = Callable[[argparse.ArgumentParser], None]
C = TypeVar("C")


class CommandGroup(argparse._SubParsersAction):
    """Subcommands whose arguments are added only when the subcommand is chosen (or for a full listing)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._pending: dict[str, Configure] = {}

    def add_command(
        self, name: str, *, help: str, configure: Configure, description: str | None = None
    ) -> argparse.ArgumentParser:
        """Register ``name``; ``configure(parser)`` adds its arguments and sets ``func`` (or a group's
        subcommands) when the command is used."""
        parser = self.add_parser(name, help=help, description=description or _sentence(help))
        self._pending[name] = configure
        return parser

    def configure(self, name: str) -> argparse.ArgumentParser:
        """The parser of ``name`` with its arguments added."""
        parser = self._name_parser_map[name]
        configure = self._pending.pop(name, None)
        if configure is not None:
            configure(parser)
        return parser

    def configure_all(self) -> dict[str, argparse.ArgumentParser]:
        """Every command's parser, groups recursively, keyed by the command line (``convert recon``)."""
        out: dict[str, argparse.ArgumentParser] = {}
        for name in list(self._name_parser_map):
            parser = self.configure(name)
            out[name] = parser
            for group in _command_groups(parser):
                for sub_name, sub_parser in group.configure_all().items():
                    out[f"{name} {sub_name}"] = sub_parser
        return out

    def __call__(self, parser: Any, namespace: Any, values: Any, option_string: Any = None) -> None:
        if values and values[0] in self._name_parser_map:
            self.configure(values[0])
        super().__call__(parser, namespace, values, option_string)


def command_group(parser: argparse.ArgumentParser, *, dest: str, title: str = "commands") -> CommandGroup:
    """The subcommands of ``parser`` (a command group such as ``convert`` or ``label``)."""
    group = parser.add_subparsers(dest=dest, metavar="COMMAND", title=title, required=True, action=CommandGroup)
    assert isinstance(group, CommandGroup)
    return group


def _command_groups(parser: argparse.ArgumentParser) -> list[CommandGroup]:
    return [a for a in parser._actions if isinstance(a, CommandGroup)]


def _sentence(text: str) -> str:
    return text[:1].upper() + text[1:] + ("" if text.endswith(".") else ".")


# -- config dataclasses as flags


_DOC_ITEM = re.compile(r"^(\w+(?:,\s*\w+)*):\s+(.*)$")


def _class_doc_items(doc: str | None) -> dict[str, str]:
    """``name: text`` (or ``a, b: text``) items of a class docstring, continuation lines joined."""
    items: dict[str, str] = {}
    current: list[str] = []
    for line in inspect.cleandoc(doc or "").splitlines():
        match = _DOC_ITEM.match(line)
        if match:
            current = [n.strip() for n in match.group(1).split(",")]
            for name in current:
                items[name] = match.group(2).strip()
        elif line.startswith((" ", "\t")) and current and line.strip():
            for name in current:
                items[name] += " " + line.strip()
        else:
            current = []
    return items


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The help of each field of a dataclass (and of its dataclass bases), by field name: the docstring
    under the field, else a comment after it on its line, else a ``name: text`` item of the class
    docstring."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        docs.update(_class_doc_items(klass.__doc__))
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        tree = ast.parse(source)
        lines = source.splitlines()
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, after in zip(body, [*body[1:], None], strict=True):
            if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
                continue
            end = node.end_lineno or node.lineno
            trailing = lines[end - 1][node.end_col_offset or 0 :].strip()
            if trailing.startswith("#"):
                docs[node.target.id] = trailing.lstrip("#").strip()
            if (
                isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                docs[node.target.id] = " ".join(inspect.cleandoc(after.value.value).split())
    return docs


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _dest(cls: type, name: str, prefix: str = "") -> str:
    return f"{prefix}{cls.__name__}.{name}"


def _scalar_parser(tp: Any, field: str) -> Callable[[str], Any] | None:
    if tp in (int, float, str):
        return tp
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple and args:
        inner = args[0]
        if inner in (int, float, str) and (len(args) == 2 and args[1] is Ellipsis or all(a is inner for a in args)):
            return functools.partial(_comma_list, inner, tuple)
    if origin is list and args and args[0] in (int, float, str):
        return functools.partial(_comma_list, args[0], list)
    if origin is typing.Literal:
        return type(args[0])
    return None


def _comma_list(inner: Callable[[str], Any], container: type, text: str) -> Any:
    try:
        return container(inner(v.strip()) for v in text.split(",") if v.strip())
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of {inner.__name__}, got {text!r}") from err


def _optional(parse: Callable[[str], Any], text: str) -> Any:
    return None if text.lower() == "none" else parse(text)


def _show(value: Any) -> str:
    if isinstance(value, tuple | list):
        return ",".join(str(v) for v in value)
    return str(value)


def flaggable_fields(cls: type) -> list[dataclasses.Field]:
    """Fields of ``cls`` that a flag can set: numbers, strings, booleans, flat lists and tuples of them."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        inner = _unwrap_optional(tp)
        if inner is bool or _scalar_parser(inner, f.name) is not None:
            out.append(f)
    return out


def _unwrap_optional(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        rest = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(rest) == 1:
            return rest[0]
    return tp


def add_config_flags(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    base: Any = None,
    skip: Iterable[str] = (),
    aliases: Mapping[str, Sequence[str]] | None = None,
    choices: Mapping[str, Iterable[Any]] | None = None,
    title: str | None = None,
    prefix: str = "",
    types: Mapping[str, Callable[[str], Any]] | None = None,
    metavars: Mapping[str, str] | None = None,
) -> None:
    """One flag per settable field of the dataclass ``cls``: ``--field-name``, typed from the annotation,
    helped by the field's docstring, with the default of ``base`` (or of ``cls()``) shown.

    A flag left out leaves the field at ``base``'s value (:func:`config_from_args`). Booleans get
    ``--name``/``--no-name``; optional fields accept ``none``; tuples and lists are comma-separated.
    ``aliases`` gives extra flag names (kept where a command had shorter ones), ``choices`` allowed values,
    ``prefix`` a prefix of every flag (``prefix="world_"``: ``--world-size-m``) for a nested config,
    ``types`` and ``metavars`` a parser and a metavar of a field's value (``size_wh`` for ``64x48``).
    """
    types = types or {}
    metavars = metavars or {}
    if title is not None and isinstance(parser, argparse.ArgumentParser):
        first = _first_line(cls.__doc__)
        parser = parser.add_argument_group(title, _plain(first) if first else None)
    aliases = aliases or {}
    choices = choices or {}
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    defaults = base if base is not None else _default_instance(cls)
    skipped = set(skip)
    for f in flaggable_fields(cls):
        if f.name in skipped:
            continue
        tp = hints[f.name]
        inner = _unwrap_optional(tp)
        default = getattr(defaults, f.name) if defaults is not None else None
        shown = f" (default: {_show(default)})" if defaults is not None else ""
        help_text = _plain(docs.get(f.name, "") + shown).strip()
        names = [_flag(prefix + f.name), *aliases.get(f.name, ())]
        kwargs: dict[str, Any] = {
            "dest": _dest(cls, f.name, prefix),
            "default": argparse.SUPPRESS,
            "help": help_text,
        }
        if inner is bool and inner is tp:
            parser.add_argument(*names, action=argparse.BooleanOptionalAction, **kwargs)
            continue
        parse = types.get(f.name) or _scalar_parser(bool if inner is bool else inner, f.name) or _parse_bool
        if inner is not tp:
            parse = functools.partial(_optional, parse)
        allowed = choices.get(f.name)
        if allowed is None and typing.get_origin(inner) is typing.Literal:
            allowed = typing.get_args(inner)
        if allowed is not None:
            kwargs["choices"] = list(allowed)
        else:
            kwargs["metavar"] = metavars.get(f.name) or _metavar(inner, f.name)
        parser.add_argument(*names, type=parse, **kwargs)


def _plain(text: str) -> str:
    """Docstring markup as plain help text (argparse formats ``%`` itself, so it is doubled)."""
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", text).replace("``", "")
    return text.replace("%", "%%")


def _parse_bool(text: str) -> bool:
    lowered = text.lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _metavar(tp: Any, name: str) -> str:
    origin = typing.get_origin(tp)
    if origin in (tuple, list):
        return "A,B,..."
    return {int: "N", float: "X", str: "TEXT"}.get(tp, name.upper())


def _first_line(doc: str | None) -> str | None:
    return doc.strip().splitlines()[0] if doc else None


def _default_instance(cls: type) -> Any:
    try:
        return cls()
    except TypeError:
        return None


def given_config_fields(cls: type, args: argparse.Namespace, prefix: str = "") -> dict[str, Any]:
    """The fields of ``cls`` set by a flag (added with the same ``prefix``) on this command line."""
    names = {f.name for f in dataclasses.fields(cls)}
    given = {}
    for name in names:
        key = _dest(cls, name, prefix)
        if hasattr(args, key):
            given[name] = getattr(args, key)
    return given


def config_from_args(
    cls: type[C], args: argparse.Namespace, base: C | None = None, *, prefix: str = "", **overrides: Any
) -> C:
    """``base`` (or ``cls()``) with the fields given as flags, then ``overrides``, replaced."""
    changes = {**given_config_fields(cls, args, prefix), **overrides}
    if base is None:
        return cls(**changes)
    return dataclasses.replace(base, **changes)  # type: ignore[type-var]


# -- argument types


def lat_lon(text: str) -> tuple[float, float]:
    """``LAT,LON`` in degrees."""
    try:
        lat, lon = (float(p) for p in text.split(","))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees, got {text!r}") from err
    return lat, lon


def size_wh(text: str) -> tuple[int, int]:
    """``WxH`` in pixels, e.g. ``64x48``."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 64x48, got {text!r}") from err
    if width <= 0 or height <= 0:
        raise argparse.ArgumentTypeError(f"width and height must be > 0, got {text!r}")
    return width, height


def name_list(text: str) -> list[str]:
    """Comma-separated names, e.g. ``grass,sunny``."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("expected one or more comma-separated names")
    return names


def name_value(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` with a number as the value."""
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        sep = ""
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return name, number


def int_triple(text: str) -> tuple[int, int, int]:
    """Three comma-separated integers, e.g. ``28,40,40``."""
    try:
        a, b, c = (int(v) for v in text.split(","))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected three comma-separated integers, got {text!r}") from err
    return a, b, c
