"""The paper's three rewards, named once for every layer: ``distance``, ``grass`` and ``sunny``.

Each is linear in indicator labels: ``r(s) = base + sum(weight * label)``, strictly negative. The
labelers write one as a reward spec (:attr:`PaperReward.expression`, ``-1 + 0.75*grass``), the
synthetic world's oracle as a terrain reward (:attr:`PaperReward.terrain`, ``{"base": -1.0, "grass":
0.75}``). :data:`DISTANCE` (-1 per step) needs no label: every IQL run trains its head, and the graph
whose edge costs come from that head carries its name.

This module imports nothing, so that any layer can name a reward without loading the others.
"""

from __future__ import annotations

from dataclasses import dataclass

DISTANCE = "distance"
"""The reward of -1 per step: the built-in head of every run and the graph costed by it."""


@dataclass(frozen=True)
class PaperReward:
    """``r(s) = base + sum(weight * label)`` over indicator labels in [0, 1]."""

    name: str
    weights: tuple[tuple[str, float], ...] = ()
    """(label name, weight) pairs, in the order they are written."""
    base: float = -1.0

    @property
    def expression(self) -> str:
        """The reward spec of :mod:`labelers.specs`, e.g. ``-1 + 0.75*grass``."""
        return " + ".join([f"{self.base:g}", *(f"{weight:g}*{label}" for label, weight in self.weights)])

    @property
    def terrain(self) -> dict[str, float]:
        """The terrain reward of :mod:`datatools.synth.oracle`, e.g. ``{"base": -1.0, "grass": 0.75}``."""
        return {"base": self.base, **dict(self.weights)}


PAPER_REWARDS: dict[str, PaperReward] = {
    reward.name: reward
    for reward in (
        PaperReward(DISTANCE),
        PaperReward("grass", (("grass", 0.75),)),
        PaperReward("sunny", (("sunny", 0.75),)),
    )
}
"""The paper's rewards by name (distance, grass, sunny)."""

LABELLED_REWARDS: tuple[str, ...] = tuple(name for name, reward in PAPER_REWARDS.items() if reward.weights)
"""The paper's rewards that need a label set of their own name (grass, sunny)."""
