"""The ``revind`` entry point: every command's config fields are flags, and help loads nothing heavy."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from datatools.commandline import CommandGroup, field_docs, flaggable_fields
from revind.cli import build_parser

HEAVY = ("torch", "rerun", "scipy", "cv2", "pyarrow", "h5py", "fastapi", "numpy", "datatools.synth.world")


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    group = next(a for a in parser._actions if isinstance(a, CommandGroup))
    return group.configure_all()


def _configs() -> dict[str, list[tuple[type, str, set[str]]]]:
    """Command -> (config class, flag prefix, fields without a flag of their own by design)."""
    from datatools.bags.sync import SyncConfig
    from datatools.gnm.export import ExportConfig
    from datatools.synth.cli import NESTED
    from datatools.synth.presets import SynthConfig
    from labelers.classifier.config import ClassifierConfig
    from labelers.hsv import HsvConfig
    from planner.evaluation.harness import EvalSettings
    from planner.graph.config import GraphConfig, SearchConfig, ServiceConfig
    from planner.iql.config import IQLConfig
    from planner.iql.evaluate import ValueEvalConfig
    from planner.navigation.navigator import NavConfig

    synth = SynthConfig()
    return {
        "train": [(IQLConfig, "", {"preset"})],
        "eval-values": [(ValueEvalConfig, "", set())],
        "graph build": [(GraphConfig, "", {"batch_size"})],
        "plan": [(SearchConfig, "", set())],
        "viz graph": [(SearchConfig, "", set())],
        "serve": [(ServiceConfig, "", {"load_runs"})],
        "navigate": [(NavConfig, "", set())],
        "convert bag": [(SyncConfig, "", set())],
        "export gnm": [(ExportConfig, "", set())],
        "label hsv": [(HsvConfig, "", set())],
        "label classifier": [(ClassifierConfig, "", set())],
        "evaluate": [(EvalSettings, "", {"methods", "rewards"})],
        "synth": [(SynthConfig, "", {"preset", *NESTED})]
        + [(type(getattr(synth, part)), f"{part}_", set()) for part in NESTED],
    }


def test_every_command_has_a_handler() -> None:
    for name, parser in _commands().items():
        if any(isinstance(a, CommandGroup) for a in parser._actions):
            continue
        assert callable(parser.get_default("func")), name


def test_every_config_field_is_a_flag_in_its_commands_help() -> None:
    commands = _commands()
    for command, configs in _configs().items():
        parser = commands[command]
        flags = {s for a in parser._actions for s in a.option_strings}
        text = parser.format_help()
        for cls, prefix, by_design in configs:
            for f in flaggable_fields(cls):
                if f.name in by_design:
                    continue
                flag = "--" + (prefix + f.name).replace("_", "-")
                assert flag in flags, f"revind {command}: {cls.__name__}.{f.name} has no {flag}"
                assert flag in text
                assert field_docs(cls).get(f.name), f"{cls.__name__}.{f.name} has no help (a docstring or comment)"


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        ["info", "--help"],
        ["plan", "--help"],
        ["graph", "build", "--help"],
        ["serve", "--help"],
        ["train", "--help"],
        ["label", "--help"],
        ["convert", "--help"],
    ],
)
def test_help_imports_no_heavy_module(argv: list[str]) -> None:
    code = (
        "import json, runpy, sys\n"
        f"sys.argv = ['revind', *{argv!r}]\n"
        "try:\n    runpy.run_module('revind', run_name='__main__')\nexcept SystemExit:\n    pass\n"
        f"print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)), file=sys.stderr)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert "usage: revind" in proc.stdout
    assert json.loads(proc.stderr.strip().splitlines()[-1]) == []


def test_unknown_command_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as err:
        build_parser().parse_args(["no-such-command"])
    assert err.value.code == 2
    assert "invalid choice" in capsys.readouterr().err
