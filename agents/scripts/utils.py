"""Pieces the training script composes (torchrl's sota-implementations split: script + utils + config)."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from agents.rl.episode import EpisodeConfig
from agents.rl.modules import NetworkConfig, make_actor, make_qvalue
from agents.rl.reward import RewardConfig
from agents.scripts.config import TRAIN_SEED_STRIDE, TrainConfig

CHECKPOINT = "checkpoint.pt"
POLICY = "policy.pt"


def env_kwargs(cfg: TrainConfig, task: str, training: bool = True) -> dict[str, Any]:
    reward = RewardConfig().without(*cfg.reward_without) if cfg.reward_without else RewardConfig()
    episode = EpisodeConfig(max_steps=cfg.max_episode_steps) if training else EpisodeConfig()
    return {"task": task, "sensors": cfg.sensors(), "reward": reward, "episode": episode, "bev_pool": cfg.bev_pool,
            "intention_obs": cfg.intention_obs, "with_scene": cfg.effective_blend > 0}


def train_seed(cfg: TrainConfig, stage: int) -> int:
    """The first training-environment seed of a collector: from the run's seed and the stage."""
    return cfg.seed * TRAIN_SEED_STRIDE + stage * 1000


def make_train_env(cfg: TrainConfig, task: str, stage: int):
    """One environment, or ``ParallelEnv(workers)``, seeded from the run's seed and the stage."""
    from agents.rl.envs import make_env, parallel_env

    kwargs = env_kwargs(cfg, task)
    env = parallel_env(cfg.workers, **kwargs) if cfg.workers > 1 else make_env(**kwargs)
    env.set_seed(train_seed(cfg, stage))
    return env


def make_networks(cfg: TrainConfig, action_spec):
    actor = make_actor(cfg.network, action_spec)
    qvalue = make_qvalue(cfg.network)
    return actor, qvalue


def init_lazy_modules(cfg: TrainConfig, actor, qvalue) -> None:
    """One forward pass of zeros so every lazy parameter exists before an optimiser or a weight sync sees it."""
    from agents.rl.envs import INTENT_ROWS

    n = cfg.network
    td = TensorDict({"ego_state": torch.zeros(1, 10), "route_ahead": torch.zeros(1, 20),
                     "stop_line_ahead": torch.zeros(1, 4), "actors": torch.zeros(1, 8, 8)}, [1])
    if n.bus_stop:
        td["bus_stop_ahead"] = torch.zeros(1, 4)
    if n.oncoming:
        td["oncoming_ahead"] = torch.zeros(1, 4)
    if n.lead:
        td["lead_ahead"] = torch.zeros(1, 5)
    if n.intention:
        td["pedestrian_intent"] = torch.zeros(1, INTENT_ROWS, 5)
    if n.bev:
        side = 128 // cfg.bev_pool
        td["bev"] = torch.zeros(1, n.bev_channels, side, side, dtype=torch.uint8)
    actor(td)
    td["action"] = torch.zeros(1, 3)
    qvalue(td)


def make_loss(cfg: TrainConfig, actor, qvalue, action_spec):
    """torchrl's SACLoss; with ``blend > 0`` its critic target blends in the world model's Q_w."""
    from torchrl.objectives import SoftUpdate, ValueEstimators

    target_entropy = "auto" if cfg.target_entropy is None else float(cfg.target_entropy)
    if cfg.effective_blend > 0:
        from agents.rl.objectives import JTPWMSACLoss, WorldModelReturn

        loss = JTPWMSACLoss(actor, qvalue, world_return=WorldModelReturn.load(cfg.world_model, cfg.wm_horizon,
                                                                              cfg.gamma),
                            blend=cfg.effective_blend, num_qvalue_nets=2, loss_function="l2",
                            alpha_init=cfg.alpha_init, action_spec=action_spec, target_entropy=target_entropy)
    else:
        from torchrl.objectives import SACLoss

        loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=cfg.alpha_init,
                       action_spec=action_spec, target_entropy=target_entropy)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
    return loss, SoftUpdate(loss, tau=cfg.tau)


def make_optimisers(cfg: TrainConfig, loss) -> dict[str, torch.optim.Optimizer]:
    return {"actor": torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=cfg.lr),
            "critic": torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), lr=cfg.lr),
            "alpha": torch.optim.Adam([loss.log_alpha], lr=cfg.lr)}


def bc_dataset(paths: tuple[str, ...], keys: list[str], ds=None) -> TensorDict:
    """Observations and the expert's clean actions of recorded datasets (``unicve-sim data collect``);
    ``ds``: those datasets already loaded (:func:`agents.data.store.load_dataset`)."""
    if ds is None:
        from agents.data.store import load_dataset

        ds = load_dataset(list(paths))
    tr = ds.transitions
    missing = [k for k in keys if ("observation", k) not in tr.keys(include_nested=True)]
    if missing:
        raise ValueError(f"datasets {list(paths)} lack the observations {missing} the policy reads")
    out = TensorDict({k: tr["observation", k].float() for k in keys}, batch_size=tr.batch_size)
    out["expert_action"] = tr["expert_action"].float()
    return out


#: below this speed (m/s) a frame whose teacher drives on (throttle > brake) is the bus starting
STARTING_SPEED = 1.0


