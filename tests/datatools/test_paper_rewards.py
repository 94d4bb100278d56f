"""The paper's rewards: one definition, written as a spec for the labelers and a terrain reward for the oracle."""

from __future__ import annotations

from datatools.paper_rewards import DISTANCE, LABELLED_REWARDS, PAPER_REWARDS


def test_the_paper_rewards_in_both_notations() -> None:
    assert list(PAPER_REWARDS) == [DISTANCE, "grass", "sunny"]
    assert LABELLED_REWARDS == ("grass", "sunny")
    assert PAPER_REWARDS["grass"].expression == "-1 + 0.75*grass"
    assert PAPER_REWARDS["sunny"].expression == "-1 + 0.75*sunny"
    assert PAPER_REWARDS[DISTANCE].expression == "-1"
    assert PAPER_REWARDS[DISTANCE].terrain == {"base": -1.0}
    assert PAPER_REWARDS["grass"].terrain == {"base": -1.0, "grass": 0.75}
    assert PAPER_REWARDS["sunny"].terrain == {"base": -1.0, "sunny": 0.75}
