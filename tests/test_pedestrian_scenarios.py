"""The two pedestrian scenarios, bus_stop_pickup and crosswalk_yield: dm_env conformance, seeded variation,
placement on the full route, the expert against the no-interaction baseline, and clear errors.

Default size: the expert and the baseline through one interaction of the bus stop (a hailer), the
baseline at the crosswalk (a waving pedestrian) and one CLI episode of the expert there. ``--full``: 20 seeded episodes per task and driver through the CLI and
the issue's bar: the expert at RC 100, mean DS >= 90, no collisions, every requested pickup made, no
unneeded stop, no yield failure; the baseline clearly lower on the extended score (the same as
``unicve-sim run TASK --driver expert --episodes 20 --seed 0``).
"""

from __future__ import annotations

import json
import unittest

import numpy as np
import pytest

import tasks
from tests.task_envs import TaskEnvs
from agents.drivers import make_driver
from tasks.scenarios.base import ScenarioTask, ScenarioTaskConfig
from tasks.scenarios.bus_stop import BusStopScenario
from tasks.scenarios.crosswalk import CHANNEL, CrosswalkScenario
from unicve_sim.cli import main
from unicve_sim.env import DrivingEnvironment
from unicve_sim.road import BUS_ROUTE_LANES
from unicve_sim.runner import run_episode

COLLISIONS = ("collision_pedestrian", "collision_vehicle", "collision_static")
#: one task per name, built once (building the pedestrians' bodies dominates); draws that need interaction
_OPTIONS = {"bus_stop_pickup": {"hailers": 1}, "crosswalk_yield": {"variant": "kerb_wave"}}
ENVS = TaskEnvs(_OPTIONS)
_task, _env = ENVS.task, ENVS.env
_Conformance = ENVS.conformance()


class TestBusStopConformance(_Conformance, unittest.TestCase):
    TASK = "bus_stop_pickup"


class TestCrosswalkConformance(_Conformance, unittest.TestCase):
    TASK = "crosswalk_yield"


def test_registered_with_descriptions():
    d = tasks.describe()
    assert "bus_stop_pickup" in d and "crosswalk_yield" in d
    assert "hail" in d["bus_stop_pickup"] and "yield" in d["crosswalk_yield"]


def _people(task):
    """Roles and scripted spots of the people (the seeded draw)."""
    sc = task.scenarios[0]
    return [(role, *np.round(p.position(), 3)) for role, p in zip(sc.role, sc.peds)]


def test_episodes_are_seeded_draws_placed_at_the_network_objects():
    env = _env("bus_stop_pickup", 0)
    task = env.task
    seen = []
    for _ in range(2):
        env.reset()
        gt = task.ground_truth()["bus_stop"]
        assert gt["bay_s"] == pytest.approx((150.0, 190.0)) and gt["bay_offset"] == pytest.approx(-3.25)
        roles = [p["role"] for p in gt["people"]]
        assert roles.count("hailer") == 1 and 3 <= len([r for r in roles if r != "decoy" and r != "parked"]) <= 5
        for p in gt["people"]:
            if p["role"] in ("hailer", "bystander"):  # on the platform, behind its edge
                assert 150.0 <= p["s"] <= 190.0 and -6.3 <= p["d"] <= -5.4
            if p["role"] == "hailer":
                assert p["s"] >= 161.0 and p["intends_to_board"] and not p["requesting"]
        seen.append(_people(task))
    assert seen[0] != seen[1]  # a new draw every episode
    again = _env("bus_stop_pickup", 0)
    again.reset()
    assert _people(task) == seen[0]  # the same seed, the same first draw


def test_crosswalk_variants_place_the_van_and_the_signal():
    task = tasks.make_task("crosswalk_yield", variant="occluded")
    env = DrivingEnvironment(task, random_state=1, strip_singleton_obs_buffer_dim=True)
    env.reset()
    sc = task.scenarios[0]
    gt = task.ground_truth()["crosswalk"]
    assert gt["s_near"] == pytest.approx(158.0) and gt["s_far"] == pytest.approx(162.0)
    assert gt["variant"] == "occluded"
    w = task.world
    van = w.actor_names.index(task.fleet.names[sc.cars[0]])
    s, d, _ = task.actors_on_route(w)
    assert 150.0 < s[van] < 156.0 and d[van] < -2.8  # on the near kerb, just before the crosswalk
    assert w.signal_state("blvd_cw") == 0  # the vehicles' red until the scenario releases it
    env.step(np.array([0.3, 0.0, 0.0]))
    dist = task.profile_extras(task.world)[CHANNEL]
    front = task.front_s(task.world)
    assert dist == pytest.approx(158.0 - front)


