"""The learning stack end to end at a small size: CTX-HG, the world-model critic target, SAC, UniCVE, BC,
checkpoints that resume, and a learned policy as a driver."""

from __future__ import annotations

import json
import re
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


def test_intent_summary_and_bus_stop_reach_the_state_mlp():
    from agents.rl.modules import ObservationEncoder

    with pytest.raises(ValueError, match="intent_summary"):
        NetworkConfig(intent_summary=True)
    torch.manual_seed(0)
    enc = ObservationEncoder(NetworkConfig(hidden=16, actor_feat=8, intention=True, intent_summary=True,
                                           bus_stop=True))
    assert enc.state[0].in_features == 10 + 20 + 4 + 4 + 2
    obs = [torch.zeros(1, 10), torch.zeros(1, 20), torch.zeros(1, 4), torch.zeros(1, 8, 8), torch.zeros(1, 4)]
    rows = torch.zeros(1, 4, 5)
    rows[0, 1] = torch.tensor([1.0, 20.0, -5.0, 0.9, 0.0])
    ghost = rows.clone()
    ghost[0, 2] = torch.tensor([0.0, 10.0, -5.0, 1.0, 1.0])  # an empty row: its probabilities do not count
    out = enc(*obs, rows)
    assert torch.equal(out, enc(*obs, ghost)) and out.shape == (1, 16)
    rows[0, 1, 3] = 0.1
    assert not torch.equal(out, enc(*obs, rows))


def test_oncoming_reaches_the_state_mlp_in_its_key_order():
    from agents.rl.modules import ObservationEncoder

    cfg = NetworkConfig(hidden=16, actor_feat=8, bus_stop=True, oncoming=True)
    assert cfg.in_keys()[4:6] == ["bus_stop_ahead", "oncoming_ahead"]
    torch.manual_seed(0)
    enc = ObservationEncoder(cfg)
    assert enc.state[0].in_features == 10 + 20 + 4 + 4 + 4
    obs = [torch.zeros(1, 10), torch.zeros(1, 20), torch.zeros(1, 4), torch.zeros(1, 8, 8), torch.zeros(1, 4)]
    far, near = torch.tensor([[0.0, 150.0, 0.0, 0.0]]), torch.tensor([[1.0, 90.0, 7.0, 3.0]])
    assert not torch.equal(enc(*obs, far), enc(*obs, near))


def test_without_last_action_the_encoder_ignores_the_last_pedals_and_wheel():
    from agents.rl.modules import ObservationEncoder
    from agents.scripts.dagger import DaggerConfig

    torch.manual_seed(0)
    with_last = ObservationEncoder(NetworkConfig(hidden=16, actor_feat=8))
    without = ObservationEncoder(NetworkConfig(hidden=16, actor_feat=8, last_action=False))
    assert without.state[0].in_features == with_last.state[0].in_features - 3
    rest = [torch.zeros(1, 20), torch.zeros(1, 4), torch.zeros(1, 8, 8)]
    braking, throttling = torch.zeros(1, 10), torch.zeros(1, 10)
    braking[0, 8], throttling[0, 7] = 1.0, 1.0  # ego_state's last brake, last throttle
    assert torch.equal(without(braking, *rest), without(throttling, *rest))
    assert not torch.equal(with_last(braking, *rest), with_last(throttling, *rest))
    assert DaggerConfig(last_action_obs=False).bc_config(("d",), 0).network.last_action is False
    assert DaggerConfig.from_dict({}).last_action_obs is True  # runs from before the option saw it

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
    with pytest.raises(ValueError, match="trained without intentions"):
        make_driver(f"policy+recognised:{policy}")
    with pytest.raises(ValueError, match="'telepathy'"):
        make_driver(f"policy+telepathy:{policy}")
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
    for bad in (-0.1, 1.0, 1.5, float("nan"), True, "0.5"):
        with pytest.raises(ValueError, match="TrainConfig.demo_ratio"):
            TrainConfig(algo="sac", bc_data=("d",), demo_ratio=bad)
    with pytest.raises(ValueError, match="TrainConfig.demo_ratio = 0.5 > 0 needs bc_data"):
        TrainConfig(algo="sac", demo_ratio=0.5)
    with pytest.raises(ValueError, match="TrainConfig.demo_ratio = 0.5 is for algo"):
        TrainConfig(algo="bc", bc_data=("d",), demo_ratio=0.5)
    with pytest.raises(ValueError, match="TrainConfig.demo_ratio = 0.01 of batch_size 32 gives 0 expert"):
        TrainConfig(algo="sac", bc_data=("d",), demo_ratio=0.01, batch_size=32)
    for bad in (float("nan"), float("inf"), "low", True):
        with pytest.raises(ValueError, match="TrainConfig.target_entropy"):
            TrainConfig(algo="sac", target_entropy=bad)


