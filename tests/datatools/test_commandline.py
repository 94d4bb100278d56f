"""Config dataclasses as flags, lazily configured command groups, and the shared argument types."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Literal

import pytest

from datatools.commandline import (
    CommandGroup,
    add_config_flags,
    command_group,
    config_from_args,
    field_docs,
    lat_lon,
    name_list,
    name_value,
    size_wh,
)


@dataclass(frozen=True)
class Example:
    """An example config.

    documented_in_class: help written in the class docstring,
        over two lines.
    """

    steps: int = 10
    """Updates to run."""
    rate_hz: float | None = None
    """None: every frame."""
    prune: bool = True
    """Drop redundant edges; 100% of them."""
    channels: tuple[int, ...] = (16, 32)  # encoder widths
    mode: Literal["fast", "exact"] = "fast"
    documented_in_class: str = "x"
    nested: dict | None = None


def _parser(**kwargs: object) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="t", exit_on_error=False)
    add_config_flags(parser, Example, **kwargs)  # type: ignore[arg-type]
    return parser


def test_field_docs_come_from_field_docstrings_and_class_docstring_items() -> None:
    docs = field_docs(Example)
    assert docs["steps"] == "Updates to run."
    assert docs["documented_in_class"] == "help written in the class docstring, over two lines."
    assert docs["channels"] == "encoder widths"
    assert "mode" not in docs


def test_flags_parse_to_typed_fields_and_absent_flags_keep_the_base() -> None:
    args = _parser().parse_args(["--steps", "3", "--rate-hz", "none", "--no-prune", "--channels", "8,8,4"])
    config = config_from_args(Example, args)
    assert config == Example(steps=3, rate_hz=None, prune=False, channels=(8, 8, 4))
    base = Example(steps=99, mode="exact")
    args = _parser(base=base).parse_args(["--rate-hz", "2.5"])
    assert config_from_args(Example, args, base=base) == Example(steps=99, rate_hz=2.5, mode="exact")
    assert config_from_args(Example, args, base=base, steps=1).steps == 1


def test_help_shows_each_flag_with_its_docstring_and_the_base_default() -> None:
    text = _parser(base=Example(steps=7)).format_help()
    assert "--steps N" in text and "Updates to run. (default: 7)" in text
    assert "100% of them" in text
    assert "--prune, --no-prune" in text
    assert "{fast,exact}" in text
    assert "--nested" not in text  # a mapping has no flag form


def test_aliases_choices_skip_and_prefix() -> None:
    parser = _parser(aliases={"rate_hz": ["--rate"]}, skip={"mode"}, prefix="part_")
    args = parser.parse_args(["--rate", "4", "--part-steps", "2"])
    assert config_from_args(Example, args, prefix="part_") == Example(steps=2, rate_hz=4.0)
    assert "--part-mode" not in parser.format_help()


@pytest.mark.parametrize("argv", [["--steps", "x"], ["--mode", "slow"], ["--channels", "1,a"]])
def test_bad_values_are_argparse_errors(argv: list[str]) -> None:
    with pytest.raises(argparse.ArgumentError):
        _parser().parse_args(argv)


def test_a_command_is_configured_only_when_chosen() -> None:
    configured: list[str] = []

    def configure(name: str):  # noqa: ANN202
        def add(parser: argparse.ArgumentParser) -> None:
            configured.append(name)
            parser.add_argument("--flag-of-" + name)
            parser.set_defaults(func=name)

        return add

    parser = argparse.ArgumentParser(prog="t")
    commands = parser.add_subparsers(dest="command", required=True, action=CommandGroup)
    commands.add_command("one", help="first", configure=configure("one"))
    group = commands.add_command("two", help="a group", configure=lambda p: None)
    assert isinstance(commands, CommandGroup)
    args = parser.parse_args(["one", "--flag-of-one", "v"])
    assert configured == ["one"] and args.func == "one"
    assert "first" in parser.format_help() and configured == ["one"]
    sub = command_group(group, dest="inner")
    sub.add_command("leaf", help="leaf", configure=configure("leaf"))
    every = commands.configure_all()
    assert set(every) == {"one", "two", "two leaf"} and configured == ["one", "leaf"]


def test_argument_types() -> None:
    assert lat_lon("37.9,-122.3") == (37.9, -122.3)
    assert size_wh("64x48") == (64, 48)
    assert name_list("grass, sunny,") == ["grass", "sunny"]
    assert name_value("grass=0.25") == ("grass", 0.25)
    for parse, text in (
        (lat_lon, "37.9"),
        (size_wh, "64by48"),
        (size_wh, "0x4"),
        (name_value, "grass"),
        (name_list, ","),
    ):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(text)
