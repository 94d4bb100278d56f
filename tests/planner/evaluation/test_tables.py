"""Tables 1-3 and the ordering checks on hand-made episode records (known answers), and the episode log."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from planner.evaluation.log import EpisodeLog, episode_key
from planner.evaluation.methods import METHODS, episodes_for
from planner.evaluation.tables import BINS, ordering, report, table1, table23


def rec(method: str, reward: str, b: str, success: bool, grass: float, sun: float, spl: float = 0.0, pair: int = 0):
    return {
        "key": episode_key(0, method, reward, pair),
        "method": method,
        "reward": reward,
        "bin": b,
        "success": success,
        "collision": not success,
        "spl": spl if success else 0.0,
        "grass_fraction": grass,
        "sun_fraction": sun,
    }


def paper_like_records() -> list[dict]:
    """Graph methods reach Medium/Hard goals, flat ones do not; ReViND takes the grass and the sun."""
    rows = []
    for b, _, _ in BINS:
        for name in METHODS:
            graph = not METHODS[name].flat
            for reward in ("grass", "sunny"):
                revind = name == "ReViND"
                grass = 0.8 if revind and reward == "grass" else 0.3
                sun = 0.9 if revind and reward == "sunny" else 0.4
                rows.append(rec(name, reward, b, graph or b == "easy", grass, sun))
        rows.append(rec("ReViND", "distance", b, True, 0.3, 0.4, spl=0.9))
    rows[-1]["grass_fraction"] = None  # an episode that never moved has no fractions
    return rows


def test_tables_have_the_papers_shape() -> None:
    rep = report(paper_like_records(), ["distance", "grass", "sunny"])
    t1 = rep["table1"]
    assert list(t1) == ["distance", "grass", "sunny"]
    assert all({"spl", "grass", "sunny", "paper"} <= set(row) for row in t1.values())
    assert t1["distance"]["paper"]["spl"] == 0.87 and t1["grass"]["paper"]["grass"] == 0.86
    assert t1["sunny"]["paper"]["sunny"] == 0.68
    for reward in ("grass", "sunny"):
        t = rep["tables_2_3"][reward]
        assert list(t) == list(METHODS)  # BC, fBC, IQL, ViNG, fBC + graph, ReViND
        assert all([b for b, _, _ in BINS] == [k for k in row if k != "all"] for row in t.values())
    assert rep["tables_2_3"]["grass"]["ReViND"]["hard"]["paper"] == {"success": (4, 5), "utility": 0.78}
    assert rep["tables_2_3"]["grass"]["ViNG"]["hard"]["paper"] == {"success": (3, 5), "utility": 0.14}
    md = rep["markdown"]
    assert "Table 1" in md and "Table 2" in md and "Table 3" in md
    assert "| ReViND | 1/1 [0] / 5/5 | 0.80 / n/a |" in md
    json.dumps({k: v for k, v in rep.items() if k != "markdown"})  # JSON-able


def test_ordering_checks_hold_on_paper_like_records_and_fail_otherwise() -> None:
    rows = paper_like_records()
    assert all(c["holds"] for c in ordering(rows)), ordering(rows)
    # A ViNG as grassy as ReViND breaks the utility ordering; flat methods that arrive break the first.
    for r in rows:
        if r["method"] == "ViNG":
            r["grass_fraction"] = 0.75
        if METHODS[r["method"]].flat:
            r["success"] = True
    checks = {c["check"]: c for c in ordering(rows)}
    assert checks["ReViND's E[1_grass] >= ViNG's + 0.2 (hard)"]["holds"] is False
    assert checks["ReViND's E[1_sunny] >= ViNG's + 0.2 (hard)"]["holds"] is True
    for r in rows:  # the distance route as grassy as can be breaks Table 1's diagonal
        if r["method"] == "ReViND" and r["reward"] == "distance":
            r["grass_fraction"] = 0.95
    checks = {c["check"]: c for c in ordering(rows)}
    assert checks["Table 1 diagonal: grass is highest under R_grass"]["holds"] is False
    assert checks["Table 1 diagonal: sunny is highest under R_sunny"]["holds"] is True
    assert checks["graph methods succeed more often than flat ones (grass, medium)"]["holds"] is False


def test_utilities_skip_episodes_that_never_moved_and_success_counts_all() -> None:
    rows = [rec("ReViND", "grass", "easy", True, 0.5, 0.5), rec("ReViND", "grass", "easy", False, None, None, pair=1)]
    c = table23(rows, "grass")["ReViND"]["easy"]
    assert c["episodes"] == 2 and c["successes"] == 1 and c["utility"] == pytest.approx(0.5)
    assert table1(rows)["grass"]["success_rate"] == 0.5


def test_distance_reward_drives_revind_only() -> None:
    combos = episodes_for(list(METHODS), ["distance", "grass"])
    assert [m for m, r in combos if r == "distance"] == ["ReViND"]
    assert [m for m, r in combos if r == "grass"] == list(METHODS)


def test_episode_log_drops_a_torn_tail_and_keeps_first_records(tmp_path: Path) -> None:
    path = tmp_path / "episodes.jsonl"
    log = EpisodeLog(path)
    log.append({"key": "a", "v": 1})
    log.append({"key": "a", "v": 2})  # a repeat is not written twice
    log.append({"key": "b", "v": 3})
    with path.open("ab") as f:
        f.write(b'{"key": "c", "v"')  # killed mid-write
    again = EpisodeLog(path)
    assert again.dropped_tail > 0 and len(again) == 2 and again.records["a"]["v"] == 1 and "c" not in again
    again.append({"key": "c", "v": 4})
    lines = path.read_text().splitlines()
    assert [json.loads(x)["key"] for x in lines] == ["a", "b", "c"]


def test_evaluate_user_errors_are_one_line(tmp_path: Path, capsys) -> None:
    from revind.cli import main

    cases = [
        (["evaluate", "-o", str(tmp_path / "e")], "--world"),
        (["evaluate", "--from", str(tmp_path), "-o", str(tmp_path / "e")], "finished `revind demo"),
        (["evaluate", "--graph", "g", "-o", str(tmp_path / "e")], "one --world per --graph"),
    ]
    for argv, text in cases:
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert text in err and len(err.strip().splitlines()) == 1, err