def test_target_entropy_reaches_the_sac_loss(tmp_path):
    from agents.scripts.train import Trainer

    default = Trainer(TrainConfig(algo="sac"), tmp_path / "a", progress=False)
    low = Trainer(TrainConfig(algo="sac", target_entropy=-9.0), tmp_path / "b", progress=False)
    assert float(default.loss.target_entropy) == -3.0 and float(low.loss.target_entropy) == -9.0


def test_ctx_hg_reads_the_bev_in_training(tmp_path):
    from agents.scripts.train import train

    net = NetworkConfig(hidden=32, actor_feat=16, bev=True, ctx_dim=16, top_n=16, knn_k=5)
    cfg = TrainConfig(algo="sac", seed=3, **{**SMALL, "frames": 120, "network": net, "checkpoint_every": 120})
    res = train(cfg, tmp_path / "run", progress=False)
    assert res["frames"] == 120 and res["updates"] > 0
    payload = torch.load(tmp_path / "run" / "policy.pt", weights_only=True)
    assert payload["network"]["bev"] is True and payload["bev_pool"] == 4


# -- expert transitions replayed in every update batch (demo_ratio) --------------------------------------------
DEMO = {"task": "car_following", "frames": 120, "frames_per_batch": 30, "init_random_frames": 30, "batch_size": 16,
        "updates_per_frame": 0.2, "eval_every": 10_000, "checkpoint_every": 60, "eval_seeds": (900_000,),
        "max_episode_steps": 30, "buffer_size": 500, "network": NetworkConfig(hidden=16, actor_feat=8),
        "demo_ratio": 0.5}


@pytest.fixture(scope="module")
def expert_data(tmp_path_factory):
    """Two noise-injected expert episodes of 40 steps, recorded with the project's collector."""
    from agents.data.collect import CollectConfig, collect

    d = tmp_path_factory.mktemp("expert") / "car_following"
    collect(CollectConfig(task="car_following", episodes=2, seed=5, max_steps=40, action_noise=0.1, noise_hold=5),
            d, progress=False)
    return d


def _tiny_world_model(path):
    from agents.world_model.model import JTPWM, ModelConfig
    from agents.world_model.train import CHECKPOINT_FORMAT

    torch.manual_seed(0)
    mc = ModelConfig(d_model=16, layers=1, heads=2, modes=3)
    torch.save({"format": CHECKPOINT_FORMAT, "model_config": mc.to_dict(), "state_dict": JTPWM(mc).state_dict()},
               path)
    return str(path)


