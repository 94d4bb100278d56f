"""The ``revind`` command: one entry point over every package's subcommands.

Errors a user can cause are printed as one line (``revind: error: FILE: FIELD: PROBLEM (HINT)``) with a
non-zero exit and no traceback, unless ``--debug`` is given.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from datatools import cli as datatools_cli
from datatools.errors import RevindError
from labelers import cli as labelers_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="revind",
        description="ReViND toolkit: datasets, labels, rewards, value functions, graphs and plans.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    datatools_cli.add_commands(sub)
    # -- labelers and planner commands register here (one line each: module.add_commands(sub))
    labelers_cli.add_commands(sub)
    from planner import demo
    from planner.graph import cli as graph_cli

    demo.add_commands(sub)
    graph_cli.add_commands(sub)
    __import__("planner.viz.cli", fromlist=["add_commands"]).add_commands(sub)
    __import__("planner.iql.cli", fromlist=["add_commands"]).add_commands(sub)
    __import__("planner.evaluation.cli", fromlist=["add_commands"]).add_commands(sub)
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
