"""``revind``: one entry point over every package's subcommands.

Each package's ``cli`` module registers its commands with ``register(commands)``
(:class:`datatools.commandline.CommandGroup`); a command's arguments, and the modules they need, load only
when that command runs. Errors a user can cause are printed as one line
(``revind: error: FILE: FIELD: PROBLEM (HINT)``) with a non-zero exit and no traceback, unless
``--debug`` is given.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from datatools.commandline import CommandGroup
from datatools.errors import RevindError

PACKAGES = ("datatools", "labelers", "planner")
"""Packages whose ``cli.register`` adds commands, in the order of the pipeline."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="revind",
        description="ReViND toolkit: datasets, labels, rewards, value functions, graphs and plans.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, action=CommandGroup)
    for package in PACKAGES:
        importlib.import_module(f"{package}.cli").register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RevindError as err:
        if args.debug:
            raise
        print(f"revind: error: {err.one_line()}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("revind: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`revind info DATASET | head`): stop quietly, as other CLI tools do.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
