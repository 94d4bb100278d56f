"""Shared fixtures: one small synth run (the ``tiny`` preset, a few more drives) per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from datatools.synth.build import run_synth
from datatools.synth.presets import preset_config


@pytest.fixture(scope="session")
def tiny_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "tiny"
    cfg = preset_config("tiny", episodes_per_world=24, traversals_per_world=3)
    run_synth(out, cfg, workers=2, preview=True, progress=False)
    return out
