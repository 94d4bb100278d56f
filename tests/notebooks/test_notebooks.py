"""The notebooks execute top to bottom (nbclient) on small settings."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"


def _execute(name: str, tmp_path: Path, env: dict[str, str]) -> nbformat.NotebookNode:
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        NotebookClient(
            nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
        ).execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return nb


def _text(nb: nbformat.NotebookNode) -> str:
    return "\n".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))


def test_quickstart(tmp_path: Path) -> None:
    nb = _execute("quickstart.ipynb", tmp_path, {"REVIND_NOTEBOOK_DIR": str(tmp_path)})
    out = _text(nb)
    assert "3 trajectories, 42 frames" in out
    assert (tmp_path / "recon_sample.rrd").stat().st_size > 0


@pytest.mark.timeout(1200)
def test_rewards_notebook(tmp_path: Path) -> None:
    env = {"REVIND_NOTEBOOK_DIR": str(tmp_path), "REVIND_NOTEBOOK_PRESET": "tiny", "REVIND_NOTEBOOK_STEPS": "30"}
    nb = _execute("rewards.ipynb", tmp_path, env)
    out = _text(nb)
    assert "distance" in out and "grass" in out and "sunny" in out
    assert (tmp_path / "pipeline" / "graph.rrd").is_file()
