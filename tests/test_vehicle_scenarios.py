"""The three vehicle-to-vehicle scenarios: unprotected left turn, narrow-road encounter, overtaking.

dm_env conformance, seeded variation, the left turn's geometry and switch TTI, the imposed-braking
monitor on real physics, and the expert against the no-interaction baseline. Default size: 1 episode
per task for the expert, the baseline's wait behind the truck on a shortened episode;
``--full``: 20 episodes per task and driver (the issue's bar: RC 100, mean DS >= 90, no collision), the
same as ``unicve-sim run TASK --driver expert --episodes 20 --seed 0``.
"""

from __future__ import annotations

import importlib
import unittest

import numpy as np
import pytest

import tasks
from tests.task_envs import TaskEnvs
from agents.drivers import make_driver
from tasks.scenarios.vehicle_monitors import spawn_during_step
from unicve_sim.metrics import InfractionType, ProfileRecorder
from unicve_sim.runner import run_episode

TASKS = ("unprotected_left_turn", "narrow_road_encounter", "overtake_lane_change")
COLLISIONS = (InfractionType.COLLISION_PEDESTRIAN, InfractionType.COLLISION_VEHICLE, InfractionType.COLLISION_STATIC)
ENVS = TaskEnvs()
_task, _env = ENVS.task, ENVS.env
_Conformance = ENVS.conformance()


class TestLeftTurnConformance(_Conformance, unittest.TestCase):
    TASK = "unprotected_left_turn"


class TestNarrowRoadConformance(_Conformance, unittest.TestCase):
    TASK = "narrow_road_encounter"


class TestOvertakeConformance(_Conformance, unittest.TestCase):
    TASK = "overtake_lane_change"


def test_registered_documented_and_seeded():
    for name in TASKS:
        assert name in tasks.names() and len(tasks.describe()[name]) > 20
        task = _task(name)
        assert "Randomised by seed" in importlib.import_module(type(task).__module__).__doc__
        env = _env(name, 0)
        env.reset()
        a = dict(task.scenarios[0].events)
        env.reset()
        assert dict(task.scenarios[0].events) != a  # a new draw each episode
        _env(name, 0).reset()
        assert dict(task.scenarios[0].events) == a  # same seed, same episode
        assert task.scenarios[0].profile_channels()[0] in task.profile_extras(task.world)


def test_left_turn_geometry_and_switch_tti():
    from agents.drivers.interactions.vehicles import LeftTurnGap

    task = _task("unprotected_left_turn")
    sc = task.scenarios[0]
    conn, _conf, by_lane, wait = sc.geometry(task)
    assert conn == "j1:south/f1>west/f0"
    # both straight-on lanes and the right turn into the bus's target lane cross its path; the opposing
    # left turn into the east arm does not
    assert set(by_lane) == {"j1:north/b1>south/b1", "j1:north/b0>south/b0", "j1:north/b0>west/f0"}
    assert by_lane["j1:north/b1>south/b1"].route_in < by_lane["j1:north/b0>south/b0"].route_in
    stop_line = task.route.lane_offset(conn) - 0.5
    assert wait < stop_line  # the bus waits before its stop line, not inside the junction
    env = _env("unprotected_left_turn", 0)
    env.reset()
    gap = LeftTurnGap(task, sc)
    assert 7.0 < gap.switch_tti_s < 12.0 and sc.events["switch_tti_s"] == pytest.approx(gap.switch_tti_s, abs=0.01)
    assert gap.clear_time(30.0, 0.0) > gap.clear_time(30.0, 5.0) > 30.0 / 5.5  # slower from a standstill
    with pytest.raises(ValueError, match="n_cars"):
        type(sc)(200.0, 350.0, n_cars=2)


def test_left_turn_ground_truth_tti_counts_down():
    env = _env("unprotected_left_turn", 1)
    env.reset()
    task = env.task
    sc = task.scenarios[0]
    ts = None
    for _ in range(20):
        ts = env.step(np.array([0.0, 0.5, 0.0]))  # the bus stands; the stream comes
    gt = sc.ground_truth(task, task.world)
    assert gt["started"] and gt["cars"]
    first = min(gt["cars"], key=lambda c: c["distance_m"])
    t0 = first["tti_s"]
    for _ in range(10):
        ts = env.step(np.array([0.0, 0.5, 0.0]))
    again = next(c for c in sc.ground_truth(task, task.world)["cars"] if c["name"] == first["name"])
    assert again["tti_s"] == pytest.approx(t0 - 1.0, abs=0.3)  # constant speed: one second closer
    assert np.isfinite(ts.reward)
    prof = task.profiles.as_arrays()
    assert np.isfinite(prof["tti_oncoming_s"][-1]) and prof[f"tti/{first['name']}"][-1] < 15.0


