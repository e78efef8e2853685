"""Shared by the task test files: one task and one environment per name, and dm_env's conformance tests.

An environment compiles its model once (about a second, more with pedestrians), so each test file keeps
one per task; re-seeding its random state gives the episode a fresh environment with that seed would.
"""

from __future__ import annotations

import unittest
from typing import Any

import numpy as np
from dm_env import test_utils

import tasks
from unicve_sim.env import DrivingEnvironment


class TaskEnvs:
    """Tasks built once per name (with ``options[name]``) and one shared environment per task."""

    def __init__(self, options: dict[str, dict[str, Any]] | None = None):
        self.options = options or {}
        self.tasks: dict[str, Any] = {}
        self.envs: dict[str, DrivingEnvironment] = {}

    def task(self, name: str):
        if name not in self.tasks:
            self.tasks[name] = tasks.make_task(name, **self.options.get(name, {}))
        return self.tasks[name]

    def fresh(self, name: str, seed: int) -> DrivingEnvironment:
        return DrivingEnvironment(self.task(name), random_state=seed, strip_singleton_obs_buffer_dim=True)

    def env(self, name: str, seed: int) -> DrivingEnvironment:
        if name not in self.envs:
            self.envs[name] = self.fresh(name, seed)
        env = self.envs[name]
        env.random_state.seed(seed)
        return env

    def conformance(self, steps: int = 10) -> type:
        """A mixin running dm_env's conformance tests on ``TASK`` (set by the test class). Only the
        fresh-environment test gets a new environment; the others reset first and share this cache's."""
        envs = self

        class Conformance(test_utils.EnvironmentTestMixin):
            TASK = ""
            FRESH = "test_step_on_fresh_environment"

            def make_object_under_test(self):
                if self._testMethodName == self.FRESH:
                    return envs.fresh(self.TASK, 3)
                return envs.env(self.TASK, 3)

            def tearDown(self):
                if self._testMethodName == self.FRESH:
                    super().tearDown()
                else:
                    unittest.TestCase.tearDown(self)  # the shared environment stays open

            def make_action_sequence(self):
                rng = np.random.default_rng(0)
                for _ in range(steps):
                    yield np.array([rng.uniform(0, 1), rng.uniform(0, 0.3), rng.uniform(-0.3, 0.3)])

        return Conformance


def expert_steps(name: str, seed: int, steps: int):
    """The expert driving task ``name`` from ``reset``: yields (env, timestep) after each of ``steps`` steps,
    then closes the environment."""
    from agents.drivers import make_driver

    env = tasks.load(name, seed=seed)
    drv = make_driver("expert")
    ts = env.reset()
    drv.reset(env)
    try:
        for _ in range(steps):
            ts = env.step(drv.act(ts))
            yield env, ts
    finally:
        env.close()
