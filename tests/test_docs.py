"""The repository's own documents agree with the code, and nothing committed points outside the repository."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tracked_text_files(*suffixes: str) -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are unknown")
    return [ROOT / p for p in out.split() if p.endswith(suffixes) and (ROOT / p).is_file()]


def _format_table() -> dict[str, tuple[str, set[int]]]:
    """Marker file -> (format, the versions it names) from the table at the top of docs/formats.md."""
    rows = {}
    for line in (ROOT / "docs" / "formats.md").read_text().splitlines():
        cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[1].endswith(".json"):
            rows[cells[1]] = (cells[2], {int(v) for v in re.findall(r"\d+", cells[3])})
    return rows


def test_formats_doc_names_each_format_and_version_the_code_writes() -> None:
    from datatools import dataset
    from datatools.synth import output
    from planner.graph import storage
    from planner.iql import run

    table = _format_table()
    assert table["dataset.json"] == (dataset.FORMAT_NAME, {dataset.FORMAT_VERSION})
    assert table["meta.json"] == (dataset.SET_FORMAT, {dataset.SET_VERSION})
    assert table["synth.json"] == (output.SYNTH_FORMAT, {output.SYNTH_VERSION})
    assert table["run.json"] == (run.RUN_FORMAT, set(run.READ_VERSIONS))
    assert table["graph.json"] == (storage.FORMAT_NAME, {storage.FORMAT_VERSION})


def test_readme_test_command_is_what_ci_runs() -> None:
    readme = (ROOT / "README.md").read_text()
    ci_command = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    assert f"\n{ci_command}\n" in readme


def test_nothing_committed_points_to_the_team_notes() -> None:
    offenders = [
        f"{path.relative_to(ROOT)}:{n}"
        for path in _tracked_text_files(".py", ".md", ".toml", ".ipynb")
        if path != Path(__file__).resolve()  # this file names what it looks for
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1)
        if "../shared" in line or "DESIGN.md" in line
    ]
    assert not offenders, f"point to docs/ instead: {offenders}"


def test_code_cites_rules_not_issue_numbers() -> None:
    cite = re.compile(r"\bissues? \d+", re.IGNORECASE)
    offenders = [
        f"{path.relative_to(ROOT)}:{n}"
        for path in _tracked_text_files(".py")
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if cite.search(line)
    ]
    assert not offenders, f"state the rule instead of the issue: {offenders}"
