"""The learning stack end to end at a small size: CTX-HG, the world-model critic target, SAC, UniCVE, BC,
checkpoints that resume, and a learned policy as a driver."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from agents.rl.modules import NetworkConfig
from agents.scripts.config import TrainConfig

SMALL = dict(task="car_following", frames=240, frames_per_batch=60, init_random_frames=60, batch_size=32,
             updates_per_frame=0.25, eval_every=10_000, checkpoint_every=120, eval_seeds=(900_000,),
             max_episode_steps=60, buffer_size=2_000, network=NetworkConfig(hidden=32, actor_feat=16))


def test_hypergraph_incidence_and_context_feature():
    from agents.rl.modules import ContextHypergraph, hypergraph_incidence

    x = torch.randn(2, 12, 5)
    h = hypergraph_incidence(x, 4)
    assert h.shape == (2, 12, 12)
    assert torch.all(h.sum(1) >= 4)  # each hyperedge holds its vertex and at least 3 neighbours
    assert torch.all(torch.diagonal(h, dim1=1, dim2=2) == 1)
    ctx = ContextHypergraph(9, 16, top_n=12, knn_k=4, layers=2)
    bev = torch.rand(3, 9, 32, 32, requires_grad=True)
    out = ctx(bev)
    assert out.shape == (3, 32) and torch.isfinite(out).all()
    out.sum().backward()
    assert bev.grad is not None and bev.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="knn_k"):
        NetworkConfig(top_n=4, knn_k=10)


def test_bus_plan_follows_the_pedals_and_the_wheel():
    from agents.rl.objectives import bus_plan

    act = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.4, 0.0, 0.6], [0.4, 0.0, -0.6]])
    xy, v = bus_plan(act, torch.full((4,), 5.0), 30)
    assert v[0, -1] > 5.5 and v[1, -1] == 0.0  # throttle speeds up, brakes stop
    assert xy[1, -1, 0] < 5.0 * 3.0 / 2  # stopped well short of constant speed
    assert xy[2, -1, 1] > 1.0 and xy[3, -1, 1] < -1.0  # positive steer turns left (+y)
    assert torch.allclose(xy[2, :, 1], -xy[3, :, 1], atol=1e-5)


def test_sac_trains_checkpoints_and_resumes_to_the_same_step(tmp_path):
    from agents.scripts.train import load_checkpoint, train

    cfg = TrainConfig(algo="sac", seed=1, **SMALL)
    res = train(cfg, tmp_path / "run", progress=False)
    assert res["frames"] == 240 and res["updates"] > 0
    ck = load_checkpoint(tmp_path / "run" / "checkpoint.pt")  # weights_only inside
    assert ck["frames"] == 240 and ck["updates"] == res["updates"]
    log = (tmp_path / "run" / "log").rglob("*.csv")
    values = [float(line.split(",")[1]) for f in log if "loss" in f.name for line in f.read_text().splitlines()]
    assert values and np.all(np.isfinite(values))
    # resuming the finished run goes on from its counters; extending it adds frames
    res2 = train(replace(cfg, frames=300), tmp_path / "run", resume=True, progress=False)
    assert res2["frames"] == 300 and res2["updates"] > res["updates"]
    with pytest.raises(ValueError, match="already holds a run"):
        train(cfg, tmp_path / "run", progress=False)
    with pytest.raises(ValueError, match="different configuration"):
        train(replace(cfg, lr=1e-3), tmp_path / "run", resume=True, progress=False)


def test_unicve_trains_with_a_world_model_critic(tmp_path):
    from agents.scripts.train import train
    from agents.world_model.model import JTPWM, ModelConfig
    from agents.world_model.train import CHECKPOINT_FORMAT

    torch.manual_seed(0)
    mc = ModelConfig(d_model=16, layers=1, heads=2, modes=3)
    wm_path = tmp_path / "wm.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "model_config": mc.to_dict(), "state_dict": JTPWM(mc).state_dict()},
               wm_path)
    cfg = TrainConfig(algo="unicve", seed=2, world_model=str(wm_path), blend=0.5, wm_horizon=10, **SMALL)
    res = train(cfg, tmp_path / "run", progress=False)
    assert res["frames"] == 240 and res["updates"] > 0
    q_w = [float(line.split(",")[1]) for f in (tmp_path / "run" / "log").rglob("q_w_mean.csv")
           for line in f.read_text().splitlines()]
    assert q_w and np.all(np.isfinite(q_w))


def test_bc_clones_recorded_expert_data_and_drives_as_a_policy(tmp_path):
    from agents.data.collect import CollectConfig, collect
    from agents.drivers import make_driver
    from agents.scripts.train import train
    from unicve_sim.runner import run_episode

    import tasks

    collect(CollectConfig(task="car_following", episodes=2, seed=5, max_steps=80, action_noise=0.1),
            tmp_path / "data", progress=False)
    cfg = TrainConfig(algo="bc", bc_data=(str(tmp_path / "data"),), **{**SMALL, "frames": 150,
                                                                         "checkpoint_every": 150})
    res = train(cfg, tmp_path / "bc", progress=False)
    assert res["frames"] == 160 and res["bc_steps"] == 150  # frames: the expert transitions it learned from
    mse = [float(line.split(",")[1]) for f in (tmp_path / "bc" / "log").rglob("bc_mse.csv")
           for line in f.read_text().splitlines()]
    assert len(mse) >= 1
    policy = tmp_path / "bc" / "policy.pt"
    payload = torch.load(policy, weights_only=True)
    assert payload["kind"] == "unicve-sim policy" and payload["algo"] == "bc"
    drv = make_driver(f"policy:{policy}")
    env = tasks.load("car_following", seed=9)
    run = run_episode(env, drv, max_steps=30)
    assert run.steps == 30
    with pytest.raises(ValueError, match="does not exist"):
        make_driver(f"policy:{tmp_path / 'missing.pt'}")
    json.loads((tmp_path / "bc" / "config.json").read_text())


def test_train_config_rejects_bad_values():
    with pytest.raises(ValueError, match="TrainConfig.algo"):
        TrainConfig(algo="ppo")
    with pytest.raises(ValueError, match="TrainConfig.frames"):
        TrainConfig(frames=0)
    with pytest.raises(ValueError, match="TrainConfig.blend"):
        TrainConfig(blend=1.5)
    with pytest.raises(ValueError, match="bc_data"):
        TrainConfig(algo="bc")
    with pytest.raises(ValueError, match="unknown task"):
        TrainConfig(task="moon_landing")


def test_ctx_hg_reads_the_bev_in_training(tmp_path):
    from agents.scripts.train import train

    net = NetworkConfig(hidden=32, actor_feat=16, bev=True, ctx_dim=16, top_n=16, knn_k=5)
    cfg = TrainConfig(algo="sac", seed=3, **{**SMALL, "frames": 120, "network": net, "checkpoint_every": 120})
    res = train(cfg, tmp_path / "run", progress=False)
    assert res["frames"] == 120 and res["updates"] > 0
    payload = torch.load(tmp_path / "run" / "policy.pt", weights_only=True)
    assert payload["network"]["bev"] is True and payload["bev_pool"] == 4
