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

import time
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from agents.rl.episode import DrivingEpisode, EpisodeConfig, observation_bounds
from agents.rl.intention import INTENTION_SOURCES, make_intention
from agents.rl.reward import TERM_NAMES, RewardConfig, UnifiedReward
from unicve_sim.actions import ACTION_HIGH, ACTION_LOW

#: rows of the ``pedestrian_intent`` observation, and how far a pedestrian may be to fill one
INTENT_ROWS = 4
INTENT_RANGE_M = 40.0
#: the reward terms then the reward, in the order ``_step`` packs them into one tensor
_REWARD_ENTRIES = (*TERM_NAMES, "reward")


def action_spec() -> Bounded:
    """``[throttle 0..1, brake 0..1, steer -1..1]`` as a torchrl spec."""
    return Bounded(torch.tensor(ACTION_LOW, dtype=torch.float32), torch.tensor(ACTION_HIGH, dtype=torch.float32),
                   shape=(3,), dtype=torch.float32)


def pool_bev(bev: torch.Tensor, pool: int) -> torch.Tensor:
    """(C, H, W) BEV in [0, 1] -> (C, H/pool, W/pool) uint8 cell means (0-255)."""
    pooled = torch.nn.functional.avg_pool2d(bev.unsqueeze(0), pool).squeeze(0)
    return (pooled * 255.0).round().clamp(0, 255).to(torch.uint8)


def intention_rows(task, est) -> torch.Tensor:
    """The INTENT_ROWS nearest pedestrians of an intention estimate in the bus frame:
    [present, x, y, P(pickup), P(yield)] (empty rows zero)."""
    rows = np.zeros((INTENT_ROWS, 5), np.float32)
    if len(est.names):
        x, y, yaw = task.world.ego_pose
        xy = task.route.path.to_world(np.clip(est.s, 0.0, task.route.length), est.d).reshape(-1, 2)
        c, s = np.cos(yaw), np.sin(yaw)
        rel = (xy - (x, y)) @ np.array([[c, -s], [s, c]])
        dist = np.hypot(rel[:, 0], rel[:, 1])
        order = [i for i in np.argsort(dist, kind="stable") if dist[i] <= INTENT_RANGE_M][:INTENT_ROWS]
        for r, i in enumerate(order):
            rows[r] = (1.0, rel[i, 0], rel[i, 1], est.p_pickup[i], est.p_yield[i])
    return torch.from_numpy(rows)


def _obs_spec(dm_spec) -> Bounded | Unbounded:
    shape = torch.Size(dm_spec.shape)
    lo, hi = observation_bounds(dm_spec)
    if np.all(np.isinf(lo)) and np.all(np.isinf(hi)):
        return Unbounded(shape=shape, dtype=torch.float32)
    return Bounded(torch.tensor(np.broadcast_to(lo, shape), dtype=torch.float32),
                   torch.tensor(np.broadcast_to(hi, shape), dtype=torch.float32), shape=shape, dtype=torch.float32)


