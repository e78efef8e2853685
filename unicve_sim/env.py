"""The environment class every task runs in: a composer.Environment that steps physics in chunks.

composer calls Python hooks around every physics substep; at 5 ms physics and 10 Hz control that is
20 rounds of hooks a step, which cost several times the physics itself. Here the substep hooks run once
per chunk of ``substep_chunk`` physics steps (default 5 = 25 ms, four times a control step) and MuJoCo
integrates the chunk in C. What runs per chunk: the bus's governor and drag forces, contact checks for
collisions, video frames. A collision of a 5 t bus leaves contact for far longer than 25 ms, so no
contact event is missed (tests check it).

Actors at rest sleep (see `unicve_sim.sleep`): before each chunk the trees whose controls or spring
anchors moved are woken, so a parked car costs nothing until something drives it or hits it.
"""

from __future__ import annotations

import logging

import dm_env
import numpy as np
from dm_control import composer
from dm_control.rl import control

from unicve_sim.constants import N_SUBSTEPS
from unicve_sim.sleep import SleepConfig, TreeSleep

DEFAULT_CHUNK = 5


class DrivingEnvironment(composer.Environment):
    def __init__(self, task, *, substep_chunk: int = DEFAULT_CHUNK, sleep: SleepConfig | None = None,
                 **kwargs):
        sleep = SleepConfig() if sleep is None else sleep
        if not isinstance(substep_chunk, int) or substep_chunk < 1 or N_SUBSTEPS % substep_chunk:
            raise ValueError(f"substep_chunk must divide {N_SUBSTEPS} substeps, got {substep_chunk!r}")
        if not isinstance(sleep, SleepConfig):
            raise ValueError(f"sleep must be a SleepConfig, got {sleep!r}")
        self._chunk = substep_chunk
        self._sleep_config = sleep
        self._sleep: TreeSleep | None = None
        # The MJCF is fixed per task: episodes vary through physics state (poses, parked actors),
        # so the model compiles once instead of at every reset.
        kwargs.setdefault("recompile_mjcf_every_episode", False)
        super().__init__(task, **kwargs)

    def reset(self, seed: int | None = None):
        """Start an episode; with ``seed`` the episode is the one a fresh ``tasks.load(name, seed=seed)``
        would start (the random state is reseeded in place, the compiled model is kept)."""
        if seed is not None:
            self.reseed(seed)
        return super().reset()

    def reseed(self, seed: int) -> None:
        """Reseed the random state every episode draws from (its object stays the same)."""
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2 ** 32:
            raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
        self._random_state.seed(int(seed))

    @property
    def substep_chunk(self) -> int:
        return self._chunk

    @property
    def sleep(self) -> TreeSleep:
        """The sleep bookkeeping of the current compiled model (built on first use)."""
        physics = self._physics
        if self._sleep is None or not self._sleep.bound_to(physics):
            never = getattr(self._task, "never_sleep_bodies", None)
            bodies = tuple(never(physics)) if never else ()
            self._sleep = TreeSleep(physics.model.ptr, physics.data.ptr, self._sleep_config, bodies)
        return self._sleep

    def step(self, action):
        if self._reset_next_step:
            self._reset_next_step = False
            return self.reset()
        hooks, physics, proxy, rs = self._hooks, self._physics, self._physics_proxy, self._random_state
        hooks.before_step(proxy, action, rs)
        updater = self._observation_updater
        updater.prepare_for_next_control_step()
        sleep = self.sleep
        try:
            for _ in range(self._n_sub_steps // self._chunk):
                hooks.before_substep(proxy, action, rs)
                sleep.wake_changed()
                physics.step(self._chunk)
                hooks.after_substep(proxy, rs)
            self._advance_updater_clock(self._n_sub_steps - 1)
            divergent = False
        except control.PhysicsError as e:
            if not self._raise_exception_on_physics_error:
                logging.warning(e)
                divergent = True
            else:
                raise
        hooks.after_step(proxy, rs)
        updater.update()
        if not divergent:
            reward = self._task.get_reward(proxy)
            discount = self._task.get_discount(proxy)
            terminating = self._task.should_terminate_episode(proxy) or physics.time() >= self._time_limit
        else:
            reward, discount, terminating = 0.0, 0.0, True
        obs = updater.get_observation()
        if not terminating:
            return dm_env.TimeStep(dm_env.StepType.MID, reward, discount, obs)
        self._reset_next_step = True
        return dm_env.TimeStep(dm_env.StepType.LAST, reward, discount, obs)

    def _advance_updater_clock(self, n: int) -> None:
        """The observation updater counts physics steps; skip the substeps where nothing is scheduled."""
        updater = self._observation_updater
        counter = updater._step_counter
        due = any(e.update_schedule and e.update_schedule[0][0] <= counter + n for e in updater._enabled_list)
        if due:  # an observable asked for sub-step updates: let the updater run them
            for _ in range(n):
                updater.update()
        else:
            updater._step_counter = counter + n
