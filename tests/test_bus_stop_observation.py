"""The ``bus_stop_ahead`` observation: the next bay beside the route, map knowledge as the stop line is."""

import numpy as np

import tasks
from agents.drivers import make_driver
from tasks.base import BUS_STOP_HORIZON_M, NO_BUS_STOP


def test_the_bay_comes_into_view_closes_in_and_leaves_behind_the_bus():
    env = tasks.load("bus_stop_pickup", seed=500)
    ts = env.reset()
    task = env.task
    (s0, s1, stop), = task._bus_stops
    spec = task.bus.spec
    expert = make_driver("expert")
    expert.reset(env)
    seen, halted_inside, left = [], False, False
    for _ in range(400):
        ts = env.step(expert.act(ts))
        obs = np.asarray(ts.observation["bus_stop_ahead"])
        w = task._world
        front = w.route_s + spec.wheelbase + spec.front_overhang
        if obs[0] == 1.0:
            assert obs[3] == np.float32(stop.bay_offset)
            assert np.isclose(obs[1], s0 - front, atol=1e-3)
            assert np.isclose(obs[2], min(s1 - front, BUS_STOP_HORIZON_M), atol=1e-3)
            assert s0 - front <= BUS_STOP_HORIZON_M
            seen.append(float(obs[1]))
            halted_inside |= w.ego_speed < 0.1 and obs[1] < 0.0 < obs[2]
        else:
            assert np.array_equal(obs, np.asarray(NO_BUS_STOP, np.float32))
            if seen:  # out of view again: only once the rear has passed the bay's end
                assert front - spec.length >= s1
                left = True
                break
    assert seen and seen[0] > BUS_STOP_HORIZON_M - 15.0, "the bay appears at the horizon"
    assert np.all(np.diff(seen) <= 1e-6), "it only comes closer while the bus drives on"
    assert halted_inside and left


def test_a_route_without_a_bay_never_shows_one():
    env = tasks.load("car_following", seed=0)
    ts = env.reset()
    assert env.task._bus_stops == []
    for _ in range(5):
        assert np.array_equal(np.asarray(ts.observation["bus_stop_ahead"]), np.asarray(NO_BUS_STOP, np.float32))
        ts = env.step(np.array([0.5, 0.0, 0.0]))
