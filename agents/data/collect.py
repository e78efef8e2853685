"""Seeded collection of driving transitions (with noise injection) into a dataset directory.

Episode k is ``env.reset(seed=seed + k)`` on one environment from ``tasks.load(task, seed=seed)``: the
same episode a fresh environment with that seed would give. With ``action_noise`` > 0 the executed
action is the driver's plus N(0, sigma) per component, clipped to the action bounds (DART-style noise
injection: the data shows recoveries from the states the noise pushes the bus into); ``noise_hold`` > 1
holds each draw for that many steps, so the bus's future departs from what its past implies (the
others' reactions to it are what a plan-conditioned world model learns from); both the executed
``action`` and the driver's clean ``expert_action`` are stored.

With ``executor`` (a driver spec, e.g. ``policy:runs/bc/policy.pt``) another driver's action is executed
while ``driver`` still labels every step's ``expert_action``: the states are the executor's, the labels
the expert's (DAgger, Ross et al. 2011). ``expert_prob`` is DAgger's beta: for each ``noise_hold`` chunk
of steps the expert's own action is executed instead with this probability, drawn from a seeded stream
of the episode. Noise, when asked for, is added to whichever action is executed.

``intention`` records the ``pedestrian_intent`` observation a policy trained with intentions reads
(``recognised``: HGNN-MSTF on the skeleton views; ``ground_truth``: the scripts'), so the data can
clone such a policy. ``stall_s`` ends an episode (truncated, status ``stalled``) once the bus has stood
that long with no red light ahead: a stuck executor would otherwise fill the data with one state until
the route monitor's 180 s blocked rule.

A row is one control step t: the observation and scene the driver acted on, the action, and what the
step returned (reward terms, ``done``, ``terminated``, ``truncated``).
"""

from __future__ import annotations

import os
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from agents.data.scene import AGENT_FEATURES, MAX_AGENTS, MapConfig, build_map_tokens, nearest_tokens, scene_agents
from agents.data.store import write_dataset
from unicve_sim.validation import check_fields

ACTION_LOW = np.array([0.0, 0.0, -1.0])
ACTION_HIGH = np.array([1.0, 1.0, 1.0])
#: route statuses that end an episode on its merits (the rest are truncations).
TERMINAL_STATUSES = ("completed", "deviated")


@dataclass(frozen=True)
class CollectConfig:
    """What to record: task, driver, episodes from ``seed``, noise, sensors, step cap, map tokens."""

    task: str
    driver: str = "expert"
    episodes: int = 1
    seed: int = 0
    action_noise: float = 0.0
    noise_hold: int = 1  # draw a new noise vector every this many steps (held noise: longer pushes)
    max_steps: int | None = None
    sensors: tuple[str, ...] = ()
    map: MapConfig = field(default_factory=MapConfig)
    reward: bool = True  # store the unified reward's terms (agents.rl.reward)
    executor: str | None = None  # driver spec whose action is executed; ``driver`` labels expert_action
    expert_prob: float = 0.0  # with an executor: chance a noise_hold chunk executes the driver's action
    intention: str | None = None  # record observation/pedestrian_intent from this source
    stall_s: float | None = None  # truncate after this long standing with no red ahead (None: never)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes!r}")
        if not (0 <= self.seed and self.seed + self.episodes <= 2 ** 32):
            raise ValueError(f"seed must be in [0, 2**32 - episodes), got {self.seed!r}")
        if not (np.isfinite(self.action_noise) and self.action_noise >= 0):
            raise ValueError(f"action_noise must be a finite sigma >= 0, got {self.action_noise!r}")
        if not isinstance(self.noise_hold, int) or self.noise_hold < 1:
            raise ValueError(f"noise_hold must be an integer >= 1, got {self.noise_hold!r}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps!r}")
        if not (np.isfinite(self.expert_prob) and 0.0 <= self.expert_prob <= 1.0):
            raise ValueError(f"expert_prob must be a probability in [0, 1], got {self.expert_prob!r}")
        from agents.rl.intention import check_intention_source

        if self.intention is not None:
            check_intention_source(self.intention, "CollectConfig.intention")
        if self.stall_s is not None and not (np.isfinite(self.stall_s) and self.stall_s > 0):
            raise ValueError(f"stall_s must be None or a finite number of seconds > 0, got {self.stall_s!r}")
        if self.executor is None:
            if self.expert_prob != 0.0:
                raise ValueError(f"expert_prob = {self.expert_prob!r} needs an executor (without one the "
                                 f"driver's action is always executed)")
        else:
            check_driver_spec(self.executor, "executor")