def test_hard_braking_imposed_on_an_oncoming_car():
    """The bus stands in the opposite lane of the narrow street; a cooperative oncoming car arrives at
    11 m/s and has to brake hard: one infraction, the car named. A car braking as hard with nobody in its
    way is not counted."""
    env = _env("narrow_road_encounter", 0)
    env.reset()
    task = env.task
    sc = task.scenarios[0]
    tr = task.traffic
    x, y, yaw = task.route.pose_at(120.0)
    physics = env.physics
    task.bus.set_pose(physics, float(x) - 3.0, float(y), float(yaw), 0.0)  # in narrow/b0, facing north
    car, other = int(sc.oncoming[0]), int(sc.oncoming[1])
    L = task.network.lane("narrow/b0").length
    w = task.world
    spawn_during_step(task, physics, w, car, ["narrow/b0"], L - 120.0 - 30.0, 11.0, extend=False)  # 30 m ahead
    tr.v0_override[car] = 11.0
    spawn_during_step(task, physics, w, other, ["narrow/b0"], 20.0, 11.0, extend=False)  # far, toward J2
    sc.spawned[:] = True  # the scenario's own schedule is overridden here
    sc.spawn_time[:] = 0.0
    for k in range(60):
        if k == 10:
            tr.accel_override[other] = -6.0
            tr.v0_override[other] = 0.5
        env.step(np.array([0.0, 0.6, 0.0]))
    hard = [i for i in sc.infractions() if i.type is InfractionType.HARD_BRAKING_IMPOSED]
    assert [i.actor_name for i in hard] == [task.fleet.names[car]], hard
    assert hard[0].details["decel_mps2"] > 3.5
    assert sc.braking.max_decel[list(sc.oncoming).index(other)] == 0.0


def _run(name, driver, seed, max_steps=None, reseed=True):
    env = _env(name, seed) if reseed else ENVS.envs[name]
    run = run_episode(env, make_driver(driver), max_steps=max_steps)
    return run, run.record.result


#: the seed of the default (short) run per task
SHORT_SEED = {"unprotected_left_turn": 0, "narrow_road_encounter": 0, "overtake_lane_change": 1}


@pytest.mark.parametrize("name", TASKS)
def test_expert_completes_without_collisions(name, full):
    """Full size: 20 episodes in a row from seed 0, as ``unicve-sim run NAME --driver expert --seed 0
    --episodes 20`` runs them."""
    ds = []
    for k in range(20 if full else 1):
        run, r = _run(name, "expert", 0 if full else SHORT_SEED[name], reseed=k == 0)
        assert r.route_completion == pytest.approx(100.0), (k, r.status)
        assert sum(r.infractions[c] for c in COLLISIONS) == 0, (k, r.infractions)
        ds.append(r.driving_score)
        if name == "narrow_road_encounter":  # LB1.0 charges the pass in the opposite lane, and nothing else
            assert 0.0 < r.off_route_fraction < 0.35, k
            assert r.infraction_penalty == pytest.approx(1.0 - r.off_route_fraction), (k, r.infractions)
        sc = run.record.meta["scenario_events"][_task(name).scenarios[0].name]
        phases = [p[1] for p in run.record.meta["phases"]]
        if name == "unprotected_left_turn":
            assert phases[0] == "approach" and "go" in phases and phases[-1] == "clear"
            assert run.record.meta["switch_tti_s"] == sc["switch_tti_s"]
        elif name == "narrow_road_encounter":
            assert {"accelerate", "return"} <= set(phases)
            cols = ProfileRecorder.from_dict(run.record.profiles).as_arrays()
            assert np.isfinite(cols["dist_oncoming_m"]).any()
            assert np.max(cols["route_d"]) > 2.0  # used the opposite lane
        else:
            cols = ProfileRecorder.from_dict(run.record.profiles).as_arrays()
            assert cols["lane_change_active"].max() == 1.0 and sc["overtaken"] >= 1
    if name != "narrow_road_encounter":
        assert np.mean(ds) >= 90.0


def test_no_interaction_waits_behind_the_truck_for_ever(full):
    """Without the scenario's knowledge the bus stops behind the truck and never passes it (the expert's
    run of the same seed above passes it)."""
    run, r = _run("narrow_road_encounter", "no_interaction", 0, max_steps=None if full else 300)
    sc = _task("narrow_road_encounter").scenarios[0]
    cols = ProfileRecorder.from_dict(run.record.profiles).as_arrays()
    assert np.max(cols["route_d"]) < 0.5 and cols["route_s"][-1] < sc.truck_rear
    assert cols["ego_speed_mps"][-50:].max() < 0.2
    if full:
        assert r.status.value == "blocked" and r.driving_score < 60.0
