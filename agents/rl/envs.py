"""torchrl environments over the project's tasks: ``UnicveEnv("bus_route", seed=0)``.

The adapter steps the very ``composer.Environment`` that ``tasks.load`` returns (no second copy of a
scenario) and adds what learning needs on top of it:

* every dm_env observable as a tensordict entry (float32; ``Bounded`` where the task declares bounds);
  the action ``[throttle, brake, steer]`` as a ``Bounded`` spec; reward of shape (1,);
* the unified reward of :mod:`agents.rl.reward`, its four terms under ``("reward_terms", name)``;
* ``terminated`` (route completed, deviated, or a collision when ``end_on_collision``) apart from
  ``truncated`` (the leaderboard's timeout and blocked rules, a stall without cause, a step limit), so a
  value target bootstraps through a truncation and not through a crash;
* seeding through ``set_seed``: the next reset starts the episode a fresh ``tasks.load(name, seed)``
  starts; later resets continue that random stream (reproducible from the seed).

``DriverPolicy`` lets a project driver (expert, baselines) act inside ``env.rollout`` and collectors,
e.g. to record demonstrations or to rank drivers by return.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from agents.rl.reward import TERM_NAMES, RewardConfig, UnifiedReward, infraction_counts
from unicve_sim.actions import ACTION_HIGH, ACTION_LOW
from unicve_sim.constants import CONTROL_TIMESTEP
from unicve_sim.metrics.infractions import InfractionType
from unicve_sim.road.signals import AMBER, RED

_COLLISIONS = (InfractionType.COLLISION_VEHICLE, InfractionType.COLLISION_STATIC, InfractionType.COLLISION_PEDESTRIAN)
#: observables whose values the tasks keep in [0, 1]
_UNIT_RANGE = ("bev",)


@dataclass(frozen=True)
class EpisodeConfig:
    """How a training episode ends on top of the leaderboard's rules (timeout, blocked, deviation).

    ``stall_s``: truncate after this long below 0.1 m/s with no red or amber signal within
    ``stall_signal_m`` ahead (a wait nobody asked for; the expert's longest legitimate wait on the route
    is ~15 s); inf turns it off. ``max_steps``: truncate after this many steps (None: no limit).
    """

    end_on_collision: bool = True
    stall_s: float = 40.0
    stall_signal_m: float = 60.0
    max_steps: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.end_on_collision, bool):
            raise ValueError(f"EpisodeConfig.end_on_collision must be a bool, got {self.end_on_collision!r}")
        for name in ("stall_s", "stall_signal_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v <= 0:
                raise ValueError(f"EpisodeConfig.{name} must be > 0 (inf allowed), got {v!r}")
        m = self.max_steps
        if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
            raise ValueError(f"EpisodeConfig.max_steps must be None or an int >= 1, got {m!r}")


class EpisodeEnd:
    """Decides, after every step, whether the episode ends and how (terminated / truncated, reason)."""

    def __init__(self, config: EpisodeConfig):
        self.config = config

    def reset(self, task) -> None:
        self._steps = 0
        self._stalled_s = 0.0
        self._collisions = self._n_collisions(task)

    @staticmethod
    def _n_collisions(task) -> int:
        counts = infraction_counts(task)
        return sum(counts.get(t, 0) for t in _COLLISIONS)

    def update(self, task) -> tuple[bool, bool, str]:
        cfg = self.config
        self._steps += 1
        mon = task.monitor
        if mon.done:
            status = mon.status.value
            return status in ("completed", "deviated"), status not in ("completed", "deviated"), status
        n = self._n_collisions(task)
        hit, self._collisions = n > self._collisions, n
        if cfg.end_on_collision and hit:
            mon.stop()
            return True, False, "collision"
        w = task.world
        dist, state = task.next_stop_line(w)
        held = state in (RED, AMBER) and dist <= cfg.stall_signal_m
        self._stalled_s = self._stalled_s + CONTROL_TIMESTEP if (abs(w.ego_speed) < 0.1 and not held) else 0.0
        if self._stalled_s >= cfg.stall_s:
            mon.stop()
            return False, True, "stalled"
        if cfg.max_steps is not None and self._steps >= cfg.max_steps:
            mon.stop()
            return False, True, "max_steps"
        return False, False, "running"


def _obs_spec(dm_spec) -> Bounded | Unbounded:
    shape = torch.Size(dm_spec.shape)
    if hasattr(dm_spec, "minimum") and hasattr(dm_spec, "maximum"):
        lo = np.broadcast_to(dm_spec.minimum, dm_spec.shape).astype(np.float32)
        hi = np.broadcast_to(dm_spec.maximum, dm_spec.shape).astype(np.float32)
        return Bounded(torch.as_tensor(lo), torch.as_tensor(hi), shape=shape, dtype=torch.float32)
    if dm_spec.name in _UNIT_RANGE:
        return Bounded(0.0, 1.0, shape=shape, dtype=torch.float32)
    return Unbounded(shape=shape, dtype=torch.float32)


class UnicveEnv(EnvBase):
    """A torchrl environment over ``tasks.load(task, seed, sensors=..., **task_options)``."""

    batch_locked = True

    def __init__(self, task: str = "bus_route", seed: int = 0, sensors: tuple[str, ...] | str = (),
                 reward: RewardConfig | None = None, episode: EpisodeConfig | None = None,
                 task_options: dict[str, Any] | None = None, reward_fn: UnifiedReward | None = None,
                 device: str | torch.device = "cpu"):
        import tasks

        super().__init__(device=device, batch_size=torch.Size([]))
        if reward is not None and not isinstance(reward, RewardConfig):
            raise ValueError(f"reward must be a RewardConfig, got {reward!r}")
        if episode is not None and not isinstance(episode, EpisodeConfig):
            raise ValueError(f"episode must be an EpisodeConfig, got {episode!r}")
        self.task_name = task
        self.dm_env = tasks.load(task, seed=seed, sensors=sensors, **(task_options or {}))
        self.reward_fn = reward_fn if reward_fn is not None else UnifiedReward(reward)
        self.episode = EpisodeEnd(episode or EpisodeConfig())
        self._next_seed: int | None = int(seed)
        self.episode_index = -1
        self.last_timestep = None
        self.last_record = None  # the EpisodeRecord of the last finished episode
        self.last_end_reason = ""
        self._obs_keys = tuple(self.dm_env.observation_spec())
        self._make_specs()

    @property
    def task(self):
        return self.dm_env.task

    def _make_specs(self) -> None:
        obs = {k: _obs_spec(s) for k, s in self.dm_env.observation_spec().items()}
        obs["reward_terms"] = Composite({t: Unbounded(shape=(1,), dtype=torch.float32) for t in TERM_NAMES})
        self.observation_spec = Composite(obs)
        self.action_spec = Bounded(torch.tensor(ACTION_LOW, dtype=torch.float32),
                                   torch.tensor(ACTION_HIGH, dtype=torch.float32), shape=(3,), dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite(done=Categorical(2, shape=(1,), dtype=torch.bool),
                                   terminated=Categorical(2, shape=(1,), dtype=torch.bool),
                                   truncated=Categorical(2, shape=(1,), dtype=torch.bool))

    def _observation(self, ts) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.asarray(ts.observation[k], dtype=np.float32).copy()) for k in self._obs_keys}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        seed, self._next_seed = self._next_seed, None
        ts = self.dm_env.reset(seed=seed)
        task = self.dm_env.task
        self.reward_fn.reset(self.dm_env)
        self.episode.reset(task)
        self.episode_index += 1
        self.last_timestep = ts
        self._return = {t: 0.0 for t in TERM_NAMES}
        out = self._observation(ts)
        out["reward_terms"] = {t: torch.zeros(1) for t in TERM_NAMES}
        false = torch.zeros(1, dtype=torch.bool)
        out.update(done=false, terminated=false.clone(), truncated=false.clone())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy().astype(np.float64)
        ts = self.dm_env.step(action)
        self.last_timestep = ts
        terms = self.reward_fn.step(self.dm_env, action)
        terminated, truncated, reason = self.episode.update(self.dm_env.task)
        if ts.last() and not (terminated or truncated):  # the dm_env ended for a reason of its own
            truncated, reason = True, "time_limit"
        for t in TERM_NAMES:
            self._return[t] += terms[t]
        if terminated or truncated:
            self.last_end_reason = reason
            self.last_record = self.dm_env.task.episode_record(
                {"task": self.task_name, "end_reason": reason, "episode": self.episode_index,
                 "return": {**self._return, "reward": sum(self._return.values())}})
            if not ts.last():
                self.dm_env._reset_next_step = True  # the route was ended by the episode rules
        out = self._observation(ts)
        out["reward_terms"] = {t: torch.tensor([terms[t]], dtype=torch.float32) for t in TERM_NAMES}
        out["reward"] = torch.tensor([terms["reward"]], dtype=torch.float32)
        out["terminated"] = torch.tensor([terminated])
        out["truncated"] = torch.tensor([truncated])
        out["done"] = torch.tensor([terminated or truncated])
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            return
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2 ** 32:
            raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
        self._next_seed = int(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        try:
            self.dm_env.close()
        finally:
            super().close(raise_if_closed=raise_if_closed)


class DriverPolicy:
    """A project driver (``agents.drivers.make_driver``) as a rollout policy of one :class:`UnicveEnv`."""

    def __init__(self, driver, env: UnicveEnv):
        self.driver = driver
        self.env = env
        self._episode = None

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        env = self.env
        if env.episode_index != self._episode:
            self.driver.reset(env.dm_env)
            self._episode = env.episode_index
        action = np.asarray(self.driver.act(env.last_timestep), dtype=np.float32)
        tensordict.set("action", torch.from_numpy(action))
        return tensordict


def make_env(task: str = "bus_route", seed: int = 0, **kwargs: Any) -> UnicveEnv:
    """``UnicveEnv`` with ``torch.set_num_threads(1)`` (one simulator per core: threads only contend)."""
    torch.set_num_threads(1)
    return UnicveEnv(task, seed=seed, **kwargs)


__all__ = ["DriverPolicy", "EpisodeConfig", "EpisodeEnd", "UnicveEnv", "make_env"]