def test_expert_transitions_are_the_collectors_and_the_environments(expert_data):
    """Keys, shapes and dtypes of a real collector batch; row t + 1 as the next observation; the recorded
    actions replayed with the episode's seed give the rebuilt rewards, observations and scene inputs."""
    from torchrl.collectors import Collector
    from torchrl.envs.utils import ExplorationType, step_mdp

    from agents.data.store import load_dataset
    from agents.rl.envs import action_spec, make_env
    from agents.rl.episode import EpisodeConfig
    from agents.rl.expert_replay import transition_keys
    from agents.rl.world_inputs import INPUT_KEYS
    from agents.scripts.utils import env_kwargs, expert_replay, make_networks, make_train_env

    ds = load_dataset([str(expert_data)])
    tr = ds.transitions
    cfg = TrainConfig(algo="unicve", bc_data=(str(expert_data),), **DEMO)
    obs = cfg.network.in_keys()
    ex = expert_replay(cfg, ds)
    assert sorted(map(str, ex.keys(True, True))) == sorted(map(str, transition_keys(obs, world_model=True)))
    sac = expert_replay(replace(cfg, algo="sac"), ds)
    assert sorted(map(str, sac.keys(True, True))) == sorted(map(str, transition_keys(obs)))
    # both episodes end truncated by the recording's step cap: their last rows have no next observation
    assert tr["truncated"].sum() == 2 and len(ex) == len(tr) - 2 == 78
    actor, _ = make_networks(cfg, action_spec())
    env = make_train_env(cfg, "car_following", 0)
    collector = Collector(env, policy=actor, frames_per_batch=8, total_frames=8, init_random_frames=8,
                          exploration_type=ExplorationType.RANDOM)
    batch = next(iter(collector)).reshape(-1)
    collector.shutdown()
    env.close()
    for k in transition_keys(obs, world_model=True):
        assert (batch[k].shape[1:], batch[k].dtype) == (ex[k].shape[1:], ex[k].dtype), k
    # the recorded reward, and under an ablation the environment's sum of the other terms
    rows = torch.cat([torch.arange(39), torch.arange(40, 79)])
    assert torch.equal(ex["next", "reward"].squeeze(-1), tr["reward", "reward"][rows])
    abl = expert_replay(replace(cfg, reward_without=("r_l", "r_h")), ds)
    want = (tr["reward", "r_b"][rows].double() + tr["reward", "r_t"][rows].double()).float()
    assert torch.equal(abl["next", "reward"].squeeze(-1), want)
    assert torch.equal(ex["next", "ego_state"][:38], tr["observation", "ego_state"][1:39])
    # episode 1 replayed through the training environment with its seed and the recorded actions
    env = make_env(**{**env_kwargs(cfg, "car_following"), "episode": EpisodeConfig(max_steps=None)})
    env.set_seed(int(tr["episode_seed"][40]))
    td = env.reset()
    err = {}
    for i in range(39, 78):
        for k in [*obs, *(("wm", k) for k in INPUT_KEYS)]:
            err[k] = max(err.get(k, 0.0), float((td[k].float() - ex[k][i].float()).abs().max()))
        td["action"] = ex["action"][i]
        td = env.step(td)
        for k in ("reward", *obs):
            err["next", k] = max(err.get(("next", k), 0.0), float((td["next", k] - ex["next", k][i]).abs().max()))
        assert not td["next", "done"] and not ex["next", "done"][i]
        td = step_mdp(td)
    env.close()
    # not bit-equal: the dataset stores float32 actions, the recording stepped with float64 ones
    assert max(err.values()) < 1e-4, err


def test_expert_transitions_end_episodes_as_the_training_environment_does(expert_data):
    """A terminated last row keeps its own observation as the next one; a collision (a training episode's
    end, not a recording's) terminates its step and drops the rest of the episode."""
    from agents.data.store import Dataset, load_dataset
    from agents.rl.expert_replay import expert_transitions

    ds = load_dataset([str(expert_data)])
    tr = ds.transitions.clone()
    tr["terminated"][39], tr["truncated"][39] = True, False  # episode 0 completed at its last row
    tr["reward", "r_b"][60] = -150.0  # episode 1 collided at step 20
    keys = ["ego_state", "route_ahead", "stop_line_ahead", "actors"]
    ex = expert_transitions(Dataset(tr, ds.map, ds.manifests), keys)
    assert len(ex) == 40 + 21
    assert ex["next", "terminated"].squeeze(-1).nonzero().flatten().tolist() == [39, 60]
    assert torch.equal(ex["next", "ego_state"][39], tr["observation", "ego_state"][39])
    assert torch.equal(ex["next", "ego_state"][60], tr["observation", "ego_state"][61])
    assert not ex["next", "truncated"].any() and torch.equal(ex["next", "done"], ex["next", "terminated"])
    with pytest.raises(ValueError, match=r"lack the observations \['bev'\]"):
        expert_transitions(ds, [*keys, "bev"])


class _Killed(BaseException):
    """Stands for a SIGKILL right after a checkpoint was written."""


