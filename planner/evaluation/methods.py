"""The six methods of the paper's comparison: which policy drives, and on which graph (if any).

=============  ===================================  ====================================
method         graph                                policy
=============  ===================================  ====================================
BC             none: straight at the final goal     BC (no reward)
fBC            none                                 fBC of the task's reward
IQL            none                                 the IQL run's actor of the reward
ViNG           the distance graph (distance head)   BC
fBC + graph    the task reward's graph              fBC of the task's reward
ReViND         the task reward's graph              the IQL run's actor of the reward
=============  ===================================  ====================================

Under the distance reward only ReViND is driven (Table 1): fBC filtered by −1 per step keeps an
arbitrary half of the data (every trajectory scores the same), and ViNG is ReViND's distance row.

BC and ViNG read no reward (BC's one actor runs under every reward, ViNG plans on the distance graph), so
their episode on a pair is the same under every reward: it is driven once and its record relabelled for
the other rewards (``reward_free``).
"""

from __future__ import annotations

from dataclasses import dataclass

from datatools.paper_rewards import DISTANCE


@dataclass(frozen=True)
class Method:
    name: str
    policy: str
    """``iql``, ``bc`` or ``fbc``."""
    graph: str | None
    """``None`` (flat: no graph), ``distance`` (the distance head's graph) or ``reward`` (the task's)."""

    @property
    def flat(self) -> bool:
        return self.graph is None

    @property
    def reward_free(self) -> bool:
        """Whether the task's reward changes nothing the method drives (a BC policy, no reward graph)."""
        return self.policy == "bc" and self.graph != "reward"

    def graph_reward(self, reward: str) -> str:
        """The graph (reward name) the navigator plans on; flat methods still localize the goal with it."""
        return DISTANCE if self.graph == "distance" else reward


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("BC", "bc", None),
        Method("fBC", "fbc", None),
        Method("IQL", "iql", None),
        Method("ViNG", "bc", "distance"),
        Method("fBC + graph", "fbc", "reward"),
        Method("ReViND", "iql", "reward"),
    )
}
FLAT = [m for m in METHODS.values() if m.flat]
GRAPH = [m for m in METHODS.values() if not m.flat]


def episodes_for(methods: list[str], rewards: list[str]) -> list[tuple[str, str]]:
    """(method, reward) combinations driven: every method under every non-distance reward, ReViND under all."""
    out = []
    for reward in rewards:
        for name in methods:
            if reward == DISTANCE and name != "ReViND":
                continue
            out.append((name, reward))
    return out
