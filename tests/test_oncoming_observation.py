"""The oncoming_ahead observation: the nearest car coming in the opposite lane, farther than the actors."""

from __future__ import annotations

import numpy as np

import tasks
from tests.task_envs import expert_steps
from tasks.base import ACTOR_RANGE_M, NO_ONCOMING, ONCOMING_HORIZON_M


def test_the_narrow_roads_oncoming_car_is_seen_before_the_actors_see_it():
    seen_beyond_actors = checked = 0
    for env, ts in expert_steps("narrow_road_encounter", 1000000, 400):
        task = env.task
        sc = next(s for s in task.scenarios if s.name == "narrow_road")
        obs = ts.observation["oncoming_ahead"]
        assert obs.shape == (4,) and obs.dtype == np.float32
        gt = sc.ground_truth(task, task._world)
        front = task._world.route_s + task.bus.spec.wheelbase + task.bus.spec.front_overhang
        cars = [c for c in gt["oncoming"] if c["spawned"] and c["s"] - c["half_length"] > front]
        if not cars:
            continue
        car = min(cars, key=lambda c: c["s"])
        gap = car["s"] - car["half_length"] - front
        if gap > ONCOMING_HORIZON_M:
            assert obs[0] == 0.0 and tuple(obs) == NO_ONCOMING
            continue
        assert obs[0] == 1.0
        np.testing.assert_allclose(obs[1], gap, atol=0.5)
        np.testing.assert_allclose(obs[2], car["speed_mps"], atol=0.3)
        np.testing.assert_allclose(obs[3], gt["lane_width"], atol=0.6)  # the opposite lane's centre
        checked += 1
        seen_beyond_actors += gap > ACTOR_RANGE_M + 5.0
    assert checked > 100 and seen_beyond_actors > 20


def test_nothing_oncoming_on_an_empty_town_and_cars_ahead_in_the_same_direction_do_not_count():
    env = tasks.load("free_drive", seed=3)
    ts = env.reset()
    for _ in range(5):
        ts = env.step(np.array([0.3, 0.0, 0.0]))
        assert tuple(ts.observation["oncoming_ahead"]) == NO_ONCOMING
    env.close()
    for env, ts in expert_steps("car_following", 3, 30):
        o = ts.observation["oncoming_ahead"]
        assert o[0] == 0.0 or o[3] > 1.0  # whatever it reports lies left of the route, not the lead car