def test_pedal_bins_read_two_hot_targets_back_and_act_with_one_mode():
    from agents.rl.modules import decode_pedal, pedal_bin_centres, two_hot

    c = pedal_bin_centres(21)
    u = torch.tensor([-1.0, -0.33, 0.0, 0.07, 0.95, 1.0])
    t = two_hot(u, c)
    assert torch.allclose(t.sum(-1), torch.ones(6)) and torch.allclose((t * c).sum(-1), u, atol=1e-6)
    assert torch.allclose(decode_pedal(torch.log(t + 1e-9), c), u, atol=1e-5)
    # the expert brakes hard 45 % of the time and drives on at 0.2 the rest: one mode, not their mean (-0.34)
    both = 0.45 * two_hot(torch.tensor([-1.0]), c) + 0.55 * two_hot(torch.tensor([0.2]), c)
    assert torch.allclose(decode_pedal(torch.log(both + 1e-9), c), torch.tensor([0.2]), atol=1e-4)
    # one broad hump: its mean, as an MSE clone would give; two broad humps: the larger one's mean
    hump = torch.exp(-0.5 * ((c + 0.23) / 0.12) ** 2)
    assert torch.allclose(decode_pedal(torch.log(hump), c), torch.tensor(-0.23), atol=1e-4)
    two = 0.6 * torch.exp(-0.5 * ((c + 0.8) / 0.1) ** 2) + 0.4 * torch.exp(-0.5 * ((c - 0.3) / 0.15) ** 2)
    assert abs(float(decode_pedal(torch.log(two), c)) + 0.8) < 0.01
    for bad in (1, 2, -1, True, 4.0):
        with pytest.raises(ValueError, match="NetworkConfig.pedal_bins"):
            NetworkConfig(pedal_bins=bad)
    with pytest.raises(ValueError, match="pedal_bins = 21 is for algo 'bc'"):
        TrainConfig(algo="sac", network=NetworkConfig(pedal_bins=21))
    with pytest.raises(ValueError, match="steer_nll_beta = 0.5 is for pedal-bins clones"):
        TrainConfig(algo="bc", bc_data=("d",), steer_nll_beta=0.5)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="TrainConfig.steer_nll_beta"):
            TrainConfig(algo="bc", bc_data=("d",), steer_nll_beta=bad, network=NetworkConfig(pedal_bins=5))


def test_bc_start_weight_draws_the_frames_that_start_the_bus(tmp_path, expert_data, monkeypatch):
    from tensordict import TensorDict

    import agents.scripts.train as train_mod
    import agents.scripts.utils as utils
    from agents.scripts.dagger import DaggerConfig

    ego = torch.zeros(4, 10)
    ego[:, 0] = torch.tensor([0.0, 0.5, 3.0, 0.0])  # standing, creeping, driving, standing
    act = torch.tensor([[0.3, 0.0, 0.0], [0.2, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.6, 0.0]])
    td = TensorDict({"ego_state": ego, "expert_action": act}, batch_size=[4])
    assert utils.bc_sample_weights(td, 1.0) is None  # uniform: the run draws as before the option
    assert utils.bc_sample_weights(td, 8.0).tolist() == [8.0, 8.0, 1.0, 1.0]  # the standing brake is no start
    for bad in (0.0, -1.0, float("nan"), float("inf"), True, "2"):
        with pytest.raises(ValueError, match="TrainConfig.bc_start_weight"):
            TrainConfig(algo="bc", bc_data=("d",), bc_start_weight=bad)
    assert DaggerConfig(expert_data=("d",), bc_start_weight=4.0).bc_config(("d",), 0).bc_start_weight == 4.0
    # car_following's expert drives at 7 m/s from the first frame: call "starting" anything below 6.9
    monkeypatch.setattr(utils, "STARTING_SPEED", 6.9)
    share = {}
    real = train_mod.bc_step

    def spy(actor, opt, batch, beta):
        a = batch["expert_action"]
        share[w].append(float(utils.starting_frames(batch["ego_state"][:, 0], a[:, 0] - a[:, 1]).float().mean()))
        return real(actor, opt, batch, beta)

    monkeypatch.setattr(train_mod, "bc_step", spy)
    for w in (1.0, 20.0):
        share[w] = []
        cfg = TrainConfig(algo="bc", bc_data=(str(expert_data),), bc_start_weight=w,
                          **{**SMALL, "frames": 40, "checkpoint_every": 40})
        train_mod.train(cfg, tmp_path / f"w{w}", progress=False)
    base = utils.bc_dataset((str(expert_data),), ["ego_state"])
    a = base["expert_action"]
    p = float(utils.starting_frames(base["ego_state"][:, 0], a[:, 0] - a[:, 1]).float().mean())
    assert 0.05 < p < 0.3
    expected = 20 * p / (20 * p + 1 - p)
    assert abs(np.mean(share[1.0]) - p) < 0.05 and abs(np.mean(share[20.0]) - expected) < 0.08


