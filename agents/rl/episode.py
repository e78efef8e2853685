"""One learning episode over a task: the dm_env, the unified reward and the training episode rules.

Both doors to the simulator for learners, the torchrl environment (:mod:`agents.rl.envs`) and the
gymnasium one (:mod:`agents.rl.gym_env`), step a :class:`DrivingEpisode`, so they give the same
observations, rewards and endings for the same seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.rl.reward import TERM_NAMES, RewardConfig, UnifiedReward, infraction_counts
from unicve_sim.constants import CONTROL_TIMESTEP
from unicve_sim.metrics.infractions import InfractionType
from unicve_sim.road.signals import AMBER, RED

_COLLISIONS = (InfractionType.COLLISION_VEHICLE, InfractionType.COLLISION_STATIC, InfractionType.COLLISION_PEDESTRIAN)
#: observables whose values the tasks keep in [0, 1] (their dm_env specs carry no bounds)
UNIT_RANGE = ("bev",)
#: statuses of the route monitor that end an episode for good (the others are truncations)
TERMINAL_STATUSES = ("completed", "deviated")


def observation_bounds(dm_spec) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Lower and upper bounds of a dm_env observation spec (unbounded: -inf, inf), for both doors."""
    if hasattr(dm_spec, "minimum") and hasattr(dm_spec, "maximum"):
        return (np.broadcast_to(dm_spec.minimum, dm_spec.shape).astype(np.float32),
                np.broadcast_to(dm_spec.maximum, dm_spec.shape).astype(np.float32))
    if dm_spec.name in UNIT_RANGE:
        return 0.0, 1.0
    return -np.inf, np.inf


@dataclass(frozen=True)
class EpisodeConfig:
    """How a training episode ends on top of the leaderboard's rules (timeout, blocked, deviation).

    ``stall_s``: truncate after this long below 0.1 m/s with no red or amber signal within
    ``stall_signal_m`` ahead (a wait nobody asked for: a deadlock costs training frames; no expert episode
    of the reward ranking stalled on the scenario tasks); inf turns it off. ``max_steps``: truncate after this many steps (None: no limit).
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


class StallClock:
    """How long the bus has stood (below 0.1 m/s) with no red or amber signal within ``signal_m`` ahead:
    the wait nobody asked for, shared by the training episodes and the recorder's step cap."""

    def __init__(self, stall_s: float, signal_m: float):
        self.stall_s = float(stall_s)
        self.signal_m = float(signal_m)
        self.reset()

    def reset(self) -> None:
        self.stalled_s = 0.0

    def update(self, task) -> bool:
        """Advance by one control step; True once the bus has stalled for ``stall_s``."""
        w = task.world
        dist, state = task.next_stop_line(w)
        held = state in (RED, AMBER) and dist <= self.signal_m
        self.stalled_s = self.stalled_s + CONTROL_TIMESTEP if (abs(w.ego_speed) < 0.1 and not held) else 0.0
        return self.stalled_s >= self.stall_s - 1e-9


class EpisodeEnd:
    """Decides, after every step, whether the episode ends and how: (terminated, truncated, reason)."""

    def __init__(self, config: EpisodeConfig):
        self.config = config
        self._stall = StallClock(config.stall_s, config.stall_signal_m)

    def reset(self, task) -> None:
        self._steps = 0
        self._stall.reset()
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
            return status in TERMINAL_STATUSES, status not in TERMINAL_STATUSES, status
        n = self._n_collisions(task)
        hit, self._collisions = n > self._collisions, n
        if cfg.end_on_collision and hit:
            mon.stop()
            return True, False, "collision"
        if self._stall.update(task):
            mon.stop()
            return False, True, "stalled"
        if cfg.max_steps is not None and self._steps >= cfg.max_steps:
            mon.stop()
            return False, True, "max_steps"
        return False, False, "running"


@dataclass
class StepResult:
    timestep: Any  # the dm_env TimeStep
    terms: dict[str, float]  # TERM_NAMES and "reward"
    terminated: bool
    truncated: bool
    reason: str  # "running", or why the episode ended


class DrivingEpisode:
    """``tasks.load(task, seed, sensors=..., **task_options)`` stepped with the unified reward and the
    episode rules. ``reset(seed)`` with a seed starts the episode a fresh environment with that seed
    starts; without, the random stream goes on. After the last step, ``record`` holds the episode's
    leaderboard record (RC, DS, infractions) with the return of each term in its meta.

    The per-step interaction profiles (THW, TTI, ... for the plots of ``unicve-sim run``) are off
    unless ``task_options`` asks for them: a learner never reads them and they cost about a seventh
    of a route step (``bench/bench_route.py``, profiles on and off)."""

    def __init__(self, task: str = "bus_route", seed: int = 0, sensors: tuple[str, ...] | str = (),
                 reward: RewardConfig | None = None, episode: EpisodeConfig | None = None,
                 task_options: dict[str, Any] | None = None, reward_fn: UnifiedReward | None = None):
        import tasks

        if reward is not None and not isinstance(reward, RewardConfig):
            raise ValueError(f"reward must be a RewardConfig, got {reward!r}")
        if episode is not None and not isinstance(episode, EpisodeConfig):
            raise ValueError(f"episode must be an EpisodeConfig, got {episode!r}")
        self.task_name = task
        options = {"record_profiles": False, **(task_options or {})}
        self.env = tasks.load(task, seed=seed, sensors=sensors, **options)
        self.reward_fn = reward_fn if reward_fn is not None else UnifiedReward(reward)
        self.ending = EpisodeEnd(episode or EpisodeConfig())
        self.index = -1
        self.timestep = None
        self.record = None
        self.end_reason = ""
        self._return: dict[str, float] = {}

    @property
    def task(self):
        return self.env.task

    def reset(self, seed: int | None = None):
        ts = self.env.reset(seed=seed)
        self.reward_fn.reset(self.env)
        self.ending.reset(self.env.task)
        self.index += 1
        self.timestep = ts
        self.record = None
        self.end_reason = ""
        self._return = {t: 0.0 for t in TERM_NAMES}
        return ts

    def step(self, action: np.ndarray) -> StepResult:
        if self.timestep is None or self.end_reason:
            raise RuntimeError("DrivingEpisode.step needs a reset first (and after every episode end)")
        ts = self.env.step(action)
        self.timestep = ts
        terms = self.reward_fn.step(self.env, action)
        terminated, truncated, reason = self.ending.update(self.env.task)
        if ts.last() and not (terminated or truncated):  # the dm_env ended for a reason of its own
            truncated, reason = True, "time_limit"
        for t in TERM_NAMES:
            self._return[t] += terms[t]
        if terminated or truncated:
            self.end_reason = reason
            self.record = self.env.task.episode_record(
                {"task": self.task_name, "end_reason": reason, "episode": self.index,
                 "return": {**self._return, "reward": sum(self._return.values())}})
            if not ts.last():
                self.env._reset_next_step = True  # the route was ended by the episode rules
        return StepResult(ts, terms, terminated, truncated, reason)

    def close(self) -> None:
        """Free the simulator (idempotent)."""
        if self.env is not None:
            self.env.close()
            self.env = None


__all__ = ["TERMINAL_STATUSES", "UNIT_RANGE", "DrivingEpisode", "EpisodeConfig", "EpisodeEnd", "StallClock",
           "StepResult", "observation_bounds"]
