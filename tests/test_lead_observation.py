"""The lead_ahead observation: the nearest actor in the bus's corridor ahead, and the gap to it."""

from __future__ import annotations

import numpy as np
import torch

import tasks
from tests.task_envs import expert_steps
from agents.rl.modules import NetworkConfig
from tasks.base import LEAD_HORIZON_M, NO_LEAD


def test_the_narrow_roads_truck_is_the_lead_until_the_bus_pulls_out_past_it():
    truck_leads = free = 0
    for env, ts in expert_steps("narrow_road_encounter", 1000000, 300):
        task = env.task
        sc = next(s for s in task.scenarios if s.name == "narrow_road")
        obs = ts.observation["lead_ahead"]
        assert obs.shape == (5,) and obs.dtype == np.float32
        w = task._world
        truck = sc.ground_truth(task, w)["truck"]
        gap = truck["rear"] - task.front_s(w)
        in_lane = abs(truck["d"] - w.route_d) < 0.5 * (task.bus.spec.width + truck["width"])
        if 0.0 < gap < LEAD_HORIZON_M - 1.0 and in_lane:
            assert obs[0] == 1.0 and obs[4] == 0.0  # a vehicle, not a pedestrian
            np.testing.assert_allclose(obs[1], gap, atol=1.0)  # gap from the pose; the scenario's rear is its spawn s
            assert abs(obs[2]) < 0.2  # parked (it settles on its springs for a step every 1.2 s)
            np.testing.assert_allclose(obs[3], truck["d"] - w.route_d, atol=0.3)
            truck_leads += 1
        elif gap < 0.0 and not in_lane and obs[0] == 0.0:
            free += 1  # beside or past it in the opposite lane: nothing in the corridor
    assert truck_leads > 100 and free > 10


def test_nothing_leads_on_an_empty_town_and_the_lead_car_is_followed():
    env = tasks.load("free_drive", seed=3)
    ts = env.reset()
    for _ in range(5):
        ts = env.step(np.array([0.3, 0.0, 0.0]))
        assert tuple(ts.observation["lead_ahead"]) == NO_LEAD
    env.close()
    for env, ts in expert_steps("car_following", 3, 30):
        o = ts.observation["lead_ahead"]
        w = env.task._world
        assert o[0] == 1.0 and 0.0 < o[1] < 60.0 and abs(o[3]) < 1.0
        np.testing.assert_allclose(o[2], w.actor_velocity[0, 0] * np.cos(w.actor_pose[0, 2])
                                   + w.actor_velocity[0, 1] * np.sin(w.actor_pose[0, 2]), atol=0.5)


def test_lead_reaches_the_state_mlp_after_oncoming():
    from agents.rl.modules import ObservationEncoder

    cfg = NetworkConfig(hidden=16, actor_feat=8, bus_stop=True, oncoming=True, lead=True)
    assert cfg.in_keys()[4:7] == ["bus_stop_ahead", "oncoming_ahead", "lead_ahead"]
    torch.manual_seed(0)
    enc = ObservationEncoder(cfg)
    assert enc.state[0].in_features == 10 + 20 + 4 + 4 + 4 + 5
    obs = [torch.zeros(1, 10), torch.zeros(1, 20), torch.zeros(1, 4), torch.zeros(1, 8, 8), torch.zeros(1, 4),
           torch.zeros(1, 4)]
    none, near = torch.tensor([NO_LEAD]), torch.tensor([[1.0, 8.0, 0.0, 0.2, 0.0]])
    assert not torch.equal(enc(*obs, none), enc(*obs, near))
