"""The held-out evaluation table: driver rows, task names, counts, the cache, one real episode."""

from __future__ import annotations

import json

import pytest

from agents.scripts import evaluate as ev


def test_driver_rows_and_task_names_are_checked():
    assert ev.DriverRow.parse("expert") == ev.DriverRow("expert", ("expert",))
    assert ev.DriverRow.parse("ref=expert,no_interaction").specs == ("expert", "no_interaction")
    with pytest.raises(ValueError, match="'nope'"):
        ev.DriverRow.parse("x=expert,nope")
    with pytest.raises(ValueError, match="does not exist"):
        ev.DriverRow.parse("x=policy:/no/such/policy.pt")
    with pytest.raises(ValueError, match="NAME=SPEC"):
        ev.DriverRow.parse("x=")
    assert ev.expand_tasks(["scenarios", "bus_route", "crosswalk_yield"]) == [*ev.SCENARIO_TASKS, "bus_route"]
    with pytest.raises(ValueError, match="'no_task'"):
        ev.expand_tasks(["no_task"])


def _row(rc, ds, *, completed=True, collisions=0, scen=None):
    return {"route_completion": rc, "driving_score": ds, "extended_driving_score": ds, "collisions": collisions,
            "completed": completed, "status": "completed" if completed else "blocked", "scenarios": scen or {}}


def test_summary_over_training_seeds_and_counts():
    cw_ok = {"crosswalk": {"yield_required": True, "yield_failures": 0}}
    cw_bad = {"crosswalk": {"yield_required": True, "yield_failures": 1}}
    seed_a = [_row(100, 80, scen=cw_ok), _row(50, 40, completed=False, collisions=2, scen=cw_bad)]
    seed_b = [_row(100, 100, scen=cw_ok), _row(100, 60, scen={"crosswalk": {"yield_required": False,
                                                                            "yield_failures": 0}})]
    cell = ev.summarise(ev.DriverRow("p", ("a", "b")), "crosswalk_yield", [seed_a, seed_b])
    assert cell["driving_score"] == pytest.approx(70.0) and cell["driving_score_std"] == pytest.approx(10.0)
    assert cell["spread_over"] == "training seeds" and cell["collisions"] == pytest.approx(0.5)
    assert cell["counts"]["crosswalk.yield_required"] == 3 and cell["counts"]["crosswalk.yields_kept"] == 2
    assert cell["counts"]["bus_stop.pickups"] is None  # no bus stop in these episodes: unknown, not 0
    one = ev.summarise(ev.DriverRow("q", ("a",)), "crosswalk_yield", [seed_a])
    assert one["spread_over"] == "episodes" and one["driving_score_std"] == pytest.approx(20.0)
    md = ev.markdown([cell, one], "cmd")
    assert "| p | crosswalk_yield | 2 | 2 | 87.5 (12.5) | 70.0 (10.0) |" in md and "| 2 / 3 |" in md


def test_one_real_episode_is_driven_then_read_back(tmp_path):
    rows = [ev.DriverRow("expert", ("expert",))]
    cells = ev.run(rows, ["crosswalk_yield"], episodes=1, route_episodes=1, seed=1_000_000, out=tmp_path)
    c = cells[0]
    assert c["episodes"] == 1 and 0 <= c["route_completion"] <= 100
    assert c["counts"]["crosswalk.yield_required"] is not None
    path = tmp_path / "expert" / "spec0" / "crosswalk_yield.json"
    cache = json.loads(path.read_text())
    assert cache["key"]["seeds"] == [1_000_000]
    again = ev.run(rows, ["crosswalk_yield"], episodes=1, route_episodes=1, seed=1_000_000, out=tmp_path)
    assert again == cells and json.loads(path.read_text())["time"] == cache["time"]  # read back, not driven