class UnicveEnv(EnvBase):
    """A torchrl environment over ``tasks.load(task, seed, sensors=..., **task_options)``: the arguments
    are those of :class:`agents.rl.episode.DrivingEpisode`."""

    batch_locked = True

    def __init__(self, task: str = "bus_route", seed: int = 0, sensors: tuple[str, ...] | str = (),
                 reward: RewardConfig | None = None, episode: EpisodeConfig | None = None,
                 task_options: dict[str, Any] | None = None, reward_fn: UnifiedReward | None = None,
                 bev_pool: int = 1, intention_obs: str | None = None, with_scene: bool = False,
                 device: str | torch.device = "cpu"):
        """``bev_pool > 1`` averages the BEV over ``bev_pool`` x ``bev_pool`` cells and hands it out as
        uint8 (0-255; a replay buffer holds 16 x fewer bytes per frame at 4). ``intention_obs``
        ("ground_truth" or "recognised") adds ``pedestrian_intent``: the INTENT_ROWS nearest pedestrians
        near the route, rows [present, x, y (bus frame), P(pickup), P(yield)]. ``with_scene`` adds the world
        model's input window of the step under ``"wm"`` (:mod:`agents.rl.world_inputs`), for the
        world-model critic; a policy does not read it."""
        super().__init__(device=device, batch_size=torch.Size([]))
        if isinstance(bev_pool, bool) or not isinstance(bev_pool, int) or bev_pool < 1:
            raise ValueError(f"bev_pool must be an int >= 1, got {bev_pool!r}")
        if intention_obs not in (None, *INTENTION_SOURCES):
            raise ValueError(f"intention_obs must be None or one of {INTENTION_SOURCES}, got {intention_obs!r}")
        self.episode = DrivingEpisode(task, seed=seed, sensors=sensors, reward=reward, episode=episode,
                                      task_options=task_options, reward_fn=reward_fn)
        self.task_name = task
        self.bev_pool = bev_pool
        self.intention_obs = intention_obs
        rf = self.episode.reward_fn
        self._intent_source = None
        if intention_obs is not None and rf.config.intention != intention_obs:
            self._intent_source = make_intention(intention_obs)
        self._next_seed: int | None = int(seed)
        self._obs_keys = tuple(self.dm_env.observation_spec())
        self._scene = None
        if with_scene:
            from agents.rl.world_inputs import WorldModelInputs

            self._scene = WorldModelInputs(self.task)
        self._make_specs()

    @property
    def dm_env(self):
        return self.episode.env

    @property
    def task(self):
        return self.episode.task

    @property
    def episode_index(self) -> int:
        return self.episode.index

    @property
    def last_timestep(self):
        return self.episode.timestep

    @property
    def last_record(self):
        """The leaderboard record of the last finished episode (None while it runs)."""
        return self.episode.record

    @property
    def last_end_reason(self) -> str:
        return self.episode.end_reason

    def _make_specs(self) -> None:
        obs = {k: _obs_spec(s) for k, s in self.dm_env.observation_spec().items()}
        if "bev" in obs and self.bev_pool > 1:
            c, h, w = obs["bev"].shape
            if h % self.bev_pool or w % self.bev_pool:
                raise ValueError(f"bev_pool={self.bev_pool} does not divide the BEV's {h}x{w} cells")
            obs["bev"] = Bounded(0, 255, shape=(c, h // self.bev_pool, w // self.bev_pool), dtype=torch.uint8)
        if self.intention_obs is not None:
            obs["pedestrian_intent"] = Unbounded(shape=(INTENT_ROWS, 5), dtype=torch.float32)
        if self._scene is not None:
            wm = {}
            for k, (shape, dtype) in self._scene.specs().items():
                if dtype == torch.bool:
                    wm[k] = Categorical(2, shape=shape, dtype=torch.bool)
                elif dtype == torch.int64:
                    wm[k] = Unbounded(shape=shape, dtype=torch.int64)
                else:
                    wm[k] = Unbounded(shape=shape, dtype=dtype)
            obs["wm"] = Composite(wm)
        obs["reward_terms"] = Composite({t: Unbounded(shape=(1,), dtype=torch.float32) for t in TERM_NAMES})
        self.observation_spec = Composite(obs)
        self.action_spec = action_spec()
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite(done=Categorical(2, shape=(1,), dtype=torch.bool),
                                   terminated=Categorical(2, shape=(1,), dtype=torch.bool),
                                   truncated=Categorical(2, shape=(1,), dtype=torch.bool))

    def _observation(self, ts) -> dict[str, torch.Tensor]:
        out = {k: torch.from_numpy(np.asarray(ts.observation[k], dtype=np.float32).copy()) for k in self._obs_keys}
        if "bev" in out and self.bev_pool > 1:
            out["bev"] = pool_bev(out["bev"], self.bev_pool)
        if self.intention_obs is not None:
            est = (self._intent_source.estimate(self.dm_env) if self._intent_source is not None
                   else self.episode.reward_fn.intention_estimate)
            out["pedestrian_intent"] = intention_rows(self.task, est)
        if self._scene is not None:
            out["wm"] = self._scene.step(self.task.world)
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        seed, self._next_seed = self._next_seed, None
        ts = self.episode.reset(seed)
        if self._scene is not None:
            self._scene.reset()
        if self._intent_source is not None:
            self._intent_source.reset(self.dm_env)
        out = self._observation(ts)
        out["reward_terms"] = {t: torch.zeros(1) for t in TERM_NAMES}
        false = torch.zeros(1, dtype=torch.bool)
        out.update(done=false, terminated=false.clone(), truncated=false.clone())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy().astype(np.float64)
        r = self.episode.step(action)
        out = self._observation(r.timestep)
        # one tensor for the terms and the reward, one for the flags, each entry a (1,) view of them
        # (two tensor constructions a step instead of eight; from_numpy costs half of torch.tensor)
        terms = torch.from_numpy(np.array([r.terms[t] for t in _REWARD_ENTRIES], np.float32))
        out["reward_terms"] = {t: terms[i:i + 1] for i, t in enumerate(TERM_NAMES)}
        out["reward"] = terms[-1:]
        flags = torch.from_numpy(np.array([r.terminated, r.truncated, r.terminated or r.truncated]))
        out["terminated"], out["truncated"], out["done"] = flags[0:1], flags[1:2], flags[2:3]
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            return
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2 ** 32:
            raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
        self._next_seed = int(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        try:
            self.episode.close()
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


#: what an observation-only driver (``pure_pursuit``) reads
DRIVER_OBSERVATIONS = ("ego_state", "route_ahead", "stop_line_ahead", "actors")


def observation_driver_action(driver, obs: dict[str, np.ndarray]) -> np.ndarray:
    """An observation-only driver's action (float32) on one environment's observations."""
    from types import SimpleNamespace

    return np.asarray(driver.act(SimpleNamespace(observation=obs)), dtype=np.float32)


class ObservationDriverPolicy:
    """Observation-only drivers (``pure_pursuit``) as a policy over a batch of environments: one driver
    per batch element reads that element's observations, so it runs in ``ParallelEnv`` collectors too.
    A driver's own state (an integrator) is kept per element and reset where ``("is_init")`` or a reset
    of the batch shows a new episode (without an ``InitTracker`` it carries over: fine for throughput)."""

    def __init__(self, driver_name: str, batch: int = 1, observation_keys: tuple[str, ...] = DRIVER_OBSERVATIONS):
        from agents.drivers import make_driver

        self.drivers = [make_driver(driver_name) for _ in range(batch)]
        self.keys = observation_keys

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = tensordict.batch_size.numel()
        if n != len(self.drivers):
            raise ValueError(f"policy built for {len(self.drivers)} environments got a batch of {n}")
        # the entries as (n, ...) arrays: a reshape of each, not of the tensordict (which costs as much as
        # the driver itself)
        bd = tensordict.batch_dims
        if bd == 0:  # one environment, not batched: the entries are its observations as they are
            init = tensordict.get("is_init", None)
            if init is not None and bool(init):
                self.drivers[0].reset(None)
            obs = {k: tensordict.get(k).numpy() for k in self.keys}
            tensordict.set("action", torch.from_numpy(observation_driver_action(self.drivers[0], obs)))
            return tensordict
        obs_all = {}
        for k in self.keys:
            v = tensordict.get(k)
            obs_all[k] = v.reshape(n, *v.shape[bd:]).numpy()
        init = tensordict.get("is_init", None)
        if init is not None:
            init = init.reshape(n).numpy()
        actions = []
        for i, drv in enumerate(self.drivers):
            if init is not None and init[i]:
                drv.reset(None)
            actions.append(observation_driver_action(drv, {k: v[i] for k, v in obs_all.items()}))
        tensordict.set("action", torch.from_numpy(np.stack(actions)).reshape(*tensordict.batch_size, 3))
        return tensordict


def _driver_action_transform_class():
    from torchrl.envs import Transform

    class DriverAction(Transform):
        """An observation-only driver's action written beside the observations as ``driver_action``,
        computed inside the environment's process (a ``ParallelEnv`` worker, where the simulator runs):
        a policy that copies it (:func:`copy_driver_action`) costs the parent nothing, as a batched
        network's forward pass costs it little, where a per-environment Python driver in the parent
        (:class:`ObservationDriverPolicy`, ~1 ms a frame) is serial work between every two steps. The
        driver's state resets with every episode."""

        def __init__(self, driver_name: str, observation_keys: tuple[str, ...] = DRIVER_OBSERVATIONS):
            from agents.drivers import make_driver

            super().__init__(in_keys=list(observation_keys), out_keys=["driver_action"])
            self.driver = make_driver(driver_name)

        def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
            obs = {k: next_tensordict.get(k).numpy() for k in self.in_keys}
            next_tensordict.set("driver_action", torch.from_numpy(observation_driver_action(self.driver, obs)))
            return next_tensordict

        def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
            self.driver.reset(None)
            return self._call(tensordict_reset)

        def transform_observation_spec(self, observation_spec: Composite) -> Composite:
            observation_spec["driver_action"] = action_spec()
            return observation_spec

    return DriverAction


def copy_driver_action(tensordict: TensorDictBase) -> TensorDictBase:
    """The policy of an environment made with ``make_env(..., driver_action=NAME)``: its driver's action."""
    tensordict.set("action", tensordict.get("driver_action").clone())
    return tensordict


def _yielding_parallel_env_class():
    from torchrl.envs import ParallelEnv

    class YieldingParallelEnv(ParallelEnv):
        """torchrl's ParallelEnv whose parent process sleeps 50 us between polls of the workers' done
        flags instead of spinning: on a machine with as many cores as workers (a 2-core laptop, two
        workers) the spinning parent takes a core from a worker and two workers ran slower than one
        environment (0.88x); the shared-memory hand-over is kept."""

        POLL_S = 50e-6

        def _wait_for_workers(self, workers_range):
            if not self._use_buffers:
                return super()._wait_for_workers(workers_range)
            flags, index = self._shm_done_flags, self._worker_indices
            t0 = time.time()
            polls = 0
            while True:
                if all(flags[index[i]] for i in workers_range):
                    for i in workers_range:
                        flags[index[i]] = 0
                    return
                time.sleep(self.POLL_S)
                polls += 1
                if polls % 2000 == 0:  # about every 0.1 s: the time limit and the workers' health
                    if time.time() - t0 > self.BATCHED_PIPE_TIMEOUT:
                        raise RuntimeError(f"workers did not finish within {self.BATCHED_PIPE_TIMEOUT} s "
                                           f"(BATCHED_PIPE_TIMEOUT)")
                    for i in workers_range:
                        if not flags[index[i]] and not self._workers[i].is_alive():
                            try:
                                self._shutdown_workers()
                            finally:
                                raise RuntimeError(f"Cannot proceed, worker {i} dead.")

    return YieldingParallelEnv


def parallel_env(workers: int, **env_kwargs: Any):
    """``workers`` environments in subprocesses (``YieldingParallelEnv`` over :func:`make_env`)."""
    cls = _yielding_parallel_env_class()
    return cls(workers, make_env, create_env_kwargs=env_kwargs, mp_start_method="fork")


def make_env(task: str = "bus_route", seed: int = 0, driver_action: str | None = None, **kwargs: Any):
    """``UnicveEnv`` with ``torch.set_num_threads(1)`` (one simulator per core: threads only contend);
    ``driver_action``: an observation-only driver (``pure_pursuit``) whose action the environment adds as
    ``driver_action`` (a ``TransformedEnv``; see ``DriverAction``)."""
    torch.set_num_threads(1)
    env = UnicveEnv(task, seed=seed, **kwargs)
    if driver_action is None:
        return env
    from torchrl.envs import TransformedEnv

    return TransformedEnv(env, _driver_action_transform_class()(driver_action))


__all__ = ["DriverPolicy", "EpisodeConfig", "ObservationDriverPolicy", "UnicveEnv", "copy_driver_action", "make_env",
           "parallel_env"]
