"""The gymnasium door: ``gymnasium.make("unicve_sim/BusRoute-v0")`` after ``import unicve_sim.gym``.

The same :class:`agents.rl.episode.DrivingEpisode` as the torchrl environment steps underneath, so a
Stable-Baselines3 or highway-env user gets the same observations, unified reward and episode endings.
Observations are a ``Dict`` of float32 ``Box`` es (one per task observable); ``info`` carries the reward
terms every step and, at the end, the episode's leaderboard result. ``render_mode="rgb_array"`` renders
the chase camera.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agents.rl.episode import DrivingEpisode, EpisodeConfig, observation_bounds
from agents.rl.reward import TERM_NAMES, RewardConfig
from unicve_sim.actions import ACTION_HIGH, ACTION_LOW

class UnicveGymEnv(gym.Env):
    """A gymnasium environment over one task (arguments as :class:`DrivingEpisode`)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, task: str = "bus_route", sensors: tuple[str, ...] | str = (),
                 reward: RewardConfig | None = None, episode: EpisodeConfig | None = None,
                 task_options: dict[str, Any] | None = None, render_mode: str | None = None,
                 render_size: tuple[int, int] = (360, 640)):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.render_size = tuple(int(x) for x in render_size)
        self.episode = DrivingEpisode(task, seed=0, sensors=sensors, reward=reward, episode=episode,
                                      task_options=task_options)
        dm_specs = self.episode.env.observation_spec()
        boxes = {}
        for k, s in dm_specs.items():
            lo, hi = observation_bounds(s)
            boxes[k] = spaces.Box(low=lo, high=hi, shape=tuple(s.shape), dtype=np.float32)
        self.observation_space = spaces.Dict(boxes)
        self.action_space = spaces.Box(low=np.asarray(ACTION_LOW, np.float32), high=np.asarray(ACTION_HIGH, np.float32),
                                       dtype=np.float32)
        self._keys = tuple(dm_specs)
        self._needs_reset = True

    def _obs(self, ts) -> dict[str, np.ndarray]:
        return {k: np.asarray(ts.observation[k], dtype=np.float32).copy() for k in self._keys}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        ts = self.episode.reset(seed)
        self._needs_reset = False
        return self._obs(ts), {"episode": self.episode.index}

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (and after an episode ends)")
        a = np.asarray(action, dtype=np.float64)
        r = self.episode.step(a)
        info: dict[str, Any] = {"reward_terms": {t: r.terms[t] for t in TERM_NAMES}}
        if r.terminated or r.truncated:
            self._needs_reset = True
            info["end_reason"] = r.reason
            info["result"] = self.episode.record.result.to_dict()
        return self._obs(r.timestep), float(r.terms["reward"]), bool(r.terminated), bool(r.truncated), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from unicve_sim.render.video import VideoConfig, scene_option

        h, w = self.render_size
        return self.episode.env.physics.render(height=h, width=w, camera_id=VideoConfig().camera,
                                               scene_option=scene_option())

    def close(self) -> None:
        self.episode.close()


__all__ = ["UnicveGymEnv"]