def test_beta_nll_gives_the_steer_the_gradient_of_a_squared_error():
    from tensordict import TensorDict
    from tensordict.nn import TensorDictModule

    from agents.scripts.utils import bc_loss

    steer = torch.tensor([0.3, -0.2, 0.0], requires_grad=True)
    scale = torch.tensor([0.05, 0.5, 0.1])

    def head(x):
        action = torch.stack([torch.zeros(3), torch.zeros(3), steer], -1)
        return action, torch.zeros(3, 5), scale.unsqueeze(-1)

    actor = TensorDictModule(head, in_keys=["x"], out_keys=["action", "pedal_logits", "steer_scale"])
    batch = TensorDict({"x": torch.zeros(3, 1), "expert_action": torch.tensor([[0.5, 0.0, 0.1]] * 3)}, [3])
    grads = {}
    for beta in (0.0, 1.0):
        steer.grad = None
        bc_loss(actor, batch, steer_beta=beta).backward()
        grads[beta] = steer.grad.clone()
    err = steer.detach() - 0.1
    assert torch.allclose(grads[0.0], err / scale ** 2 / 3)  # plain NLL: 1/variance, 400x for the sure one
    assert torch.allclose(grads[1.0], err / 3)  # beta 1: the squared error's gradient (halved)


def test_bc_with_pedal_bins_learns_the_expert_and_drives_one_pedal_at_a_time(tmp_path, expert_data):
    from agents.drivers import make_driver
    from agents.scripts.train import train
    from agents.scripts.utils import bc_dataset, bc_loss, load_policy
    from unicve_sim.runner import run_episode

    import tasks

    net = NetworkConfig(hidden=32, actor_feat=16, pedal_bins=11)
    cfg = TrainConfig(algo="bc", bc_data=(str(expert_data),), **{**SMALL, "frames": 150, "checkpoint_every": 150,
                                                                   "network": net})
    data = bc_dataset(cfg.bc_data, net.in_keys())
    torch.manual_seed(0)
    from agents.rl.envs import action_spec
    from agents.rl.modules import make_actor

    fresh = make_actor(net, action_spec())
    first = float(bc_loss(fresh, data).detach())
    train(cfg, tmp_path / "bc", progress=False)
    actor, payload = load_policy(tmp_path / "bc" / "policy.pt")
    again = train(cfg, tmp_path / "bc", resume=True, progress=False)  # a finished run resumes to its own end
    assert again["bc_steps"] == 150
    assert all(torch.equal(v, load_policy(tmp_path / "bc" / "policy.pt")[0].state_dict()[k])
               for k, v in actor.state_dict().items())
    assert payload["network"]["pedal_bins"] == 11
    last = float(bc_loss(actor, data).detach())
    assert np.isfinite(last) and last < first - 0.5  # the likelihood of the expert's actions rose
    out = actor(data.exclude("expert_action").clone(False))["action"]
    assert torch.all((out[:, 0] == 0) | (out[:, 1] == 0))  # never both pedals
    drv = make_driver(f"policy:{tmp_path / 'bc' / 'policy.pt'}")
    env = tasks.load("car_following", seed=9)
    assert run_episode(env, drv, max_steps=20).steps == 20
    from agents.scripts.clone_errors import main as clone_errors

    out = tmp_path / "errors.json"
    assert clone_errors(["--policy", f"bins={tmp_path / 'bc' / 'policy.pt'}", "--data", f"expert={expert_data}",
                         "--json", str(out)]) == 0
    rows = {r["slice"]: r for r in json.loads(out.read_text())["rows"]}
    assert rows["all"]["frames"] == len(data) and rows["all"]["both_pedals"] == 0.0
    assert 0.0 <= rows["all"]["pedal_mae"] < 2.0 and 0.0 <= rows["all"]["pedal_sign_agrees"] <= 1.0
    with pytest.raises(SystemExit):
        clone_errors(["--policy", "no-name-given", "--data", f"expert={expert_data}"])