def check_driver_spec(spec: str, what: str) -> None:
    """A registered driver name or ``policy:PATH`` naming an existing file, else a ValueError naming it."""
    from agents.drivers.base import POLICY_PREFIX, driver_names, parse_policy_spec

    policy = parse_policy_spec(spec)
    if policy is not None:
        path = policy[0]
        if not path.is_file():
            raise ValueError(f"{what} {spec!r}: policy file {str(path)!r} does not exist")
    elif spec not in driver_names():
        raise ValueError(f"{what} {spec!r} is not a driver; valid: {', '.join(driver_names())}, "
                         f"or {POLICY_PREFIX}PATH for a learned policy")


def driver_provenance(spec: str) -> dict:
    """What identifies a driver spec in a manifest: a policy file's sha256 (a path alone can be rewritten)."""
    from agents.data.store import _sha256
    from agents.drivers.base import parse_policy_spec

    policy = parse_policy_spec(spec)
    if policy is not None:
        return {"spec": spec, "sha256": _sha256(policy[0])}
    return {"spec": spec}


def code_version() -> str | None:
    """``git rev-parse HEAD`` of the checkout this code runs from, when there is one."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


class _LatestIntention:
    """The recorder's intention estimate of the current step, handed to an executor with the same source."""

    latest = None

    def estimate(self, env):
        return self.latest


def _make_reward():
    from agents.rl.reward import TERM_NAMES, RewardConfig, UnifiedReward

    return UnifiedReward(RewardConfig()), tuple(TERM_NAMES)


def _ended(task, ts, steps: int, max_steps: int | None) -> tuple[bool, bool]:
    """(terminated, truncated) of the step just taken."""
    status = task.monitor.status.value
    if ts.last() and task.monitor.done and status in TERMINAL_STATUSES:
        return True, False
    if ts.last():
        return False, True  # timeout, blocked, stopped or the environment's time limit
    return False, max_steps is not None and steps >= max_steps