def test_components_work_on_the_full_route():
    class Both(ScenarioTask):
        name = "both"

        def make_scenarios(self):
            r = self.route
            return [BusStopScenario(r.lane_offset("west/f0") + 120.0, r.lane_offset("west/f0") + 210.0, hailers=1),
                    CrosswalkScenario(r.lane_offset("blvd/f0") + 100.0, r.lane_offset("blvd/f0") + 180.0,
                                      variant="refuge_wave")]

    task = Both(ScenarioTaskConfig(route_lanes=BUS_ROUTE_LANES, start_s=5.0))
    env = DrivingEnvironment(task, random_state=0, strip_singleton_obs_buffer_dim=True)
    env.reset()
    gt = task.ground_truth()
    off_w, off_b = task.route.lane_offset("west/f0"), task.route.lane_offset("blvd/f0")
    assert gt["bus_stop"]["bay_s"] == pytest.approx((off_w + 150.0, off_w + 190.0))
    assert gt["crosswalk"]["s_near"] == pytest.approx(off_b + 158.0)
    for _ in range(3):
        env.step(np.array([0.5, 0.0, 0.0]))
    assert task.profile_extras(task.world)[CHANNEL] == float("inf")  # far from the crosswalk


def _run(name, driver, seed, max_steps=None):
    env = _env(name, seed)
    run = run_episode(env, make_driver(driver), max_steps=max_steps)
    return run.record, run.record.meta["scenario_events"][env.task.scenarios[0].name]


def _types(rec):
    return [i.type.value for i in rec.infractions]


def test_expert_picks_up_the_hailer_and_the_baseline_drives_past():
    rec, ev = _run("bus_stop_pickup", "expert", 0, max_steps=270)  # through the pickup and the pull-out
    assert ev["requests"] == ev["pickups"] == 1 and ev["missed_pickups"] == 0 and ev["unneeded_stops"] == 0
    assert 0 < ev["time_to_pickup_s"][0] < 30.0
    assert [p[1] for p in rec.meta["phases"]] == ["approach", "pull in", "dwell", "boarded", "leave"]
    assert _types(rec) == []
    rec, ev = _run("bus_stop_pickup", "no_interaction", 0, max_steps=180)
    assert ev["pickups"] == 0 and ev["missed_pickups"] == 1 and _types(rec) == ["missed_pickup"]
    assert rec.result.extended_driving_score < rec.result.driving_score


def test_the_baseline_fails_to_yield_to_the_waving_pedestrian():
    """(The expert's yield is checked through the CLI below.)"""
    rec, ev = _run("crosswalk_yield", "no_interaction", 0, max_steps=140)
    assert ev["yield_required"] and ev["yield_failures"] == 1 and "yield_failure" in _types(rec)
    assert ev["stop_distance_m"] is None


def test_cli_runs_and_twenty_seeds_of_expert_against_baseline(full, tmp_path, capsys):
    """``unicve-sim run`` on the seeded draws. Full size: 20 episodes per task and driver and the issue's
    bar (the expert at RC 100, mean DS >= 90, no collision, every requested pickup made, no unneeded
    stop, no yield failure; the baseline 10 points lower on the extended score). Default: one expert
    episode of the crosswalk task (its seed-0 draw asks the bus to yield)."""
    runs = [(n, d) for n in ("bus_stop_pickup", "crosswalk_yield") for d in ("expert", "no_interaction")] \
        if full else [("crosswalk_yield", "expert")]
    episodes = 20 if full else 1
    out = {}
    for name, driver in runs:
        path = tmp_path / f"{name}_{driver}.json"
        assert main(["run", name, "--driver", driver, "--seed", "0", "--episodes", str(episodes), "--json",
                     str(path), "--no-progress"]) == 0
        out[name, driver] = json.loads(path.read_text())
    capsys.readouterr()
    for name in {n for n, _ in runs}:
        key = "bus_stop" if name == "bus_stop_pickup" else "crosswalk"
        exp = out[name, "expert"]
        assert len(exp["episodes"]) == episodes
        for e in exp["episodes"]:
            ev = e["meta"]["scenario_events"][key]
            types = [i["type"] for i in e["infractions"]]
            assert e["result"]["route_completion"] == pytest.approx(100.0)
            assert not any(t in COLLISIONS for t in types)
            assert ev["unneeded_stops"] == 0
            if key == "bus_stop":
                assert ev["pickups"] == ev["requests"] and ev["missed_pickups"] == 0
            else:
                assert ev["yield_failures"] == 0
                if ev["yield_required"]:
                    assert 1.7 <= ev["stop_distance_m"] <= 2.5
        assert exp["summary"]["driving_score"] >= 90.0
        if full:
            base = out[name, "no_interaction"]["summary"]
            assert base["extended_driving_score"] <= exp["summary"]["extended_driving_score"] - 10.0
    if not full:
        e = out["crosswalk_yield", "expert"]["episodes"][0]
        assert e["meta"]["scenario_events"]["crosswalk"]["yield_required"]
        assert [p[1] for p in e["meta"]["phases"]] == ["approach", "yield", "wait", "go"]


def test_bad_options_are_named():
    with pytest.raises(ValueError, match="'sideways'"):
        tasks.make_task("crosswalk_yield", variant="sideways")
    with pytest.raises(ValueError, match="hailers"):
        tasks.make_task("bus_stop_pickup", hailers=3)
    with pytest.raises(ValueError, match="lies outside the scenario span"):
        BusStopScenario(0.0, 50.0).initialize(_task("bus_stop_pickup"), None, np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown crosswalk 'cw_nowhere'"):
        CrosswalkScenario(0.0, 300.0, crosswalk="cw_nowhere").initialize(_task("crosswalk_yield"), None,
                                                                         np.random.default_rng(0))
