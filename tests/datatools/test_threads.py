"""Torch thread counts set for one scope are restored after it, on return and on error."""

from __future__ import annotations

import pytest
import torch

from datatools.threads import keeps_torch_threads, torch_threads


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_torch_threads_sets_and_restores(two_threads: None) -> None:
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2
    with pytest.raises(RuntimeError), torch_threads(1):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == 2
    with torch_threads(None):
        torch.set_num_threads(1)  # a block that sets them itself is undone too
    assert torch.get_num_threads() == 2


def test_keeps_torch_threads_undoes_what_the_function_sets(two_threads: None) -> None:
    @keeps_torch_threads
    def sets_one(fail: bool) -> int:
        torch.set_num_threads(1)
        if fail:
            raise ValueError("boom")
        return torch.get_num_threads()

    assert sets_one(False) == 1 and torch.get_num_threads() == 2
    with pytest.raises(ValueError):
        sets_one(True)
    assert torch.get_num_threads() == 2


def test_the_commands_that_set_threads_are_scoped() -> None:
    from labelers.classifier import labeler
    from planner.graph import cli as graph_cli
    from planner.iql import train
    from planner.navigation import cli as navigation_cli

    for fn in (train.train, graph_cli._graph_build, navigation_cli.navigate_command, labeler._train_and_stage):
        assert getattr(fn, "__wrapped__", None) is not None, fn