def collect(config: CollectConfig, out: str | os.PathLike | None = None, progress: bool = True,
            overwrite: bool = False) -> tuple[TensorDict, TensorDict, dict]:
    """Record ``config.episodes`` episodes; write them to ``out`` (when given); return
    (transitions, map table, manifest)."""
    import tasks
    from agents.drivers import make_driver
    from agents.rl.envs import intention_rows
    from agents.rl.episode import EpisodeConfig, StallClock
    from agents.rl.intention import make_intention
    from unicve_sim.actions import validate_action
    from unicve_sim.progress import EpisodeProgress

    t_start = time.perf_counter()
    env = tasks.load(config.task, seed=config.seed, sensors=config.sensors) if config.sensors else \
        tasks.load(config.task, seed=config.seed)
    task = env.task
    driver = make_driver(config.driver)
    executor = make_driver(config.executor) if config.executor is not None else None
    reward, term_names = _make_reward() if config.reward else (None, ())
    intent = make_intention(config.intention) if config.intention is not None else None
    shared = _LatestIntention()
    stall = StallClock(config.stall_s, EpisodeConfig().stall_signal_m) if config.stall_s is not None else None
    tokens = build_map_tokens(task.network, config.map)
    bus_size = (float(task.bus.spec.length), float(task.bus.spec.width))
    rows: dict[str, list] = {}
    episodes, walls = [], []
    sim_wall = 0.0
    for k in range(config.episodes):
        ep_seed = config.seed + k
        rng = np.random.default_rng([ep_seed, 0x6E6F697365])  # the noise stream of this episode
        beta_rng = np.random.default_rng([ep_seed, 0x62657461])  # which chunks the expert executes
        t0 = time.perf_counter()
        ts = env.reset(seed=ep_seed)
        driver.reset(env)
        if executor is not None:
            executor.reset(env)
        executed_own = 0  # steps that executed the executor's action
        if reward is not None:
            reward.reset(env)
        if intent is not None:
            intent.reset(env)
            if getattr(executor, "intention_obs", None) == config.intention:
                executor.use_intentions_from(shared)  # one HGNN-MSTF pass a step, not two
        if stall is not None:
            stall.reset()
        stalled = False
        steps = 0
        bar = EpisodeProgress(f"{config.task} seed {ep_seed} ({k + 1}/{config.episodes})", disable=not progress,
                              leave=False)
        while True:
            world = task.world
            agents, present = scene_agents(world, bus_size)
            map_index, map_mask = nearest_tokens(tokens, world.ego_pose[:2], config.map)
            obs = {name: np.asarray(v, np.float32).copy() for name, v in ts.observation.items()}
            if intent is not None:
                shared.latest = intent.estimate(env)
                obs["pedestrian_intent"] = intention_rows(task, shared.latest).numpy()
            clean = validate_action(np.asarray(driver.act(ts), np.float64))
            action = clean
            if executor is not None:  # asked every step, so a driver with memory sees the whole episode
                own = validate_action(np.asarray(executor.act(ts), np.float64))
                if steps % config.noise_hold == 0:
                    expert_turn = bool(beta_rng.random() < config.expert_prob)
                if not expert_turn:
                    action = own
                    executed_own += 1
            if config.action_noise > 0:
                if steps % config.noise_hold == 0:
                    noise = rng.normal(0.0, config.action_noise, 3)
                action = np.clip(clean + noise, ACTION_LOW, ACTION_HIGH)
            ts = env.step(action)
            steps += 1
            terms = reward.step(env, action) if reward is not None else {}
            terminated, truncated = _ended(task, ts, steps, config.max_steps)
            if stall is not None and not (terminated or truncated) and stall.update(task):
                truncated = stalled = True
            row = {"agents": agents, "agent_present": present, "map_index": map_index, "map_mask": map_mask,
                   "signal_states": np.asarray(world.signal_states, np.int64), "time": np.float32(world.time),
                   "action": action.astype(np.float32), "expert_action": clean.astype(np.float32),
                   "done": terminated or truncated, "terminated": terminated, "truncated": truncated,
                   "episode": k, "episode_seed": ep_seed, "step": steps - 1,
                   **{f"observation/{n}": v for n, v in obs.items()},
                   **{f"reward/{n}": np.float32(terms[n]) for n in (*term_names, "reward") if term_names}}
            for key, v in row.items():
                rows.setdefault(key, []).append(v)
            bar.update_from(env)
            if terminated or truncated:
                break
        bar.close()
        wall = time.perf_counter() - t0
        sim_wall += wall
        status = "stalled" if stalled else task.monitor.status.value
        episodes.append({"episode": k, "seed": ep_seed, "steps": steps, "status": status,
                         "route_completion": float(task.monitor.route_completion),
                         **({"executor_steps": executed_own} if executor is not None else {})})
        walls.append(wall)
    n = len(rows["step"])
    td = TensorDict({}, batch_size=[n])
    for key, vals in rows.items():
        arr = torch.as_tensor(np.stack([np.asarray(v) for v in vals]))
        td[tuple(key.split("/"))] = arr
    map_table = TensorDict({"points": torch.as_tensor(tokens.points), "kind": torch.as_tensor(tokens.kind),
                            "signal": torch.as_tensor(tokens.signal)}, batch_size=[tokens.n])
    manifest = {
        "task": config.task, "driver": config.driver, "episodes": config.episodes, "seed": config.seed,
        "episode_seeds": [e["seed"] for e in episodes], "action_noise": config.action_noise,
        "noise_hold": config.noise_hold, "executor": driver_provenance(config.executor) if config.executor else None,
        "expert_prob": float(config.expert_prob), "max_steps": config.max_steps,
        "intention": config.intention, "stall_s": config.stall_s, "sensors": list(config.sensors), "transitions": n,
        "map": asdict(config.map), "map_tokens": tokens.n, "signal_groups": list(tokens.signal_groups),
        "max_agents": MAX_AGENTS, "agent_features": list(AGENT_FEATURES),
        "reward_terms": list(term_names), "code_version": code_version(), "per_episode": episodes,
        "control_timestep_s": float(env.control_timestep()),
    }
    stats = {"transitions_per_s": n / max(sim_wall, 1e-9), "wall_s": time.perf_counter() - t_start,
             "episode_wall_s": [round(w, 3) for w in walls]}  # timings: returned, not written (bytes stay seed-determined)
    if out is not None:
        write_dataset(out, td, map_table, manifest, overwrite=overwrite)
    return td, map_table, {**manifest, "stats": stats}
