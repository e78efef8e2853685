"""The three basic tasks: dm_env conformance, seeded variation, routes and time limits, profiles, the bad
driver and clear errors. The expert's runs through the CLI are in test_expert.py."""

from __future__ import annotations

import unittest

import numpy as np
import pytest

import tasks
from tests.task_envs import TaskEnvs
from agents.drivers import make_driver
from unicve_sim.metrics import InfractionType, ProfileRecorder
from unicve_sim.runner import DriverError, run_episode

BASIC = ("car_following", "lane_change", "right_turn")
ENVS = TaskEnvs()
_task = ENVS.task


class _Conformance(ENVS.conformance(steps=12)):
    def test_episodes_differ_and_observe_the_traffic(self):
        env = self.environment
        env.reset()
        a = env.task.world.actor_pose.copy()
        ts = env.reset()
        b = env.task.world.actor_pose.copy()
        assert a.shape == b.shape and not np.array_equal(a, b)  # a new draw each episode
        actors = ts.observation["actors"]
        assert actors.shape == (8, 8) and actors[:, 0].sum() >= 1  # some traffic in view


class TestCarFollowingConformance(_Conformance, unittest.TestCase):
    TASK = "car_following"


class TestLaneChangeConformance(_Conformance, unittest.TestCase):
    TASK = "lane_change"


class TestRightTurnConformance(_Conformance, unittest.TestCase):
    TASK = "right_turn"


def test_registry_descriptions_routes_and_time_limits():
    desc = tasks.describe()
    for name in BASIC:
        assert name in tasks.names() and len(desc[name]) > 20
        task = _task(name)
        doc = type(task).__module__
        assert "Randomised by seed" in __import__(doc, fromlist=["x"]).__doc__
        assert 150.0 < task.route_length < 600.0
    with pytest.raises(KeyError, match="valid tasks: .*car_following.*lane_change.*right_turn"):
        tasks.load("car_followin")


def test_route_timeout_is_the_lb1_rule():
    env = ENVS.fresh("right_turn", 0)
    env.reset()
    task = env.task
    assert task.monitor.timeout_limit_s == pytest.approx(0.8 * task.route_length + 5.0)
    assert task.route.lane_ids == ("south/f0", "j1:south/f0>east/f0", "east/f0")


def test_profiles_have_headways_and_times_to_intersection(tmp_path):
    env = ENVS.fresh("car_following", 1)
    env.reset()
    for _ in range(20):
        env.step(np.array([0.3, 0.0, 0.0]))
    prof = env.task.profiles
    cols = prof.as_arrays()
    assert np.all(np.isfinite(cols["thw_leader_s"]))  # the lead car is always ahead
    assert np.all(np.isfinite(cols["nearest_actor_m"]))
    names = [c for c in prof.channels if c.startswith("tti/")]
    assert len(names) == env.task.fleet.__len__()  # one TTI channel per actor
    prof.to_csv(tmp_path / "p.csv")
    again = ProfileRecorder.from_csv(tmp_path / "p.csv")
    assert again.channels == prof.channels and len(again) == 20


def test_full_throttle_crashes_into_the_lead_car():
    env = ENVS.fresh("car_following", 0)
    run = run_episode(env, make_driver("full_throttle"), max_steps=300)
    r = run.record.result
    assert r.infractions[InfractionType.COLLISION_VEHICLE] >= 1
    assert r.infraction_penalty <= 0.6 + 1e-9
    assert r.driving_score <= 0.6 * r.route_completion + 1e-9
    hit = [i for i in run.record.infractions if i.type is InfractionType.COLLISION_VEHICLE]
    assert hit[0].actor_name.startswith("vehicle_car_")


def test_a_bad_action_is_a_clear_error():
    class Broken:
        def reset(self, env):
            pass

        def act(self, ts):
            return [0.2, float("nan"), 0.0]

    env = ENVS.fresh("lane_change", 0)
    with pytest.raises(DriverError, match="brake"):
        run_episode(env, Broken(), max_steps=3)


def test_cli_names_the_valid_tasks(capsys):
    from unicve_sim.cli import main

    assert main(["run", "right_turnn", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "valid tasks" in err and all(n in err for n in BASIC)
