"""The README's driving tables are summaries of `unicve-sim run --json` files."""

from __future__ import annotations

import json

from bench.driving_tables import main, summarise


def _run_file(path, task, driver, statuses, infractions, seeds=None):
    eps = []
    for k, (st, inf) in enumerate(zip(statuses, infractions)):
        eps.append({"result": {"status": st, "duration_s": 100.0}, "infractions": [{"type": t} for t in inf],
                    "meta": {} if seeds is None else {"seed": seeds[k], "episode": k}, "profiles": {}})
    summary = {"route_completion": 75.0, "driving_score": 70.0, "extended_driving_score": 65.0,
               "scenarios": {"overtake": {"route_completion": 100.0, "driving_score": 100.0,
                                          "extended_driving_score": 95.0},
                             "left_turn": {"route_completion": 50.0, "driving_score": 40.0,
                                           "extended_driving_score": 40.0}}}
    path.write_text(json.dumps({"task": task, "driver": driver, "seed": 3, "episodes": eps, "summary": summary}))


def test_summary_counts_statuses_and_infractions_and_orders_scenarios(tmp_path):
    _run_file(tmp_path / "bus_route_expert.json", "bus_route", "expert", ["completed", "blocked"],
              [["red_light"], ["red_light", "vehicle_blocked"]])
    row = summarise(tmp_path / "bus_route_expert.json")
    assert row["statuses"] == {"completed": 1, "blocked": 1}
    assert row["infractions"] == {"red_light": 2, "vehicle_blocked": 1}
    assert list(row["scenarios"]) == ["left_turn", "overtake"]  # the paper's order
    assert row["command"] == "unicve-sim run bus_route --driver expert --seed 3 --episodes 2"
    assert row["seeds"] == [3, 3] and "reset 2 times" in row["seeding"]  # a file from before per-episode seeds
    assert main([str(tmp_path), "--md", str(tmp_path / "t.md"), "--json", str(tmp_path / "t.json")]) == 0
    assert "| bus_route | expert | 2 | 75.0 | 70.0 | 65.0 |" in (tmp_path / "t.md").read_text()


def test_rows_name_each_episodes_seed(tmp_path):
    _run_file(tmp_path / "car_following_expert.json", "car_following", "expert", ["completed"] * 3, [[], [], []],
              seeds=[3, 4, 5])
    row = summarise(tmp_path / "car_following_expert.json")
    assert row["seeds"] == [3, 4, 5] and row["seeding"] == "episode k seeded 3 + k"
    assert main([str(tmp_path), "--md", str(tmp_path / "t.md")]) == 0
    assert "seeding: episode k seeded 3 + k" in (tmp_path / "t.md").read_text()


def test_rows_carry_the_lb1_spread_rate_and_outside_share(tmp_path):
    path = tmp_path / "narrow_road_encounter_expert.json"
    eps = [{"result": {"status": "completed", "duration_s": 50.0, "off_route_fraction": f}, "infractions": [],
            "meta": {"seed": k}, "profiles": {}} for k, f in enumerate((0.2, 0.3))]
    summary = {"route_completion": 100.0, "driving_score": 75.0, "extended_driving_score": 75.0,
               "infraction_penalty": 0.75, "driving_score_std": 7.0710678, "infractions_per_km": 0.0}
    path.write_text(json.dumps({"task": "narrow_road_encounter", "driver": "expert", "seed": 0, "episodes": eps,
                                "summary": summary}))
    row = summarise(path)
    assert row["off_route_percent"] == 25.0 and row["driving_score_std"] == 7.0710678
    assert main([str(tmp_path), "--md", str(tmp_path / "t.md")]) == 0
    assert "| 100.0 | 75.0 | 75.0 | 0.750 | 7.1 | 0.00 | 25.0 | completed 2 |" in (tmp_path / "t.md").read_text()
    _run_file(tmp_path / "bus_route_expert.json", "bus_route", "expert", ["completed"], [[]])  # an older file
    assert main([str(tmp_path), "--md", str(tmp_path / "t.md")]) == 0
    assert "| 75.0 | 70.0 | 65.0 | - | - | - | - | completed 1 |" in (tmp_path / "t.md").read_text()