def test_sac_with_expert_replay_trains_and_resumes_as_if_never_stopped(tmp_path, expert_data, monkeypatch):
    import shutil

    from agents.data.store import load_dataset, write_dataset
    from agents.scripts.train import Trainer, load_checkpoint, train

    data = tmp_path / "data"
    shutil.copytree(expert_data, data)
    # two stages: the resumed run starts a new collector at the checkpoint, where the uninterrupted one does too
    cfg = TrainConfig(algo="sac", seed=4, bc_data=(str(data),), **{**DEMO, "frames": 60, "checkpoint_every": 30,
                                                                     "curriculum": ("car_following",) * 2})
    res = train(cfg, tmp_path / "full", progress=False)
    assert res["frames"] == 60 and res["updates"] == 12  # from the first batch on: 8 of its 16 its own frames
    loss = [float(line.split(",")[1]) for f in (tmp_path / "full" / "log").rglob("loss_*.csv")
            for line in f.read_text().splitlines()]
    assert len(loss) >= 6 and np.all(np.isfinite(loss))
    real_save = Trainer.save

    def save_and_die(self):
        real_save(self)
        raise _Killed

    monkeypatch.setattr(Trainer, "save", save_and_die)
    with pytest.raises(_Killed):
        train(cfg, tmp_path / "killed", progress=False)
    monkeypatch.undo()
    assert load_checkpoint(tmp_path / "killed" / "checkpoint.pt")["frames"] == 30
    train(cfg, tmp_path / "killed", resume=True, progress=False)
    full, resumed = (load_checkpoint(tmp_path / d / "checkpoint.pt") for d in ("full", "killed"))
    assert (resumed["frames"], resumed["updates"]) == (full["frames"], full["updates"]) == (60, 12)
    for k, v in full["loss"].items():
        assert torch.equal(v, resumed["loss"][k]), k
    for k, v in full["generators"].items():
        assert torch.equal(v, resumed["generators"][k]), k
    # other data under the same path: the resume refuses it, naming the datasets
    ds = load_dataset([str(data)])
    write_dataset(data, ds.transitions[:40].clone(), ds.map, {**ds.manifests[0], "transitions": 40}, overwrite=True)
    with pytest.raises(ValueError, match=re.escape(f"the expert datasets {[str(data)]} changed")):
        train(cfg, tmp_path / "killed", resume=True, progress=False)


def test_unicve_with_expert_replay_trains(tmp_path, expert_data):
    from agents.scripts.train import train

    cfg = TrainConfig(algo="unicve", seed=6, bc_data=(str(expert_data),), world_model=_tiny_world_model(
        tmp_path / "wm.pt"), **{**DEMO, "frames": 60, "checkpoint_every": 60})
    res = train(cfg, tmp_path / "run", progress=False)
    assert res["frames"] == 60 and res["updates"] == 12
    logged = {f.stem: [float(line.split(",")[1]) for line in f.read_text().splitlines()]
              for f in (tmp_path / "run" / "log").rglob("*.csv") if f.stem in ("loss_qvalue", "loss_actor", "q_w_mean")}
    assert sorted(logged) == ["loss_actor", "loss_qvalue", "q_w_mean"]
    assert all(v and np.all(np.isfinite(v)) for v in logged.values())


def test_demo_ratio_on_the_command_line():
    from agents.scripts.train import build_parser, config_from_args

    a = build_parser().parse_args(["--algo", "sac", "--out", "x", "--bc-data", "d", "--demo-ratio", "0.25"])
    assert config_from_args(a).demo_ratio == 0.25


def test_learning_experiments_name_the_demo_ratio_and_refuse_other_settings_results(tmp_path):
    from agents.scripts.learning_experiments import markdown, run_one

    cfg = TrainConfig(algo="sac", bc_data=("d",), demo_ratio=0.5)
    run = tmp_path / "sac_seed0"
    run.mkdir()
    replace(cfg, demo_ratio=0.0).save(run / "config.json")
    (run / "result.json").write_text("{}")
    with pytest.raises(ValueError, match=r"holds a finished run with other settings \(demo_ratio\)"):
        run_one(cfg, run)
    cfg.save(run / "config.json")
    assert run_one(cfg, run) == {}
    out = {"task": "car_following", "expert_frames": 10, "warm_start_frames": 5, "own_frames": 5,
           "test_seeds": [1, 2], "summary": [], "demo_ratio": 0.5}
    assert "Expert replay: 0.5 of every SAC and UniCVE update batch" in markdown(out)


def test_async_backend_collects_with_two_processes_and_learns(tmp_path):
    """``--backend async``: two one-environment collectors in their own processes feed the learner."""
    from agents.scripts.train import train

    cfg = TrainConfig(algo="sac", seed=4, workers=2, backend="async", **SMALL)
    res = train(cfg, tmp_path / "run", progress=False)
    assert res["frames"] == 240 and res["updates"] > 0
    assert res["collection"]["backend"] == "async" and res["collection"]["worker_frames"] is None
    losses = [float(line.split(",")[1]) for f in (tmp_path / "run" / "log").rglob("*loss_qvalue*.csv")
              for line in f.read_text().splitlines()]
    assert losses and np.all(np.isfinite(losses))