def starting_frames(speed: torch.Tensor, pedal: torch.Tensor) -> torch.Tensor:
    """Frames where the bus stands or creeps and the teacher's pedal ``throttle - brake`` drives on: the
    moment a stop ends (a light turns green, the oncoming car has passed, the passenger is aboard). Why they
    get their own name: a stop gives one or two of them against hundreds of standing frames, so a clone
    learns to stay."""
    return (speed.abs() < STARTING_SPEED) & (pedal > 0)


def bc_sample_weights(data: TensorDict, start_weight: float) -> torch.Tensor | None:
    """Per-frame sampling weights of BC data: ``start_weight`` for :func:`starting_frames`, 1 elsewhere;
    None (uniform) at weight 1."""
    if start_weight == 1.0:
        return None
    a = data["expert_action"]
    w = torch.ones(len(data))
    w[starting_frames(data["ego_state"][:, 0], a[:, 0] - a[:, 1])] = start_weight
    return w


def expert_replay(cfg: TrainConfig, ds) -> TensorDict:
    """The transitions of the loaded expert datasets ``ds`` with the keys, dtypes, reward and episode
    ends this run's training environment gives (:mod:`agents.rl.expert_replay`)."""
    from agents.rl.expert_replay import expert_transitions

    kw = env_kwargs(cfg, cfg.tasks[0])
    return expert_transitions(ds, cfg.network.in_keys(), reward_without=cfg.reward_without, bev_pool=kw["bev_pool"],
                              world_model=kw["with_scene"], end_on_collision=kw["episode"].end_on_collision)


def bc_loss(actor, batch: TensorDict, steer_beta: float = 0.0) -> torch.Tensor:
    """The behaviour-cloning loss on a batch of recorded data: MSE between the actor's deterministic
    action and the expert's; for a ``pedal_bins`` actor the negative log-likelihood of the expert's
    action (cross-entropy of its pedal's two-hot bins plus the Gaussian NLL of its steer), each frame's
    steer term weighted by its detached variance to the power ``steer_beta`` (beta-NLL, Seitzer et al.
    2022: 0 is the plain NLL, whose 1/variance gradients let a well-fitted steer outweigh the pedal in
    the shared encoder; 1 gives the steer mean the gradient of a squared error)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = actor(batch.exclude("expert_action").clone(False))
    target = batch["expert_action"]
    if "pedal_logits" not in out.keys():
        return torch.nn.functional.mse_loss(out["action"], target)
    from agents.rl.modules import pedal_bin_centres, two_hot

    logits = out["pedal_logits"]
    bins = two_hot(target[..., 0] - target[..., 1], pedal_bin_centres(logits.shape[-1]).to(logits))
    pedal_nll = torch.nn.functional.cross_entropy(logits, bins)  # probability targets: the two-hot bins
    var = out["steer_scale"][..., 0] ** 2
    steer_nll = torch.nn.functional.gaussian_nll_loss(out["action"][..., 2], target[..., 2], var, full=True,
                                                      reduction="none")
    if steer_beta:
        steer_nll = steer_nll * var.detach() ** steer_beta
    return pedal_nll + steer_nll.mean()


def bc_step(actor, opt: torch.optim.Optimizer, batch: TensorDict, steer_beta: float = 0.0) -> float:
    """One behaviour-cloning step (:func:`bc_loss`)."""
    loss = bc_loss(actor, batch, steer_beta)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return float(loss.detach())


def rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    return {"torch": torch.get_rng_state(), "numpy_keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "numpy_pos": int(np_state[2])}


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(("MT19937", state["numpy_keys"].numpy().astype(np.uint32), state["numpy_pos"], 0, 0.0))


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """torch.save into a temporary file, fsync, rename: a reader sees the old file or the new one."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        torch.save(payload, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict[str, Any]:
    """A checkpoint or policy file, weights only; a missing, truncated or foreign file names itself."""
    from unicve_sim.io import read_torch

    return read_torch(path, "checkpoint")


def policy_payload(cfg: TrainConfig, actor, frames: int, metrics: dict[str, float]) -> dict[str, Any]:
    """What a driver needs to act: the actor's weights, its network config, observation settings."""
    return {"kind": "unicve-sim policy", "algo": cfg.algo, "network": cfg.network.to_dict(),
            "bev_pool": cfg.bev_pool, "intention_obs": cfg.intention_obs or "", "frames": frames,
            "tasks": list(cfg.tasks), "seed": cfg.seed, "actor": actor.state_dict(),
            "metrics": {k: float(v) for k, v in metrics.items() if isinstance(v, (int, float)) and math.isfinite(v)}}


def load_policy(path: str | Path):
    """(actor, payload) from a policy file (or a training checkpoint), weights only."""
    from agents.rl.envs import action_spec

    payload = load_checkpoint(Path(path))
    if payload.get("kind") == "unicve-sim checkpoint":
        payload = payload["policy"]
    if payload.get("kind") != "unicve-sim policy":
        raise ValueError(f"{path} is not a unicve-sim policy (kind {payload.get('kind')!r})")
    actor = make_actor(NetworkConfig(**payload["network"]), action_spec())
    actor.load_state_dict(payload["actor"])
    actor.eval()
    return actor, payload


__all__ = ["CHECKPOINT", "POLICY", "STARTING_SPEED", "bc_dataset", "bc_loss", "bc_sample_weights", "bc_step", "env_kwargs", "expert_replay",
           "init_lazy_modules", "load_checkpoint", "load_policy", "make_loss", "make_networks", "make_optimisers",
           "make_train_env", "policy_payload", "rng_state", "save_checkpoint", "set_rng_state", "starting_frames",
           "train_seed"]
