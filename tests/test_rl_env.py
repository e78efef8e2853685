"""The learning interface: torchrl and gymnasium environments over every task, episode rules, seeding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import tasks

ALL_TASKS = tasks.names()


@pytest.mark.parametrize("name", ALL_TASKS)
def test_torchrl_specs_hold_for_every_task(name):
    from torchrl.envs.utils import check_env_specs

    from agents.rl.envs import UnicveEnv

    env = UnicveEnv(name, seed=1)
    try:
        check_env_specs(env, seed=1)
        td = env.reset()
        assert set(td["reward_terms"].keys()) == {"r_b", "r_h", "r_t", "r_l"}
        assert env.action_spec.shape == (3,)
        assert torch.equal(env.action_spec.space.low, torch.tensor([0.0, 0.0, -1.0]))
    finally:
        env.close()


@pytest.mark.parametrize("name", ALL_TASKS)
def test_gymnasium_checker_passes_for_every_task(name):
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    import unicve_sim.gym as ug

    env = gymnasium.make(ug.IDS[name], render_mode="rgb_array")
    try:
        check_env(env.unwrapped, skip_render_check=name != "car_following")
        obs, _ = env.reset(seed=4)
        assert env.observation_space.contains(obs)
        if name == "car_following":
            frame = env.render()
            assert frame.shape == (360, 640, 3) and frame.dtype == np.uint8 and frame.std() > 10
    finally:
        env.close()


def test_gym_ids_name_every_task():
    import unicve_sim.gym as ug

    assert ug.gym_id("bus_route") == "unicve_sim/BusRoute-v0"
    assert ug.gym_id("crosswalk_yield") == "unicve_sim/CrosswalkYield-v0"
    assert set(ug.IDS) == set(ALL_TASKS)


def test_same_seed_same_rollout_and_reward_terms_sum_to_reward():
    from agents.rl.envs import UnicveEnv

    env = UnicveEnv("crosswalk_yield", seed=0)
    torch.manual_seed(0)
    actions = torch.rand(60, 3) * torch.tensor([1.0, 0.2, 0.2]) + torch.tensor([0.0, 0.0, -0.1])
    runs = []
    for _ in range(2):
        env.set_seed(11)
        td = env.reset()
        out = []
        for a in actions:
            td["action"] = a
            td = env.step(td)
            out.append(td["next"].clone())
            td = td["next"]
        runs.append(torch.stack(out))
    env.close()
    a, b = runs
    for key in ("ego_state", "actors", "reward", ("reward_terms", "r_b"), ("reward_terms", "r_l")):
        assert torch.equal(a[key], b[key]), key
    total = sum(a["reward_terms", t] for t in ("r_b", "r_h", "r_t", "r_l"))
    torch.testing.assert_close(total, a["reward"], rtol=1e-5, atol=1e-4)


def test_a_collision_terminates_and_a_stall_truncates():
    from agents.rl.episode import DrivingEpisode, EpisodeConfig

    # full throttle into the lead car of car_following: a collision ends the episode as terminated
    ep = DrivingEpisode("car_following", seed=2)
    ep.reset(2)
    for _ in range(600):
        r = ep.step(np.array([1.0, 0.0, 0.0]))
        if r.terminated or r.truncated:
            break
    assert (r.terminated, r.truncated, r.reason) == (True, False, "collision")
    assert r.terms["r_b"] < -100.0  # the collision penalty
    assert ep.record.meta["end_reason"] == "collision"
    with pytest.raises(RuntimeError, match="reset"):
        ep.step(np.zeros(3))
    ep.close()
    # standing still on an empty road with nothing to wait for: truncated as a stall, not terminated
    ep = DrivingEpisode("free_drive", seed=0, episode=EpisodeConfig(stall_s=2.0))
    ep.reset(0)
    for k in range(100):
        r = ep.step(np.array([0.0, 1.0, 0.0]))
        if r.terminated or r.truncated:
            break
    assert (r.terminated, r.truncated, r.reason) == (False, True, "stalled")
    assert k == 19  # 2 s at 10 Hz
    ep.close()


def test_bad_configuration_names_the_field():
    from agents.rl.episode import EpisodeConfig
    from agents.rl.reward import RewardConfig

    with pytest.raises(ValueError, match="RewardConfig.collision"):
        RewardConfig(collision=-1.0)
    with pytest.raises(ValueError, match="RewardConfig.progress_per_m"):
        RewardConfig(progress_per_m=float("nan"))
    with pytest.raises(ValueError, match="intention"):
        RewardConfig(intention="telepathy")
    with pytest.raises(ValueError, match="EpisodeConfig.stall_s"):
        EpisodeConfig(stall_s=0.0)
    with pytest.raises(ValueError, match="EpisodeConfig.max_steps"):
        EpisodeConfig(max_steps=0)
    with pytest.raises(ValueError, match="unknown reward terms"):
        RewardConfig().without("r_x")
    assert RewardConfig().without("r_l").reference_weight == 0.0


def test_bad_seed_and_bad_action_are_clear_errors():
    from agents.rl.envs import UnicveEnv

    env = UnicveEnv("car_following", seed=0)
    with pytest.raises(ValueError, match="seed"):
        env.set_seed(-3)
    td = env.reset()
    td["action"] = torch.tensor([float("nan"), 0.0, 0.0])
    with pytest.raises(ValueError, match="nan"):
        env.step(td)
    env.close()


def test_parallel_env_feeds_a_collector():
    from torchrl.collectors import Collector

    from agents.rl.envs import copy_driver_action, parallel_env

    penv = parallel_env(2, task="car_following", driver_action="pure_pursuit")  # the driver in the workers
    try:
        penv.set_seed(3)
        collector = Collector(penv, policy=copy_driver_action, frames_per_batch=40, total_frames=80)
        batches = list(collector)
        collector.shutdown()
    finally:
        if not penv.is_closed:
            penv.close()
    assert len(batches) == 2
    b = batches[0]
    assert b.batch_size == torch.Size([2, 20])
    assert torch.isfinite(b["next", "reward"]).all()
    # the two workers drive different episodes (seeds 3 and 4)
    assert not torch.equal(b["ego_state"][0], b["ego_state"][1])
    assert torch.equal(b["action"], b["driver_action"]) and bool((b["action"][..., 0] > 0).any())


def test_driver_action_in_the_env_equals_the_driver_in_the_policy():
    from agents.rl.envs import ObservationDriverPolicy, copy_driver_action, make_env

    plain, wrapped = make_env("car_following", seed=5), make_env("car_following", seed=5, driver_action="pure_pursuit")
    try:
        a = plain.rollout(40, policy=ObservationDriverPolicy("pure_pursuit"))
        b = wrapped.rollout(40, policy=copy_driver_action)
    finally:
        plain.close()
        wrapped.close()
    assert torch.equal(a["action"], b["action"]) and torch.equal(a["next", "reward"], b["next", "reward"])


def test_reset_with_a_seed_equals_a_fresh_environment():
    from agents.drivers import make_driver

    fresh = tasks.load("crosswalk_yield", seed=7)
    reused = tasks.load("crosswalk_yield", seed=0)
    reused.reset()
    for _ in range(30):
        reused.step(np.array([0.4, 0.0, 0.05]))
    ta, tb = fresh.reset(), reused.reset(seed=7)
    da, db = make_driver("expert"), make_driver("expert")
    da.reset(fresh)
    db.reset(reused)
    for _ in range(120):  # past the first pedestrian's entrance (the motion state of the last episode mattered)
        for key in ta.observation:
            assert np.array_equal(ta.observation[key], tb.observation[key]), key
        ta, tb = fresh.step(da.act(ta)), reused.step(db.act(tb))
    with pytest.raises(ValueError, match="seed"):
        reused.reset(seed=-1)
